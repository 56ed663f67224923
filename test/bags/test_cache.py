"""
A bag's transitions kept once read: used only while the bag and the reading settings are the same.

The cache gives back the reader's transitions and problems bit for bit without reading the bag
again (no progress is told); a change of the bag's bytes or of a setting that changes reading
makes it refused in one line and the bag read again; a cache file that is damaged, too large, not
a regular file or made for other columns is refused the same way, never trusted.
"""

from __future__ import annotations

import json
import logging
import os
from pathlib import Path
import shutil

import numpy as np
from poem_ros.bags.cache import cache_file, cache_key, CACHE_VERSION, save_cached
from poem_ros.bags.reader import bag_info, read_bag, read_transitions
from poem_ros.bags.writer import write_bag
from poem_ros.core.dataset import Transitions
from poem_ros.envs.generators import generate
from poem_ros.settings import load_setup
import pytest

FIELDS = ('states', 'actions', 'rewards', 'next_states', 'terminated', 'truncated', 'episodes')


def _cfg(**overrides: dict) -> object:
    return load_setup('config/pendulum.yaml', overrides=overrides or None)


@pytest.fixture
def bag(tmp_path: Path) -> Path:
    cfg = _cfg()
    path = tmp_path / 'bag'
    write_bag(path, generate(cfg, grid=(6, 6, 2)), cfg)
    return path


def _read(bag: Path, cfg: object, cache: Path) -> tuple[Transitions, list[str], int]:
    """Return the transitions, the problems and how often progress was told."""
    told: list[int] = []
    data, problems = read_bag(bag, cfg, lambda _, done, total: told.append(done), cache)
    return data, problems, len(told)


def _same(a: Transitions, b: Transitions) -> None:
    for name in FIELDS:
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype and x.shape == y.shape and x.tobytes() == y.tobytes(), name


def test_the_cache_gives_back_the_readers_transitions_without_reading(
        bag: Path, tmp_path: Path, caplog) -> None:
    cfg, folder = _cfg(), tmp_path / 'cache'
    want, problems = read_bag(bag, cfg)
    assert bag_info(bag, cfg, folder)['cache']['state'] == 'absent'
    first, said, told = _read(bag, cfg, folder)
    assert told > 0 and said == problems
    _same(first, want)
    file = cache_file(bag, folder, cache_key(bag, cfg))
    assert bag_info(bag, cfg, folder)['cache'] == {'file': str(file), 'state': 'current'}
    with caplog.at_level(logging.WARNING):
        again, said, told = _read(bag, cfg, folder)
    assert told == 0 and said == problems and not caplog.records  # not read: from the cache
    _same(again, want)
    both = read_transitions([bag, bag], cfg, cache=folder)
    assert len(both) == 2 * len(want)
    # a setting reading does not depend on keeps the cache
    assert _read(bag, _cfg(optimizer={'iterations': 7}), folder)[2] == 0


def test_a_cached_read_holds_the_file_once(bag: Path, tmp_path: Path) -> None:
    """The numbers come back as writable views of the file's bytes, read once: not copied again."""
    cfg, folder = _cfg(), tmp_path / 'cache'
    want = _read(bag, cfg, folder)[0]
    got = _read(bag, cfg, folder)[0]
    _same(got, want)
    size = cache_file(bag, folder, cache_key(bag, cfg)).stat().st_size
    for name in FIELDS:
        column = getattr(got, name)
        assert column.flags.writeable and column.flags.c_contiguous, name
        if column.dtype != bool:  # Arrow keeps booleans as bits: those come unpacked
            base = column
            while base.base is not None:
                base = base.base
            assert base.dtype == np.uint8 and base.size == size, name
    got.rewards[0] += 1.0  # the caller's to change: the file is not
    _same(_read(bag, cfg, folder)[0], want)


@pytest.mark.parametrize('change', [{'topics': {'joint_max_age': 0.5}}, {'data': {'rate_hz': 25}},
                                    {'system': {'dt': 0.025}}])
def test_settings_that_change_reading_have_a_cache_of_their_own(
        bag: Path, tmp_path: Path, caplog, change: dict) -> None:
    folder, before = tmp_path / 'cache', _cfg()
    _read(bag, before, folder)
    cfg = _cfg(**change)
    assert bag_info(bag, cfg, folder)['cache']['state'] == 'absent'
    with caplog.at_level(logging.WARNING):
        data, _, told = _read(bag, cfg, folder)
    assert told > 0 and not caplog.records
    _same(data, read_bag(bag, cfg)[0])
    for settings in (before, cfg):
        assert bag_info(bag, settings, folder)['cache']['state'] == 'current'
    # a cache put where another settings' would be is refused in one line, then replaced
    mine, theirs = (cache_file(bag, folder, cache_key(bag, c)) for c in (cfg, before))
    shutil.copyfile(theirs, mine)
    assert 'other bag contents or settings' in bag_info(bag, cfg, folder)['cache']['state']
    with caplog.at_level(logging.WARNING):
        data, _, told = _read(bag, cfg, folder)
    lines = [r.getMessage() for r in caplog.records]
    assert told > 0 and len(lines) == 1 and 'not used' in lines[0] and '\n' not in lines[0]
    _same(data, read_bag(bag, cfg)[0])
    assert bag_info(bag, cfg, folder)['cache']['state'] == 'current'


def test_other_bytes_in_the_bag_refuse_the_cache(bag: Path, tmp_path: Path) -> None:
    folder = tmp_path / 'cache'
    _read(bag, _cfg(), folder)
    other = tmp_path / 'other'
    cfg = _cfg()
    write_bag(other, generate(cfg, grid=(5, 5, 2)), cfg)
    shutil.rmtree(bag)
    shutil.copytree(other, bag)
    assert 'other bag contents' in bag_info(bag, cfg, folder)['cache']['state']
    data, _, told = _read(bag, cfg, folder)
    assert told > 0
    _same(data, read_bag(other, cfg)[0])


def _damaged(file: Path, how: str, bag: Path) -> None:
    """Damage a cache file in place."""
    raw = file.read_bytes()
    if how == 'truncated':
        file.write_bytes(raw[:len(raw) // 2])
    elif how == 'garbage':
        file.write_bytes(os.urandom(len(raw)))
    elif how == 'flipped':
        file.write_bytes(raw[:len(raw) // 2] + bytes([raw[len(raw) // 2] ^ 0xFF])
                         + raw[len(raw) // 2 + 1:])
    elif how == 'huge':
        with open(file, 'r+b') as fh:
            fh.truncate(10 * sum(p.stat().st_size for p in bag.iterdir()) + (1 << 21))
    elif how == 'fifo':
        file.unlink()
        os.mkfifo(file)
    elif how == 'directory':
        file.unlink()
        file.mkdir()
    elif how in ('narrow', 'nan'):
        cfg = _cfg()
        data, problems = read_bag(bag, cfg)
        states = data.states[:, :1] if how == 'narrow' else data.states
        fake = Transitions(states, data.actions, data.rewards,
                           data.next_states[:, :states.shape[1]], data.terminated,
                           data.truncated, data.episodes)
        save_cached(file, cache_key(bag, cfg), fake, problems)
        if how == 'nan':  # a NaN written past the checks of Transitions
            raw = file.read_bytes()
            at = raw.find(np.float64(data.states[3, 1]).tobytes())
            file.write_bytes(raw[:at] + np.float64(np.nan).tobytes() + raw[at + 8:])


@pytest.mark.parametrize('how', ['truncated', 'garbage', 'flipped', 'huge', 'fifo', 'directory',
                                 'narrow', 'nan'])
def test_a_damaged_or_foreign_cache_is_refused_in_one_line_and_the_bag_read(
        bag: Path, tmp_path: Path, caplog, how: str) -> None:
    cfg, folder = _cfg(), tmp_path / 'cache'
    want, _, _ = _read(bag, cfg, folder)
    file = cache_file(bag, folder, cache_key(bag, cfg))
    _damaged(file, how, bag)
    state = bag_info(bag, cfg, folder)['cache']['state']
    assert state != 'current' and '\n' not in state
    with caplog.at_level(logging.WARNING):
        data, _, told = _read(bag, cfg, folder)
    # refused, and (a directory in its place) not written either
    assert told > 0 and len(caplog.records) == (2 if how == 'directory' else 1)
    assert all('\n' not in r.getMessage() for r in caplog.records)
    _same(data, want)


def test_the_key_names_every_file_the_settings_and_the_version(bag: Path) -> None:
    key = cache_key(bag, _cfg())
    assert key['version'] == CACHE_VERSION
    assert sorted(key['files']) == sorted(p.name for p in bag.iterdir())
    assert key['settings'] != cache_key(bag, _cfg(topics={'joint_max_age': 0.5}))['settings']
    assert json.loads(json.dumps(key)) == key
