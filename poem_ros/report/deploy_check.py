"""
The checks of `poem deploy-check`: a run's contract against a bag of the robot's states.

ROS-free.

Each check is a :class:`Finding`, named and said in one line:

- ``rate``: the bag's state period (median of its stamps' gaps) against the run's ``system.dt``,
  within :data:`RATE_TOL`; stamps that repeat or go back fail it
  (:mod:`~poem_ros.learn.stamps`); a faster driver passes only where ``policy_server.rate_hz``
  brings the commands down to the learned rate (or the fit resampled with ``data.rate_hz``).
- ``joints``: the joints of the bag's joint_states in message order against the state order of the
  run (a controller that reads the state by index, as actor.onnx's contract does, takes them so).
- ``logged commands``: the commands the bag holds against the run's action box (another scale or
  unit shows up as commands beyond it).
- ``support``: the share of the bag's states outside the data the run was fitted on, and where.
- ``contract``: the run's actor.onnx contract against its config (joints, layout, dt, hashes).
- ``parity``: the commands the policy server sent over topics against the offline actor's on the
  same states, through the same limits, to ``tolerance``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, TYPE_CHECKING

import numpy as np
from poem_ros.bags.layout import StateSpec
from poem_ros.bags.streams import defect_codes, Rows
from poem_ros.envs.base import System
from poem_ros.learn.command_limits import CommandLimits
from poem_ros.learn.contract import Contract
from poem_ros.learn.stamps import describe_faults, stamp_faults
from poem_ros.learn.support import Support

if TYPE_CHECKING:
    from collections.abc import Callable, Sequence

    from poem_ros.bags.reader import StateLog
    from poem_ros.learn.sections import ReadsLimitSections

__all__ = ['Finding', 'RATE_TOL', 'TOLERANCE', 'MAX_OUTSIDE', 'usable_states', 'check_rate',
           'check_joints', 'check_logged_commands', 'check_support', 'check_contract',
           'check_parity', 'offline_commands', 'render']

RATE_TOL = 0.05
"""The largest relative difference between the bag's state period and system.dt."""
TOLERANCE = 1e-6
"""The largest difference between a sent and an offline command (float64 over DDS is exact)."""
MAX_OUTSIDE = 0.05
"""The largest share of a bag's states outside the run's data support that passes."""


@dataclass(frozen=True)
class Finding:
    """One check: its name, whether it passed and what it found, in one line."""

    check: str
    ok: bool
    detail: str

    def as_json(self) -> dict[str, Any]:
        """Return the finding as a JSON object."""
        return asdict(self)


def usable_states(log: StateLog) -> tuple[np.ndarray, np.ndarray]:
    """
    Return the bag's usable states (finite, every joint) in bag order and their times (ns).

    The header stamp where the driver set one, else the bag's receive time.
    """
    st = log.states
    ok = defect_codes(st.defects, len(st.times))[0] == 0
    ok &= np.all(np.isfinite(st.states), axis=1)
    stamps = np.where(np.asarray(st.stamps) > 0, st.stamps, st.times).astype(np.int64)
    return np.asarray(st.states)[ok], stamps[ok]


def _period(times_ns: np.ndarray) -> float | None:
    """Return the median valid gap (later than the stamp before, in bag order), s; None: none."""
    gaps = np.diff(np.asarray(times_ns, dtype=np.int64)) / 1e9
    gaps = gaps[gaps > 0]
    return float(np.median(gaps)) if gaps.size else None


def check_rate(times_ns: np.ndarray, cfg: ReadsLimitSections) -> Finding:
    """
    Check the bag's state rate against the rate the run was learned at (system.dt).

    Stamps are evidence: a stream whose stamps repeat or go back (in bag order) fails, named in
    one line, whatever its median gap says; the period is the median of the valid gaps alone.
    """
    dt = float(cfg.system.dt)
    faulty = describe_faults(stamp_faults(times_ns))
    if faulty is not None:
        return Finding('rate', False, f"{faulty}: the server's rate limit and support window"
                                      " take no time from them; fix the driver's stamps")
    period = _period(times_ns)
    if period is None:
        return Finding('rate', False, 'fewer than two timed states: the rate cannot be told')
    said = (f'states at {1 / period:.4g} Hz (period {period * 1e3:.4g} ms), the run was learned'
            f' at {1 / dt:.4g} Hz (system.dt {dt:g} s)')
    if abs(period - dt) <= RATE_TOL * dt:
        return Finding('rate', True, said)
    served = float(cfg.policy_server.rate_hz)
    if period < dt and served > 0 and abs(1 / served - dt) <= RATE_TOL * dt:
        return Finding('rate', True, f'{said}; policy_server.rate_hz {served:g} acts at the'
                                     ' learned rate on the latest state')
    return Finding('rate', False, f'{said}: serve it with policy_server.rate_hz {1 / dt:.4g} (the'
                                  ' learned rate, on the latest state), and learn from such logs'
                                  f' with data.rate_hz {1 / dt:.4g}')


def check_joints(log: StateLog, spec: StateSpec) -> Finding:
    """Check the joints of the bag's state messages, in message order, against the run's."""
    want = list(spec.joints)
    names, count = log.main_order
    if not count:
        return Finding('joints', False, 'the bag holds no joint_states names')
    order = [n for n in names if n in want]
    total = sum(log.name_orders.values())
    if order == want:
        return Finding('joints', True, f"{want} in the run's order ({count} of {total} state"
                                       ' messages name them so)')
    if sorted(order) == sorted(want):
        return Finding(
            'joints', False,
            f"joint order: the bag lists {order}, the run's state takes {want}; the policy"
            ' server maps them by name, but a controller feeding actor.onnx by index must reorder'
            " them by the contract's joints (or the driver publish them in the run's order)")
    missing = [j for j in want if j not in order]
    return Finding('joints', False, f"the bag's joint_states name {list(names)[:12]}, without"
                                    f' {missing} (topics.joints maps other names)')


def check_logged_commands(log: StateLog, system: System, actions: Sequence[str]) -> Finding:
    """Check the bag's logged commands against the run's action box (scale and units)."""
    if log.commands is None or not len(log.commands.times):
        return Finding('logged commands', True, 'the bag logs no commands: nothing to compare')
    rows = log.commands.values
    values = np.asarray(rows.values if isinstance(rows, Rows) else np.vstack(list(rows)),
                        dtype=np.float64)
    values = values[np.all(np.isfinite(values), axis=1)]
    if values.shape[1] != system.action_dim or not len(values):
        return Finding('logged commands', False, f"the bag's commands are not"
                                                 f' {system.action_dim} numbers wide')
    low, high = values.min(axis=0), values.max(axis=0)
    if not system.bounded:
        return Finding('logged commands', True, f'{low.tolist()} … {high.tolist()}: the run has'
                                                ' no action box')
    slack = 0.01 * (system.action_high - system.action_low)
    beyond = (low < system.action_low - slack) | (high > system.action_high + slack)
    said = ', '.join(f'{a} {lo:.4g} … {hi:.4g} (box {bl:.4g} … {bh:.4g})' for a, lo, hi, bl, bh
                     in zip(actions, low, high, system.action_low, system.action_high))
    if beyond.any():
        return Finding('logged commands', False, f"beyond the run's action box: {said} — another"
                                                 ' scale or unit than the run learned with')
    return Finding('logged commands', True, f'within the action box: {said}')


def check_support(states: np.ndarray, support: Support | None, names: Sequence[str],
                  max_share: float = MAX_OUTSIDE) -> tuple[Finding, dict[str, Any]]:
    """Check the share of the bag's states outside the run's data support, and where."""
    if support is None:
        return Finding('support', True, 'the run keeps no data sample: not checked'), {}
    report = support.report(states, names)
    share = float(report['share'])
    where = '; '.join(
        f"{a['name']} {a['seen_low']:.3g} … {a['seen_high']:.3g} (data {a['data_low']:.3g} …"
        f" {a['data_high']:.3g}: {a['below'] + a['above']:.0%} beyond)"
        for a in report['axes'][:3]
    )
    said = (f"{share:.1%} of {report['states']} states outside the data the run was fitted on"
            + (f': {where}' if where else '')
            + (f"; {report['far']:.1%} within the ranges but far from every fitted state"
               if report.get('far') else ''))
    return Finding('support', share <= max_share, said + (
        '' if share <= max_share else f' (more than {max_share:.0%})')), report


def check_contract(contract: Contract | None, expected: Contract) -> Finding:
    """Check the run's actor.onnx contract against the one its config and files make."""
    if contract is None:
        return Finding('contract', True, 'the run has no actor.onnx: the torch actor is the'
                                         ' contract (serve with policy_server.backend torch)')
    fields = ('joints', 'state_layout', 'actions', 'action_low', 'action_high', 'dt',
              'config_sha256')
    wrong = [f for f in fields if getattr(contract, f) != getattr(expected, f)]
    if wrong:
        return Finding('contract', False, f"actor.onnx's contract differs from the run in"
                                          f' {wrong}: it was exported for another setup')
    return Finding('contract', True, f'actor.onnx: {len(contract.state_layout)} inputs'
                                     f' {_listed(contract.state_layout)},'
                                     f' {len(contract.actions)} outputs'
                                     f' {_listed(contract.actions)}, {contract.dtype},'
                                     f' dt {contract.dt:g} s')


def _listed(names: Sequence[str], most: int = 16) -> str:
    """Return every name, or the first ``most`` and how many more: a count and its names agree."""
    shown = list(names[:most])
    return f'{shown}' if len(names) <= most else f'{shown} and {len(names) - most} more'


def offline_commands(answer: Callable[[np.ndarray], np.ndarray], states: np.ndarray,
                     times_ns: np.ndarray, system: System, limits: CommandLimits,
                     positions: slice | None, sent: np.ndarray | None = None) -> np.ndarray:
    """
    Return what the policy server would send for each state in turn, computed here.

    The actor in one batch, clamped to the box, then the server's rate and soft position limits
    state by state (they depend on the command before). With ``sent`` (the commands the server
    sent), each is limited from the server's previous command, not from this function's.
    """
    raw = system.clip_actions(np.asarray(answer(states), dtype=np.float64))
    limits.reset()
    out = np.empty_like(raw)
    for i in range(len(raw)):  # sequential by nature: each command is limited by the one before
        if sent is not None and i and np.all(np.isfinite(sent[i - 1])):
            limits.follow(sent[i - 1], times_ns[i - 1] / 1e9)
        pos = states[i, positions] if positions is not None else None
        out[i] = limits.apply(raw[i], pos, times_ns[i] / 1e9)
    return out


def check_parity(sent: np.ndarray, offline: np.ndarray, tolerance: float = TOLERANCE,
                 backend: str = 'torch') -> Finding:
    """Check the commands the server sent over topics against the offline ones."""
    answered = np.all(np.isfinite(sent), axis=1)
    if not answered.any():
        return Finding('parity', False, 'the policy server answered none of the replayed states')
    diff = np.abs(sent[answered] - offline[answered])
    worst = float(diff.max())
    at = int(np.flatnonzero(answered)[int(np.argmax(diff.max(axis=1)))])
    missed = int((~answered).sum())
    said = (f'largest difference {worst:.3g} over {int(answered.sum())} commands'
            f' ({backend} backend; at state {at})'
            + (f'; {missed} state(s) unanswered' if missed else ''))
    return Finding('parity', worst <= tolerance and not missed,
                   said + ('' if worst <= tolerance else f' (more than {tolerance:g})'))


def render(findings: Sequence[Finding], figures: dict[str, Any]) -> str:
    """Return the report: one line per check, then the verdict naming what failed."""
    lines = [f"deploy check of {figures.get('run')} on {figures.get('bag')}"]
    lines += [f"  {'ok  ' if f.ok else 'FAIL'} {f.check}: {f.detail}" for f in findings]
    failed = [f.check for f in findings if not f.ok]
    lines.append('deploy check: ' + ('passed' if not failed else f"FAILED: {', '.join(failed)}"))
    return '\n'.join(lines)
