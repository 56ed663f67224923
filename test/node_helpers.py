"""
Helpers for node tests (importable as `node_helpers`).

Parameters from a config tree, actor files, the counts a node's ``~/status`` reports.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from poem_ros.schema import flatten
import torch


def params(tree: dict[str, Any]) -> list[Any]:
    """ROS parameter overrides (dotted config keys) from a nested config tree."""
    from rclpy.parameter import Parameter
    return [Parameter(k, value=v) for k, v in flatten(tree).items()]


def linear_pendulum_run(run: Path, gain: list[float], limit: float = 2.0,
                        onnx: bool = True) -> Path:
    """
    Return a run directory with u = limit·tanh(K s / limit) as its actor.

    actor.pt2, its weights-only actor.state.pt, its actor.onnx (unless not ``onnx``: a run from
    before the ONNX export) and summary.json with their hashes: what a policy server accepts when
    the path is announced.
    """
    from poem_ros.core.policies import export_actor, LinearActor, save_state
    from poem_ros.core.representation import Standardizer, StateMap
    run.mkdir(parents=True)
    actor = LinearActor(
        2, 1, 'full', torch.tensor([gain], dtype=torch.float64), torch.tensor([limit])
    )
    spec = {
        'kind': 'linear',
        'state_dim': 2,
        'action_dim': 1,
        'hidden': [],
        'activation': 'relu',
        'limit': [limit],
        'structure': 'full',
        'init_gain': list(gain),
    }
    save_state(
        actor,
        spec,
        StateMap(2, (0,)),
        Standardizer(torch.zeros(3), torch.ones(3)),
        run / 'actor.state.pt',
    )
    export_actor(actor, 2, run / 'actor.pt2')
    if onnx:
        _export_onnx(run, None)
    seal(run)
    return run


def _export_onnx(run: Path, cfg: Any) -> None:
    """Write the run's actor.onnx for ``cfg`` (default: the built-in pendulum)."""
    from poem_ros.learn.onnx_actor import export_onnx
    from poem_ros.settings import load_setup
    said: list[str] = []
    assert export_onnx(run, cfg if cfg is not None else load_setup(None), said.append), said


def deployable_pendulum_run(run: Path, gain: list[float], states: Any = None,
                            cfg: Any = None) -> Path:
    """
    Return :func:`linear_pendulum_run` with what `poem fit` adds: config.yaml and actor.onnx.

    And, given fitted ``states`` (n, 2), the data support the run was "fitted" on (support.npz).
    """
    from poem_ros.atomic import atomic_write_text
    from poem_ros.learn.support import write_support
    from poem_ros.schema import dump_config
    from poem_ros.settings import load_setup
    linear_pendulum_run(run, gain, onnx=False)
    cfg = cfg if cfg is not None else load_setup(None)
    atomic_write_text(run / 'config.yaml', dump_config(cfg))
    if states is not None:
        write_support(run, states, states, (0,), 0)
    _export_onnx(run, cfg)
    return seal(run)


def seal(run: Path, key: bytes | None = None, **summary: Any) -> Path:
    """Write summary.json with the file hashes (and signature) the learner writes."""
    from poem_ros.learn.run_seal import seal_run
    return seal_run(run, key, **summary)


class Payload:
    """A pickle payload: unpickling it runs code, which writes a marker file."""

    def __init__(self, marker: Path) -> None:
        """Remember where the marker goes."""
        self.marker = marker

    def __reduce__(self) -> tuple[Any, tuple[Path, str]]:
        """Unpickle as a call of Path.write_text: code run by whoever loads the pickle."""
        return (Path.write_text, (self.marker, 'ran'))


def linear_pendulum_actor(path: Path, gain: list[float], limit: float = 2.0) -> Path:
    """Export u = limit·tanh(K s / limit) for the pendulum as actor.pt2."""
    from poem_ros.core.policies import export_actor, LinearActor

    actor = LinearActor(
        2, 1, 'full', torch.tensor([gain], dtype=torch.float64), torch.tensor([limit])
    )
    export_actor(actor, 2, path)
    return path


#: The policy server's wall-clock limits, out of the way of a test about something else: on a busy
#: machine a pause between two states passes the default stale_after (0.5 s) and a state waits
#: in the queue past max_age (1 s), and the zero command or the skipped state reads as the answer.
#: The tests of those limits set them.
PATIENT = {'stale_after': 3600.0, 'max_age': 0.0}


def start_server(ros_context: Any, executor: Any, tree: dict[str, Any]) -> Any:
    """
    Return a policy server in-process with ``tree``'s keys as parameters, on ``executor``.

    With :data:`PATIENT` limits unless ``tree`` sets them.
    """
    from poem_ros.nodes.policy_server import PolicyServerNode
    tree = {**tree, 'policy_server': {**PATIENT, **tree.get('policy_server', {})}}
    node = PolicyServerNode(context=ros_context, parameter_overrides=params(tree))
    executor.add_node(node)
    return node


def wait_connected(executor: Any, rig: Any, server: Any) -> None:
    """Spin until the server's commands reach the rig and the rig's states reach the server."""
    from ros_helpers import spin_until
    assert spin_until(
        executor,
        lambda: server.pub_cmd is not None
        and server.pub_cmd.get_subscription_count() > 0
        and rig.states.get_subscription_count() > 0,
        timeout=10.0,
    )


def until_started(executor: Any, proc: Any, ready: Any, timeout: float = 600.0) -> bool:
    """
    Spin until ``ready()`` while the node process ``proc`` runs; return ``ready()``.

    A node process's start (imports, discovery) takes seconds of CPU and minutes on a starved
    machine: the wait is for the start, not against a deadline. One that exits ends the wait at
    once; ``timeout`` only stops a hang.
    """
    from ros_helpers import spin_until
    spin_until(executor, lambda: ready() or not proc.running(), timeout=timeout)
    return bool(ready())


def status_counts(node: Any, topic: str) -> dict[str, int]:
    """
    Return a dict kept up to date with the per-topic counts of a latched ``~/status``.

    The counts on ``topic`` (a recorder's written counts, a sim's published ones), for waiting on
    evidence instead of on a timer.
    """
    from diagnostic_msgs.msg import DiagnosticArray
    from poem_ros.nodes.runtime import latched, status_values
    counts: dict[str, int] = {}

    def keep(msg: Any) -> None:
        counts.update({k: int(v) for k, v in status_values(msg)[1].items() if v.isdigit()})
    node.create_subscription(DiagnosticArray, topic, keep, latched())
    return counts


def exported(path: Path) -> torch.nn.Module:
    """
    Return an actor.pt2 loaded as any tool loads it (torch.export, no project code).

    The portable export under test.
    """
    return torch.export.load(str(path)).module()
