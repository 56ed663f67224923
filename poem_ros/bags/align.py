"""
Topics -> transitions: episodes, actions and rewards from time-ordered per-topic arrays.

Transition k of an episode is (s_k, a_k, r_k, s_{k+1}) with a_k = the effort carried by state
k+1 (the action applied over the step that led there) and r_k = its step's reward message
(matched in publishing order, since arrival order across topics varies; by nearest time where
messages are missing). Episodes come from the episode topic when there is one,
else from empty efforts and stamp jumps. Bad data never becomes a transition: each kind is
counted, reported in ``problems`` and the episode is split where it was.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from poem_ros.bags.layout import EpisodeEvent
from poem_ros.bags.resample import resample
from poem_ros.bags.streams import defect_codes, Rows, stack_rows, StateStream, Stream
from poem_ros.core.dataset import Transitions
from poem_ros.envs.systems import make_system

if TYPE_CHECKING:
    from poem_ros.bags.sections import ReadsBagSections
    from poem_ros.envs.base import System

__all__ = ['Rows', 'StateStream', 'Stream', 'align', 'episode_sync']

_GAP_FACTOR = 3.0
_AGREE = 0.9
"""action_source auto: the share of states whose effort equals the clipped command for the effort
to be the action."""
_AGREE_ROWS = 1 << 16
"""States compared at a time for that share (the comparison's arrays are a few of these rows)."""

# Segment end kinds: bit 1 = terminated, bit 2 = truncated, 0 = no end event seen.
_TERM, _TRUNC = 1, 2


def _time_order(times: np.ndarray) -> np.ndarray | slice:
    """
    Return the stable permutation that puts a topic in bag-time order.

    A topic already in order (as bags are read) gets ``slice(None)``, the same order as a view:
    its columns are not copied.
    """
    t = np.asarray(times, np.int64)
    if t.size < 2 or bool(np.all(t[1:] >= t[:-1])):
        return slice(None)
    return np.argsort(t, kind='stable')


def _command_columns(commands: Stream, da: int) -> tuple[np.ndarray, np.ndarray]:
    """Return the usable commands' bag times and values (right length, finite), in time order."""
    order = _time_order(commands.times)
    ct = np.asarray(commands.times, np.int64)[order]
    cv, lengths = stack_rows(commands.values, order, da)
    good = (lengths == da) & np.isfinite(cv).all(axis=1)
    return (ct, cv) if good.all() else (ct[good], cv[good])  # all good: not copied


def _hold(times: np.ndarray, ct: np.ndarray, cv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per state, the last command logged before it (zero-order hold), and whether one was."""
    j = np.searchsorted(ct, times, side='left') - 1
    have = j >= 0
    actions = np.full((times.size, cv.shape[1]), np.nan)
    actions[have] = cv[j[have]]
    return actions, have


class _Problems:
    """Counts problems by kind, so each kind is reported once with its count."""

    def __init__(self) -> None:
        """Start empty."""
        self.counts: Counter[str] = Counter()

    def add(self, kind: str, n: int = 1) -> None:
        """Record ``n`` occurrences of a kind (ignored when zero)."""
        if n:
            self.counts[kind] += int(n)

    def lines(self) -> list[str]:
        """One line per kind, in order of first appearance."""
        return [f'{n} x {kind}' for kind, n in self.counts.items()]


def _heuristic_segments(
    stamps: np.ndarray,
    has_effort: np.ndarray,
    state_ok: np.ndarray,
    split_on_effort: bool,
    problems: _Problems,
) -> tuple[np.ndarray, np.ndarray]:
    """Episodes without an episode topic: a new one at an empty effort or a stamp jump/reversal."""
    m = stamps.size
    diff = np.diff(stamps)
    ok_pair = state_ok[:-1] & state_ok[1:]
    steps = diff[ok_pair & (diff > 0)]
    start = np.zeros(m, dtype=bool)
    start[0] = m > 0
    if m > 1:
        back = diff <= 0
        problems.add('joint_states stamp(s) not after the previous one (episode split there)',
                     int(np.count_nonzero(back & ok_pair)))
        start[1:] |= back
        if steps.size:
            start[1:] |= diff > _GAP_FACTOR * float(np.median(steps))
        if split_on_effort:
            start[1:] |= ~has_effort[1:]
    seg = np.cumsum(start) - 1
    end_kind = np.full(int(start.sum()), _TRUNC, dtype=np.int64)
    return seg, end_kind


def _event_segments(
    times: np.ndarray, events: Stream, problems: _Problems
) -> tuple[np.ndarray, np.ndarray]:
    """
    Episodes from START / TERMINATED / TRUNCATED events.

    Each matched to the last state logged at or before it; states outside every episode get segment
    -1.
    """
    m = times.size
    seg = np.full(m, -1, dtype=np.int64)
    order = _time_order(events.times)
    et = np.asarray(events.times, np.int64)[order]
    ev, lengths = stack_rows(events.values, order, 2)
    at = np.searchsorted(times, et, side='right') - 1
    bounds: list[list[int]] = []
    open_ep: list[int] | None = None
    for k in range(et.size):
        if (
            lengths[k] != 2
            or not np.isfinite(ev[k]).all()
            or int(ev[k, 1]) not in set(EpisodeEvent)
        ):
            problems.add('malformed episode message(s) (ignored)')
            continue
        ep_id, event, j = int(ev[k, 0]), EpisodeEvent(int(ev[k, 1])), int(at[k])
        if j < 0:
            problems.add('episode event(s) before the first joint_states message (ignored)')
            continue
        if event == EpisodeEvent.START:
            if open_ep is not None:
                problems.add('episode(s) without an end event (last transition marked truncated)')
                open_ep[1] = max(open_ep[0], j - 1)
            open_ep = [j, j, 0, ep_id]
            bounds.append(open_ep)
            continue
        flag = _TERM if event == EpisodeEvent.TERMINATED else _TRUNC
        if open_ep is not None and j >= open_ep[0]:
            if open_ep[3] != ep_id:
                problems.add('episode end event(s) whose id differs from their start')
            open_ep[1], open_ep[2], open_ep = j, flag, None
        elif bounds and bounds[-1][1] == j and bounds[-1][3] == ep_id:
            bounds[-1][2] |= flag
        else:
            problems.add('episode end event(s) without a start (ignored)')
    if open_ep is not None:
        problems.add('episode(s) without an end event (last transition marked truncated)')
        open_ep[1] = m - 1
    for s, (lo, hi, _, _) in enumerate(bounds):
        seg[lo:hi + 1] = s
    outside = int(np.count_nonzero(seg < 0))
    problems.add('joint_states message(s) outside every episode (ignored)', outside)
    end_kind = np.array([b[2] for b in bounds], dtype=np.int64)
    return seg, end_kind


def _nearest_state(times: np.ndarray, rt: np.ndarray) -> np.ndarray:
    """Index of the state logged nearest to each reward time (the later one on a tie)."""
    m = times.size
    after = np.clip(np.searchsorted(times, rt, side='left'), 0, m - 1)
    before = np.clip(after - 1, 0, m - 1)
    return np.where(np.abs(times[before] - rt) < np.abs(times[after] - rt), before, after)


def _match_rewards(times: np.ndarray, seg: np.ndarray, rewards: Stream,
                   problems: _Problems) -> tuple[np.ndarray, np.ndarray]:
    """
    Per consecutive state pair (k, k+1), its reward and whether exactly one was found.

    Each step publishes one reward with the state it reached, and one publisher's messages keep
    their order, but topics are logged in arrival order, which varies: a reward may be logged
    before or after its state. So when the rewards are as many as the reached states (every
    state but an episode's first), the i-th reward goes to the i-th reached state, provided each
    is logged between the reached states before and after its own; otherwise each reward goes to
    the state logged nearest to it (and that is reported).
    """
    order = _time_order(rewards.times)
    rt = np.asarray(rewards.times, np.int64)[order]
    rv, lengths = stack_rows(rewards.values, order, 1)
    good = (lengths == 1) & np.isfinite(rv[:, 0])
    problems.add('reward message(s) empty, non-finite or not scalar (ignored)',
                 int(np.count_nonzero(~good)))
    rt, rv = (rt, rv[:, 0]) if good.all() else (rt[good], rv[good, 0])
    m = times.size
    reached = np.flatnonzero((seg[1:] == seg[:-1]) & (seg[1:] >= 0)) + 1
    in_order = rt.size == reached.size and rt.size > 0
    if in_order:  # each reward logged after the reached state before its own, before the next
        t = times[reached]
        in_order = bool(np.all(t[:-1] < rt[1:]) and np.all(rt[:-1] < t[1:]))
        del t
    if in_order:
        pair = reached
    else:
        if rt.size:
            problems.add(
                'reward(s) not matched in order to the reached states (matched by nearest time)',
                int(rt.size),
            )
        pair = _nearest_state(times, rt)
    pair -= 1  # the pair a reward's state ends (both arrays are made here)
    use = pair >= 0
    if not use.all():
        pair, rv = pair[use], rv[use]
    one = np.bincount(pair, minlength=m - 1)[:m - 1] == 1
    value = np.full(m - 1, np.nan)
    value[pair] = rv
    value[~one] = np.nan
    return value, one


def _empty(ds: int, da: int) -> Transitions:
    """Return a batch with no transitions of the given dimensions."""
    z = np.zeros(0)
    return Transitions(np.zeros((0, ds)), np.zeros((0, da)), z, np.zeros((0, ds)),
                       z.astype(bool), z.astype(bool), z.astype(np.int64))


def _state_ok(x: np.ndarray, defects: tuple[np.ndarray, tuple[str, ...]] | None,
              problems: _Problems) -> np.ndarray:
    """
    Which messages hold a usable state: mapped while extracting (None: all), and finite.

    ``defects``: the messages' codes (0: mapped) in this order and the texts they index; each kind
    is counted in the order it first appears.
    """
    finite = np.isfinite(x).all(axis=1)
    if defects is None:
        problems.add('joint_states message(s) with NaN/inf state', int(np.count_nonzero(~finite)))
        return finite
    codes, texts = defects
    mapped = codes == 0
    kinds, first, counts = np.unique(codes[~mapped], return_index=True, return_counts=True)
    for k in np.argsort(first, kind='stable').tolist():
        problems.add(f'joint_states message(s) unusable: {texts[int(kinds[k])]}', int(counts[k]))
    problems.add('joint_states message(s) with NaN/inf state',
                 int(np.count_nonzero(mapped & ~finite)))
    return mapped & finite


def _agreement(times: np.ndarray, efforts: np.ndarray, effort_ok: np.ndarray,
               held: tuple[np.ndarray, np.ndarray], system: System) -> tuple[int, int]:
    """
    Return on how many states the effort equals the command held (as sent or clipped), of how many.

    ``held``: the usable commands (:func:`_command_columns`). Counted :data:`_AGREE_ROWS` states
    at a time, so the comparison holds a slice of the log.
    """
    ct, cv = held
    agree = both_n = 0
    for lo in range(0, times.size, _AGREE_ROWS):
        rows = slice(lo, lo + _AGREE_ROWS)
        zoh, ok = _hold(times[rows], ct, cv)
        both = ok & effort_ok[rows]
        sent = np.where(both[:, None], zoh, 0.0)
        e = efforts[rows]
        tol = 1e-6 * (1.0 + np.abs(e))
        applied = system.clip_actions(sent)
        agree += int(np.count_nonzero(both & np.all(
            (np.abs(e - sent) <= tol) | (np.abs(e - applied) <= tol), axis=1)))
        both_n += int(np.count_nonzero(both))
    return agree, both_n


def _actions(
    times: np.ndarray,
    efforts: np.ndarray,
    lengths: np.ndarray,
    commands: Stream | None,
    system: System,
    source: str,
    problems: _Problems,
) -> tuple[np.ndarray, np.ndarray, bool]:
    """
    Per state, the action that led to it and whether it is usable; True when from commands.

    topics.action_source picks the joint_states effort or the last command before each state;
    'auto' takes the effort where it equals the clipped commands on most states (a sim reporting
    what it applied, exactly stamped; the command as sent or as clipped to the limits), else the
    commands (measured effort is gravity and friction too, not the action), and says which source
    it ignored where that held anything else.
    """
    da = system.action_dim
    have_effort = bool((lengths > 0).any())
    have_commands = commands is not None and len(commands.times) > 0
    effort_ok = (lengths == da) & np.isfinite(efforts).all(axis=1)
    held = None  # the usable commands, taken from the topic once where needed
    if source == 'auto':
        source = 'commands' if have_commands and not have_effort else 'effort'
        if have_effort and have_commands:
            assert commands is not None
            held = _command_columns(commands, da)
            agree, both = _agreement(times, efforts, effort_ok, held, system)
            share = float(agree / max(both, 1))
            if share < _AGREE:
                source = 'commands'
                problems.add(
                    f'joint_states effort ignored: it differs from the commands on {1 - share:.0%}'
                    ' of the states (measured effort); actions from the commands topic'
                )
    elif source == 'commands' and have_effort:
        problems.add('joint_states effort ignored (topics.action_source commands)')
    elif source == 'effort' and have_commands:
        problems.add('commands topic ignored (topics.action_source effort)')
    if source == 'commands':
        if not have_commands:
            problems.add(
                'no commands topic messages: no actions (topics.action_source needs them)'
            )
            return np.full((times.size, da), np.nan), np.zeros(times.size, dtype=bool), True
        assert commands is not None
        actions, ok = _hold(times, *(held or _command_columns(commands, da)))
        if not have_effort:
            problems.add(
                'joint_states carry no effort: actions taken from the last command before each'
                ' state'
            )
        return actions, ok, True
    problems.add(f'effort(s) of wrong length (expected {da})',
                 int(np.count_nonzero((lengths > 0) & (lengths != da))))
    problems.add('effort(s) with NaN/inf', int(np.count_nonzero((lengths == da) & ~effort_ok)))
    return efforts, effort_ok, False


def _flags(k: np.ndarray, seg: np.ndarray, end_kind: np.ndarray,
           problems: _Problems) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    (terminated, truncated, episode) of the kept pairs k.

    An episode is a run of consecutive pairs; its end takes the segment's end event, or truncated
    where bad data cut it short.
    """
    new_run = np.ones(k.size, dtype=bool)
    new_run[1:] = k[1:] != k[:-1] + 1
    last = np.ones(k.size, dtype=bool)
    last[:-1] = new_run[1:]
    boundary = np.ones(seg.size, dtype=bool)  # state i+1 is not in state i's segment (or none)
    boundary[:-1] = seg[1:] != seg[:-1]
    ends_segment = boundary[1:][k]
    del boundary
    kind = end_kind[seg[k]]
    terminated = last & ends_segment & ((kind & _TERM) > 0)
    truncated = last & (~ends_segment | ((kind & _TRUNC) > 0) | (kind == 0))
    problems.add('episode(s) split by dropped transitions (part ends marked truncated)',
                 int(np.count_nonzero(last & ~ends_segment)))
    return terminated, truncated, np.cumsum(new_run) - 1


@dataclass
class _Timeline:
    """
    One bag's states in bag-time order with what alignment decided about each.

    usable, its action, its episode segment (−1: none).
    """

    times: np.ndarray
    stamps: np.ndarray
    x: np.ndarray
    state_ok: np.ndarray
    actions: np.ndarray
    action_ok: np.ndarray
    seg: np.ndarray
    end_kind: np.ndarray
    with_events: bool
    rewards: Stream | None


def _timeline(
    states: StateStream,
    cfg: ReadsBagSections,
    system: System,
    rewards: Stream | None,
    events: Stream | None,
    commands: Stream | None,
    problems: _Problems,
) -> _Timeline | None:
    """
    States resampled (data.rate_hz), ordered, checked, with actions and episode segments.

    None below 2 states.
    """
    ds, da = system.state_dim, system.action_dim
    if cfg.data.rate_hz > 0:
        states, rewards, stale = resample(
            states, rewards, cfg.data.rate_hz, int(cfg.topics.joint_max_age * 1e9), da
        )
        problems.add(
            f'data.rate_hz {cfg.data.rate_hz:g} tick(s) without a state within'
            ' topics.joint_max_age (unusable)',
            stale,
        )
    order = _time_order(states.times)
    times = np.asarray(states.times, np.int64)[order]
    stamps = np.asarray(states.stamps, np.int64)[order]
    x = np.asarray(states.states, np.float64).reshape(-1, ds)[order]
    m = times.size
    if m < 2:
        problems.add('joint_states topic with fewer than 2 messages')
        return None
    codes, texts = defect_codes(states.defects, m)
    state_ok = _state_ok(x, (codes[order], texts) if codes.any() else None, problems)
    efforts, lengths = stack_rows(states.efforts, order, da)
    actions, action_ok, from_commands = _actions(
        times, efforts, lengths, commands, system, cfg.topics.action_source, problems
    )
    with_events = events is not None and len(events.times) > 0
    if with_events:
        seg, end_kind = _event_segments(times, events, problems)
    else:
        seg, end_kind = _heuristic_segments(
            stamps, lengths > 0, state_ok, not from_commands, problems
        )
    return _Timeline(
        times, stamps, x, state_ok, actions, action_ok, seg, end_kind, with_events, rewards
    )


def align(
    states: StateStream,
    cfg: ReadsBagSections,
    *,
    rewards: Stream | None = None,
    events: Stream | None = None,
    commands: Stream | None = None,
) -> tuple[Transitions, list[str]]:
    """
    Turn one bag's topics into transitions and a list of problems found on the way.

    :param states: the joint_states topic; ``states.states`` rows are raw states (positions ++
        velocities).
    :param cfg: the config (system dims, reward function when ``rewards`` is None).
    :param rewards: the reward topic, or None to compute rewards with topics.reward_function (the
        system's :meth:`~poem_ros.envs.base.System.bag_reward`).
    :param events: the episode topic, or None to split episodes on empty efforts and stamp jumps.
    :param commands: the commands topic; the actions where topics.action_source says (auto: where
        the effort is not the clipped command).

    :return: (transitions with episodes numbered 0..E-1, problems as one line per kind).
    """
    system = make_system(cfg)
    ds, da = system.state_dim, system.action_dim
    reward_of = system.bag_reward(cfg.topics.reward_function) if rewards is None else None
    problems = _Problems()
    line = _timeline(states, cfg, system, rewards, events, commands, problems)
    # the timeline holds what is left to use: a caller that handed its streams over (the reader)
    # has them freed here, and each column below once used, before the transitions are made
    del states, events, commands
    if line is None:
        return _empty(ds, da), problems.lines()
    times, x, seg, actions, rewards = line.times, line.x, line.seg, line.actions, line.rewards
    pair_ok = (seg[:-1] == seg[1:]) & (seg[:-1] >= 0) & line.state_ok[:-1] & line.state_ok[1:]
    later = line.stamps[1:] > line.stamps[:-1]
    if line.with_events:
        problems.add('joint_states stamp(s) not after the previous one (transition dropped)',
                     int(np.count_nonzero(pair_ok & ~later)))
    pair_ok &= later
    problems.add('transition(s) without a usable action (dropped)',
                 int(np.count_nonzero(pair_ok & ~line.action_ok[1:])))
    pair_ok &= line.action_ok[1:]
    end_kind = line.end_kind
    del line, later  # the stamps and the checks are used

    m = times.size
    if rewards is not None:
        r, one = _match_rewards(times, seg, rewards, problems)
        del rewards
        problems.add('transition(s) without exactly one reward message (dropped)',
                     int(np.count_nonzero(pair_ok & ~one)))
        pair_ok &= one
        del one
    else:
        r = np.full(m - 1, np.nan)
        if reward_of is not None and pair_ok.any():
            r[pair_ok] = reward_of(x[:-1][pair_ok], actions[1:][pair_ok])
    del times

    k = np.flatnonzero(pair_ok)
    del pair_ok
    if not k.size:
        return _empty(ds, da), problems.lines()
    terminated, truncated, episodes = _flags(k, seg, end_kind, problems)
    del seg
    r = r[k]
    a = actions[1:][k]
    del actions
    return Transitions(x[:-1][k], a, r, x[1:][k], terminated, truncated, episodes), (
        problems.lines())


def _in_window(t: np.ndarray, start: np.ndarray, end: np.ndarray) -> np.ndarray:
    """How many of the sorted times ``t`` fall in each [start, end]."""
    return np.searchsorted(t, end, side='right') - np.searchsorted(t, start, side='left')


def episode_sync(
    states: StateStream,
    cfg: ReadsBagSections,
    *,
    rewards: Stream | None = None,
    events: Stream | None = None,
    commands: Stream | None = None,
) -> list[dict[str, float | int]]:
    """
    Per episode (as alignment cuts them).

    When it starts and how long it lasts, the state rate and its largest gap, the commands and
    rewards recorded in it and their rates, and the median time from a state to the next command
    (how far behind the controller answers). Bag receive times; an empty list below two states.
    """
    line = _timeline(states, cfg, make_system(cfg), rewards, events, commands, _Problems())
    if line is None or not (line.seg >= 0).any():
        return []
    keep = line.seg >= 0
    t, seg = line.times[keep], line.seg[keep]
    first = np.flatnonzero(np.r_[True, seg[1:] != seg[:-1]])
    last = np.r_[first[1:], t.size] - 1
    start, end, counts = t[first], t[last], last - first + 1
    span = np.maximum(end - start, 1) / 1e9
    gap = np.zeros(t.size)
    gap[1:] = np.where(seg[1:] == seg[:-1], np.diff(t) / 1e6, 0.0)
    out: dict[str, np.ndarray] = {
        'start_s': (start - t[0]) / 1e9,
        'duration_s': (end - start) / 1e9,
        'states': counts,
        'state_hz': (counts - 1) / span,
        'max_state_gap_ms': np.maximum.reduceat(gap, first),
    }
    for name, stream in (('commands', commands), ('rewards', line.rewards)):
        st = (
            np.sort(np.asarray(stream.times, np.int64))
            if stream is not None
            else np.zeros(0, np.int64)
        )
        out[name] = _in_window(st, start, end)
        out[f'{name[:-1]}_hz'] = out[name] / span
    if commands is not None and len(commands.times):
        ct = np.sort(np.asarray(commands.times, np.int64))
        nxt = np.searchsorted(ct, t, side='left')
        lag = np.where(nxt < ct.size, (ct[np.minimum(nxt, ct.size - 1)] - t) / 1e6, np.nan)
        out['command_lag_ms'] = np.array([
            np.nanmedian(lag[a:b + 1]) if np.isfinite(lag[a:b + 1]).any() else np.nan
            for a, b in zip(first, last)
        ])
    counted = ('states', 'commands', 'rewards')
    return [
        {'episode': i, **{k: int(v[i]) if k in counted else float(v[i]) for k, v in out.items()}}
        for i in range(first.size)
    ]
