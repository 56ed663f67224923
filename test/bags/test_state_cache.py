"""
A bag's state log (deploy-check's read) kept once read: used while bag and settings are the same.

The second read comes from the cache, bit for bit the reader's (states, efforts, why a message
could not be mapped, commands, name lists in their order, notes) without opening the bag; a bag
whose bytes changed, or a cache file that is damaged, is refused in one warning line and the bag
read again.
"""

from __future__ import annotations

from dataclasses import replace
import logging
from pathlib import Path
import shutil
from typing import Any

from driver_bags import arm_config
import numpy as np
from odd_bags import write_odd_bag
from poem_ros.bags import reader
from poem_ros.bags.cache import cache_file, cache_key
from poem_ros.bags.reader import bag_info, read_bag, read_state_log, StateLog
from poem_ros.bags.state_cache import KIND, load_state_log, save_state_log
from poem_ros.errors import BagError
from poem_ros.settings import load_setup
import pytest


@pytest.fixture
def cfg() -> Any:
    return load_setup(overrides=arm_config(system={'dt': 0.02}))


@pytest.fixture
def bag(tmp_path: Path) -> Path:
    write_odd_bag(tmp_path / 'odd', steps=600)
    return tmp_path / 'odd'


def _same(a: np.ndarray, b: np.ndarray) -> None:
    a, b = np.asarray(a), np.asarray(b)
    assert a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


def _same_log(got: StateLog, want: StateLog) -> None:
    for name in ('stamps', 'times', 'states'):
        _same(getattr(got.states, name), getattr(want.states, name))
    _same(got.states.efforts.values, want.states.efforts.values)
    _same(got.states.efforts.lengths, want.states.efforts.lengths)
    assert list(got.states.defects) == list(want.states.defects)
    assert list(got.name_orders.items()) == list(want.name_orders.items())
    assert got.notes == want.notes and got.path == want.path
    assert (got.commands is None) == (want.commands is None)
    if want.commands is not None:
        _same(got.commands.times, want.commands.times)
        _same(got.commands.values.values, want.commands.values.values)
        _same(got.commands.values.lengths, want.commands.values.lengths)


def _unread(monkeypatch) -> None:
    """Make any read of a bag fail: what follows comes from the cache or nowhere."""
    def refuse(*_: Any, **__: Any) -> None:
        raise AssertionError('the bag was read')
    monkeypatch.setattr(reader, '_load', refuse)


def test_the_second_read_comes_from_the_cache_bit_for_bit(
        bag: Path, cfg: Any, tmp_path: Path, monkeypatch, caplog) -> None:
    want = read_state_log(bag, cfg)
    assert any(want.states.defects) and want.commands is not None  # partial states, said why
    folder = tmp_path / 'cache'
    assert bag_info(bag, cfg, folder)['state_log_cache']['state'] == 'absent'
    _same_log(read_state_log(bag, cfg, folder), want)
    info = bag_info(bag, cfg, folder)
    assert info['state_log_cache'] == {'file': str(cache_file(bag, folder, cache_key(
        bag, cfg, KIND))), 'state': 'current'}
    assert info['cache']['state'] == 'absent'
    read_bag(bag, cfg, cache=folder)  # the transitions keep a file of their own beside it
    assert len(list(folder.iterdir())) == 2
    with monkeypatch.context() as m, caplog.at_level(logging.WARNING):
        _unread(m)
        _same_log(read_state_log(bag, cfg, folder), want)
    assert not caplog.records


def test_a_stale_or_damaged_cache_is_refused_in_one_line_and_the_bag_read(
        bag: Path, cfg: Any, tmp_path: Path, caplog) -> None:
    folder = tmp_path / 'cache'
    read_state_log(bag, cfg, folder)
    key = cache_key(bag, cfg, KIND)
    file = cache_file(bag, folder, key)
    write_odd_bag(tmp_path / 'other', steps=500, seed=4)
    shutil.rmtree(bag)
    shutil.copytree(tmp_path / 'other', bag)
    with pytest.raises(BagError, match='other bag contents or settings'):
        load_state_log(file, cache_key(bag, cfg, KIND), bag, cfg)
    assert 'other bag contents' in bag_info(bag, cfg, folder)['state_log_cache']['state']
    with caplog.at_level(logging.WARNING):
        got = read_state_log(bag, cfg, folder)
    lines = [r.getMessage() for r in caplog.records]
    assert len(lines) == 1 and 'not used' in lines[0] and '\n' not in lines[0]
    _same_log(got, read_state_log(bag, cfg))
    raw = bytearray(file.read_bytes())
    for damage in (raw[:len(raw) // 2], raw[:600] + bytes(len(raw) - 600)):
        file.write_bytes(bytes(damage))
        with pytest.raises(BagError, match='not used'):
            load_state_log(file, cache_key(bag, cfg, KIND), bag, cfg)
    file.write_bytes(bytes(raw))
    states = load_state_log(file, cache_key(bag, cfg, KIND), bag, cfg)[0]
    where = bytes(raw).find(np.ascontiguousarray(states.states[5]).tobytes())
    assert where > 0
    raw[where] ^= 1  # one bit of one state
    file.write_bytes(bytes(raw))
    with pytest.raises(BagError, match='other numbers than it was written with'):
        load_state_log(file, cache_key(bag, cfg, KIND), bag, cfg)


def test_a_log_without_commands_comes_back_without(bag: Path, cfg: Any, tmp_path: Path) -> None:
    log = replace(read_state_log(bag, cfg), commands=None)
    key = cache_key(bag, cfg, KIND)
    file = tmp_path / 'log.arrow'
    save_state_log(file, key, log)
    states, commands, orders, notes = load_state_log(file, key, bag, cfg)
    assert commands is None
    _same_log(StateLog(bag, states, commands, orders, notes), log)
