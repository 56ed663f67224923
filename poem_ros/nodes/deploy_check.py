"""
`poem deploy-check RUN BAG`: before a robot moves, its own states through the policy server.

The bag's states are sent one at a time (lock step, as the demo's sim does) to a policy-server
process serving the run, over the configured topics, each stamped as the robot stamped it; every
command that answers one is kept and compared with what the offline actor makes of the same state
through the same limits (:func:`~poem_ros.report.deploy_check.offline_commands`). The contract is
checked against the bag beside it (:mod:`poem_ros.report.deploy_check`). The server runs with
``rate_hz`` 0 (one command per state, as lock step needs), no exploration, no age limit, no
support cut-off (the support is this check's own finding) and a deadline of a minute: parity is
what the actor answers, not how fast the machine running the check is (`poem bench ros` times it).
"""

from __future__ import annotations

from collections.abc import Callable
import dataclasses
from functools import partial
from pathlib import Path
from typing import Any, TYPE_CHECKING

import numpy as np
from poem_ros.bags.layout import state_spec, StateSpec
from poem_ros.bags.reader import read_state_log, StateLog
from poem_ros.envs.systems import make_system
from poem_ros.errors import ActorError, BagError, PoemError
from poem_ros.learn.actor_gate import load_checked_actor, probe_states
from poem_ros.learn.command_limits import limits_of, position_slice
from poem_ros.learn.contract import Contract, contract_of
from poem_ros.learn.onnx_actor import ONNX_FILE, OnnxActor
from poem_ros.learn.run_seal import gate_states_of, SealedRun
from poem_ros.learn.support import support_of_run
from poem_ros.nodes.runtime import Commands, header_ns, stamp
from poem_ros.nodes.serving import serving, spin_until
from poem_ros.report import deploy_check as dc
from poem_ros.served_actor import onnx_answer, torch_answer
from sensor_msgs.msg import JointState
import torch

if TYPE_CHECKING:
    from poem_ros.settings import Setup

__all__ = ['MAX_STATES', 'REPLAY_DEADLINE_MS', 'joint_state_messages', 'replay', 'load_reference',
           'judge', 'deploy_check']

MAX_STATES = 2000
"""States replayed by default: a minute of a 30 Hz log, a couple of seconds over DDS."""

REPLAY_DEADLINE_MS = 60_000.0
"""The replayed server's inference deadline: a busy checking machine is not a late robot."""


def _bag_order(log: StateLog, spec: StateSpec) -> list[int]:
    """Return the spec's joints in the order the bag's state messages list them most often."""
    order = [spec.joints.index(n) for n in log.main_order[0] if n in spec.joints]
    return order if sorted(order) == list(range(len(spec.joints))) else list(
        range(len(spec.joints)))


def joint_state_messages(states: np.ndarray, times_ns: np.ndarray, spec: StateSpec,
                         order: list[int]) -> list[JointState]:
    """
    Return one JointState per raw state, its joints in ``order``, stamped with its time.

    As the robot's driver sent them: each field of the state (positions, velocities, efforts) over
    the joints.
    """
    n = len(spec.joints)
    cols = {f: slice(i * n, (i + 1) * n) for i, f in enumerate(spec.fields)}
    names = [spec.joints[j] for j in order]
    msgs = []
    for x, t in zip(states, times_ns):
        msg = JointState(name=names)
        for field, cut in cols.items():
            setattr(msg, field, [float(v) for v in x[cut][order]])
        msg.header.stamp = stamp(int(t))
        msgs.append(msg)
    return msgs


def replay(cfg: Setup, run: Path, msgs: list[JointState], out: Path, backend: str,
           progress: Callable[[int, int], None] | None = None,
           timeout: float = 5.0) -> np.ndarray:
    """
    Send ``msgs`` one at a time to a policy server on ``run``; return each one's command.

    NaN rows for the states no command answered within ``timeout`` seconds of being sent or
    of the last state (an answer that comes late, a busy machine's first inference, still counts).
    """
    commands = Commands(cfg)
    answers = _Answers(commands, np.full((len(msgs), commands.spec.action_dim), np.nan),
                       {header_ns(msg): i for i, msg in enumerate(msgs)})
    keys = {'backend': backend, 'rate_hz': 0.0, 'max_unsupported_s': 0.0, 'explore_std': 0.0,
            'max_age': 0.0, 'stale_after': 3600.0, 'deadline_ms': REPLAY_DEADLINE_MS}
    with serving(cfg, run, out, 10, **keys) as served:
        answers.received = served.commands
        for i, msg in enumerate(msgs):
            served.pub.publish(msg)
            spin_until(served.executor, partial(answers.taken, i), timeout)
            if progress is not None:
                progress(i + 1, len(msgs))
        spin_until(served.executor, answers.taken, timeout)
    return answers.sent


@dataclasses.dataclass
class _Answers:
    """The command each replayed state got, matched by the stamp of the state it answers."""

    commands: Commands
    sent: np.ndarray
    rows: dict[int, int]
    received: list[Any] = dataclasses.field(default_factory=list)
    seen: int = 0

    def taken(self, row: int | None = None) -> bool:
        """
        Take the commands received since the last call; say whether ``row`` is answered.

        ``row`` None: whether every row is.
        """
        for command in self.received[self.seen:]:
            i = self.rows.get(self.commands.answered(command))
            if i is not None and np.isnan(self.sent[i]).any():
                self.sent[i] = np.asarray(self.commands.values(command), dtype=np.float64)
        self.seen = len(self.received)
        return not np.isnan(self.sent if row is None else self.sent[row]).any()


def _onnx_contract(sealed: SealedRun) -> Contract | None:
    """Return the contract the run's actor.onnx carries (None without one)."""
    data = sealed.data.get(ONNX_FILE)
    return None if data is None else OnnxActor(data, sealed.run / ONNX_FILE).contract


def load_reference(run: Path, cfg: Setup,
                   backend: str = 'torch') -> tuple[torch.nn.Module, SealedRun]:
    """
    Return the offline actor (rebuilt from the run's weights, gated) and the run, read whole.

    On ``backend`` onnxruntime the run's actor.onnx is checked as the server checks it
    (:func:`~poem_ros.served_actor.onnx_answer`) before anything starts: a run without one,
    or with one the server would refuse, is one ActorError at once, not a server that never
    comes up.
    """
    system = make_system(cfg)
    probes = probe_states(*system.state_box())
    module, sealed = load_checked_actor(run, system, probes, cfg.policy_server.max_saturated,
                                        None, None, cfg.policy_server.max_chatter)
    if backend == 'onnxruntime':
        if ONNX_FILE not in sealed.data:
            raise ActorError(f'run {sealed.run} has no {ONNX_FILE} (a run from before the ONNX'
                             ' export, or one whose export failed): refit it, or use'
                             ' --backend torch')
        onnx_answer(sealed, module, system, probes, gate_states_of(sealed, system.state_dim))
    return module, sealed


def judge(cfg: Setup, module: torch.nn.Module, sealed: SealedRun, log: StateLog,
          send: Callable[[np.ndarray, np.ndarray], np.ndarray], max_states: int = MAX_STATES,
          tolerance: float = dc.TOLERANCE, max_outside: float = dc.MAX_OUTSIDE,
          backend: str = 'torch', warm: bool = False) -> dict[str, Any]:
    """
    Return the findings on a robot's states ``log`` and on what ``send`` answered for them.

    ``send(states, times_ns)`` returns the command the policy server sent for each of the first
    ``max_states`` usable states (NaN rows where none came): the bag replayed over topics, or the
    commands a shadow server sent live. ``warm``: the server answered states before the first one
    (live), so the first command only serves as the previous of the second and is not compared.
    """
    system, spec = make_system(cfg), state_spec(cfg)
    expected = contract_of(cfg, sealed.summary['files'])
    states, times = dc.usable_states(log)
    try:
        contract = dc.check_contract(_onnx_contract(sealed), expected)
    except PoemError as exc:  # an actor.onnx that is not ours: the contract check fails, named
        contract = dc.Finding('contract', False, str(exc)[:400])
    findings = [contract, dc.check_rate(times, cfg),
                dc.check_joints(log, spec),
                dc.check_logged_commands(log, system, expected.actions)]
    support = support_of_run(sealed, system.state_dim, tuple(system.angles))
    found, support_report = dc.check_support(states, support, expected.state_layout, max_outside)
    findings.append(found)
    n = min(len(states), max_states)
    figures: dict[str, Any] = {'run': str(sealed.run), 'bag': str(log.path), 'backend': backend,
                               'states': int(len(states)), 'replayed': n,
                               'support': support_report}
    if n:
        sent = send(states[:n], times[:n])
        offline = dc.offline_commands(torch_answer(module), states[:n], times[:n], system,
                                      limits_of(cfg),
                                      position_slice(spec.fields, len(spec.joints)), sent)
        sent, offline = (sent[1:], offline[1:]) if warm else (sent, offline)
        findings.append(dc.check_parity(sent, offline, tolerance, backend))
        answered = np.all(np.isfinite(sent), axis=1)
        figures['largest_difference'] = (float(np.abs(sent - offline)[answered].max())
                                         if answered.any() else None)
    return _result(findings, figures)


def deploy_check(run: Path, bag: Path, cfg: Setup, out: Path, backend: str = 'torch',
                 max_states: int = MAX_STATES, tolerance: float = dc.TOLERANCE,
                 max_outside: float = dc.MAX_OUTSIDE,
                 progress: Callable[[int, int], None] | None = None,
                 cache: Path | None = None) -> dict[str, Any]:
    """
    Check ``run`` against the robot's ``bag`` and replay it through a policy-server process.

    Return the findings, the figures and the report text; ``ok`` is whether every check passed.
    ``cache``: the folder where the bag's state log is kept once read (none: the bag is read).
    """
    module, sealed = load_reference(run, cfg, backend)
    try:
        log = read_state_log(bag, cfg, cache)
    except BagError as exc:
        if 'joint' not in str(exc):
            raise
        finding = dc.Finding('joints', False, str(exc)[:400])
        return _result([finding], {'run': str(run), 'bag': str(bag), 'backend': backend})
    spec = state_spec(cfg)

    def send(states: np.ndarray, times: np.ndarray) -> np.ndarray:
        msgs = joint_state_messages(states, times, spec, _bag_order(log, spec))
        return replay(cfg, run, msgs, out, backend, progress)

    return judge(cfg, module, sealed, log, send, max_states, tolerance, max_outside, backend)


def _result(findings: list[dc.Finding], figures: dict[str, Any]) -> dict[str, Any]:
    """Return the JSON result: verdict, failed checks, findings, figures and the report."""
    failed = [f.check for f in findings if not f.ok]
    return {'ok': not failed, 'failed': failed, 'findings': [f.as_json() for f in findings],
            'figures': figures, 'report': dc.render(findings, figures)}
