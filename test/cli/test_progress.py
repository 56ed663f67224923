"""Progress: a bar on a terminal, plain lines in a log, nothing with --quiet."""

from __future__ import annotations

import io

from poem_ros.cli.progress import Progress


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_a_log_gets_lines_a_terminal_a_bar_and_quiet_nothing() -> None:
    log = io.StringIO()
    p = Progress(100, 'poem fit (averager)', stream=log, every=0.0)
    p.write('averager: K 800')
    for i in range(1, 4):
        p.update(i, f'J {i}')
    p.close()
    lines = log.getvalue().splitlines()
    assert lines == [
        'averager: K 800',
        'poem fit (averager): 1/100 it (J 1)',
        'poem fit (averager): 2/100 it (J 2)',
        'poem fit (averager): 3/100 it (J 3)',
    ]  # the end already said: not again
    slow = io.StringIO()
    q = Progress(100, 'fit', stream=slow, every=3600.0)
    for i in range(1, 50):
        q.update(i)
    q.close()
    assert slow.getvalue().splitlines() == [
        'fit: 1/100 it',
        'fit: 49/100 it',
    ]  # the first line, then the end
    quiet = io.StringIO()
    r = Progress(10, 'fit', quiet=True, stream=quiet)
    r.write('x')
    r.update(5)
    r.close()
    assert quiet.getvalue() == ''
    term = _Terminal()
    t = Progress(10, 'poem fit', stream=term)
    t.update(5, 'J 1')
    t.close()
    assert 'poem fit' in term.getvalue() and '5/10' in term.getvalue() and '\r' in term.getvalue()
