"""
The README's Python API example runs as written.

From a directory holding the shipped config/.
"""

from __future__ import annotations

from pathlib import Path
import re

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def _example() -> str:
    """Return the python block of the README's 'Python API' section."""
    section = (ROOT / 'README.md').read_text().split('## Python API', 1)[1]
    return re.search(r'```python\n(.*?)```', section, re.S).group(1)


def test_the_readme_api_example_runs(tmp_path: Path, monkeypatch, capsys) -> None:
    (tmp_path / 'config').symlink_to(ROOT / 'config')
    monkeypatch.chdir(tmp_path)
    exec(compile(_example(), 'README.md (Python API)', 'exec'), {})
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith('800 (800, 2) (800, 1)')
    assert 'hanging_down_500' in out[1]
    assert (tmp_path / 'runs' / 'api-example' / 'actor.pt2').is_file()
    with np.load(tmp_path / 'data' / 'grid-small.npz') as z:
        assert z['states'].shape == (800, 2)
