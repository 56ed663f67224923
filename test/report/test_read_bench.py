"""
`poem bench read BAG`: the three readers timed on the same messages (no speed is asserted).

What is checked is that they count the same messages of the layout topics, that poem's read is the
reader's (the same transitions), that the collector is left as it was found, and the command's
lines.
"""

from __future__ import annotations

import gc
import json
from pathlib import Path

from poem_cli import poem_here
from poem_ros.bags.reader import bag_info, read_bag
from poem_ros.bags.writer import write_bag
from poem_ros.envs.generators import generate
from poem_ros.report.read_bench import bench_read
from poem_ros.settings import load_setup
import pytest

ROWS = ('rosbags_raw', 'rosbags_raw_gc_paused', 'rosbags_deserialise', 'poem_read',
        'poem_read_and_cache', 'poem_cached')


@pytest.fixture(scope='module')
def bag(tmp_path_factory) -> Path:
    cfg = load_setup('config/pendulum.yaml')
    path = tmp_path_factory.mktemp('read') / 'bag'
    write_bag(path, generate(cfg, grid=(8, 8, 2)), cfg, storage='sqlite3')
    return path


@pytest.mark.parametrize('collecting', [True, False])
def test_every_reader_counts_the_layout_topics_messages(bag: Path, collecting: bool) -> None:
    cfg = load_setup('config/pendulum.yaml')
    info = bag_info(bag, cfg)
    (gc.enable if collecting else gc.disable)()
    try:
        result = bench_read(bag, cfg)
        assert gc.isenabled() == collecting  # poem's read and the paused pass put it back
    finally:
        gc.enable()
    assert result['messages'] == sum(info['topics'][t]['count'] for t in info['expected_topics'])
    n = len(read_bag(bag, cfg)[0])
    assert n == info['transitions'] > 0
    assert [result[row]['transitions'] for row in ROWS] == [None] * 3 + [n] * 3
    for row in ROWS:
        assert result[row]['seconds'] > 0
        assert result[row]['messages_per_s'] == round(result['messages']
                                                      / result[row]['seconds'])


def test_the_command_prints_its_table_and_json_and_needs_a_bag(bag: Path, tmp_path: Path) -> None:
    text = poem_here(tmp_path, 'bench', 'read', bag)
    assert text.returncode == 0, text.stderr
    lines = text.stdout.splitlines()
    assert lines[0].endswith('messages on the layout topics') and len(lines) == 8
    assert 'poem, read to transitions' in lines[4] and 'msg/s' in lines[4]
    out = poem_here(tmp_path, 'bench', 'read', bag, '--json')
    assert set(ROWS) <= set(json.loads(out.stdout))
    missing = poem_here(tmp_path, 'bench', 'read')
    assert missing.returncode == 2 and 'poem bench read BAG' in missing.stderr
    empty = tmp_path / 'nothing'
    gone = poem_here(tmp_path, 'bench', 'read', empty)
    assert gone.returncode != 0 and f'bag not found: {empty}' in gone.stderr
