"""
The limits between the actor and the command: a rate limit per actuator, soft position limits.

A learned actor may jump from one end of its range to the other between two states, and it knows
nothing of a joint's end stops beyond what the data showed. :class:`CommandLimits` takes each
action (after the server clipped it to the system's action limits and zeroed anything non-finite)
and returns the command to send, in two stages:

1. Rate (``policy_server.max_rate``, per actuator, units of the command per second):
   ``|u_t - u_prev| <= max_rate * Δt``, where ``u_prev`` is the command *sent* last (after every
   stage) and ``Δt = t - t_prev`` from the states' stamps when both are known and
   ``0 < Δt <= 1`` s, 0 when the stamp repeats or goes back (no time passed that the stamps
   show: the command is held), else ``system.dt`` (so a replayed or restamped stream is limited
   deterministically, and neither a duplicate nor a long gap opens the limit wide). The first
   command after :meth:`~CommandLimits.reset` (activate, a new actor) has no previous one and
   passes as it is.
2. Soft position limits (``system.position_low/high``, one per joint, actuator i moving joint i),
   on the measured positions of the state's joints (its ``position`` field, in joint order):
   ``command_kind`` effort: where a joint is within ``position_margin`` of its upper limit a
   positive effort is cut to 0, within the margin of its lower limit a negative one; an effort
   away from the limit passes, so the joint can always be driven back. A joint whose position is
   unknown (``positions`` None or not finite) counts as at both limits: its effort is 0.
   ``command_kind`` position: every target is clamped into
   ``[low + margin, high - margin]``, whatever the joint's position.

The soft limits come after the rate limit, so a limit is never passed because the rate limit held
the command back. ``rate_limited`` and ``soft_limited`` count the commands each stage changed (by
more than 1e-12). A non-finite action entry is held at the previous command (0 without one), so
no command is ever non-finite. Free of ROS: the policy server and offline checks both use it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from poem_ros.bags.layout import state_spec
from poem_ros.envs.systems import make_system
from poem_ros.learn.stamps import valid_gap
from poem_ros.node_settings import check_command_limits

if TYPE_CHECKING:
    from collections.abc import Sequence

    from poem_ros.learn.sections import ReadsLimitSections

__all__ = ['CommandLimits', 'limits_of', 'position_slice', 'positions_of', 'CHANGED',
           'MAX_GAP_S']

CHANGED = 1e-12
"""A stage changed a command when some entry moved by more than this."""
MAX_GAP_S = 1.0
"""The longest gap between stamps a rate limit trusts (s); beyond it, ``dt`` is assumed."""
KINDS = ('effort', 'position')


@dataclass
class CommandLimits:
    """
    Limits applied after the actor and before the command: rate per actuator, soft positions.

    ``max_rate`` (da,): units per second, inf where an actuator is unlimited, None: off;
    ``position_low``/``position_high`` (n_joints,): the soft limits, None: off; ``margin``: the
    distance to a limit where it acts; ``kind``: effort or position; ``dt``: the elapsed time
    assumed when stamps do not tell (system.dt); ``rate_limited``/``soft_limited``: the commands
    each stage changed.
    """

    max_rate: np.ndarray | None
    position_low: np.ndarray | None
    position_high: np.ndarray | None
    margin: float
    kind: str
    dt: float
    rate_limited: int = 0
    soft_limited: int = 0
    _previous: np.ndarray | None = field(default=None, init=False, repr=False)
    _previous_t: float | None = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        """Check the kind and that the arrays agree: float64 vectors, limits as a pair."""
        if self.kind not in KINDS:
            raise ValueError(f'command kind must be one of {KINDS}, got {self.kind!r}')
        if (self.position_low is None) != (self.position_high is None):
            raise ValueError('position_low and position_high are set together or not at all')
        for name in ('max_rate', 'position_low', 'position_high'):
            value = getattr(self, name)
            if value is not None:
                setattr(self, name, np.asarray(value, dtype=np.float64).reshape(-1))
        if self.position_low is not None and self.position_low.shape != self.position_high.shape:
            raise ValueError('position_low and position_high need one entry per joint each')
        if not (np.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f'dt must be a positive number of seconds, got {self.dt!r}')

    def reset(self) -> None:
        """Forget the previous command (activate, a new actor): the next is not rate limited."""
        self._previous, self._previous_t = None, None

    def restart_clock(self) -> None:
        """Forget when the previous command went (its times came from another clock): next, dt."""
        self._previous_t = None

    def follow(self, sent: np.ndarray, t: float | None) -> None:
        """
        Take ``sent`` (at time ``t``) as the previous command: one another process sent.

        A check then limits each offline command from the command the server really sent before
        it, so one difference does not carry over into every later command.
        """
        self._previous = np.array(sent, dtype=np.float64).reshape(-1)
        self._previous_t = None if t is None else float(t)

    def apply(self, action: np.ndarray, positions: np.ndarray | None,
              t: float | None) -> np.ndarray:
        """
        Return the command to send for ``action`` (da,), and remember it as the one sent.

        ``positions``: the joints' measured positions (n_joints,), in joint order; ``t``: the
        state's time (s; None: one dt after the previous).
        """
        u = np.array(action, dtype=np.float64).reshape(-1)
        held = np.zeros_like(u) if self._previous is None else self._previous
        u = np.where(np.isfinite(u), u, held)
        limited = self._rate(u, t)
        if np.any(np.abs(limited - u) > CHANGED):
            self.rate_limited += 1
        sent = self._soft(limited, positions)
        if np.any(np.abs(sent - limited) > CHANGED):
            self.soft_limited += 1
        self._previous = sent.copy()
        self._previous_t = None if t is None else float(t)
        return sent

    def _elapsed(self, t: float | None) -> float:
        """
        Return the time since the previous command: the stamps' when they tell, else dt.

        A stamp that repeats or goes back tells that no time passed (0: the command is held), so
        a duplicated state never re-opens the limit by a full period (:mod:`.stamps`).
        """
        gap = valid_gap(self._previous_t, t)
        if gap is None:
            return self.dt
        return gap if gap <= MAX_GAP_S else self.dt

    def _rate(self, u: np.ndarray, t: float | None) -> np.ndarray:
        """Return ``u`` moved at most max_rate·Δt from the previous command (as is without one)."""
        if self.max_rate is None or self._previous is None:
            return u
        step = self.max_rate * self._elapsed(t)
        return np.clip(u, self._previous - step, self._previous + step)

    def _soft(self, u: np.ndarray, positions: np.ndarray | None) -> np.ndarray:
        """Return ``u`` within the soft position limits (efforts cut, targets clamped)."""
        if self.position_low is None:
            return u
        low, high = self.position_low + self.margin, self.position_high - self.margin
        if u.shape != low.shape:
            raise ValueError(
                f'soft position limits need one actuator per joint: {u.size} action(s) for'
                f' {low.size} joint(s)'
            )
        if self.kind == 'position':
            return np.clip(u, low, high)
        if positions is None:
            return np.zeros_like(u)
        q = np.asarray(positions, dtype=np.float64).reshape(-1)
        if q.shape != low.shape:
            raise ValueError(f'{q.size} position(s) for {low.size} joint(s) with soft limits')
        unknown = ~np.isfinite(q)
        cut = unknown | ((q >= high) & (u > 0.0)) | ((q <= low) & (u < 0.0))
        return np.where(cut, 0.0, u)


def position_slice(fields: Sequence[str], joints: int) -> slice | None:
    """
    Return where a raw state holds the joints' positions (None: it holds none).

    The raw state is each field over every joint (``state_spec(cfg).fields``), in joint order.
    """
    if 'position' not in fields:
        return None
    k = list(fields).index('position')
    return slice(k * joints, (k + 1) * joints)


def positions_of(state: np.ndarray, fields: Sequence[str], joints: int) -> np.ndarray:
    """Return the joints' positions in a raw state: its ``position`` field over every joint."""
    cut = position_slice(fields, joints)
    if cut is None:
        raise ValueError(f'a state of fields {list(fields)} holds no positions')
    return np.asarray(state, dtype=np.float64).reshape(-1)[cut]


def _rates(values: Sequence[float], action_dim: int) -> np.ndarray | None:
    """Return max_rate per actuator (0: unlimited, as inf), or None when none is limited."""
    if not values:
        return None
    rate = np.broadcast_to(np.asarray(values, dtype=np.float64), (action_dim,)).copy()
    rate[rate == 0.0] = np.inf
    return None if np.all(np.isinf(rate)) else rate


def limits_of(setup: ReadsLimitSections) -> CommandLimits:
    """
    Return the command limits a config asks for (policy_server and system keys).

    Checked against the built system (a MuJoCo model's joints are known only here): a ConfigError
    naming the keys.
    """
    system, spec = make_system(setup), state_spec(setup)
    check_command_limits(setup.system, setup.policy_server, len(spec.joints), system.action_dim)
    ps, sysc = setup.policy_server, setup.system
    low = np.asarray(sysc.position_low, dtype=np.float64) if sysc.position_low else None
    high = np.asarray(sysc.position_high, dtype=np.float64) if sysc.position_high else None
    return CommandLimits(
        max_rate=_rates(ps.max_rate, system.action_dim),
        position_low=low,
        position_high=high,
        margin=float(ps.position_margin),
        kind=ps.command_kind,
        dt=float(sysc.dt),
    )
