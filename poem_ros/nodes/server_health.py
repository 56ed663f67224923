"""
What the policy server says about itself: its latency record and its /diagnostics level.

The latency of each answer (state in to command out, and from the state's DDS publication to the
command, queueing included), the states the DDS queue dropped (gaps in the publisher's sequence
numbers) and the rule that turns the server's counts into OK or WARN.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
import time
from typing import Any

from diagnostic_msgs.msg import DiagnosticStatus
import numpy as np

__all__ = ['health', 'Latency']

COUNTED = ('clamped', 'rate_limited', 'soft_limited', 'unsupported_stops', 'dropped', 'too_old',
           'refused_actors', 'nonfinite', 'failed', 'late', 'bad_stamps')
"""The counts whose growth since the last report is a WARN."""


def health(now: dict[str, Any], before: dict[str, Any], active: bool, stale: bool,
           slow_ms: float) -> tuple[bytes, str]:
    """
    Return the /diagnostics level and message of the policy server.

    From its counts now and at the last report: WARN for a stale state stream, commands clamped to
    the limits, a slow p99, states dropped or too old, a refused actor, or no actor while active;
    OK otherwise.
    """
    new = {k: now.get(k, 0) - before.get(k, 0) for k in COUNTED}
    said = [f'{n} {k.replace("_", " ")}' for k, n in new.items() if n > 0]
    if active and stale:
        said.insert(0, 'no fresh state (zero effort sent)')
    if active and not now['actor']:
        said.insert(0, 'active without an actor')
    if now.get('p99_us', 0.0) > slow_ms * 1e3:
        said.append(f"slow: p99 {now['p99_us'] / 1e3:.2f} ms > {slow_ms:g} ms")
    if said:
        return DiagnosticStatus.WARN, '; '.join(said)
    return DiagnosticStatus.OK, f"{now['answered']} command(s)" if active else 'inactive'


@dataclass
class Latency:
    """The last 20 000 answers' latencies (µs) and the states the DDS queue dropped."""

    latencies_us: deque[float] = field(default_factory=lambda: deque(maxlen=20000))
    delays_us: deque[float] = field(default_factory=lambda: deque(maxlen=20000))
    dropped: int = 0
    last_seq: int | None = None

    def count_drops(self, info: dict[str, Any]) -> None:
        """
        Count the states the DDS queue dropped before this one.

        Gaps in the publisher's sequence numbers; one state publisher assumed, as the sim or a
        robot driver is.
        """
        seq = info.get('publication_sequence_number')
        if seq is None:
            return
        if self.last_seq is not None and seq > self.last_seq + 1:
            self.dropped += seq - self.last_seq - 1
        self.last_seq = seq if self.last_seq is None else max(seq, self.last_seq)

    def answered(self, t0: float, sent: int | None) -> None:
        """Record one answer begun at perf_counter ``t0`` to a state published at ``sent`` (ns)."""
        self.latencies_us.append((time.perf_counter() - t0) * 1e6)
        if sent:
            self.delays_us.append((time.time_ns() - sent) / 1e3)

    def summary(self) -> dict[str, float]:
        """
        Return the latency percentiles in microseconds, and the count.

        p50, p99 and max of the callback's own time (state in to command out) and of the delay from
        the state's publication to the command (queueing included).
        """
        lat = np.asarray(self.latencies_us)
        if not lat.size:
            return {'count': 0}
        p50, p99 = np.percentile(lat, [50, 99])
        out = {'count': int(lat.size), 'p50_us': float(p50), 'p99_us': float(p99),
               'max_us': float(lat.max())}
        delay = np.asarray(self.delays_us)
        if delay.size:
            d50, d99 = np.percentile(delay, [50, 99])
            out.update(sent_to_command_p50_us=float(d50), sent_to_command_p99_us=float(d99),
                       sent_to_command_max_us=float(delay.max()))
        return out
