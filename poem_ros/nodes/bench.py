"""
`poem bench ros`: the recorder under load and the policy server's latency, over real DDS.

Recorder: this process publishes state + command + reward at ``rate`` Hz for ``duration`` s to a
recorder process, waits until the recorder's ``~/status`` stops growing (or shows everything),
stops it (waited for while it writes), then counts what its bag holds (loss must be 0) and the
write throughput. Policy server: a policy-server process answers ``latency_states`` states sent one
at a time; the round trip (state out → command in) is timed here, and the server's own inference
latency (state in → command out) is read from its ``~/latency`` report. Streaming
(``--stream-hz``): states at a fixed rate to a server with ``policy_server.rate_hz``, counting the
commands per second that come back.
"""

from __future__ import annotations

from pathlib import Path
import time
from typing import Any, TYPE_CHECKING

from diagnostic_msgs.msg import DiagnosticArray
import numpy as np
from poem_ros.bags import bag_info
from poem_ros.bags.layout import topic_names
from poem_ros.nodes.processes import ros_env, start_node
from poem_ros.nodes.runtime import latched, reliable, stamp, status_values
from poem_ros.nodes.serving import close_context, ros_context, serving, spin_until
from poem_ros.schema import dump_parameters
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Float64MultiArray

if TYPE_CHECKING:
    from poem_ros.settings import Setup

__all__ = ['bench_recorder', 'bench_policy_server', 'bench_policy_stream']


def _await_written(
    executor: Any, written: dict[str, int], want: dict[str, int], stall: float = 30.0
) -> None:
    """
    Spin until the recorder's status shows every message sent.

    Or shows no progress for ``stall`` seconds (what is missing then counts as lost).
    """
    last, since = dict(written), time.monotonic()
    while any(written.get(t, 0) < n for t, n in want.items()) and time.monotonic() - since < stall:
        executor.spin_once(timeout_sec=0.05)
        if written != last:
            last, since = dict(written), time.monotonic()


def bench_recorder(cfg: Setup, out: Path, rate: float, duration: float) -> dict[str, Any]:
    """
    Publish the layout topics at ``rate`` Hz to a recorder process.

    Report loss and throughput.
    """
    names = topic_names(cfg)
    out.mkdir(parents=True, exist_ok=True)
    params = out / 'recorder.yaml'
    params.write_text(dump_parameters(cfg.override({'recorder': {'out': str(out / 'bags')}})))
    proc = start_node('recorder', params, out / 'logs', env=ros_env(), writes=(out / 'bags',))
    ctx, node, executor = ros_context()
    written: dict[str, int] = {}
    try:
        node.create_subscription(DiagnosticArray, '/recorder/status', lambda m: written.update(
            {t: int(v) for t, v in status_values(m)[1].items() if v.isdigit()}), latched())
        pubs = {'js': node.create_publisher(JointState, names.joint_states, reliable(1000)),
                'cmd': node.create_publisher(Float64MultiArray, names.commands, reliable(1000)),
                'r': node.create_publisher(Float64, names.reward, reliable(1000))}
        if not spin_until(
            executor, lambda: all(p.get_subscription_count() for p in pubs.values()), 60.0
        ):
            raise RuntimeError(f'the recorder did not subscribe within 60 s; see {proc.log}')
        period, sent, t0 = 1.0 / rate, 0, time.perf_counter()
        total = int(rate * duration)
        late = 0
        while sent < total:
            target = t0 + sent * period
            now = time.perf_counter()
            if now < target:
                time.sleep(target - now)
            elif now - target > period:
                late += 1
            msg = JointState(
                name=['pendulum_joint'], position=[0.001 * sent], velocity=[0.0], effort=[0.1]
            )
            msg.header.stamp = stamp(sent * 1_000_000)
            pubs['js'].publish(msg)
            pubs['cmd'].publish(Float64MultiArray(data=[0.1]))
            pubs['r'].publish(Float64(data=-1.0))
            sent += 1
        send_s = time.perf_counter() - t0
        _await_written(
            executor, written, {names.joint_states: sent, names.commands: sent, names.reward: sent}
        )
    finally:
        try:
            close_context(ctx, node, executor)
        finally:
            rc = proc.stop()
    close_s = time.perf_counter() - t0 - send_s
    bag = out / 'bags' / 'bag_0000'
    info = bag_info(bag, cfg)
    counts = {t: v['count'] for t, v in info['topics'].items()}
    want = {names.joint_states: sent, names.commands: sent, names.reward: sent}
    lost = {t: n - counts.get(t, 0) for t, n in want.items()}
    size = sum(f.stat().st_size for f in bag.iterdir())
    return {
        'rate_hz': rate,
        'duration_s': round(send_s, 2),
        'published': 3 * sent,
        'recorded': sum(counts.get(t, 0) for t in want),
        'lost': lost,
        'lost_total': sum(lost.values()),
        'publisher_late_periods': late,
        'messages_per_s': round(3 * sent / send_s, 1),
        'bag_mb': round(size / 1e6, 3),
        'bag_mb_per_s': round(size / 1e6 / send_s, 3),
        'recorder_exit': rc,
        'close_s_after_last_message': round(close_s, 2),
        'bag': str(bag),
    }


def _state(rng: np.random.Generator) -> Any:
    """Return a random pendulum state message."""
    return JointState(name=['pendulum_joint'], position=[float(rng.uniform(-np.pi, np.pi))],
                      velocity=[float(rng.uniform(-8, 8))], effort=[])


def bench_policy_server(cfg: Setup, actor: Path, out: Path, states: int,
                        backend: str | None = None) -> dict[str, Any]:
    """
    Send states one at a time to a policy-server process (on ``backend``: default the config's).

    Time round trips and read its report.
    """
    rng = np.random.default_rng(0)
    rtt = []
    backend = backend or cfg.policy_server.backend
    with serving(cfg, actor, out, 10, backend=backend) as served:
        for _ in range(states):
            n = len(served.got)
            t = time.perf_counter()
            served.pub.publish(_state(rng))
            if not spin_until(served.executor, lambda n=n: len(served.got) > n, 1.0):
                continue
            rtt.append((served.got[-1] - t) * 1e6)
        served.await_report()
    rtt_a = np.asarray(rtt)
    server = served.reports[-1] if served.reports else {}
    return {
        'states': states,
        'answered': int(rtt_a.size),
        'round_trip_us': (
            {
                'p50': float(np.percentile(rtt_a, 50)),
                'p99': float(np.percentile(rtt_a, 99)),
                'max': float(rtt_a.max()),
            }
            if rtt_a.size
            else {}
        ),
        'server_inference_us': {
            k: float(server[k]) for k in ('p50_us', 'p99_us', 'max_us') if k in server
        },
        'actor': str(actor),
        'backend': backend,
    }


def bench_policy_stream(cfg: Setup, actor: Path, out: Path, input_hz: float, serve_hz: float,
                        duration: float) -> dict[str, Any]:
    """
    Stream states to a policy-server process; count the commands that come back.

    States at ``input_hz`` for ``duration`` s to a server at ``serve_hz`` (policy_server.rate_hz;
    0: one command per state); the commands per second are counted after the first second, and the
    server's latency percentiles (state in → command out) read from its ``~/latency`` report.
    """
    rng = np.random.default_rng(0)
    with serving(cfg, actor, out, 100, rate_hz=serve_hz) as served:
        period, sent, late, t0 = 1.0 / input_hz, 0, 0, time.perf_counter()
        total = int(input_hz * duration)
        while sent < total:
            target = t0 + sent * period
            while time.perf_counter() < target:
                served.executor.spin_once(timeout_sec=max(0.0, target - time.perf_counter()))
            if time.perf_counter() - target > period:
                late += 1
            served.pub.publish(_state(rng))
            sent += 1
        end = time.perf_counter()
        served.await_report()
    got = served.got
    window = [t for t in got if t0 + 1.0 <= t <= end]
    span = max(end - t0 - 1.0, 1e-9)
    server = served.reports[-1] if served.reports else {}
    return {
        'input_hz': round(sent / (end - t0), 1),
        'serve_rate_hz': serve_hz,
        'states_sent': sent,
        'publisher_late_periods': late,
        'commands': len(got),
        'commands_per_s': round(len(window) / span, 2),
        'server_us': {
            k: float(server[k])
            for k in (
                'count',
                'p50_us',
                'p99_us',
                'max_us',
                'sent_to_command_p50_us',
                'sent_to_command_p99_us',
            )
            if k in server
        },
    }
