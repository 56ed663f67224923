"""Tests of the topic layout, the bag writer and the bag reader (rosbags, files under tmp_path)."""

from __future__ import annotations

from pathlib import Path
import shutil

import numpy as np
from poem_ros.bags import (bag_custom_data, bag_info, BagError, BagWriter, CONFIG_KEY,
                           EpisodeEvent, joint_state_fields, read_bag, read_transitions,
                           state_from_joint_state, state_spec, topic_names, write_bag)
from poem_ros.bags.layout import typestore
from poem_ros.core.dataset import Transitions
from poem_ros.envs.generators import generate
from poem_ros.errors import ConfigError
from poem_ros.settings import load_setup
import pytest
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import Reader, StoragePlugin, Writer
import yaml

FIELDS = ('states', 'actions', 'rewards', 'next_states', 'terminated', 'truncated', 'episodes')
MODES = [('mcap', None), ('mcap', 'file'), ('mcap', 'message'), ('mcap', 'storage'),
         ('sqlite3', None), ('sqlite3', 'file'), ('sqlite3', 'message')]


def _episode(rng: np.random.Generator, ep: int, steps: int, ds: int, da: int,
             terminated: bool) -> Transitions:
    """One continuous episode of random states and actions."""
    s = rng.normal(size=(steps + 1, ds))
    end = np.zeros(steps, dtype=bool)
    end[-1] = True
    return Transitions(s[:-1], rng.normal(size=(steps, da)), rng.normal(size=steps), s[1:],
                       end & terminated, end & ~terminated, np.full(steps, ep))


def _pendulum_data() -> Transitions:
    """
    Three episodes (one terminated) of different lengths.

    Then ten one-step grid-like episodes.
    """
    rng = np.random.default_rng(0)
    eps = [_episode(rng, 0, 7, 2, 1, False), _episode(rng, 1, 4, 2, 1, True),
           _episode(rng, 2, 11, 2, 1, False)]
    eps += [_episode(rng, 3 + i, 1, 2, 1, False) for i in range(10)]
    return Transitions.concatenate(eps)


def _assert_same(a: Transitions, b: Transitions) -> None:
    """Every field equal, exactly."""
    for key in FIELDS:
        assert np.array_equal(getattr(a, key), getattr(b, key)), key


@pytest.fixture
def cfg() -> dict:
    """Return the default (pendulum) config."""
    return load_setup()


def _header(t_ns: int) -> object:
    """Return a Header stamped at t_ns."""
    types = typestore().types
    return types['std_msgs/msg/Header'](stamp=types['builtin_interfaces/msg/Time'](
        sec=t_ns // 10**9, nanosec=t_ns % 10**9), frame_id='')


def _stock_bag(
    path: Path,
    names: list[str],
    rows: list[tuple[int, list[float], list[float], list[float]]],
    topic: str = '/joint_states',
    commands: bool = True,
) -> None:
    """
    Write a bag as `ros2 bag record` of a robot would give it.

    joint_states (+ commands), nothing else.
    """
    ts = typestore()
    js_type, cmd_type = 'sensor_msgs/msg/JointState', 'std_msgs/msg/Float64MultiArray'
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        c_js = w.add_connection(topic, js_type, typestore=ts)
        c_cmd = (
            w.add_connection('/effort_controller/commands', cmd_type, typestore=ts)
            if commands
            else None
        )
        for k, (t_ns, pos, vel, eff) in enumerate(rows):
            msg = ts.types[js_type](header=_header(t_ns), name=names, position=np.array(pos),
                                    velocity=np.array(vel), effort=np.array(eff))
            w.write(c_js, t_ns + 1000, ts.serialize_cdr(msg, js_type))
            if c_cmd is not None:  # the command the next state's effort reports as applied
                applied = rows[k + 1][3][-1:] if k + 1 < len(rows) and rows[k + 1][3] else [0.0]
                layout = ts.types['std_msgs/msg/MultiArrayLayout'](dim=[], data_offset=0)
                cmd = ts.types[cmd_type](layout=layout, data=np.array(applied))
                w.write(c_cmd, t_ns + 2000, ts.serialize_cdr(cmd, cmd_type))


def test_topic_names_and_state_spec() -> None:
    pend, lqr = load_setup(), load_setup(overrides={'system': {'name': 'lqr'}})
    assert topic_names(pend).joint_states == '/pendulum/joint_states'
    assert topic_names(lqr).commands == '/lqr/effort_controller/commands'
    robot = load_setup(
        overrides={'topics': {'namespace': '/', 'reward': '/rl/reward', 'joints': ['j2']}}
    )
    names = topic_names(robot)
    assert (
        (names.joint_states, names.reward, names.episode)
        == ('/joint_states', '/rl/reward', '/episode')
    )
    spec = state_spec(robot)
    assert spec.joints == ('j2',) and spec.use_velocity and spec.state_dim == 2
    assert state_spec(lqr).joints == ('x1', 'x2') and not state_spec(lqr).use_velocity
    state = state_from_joint_state(['j1', 'j2'], np.array([1.0, 2.0]), np.array([3.0, 4.0]), spec)
    assert state.tolist() == [2.0, 4.0]
    assert (
        [x.tolist() if hasattr(x, 'tolist') else x for x in joint_state_fields(state, spec)]
        == [['j2'], [2.0], [4.0]]
    )
    with pytest.raises(BagError, match='lack joint'):
        state_from_joint_state(['j1'], np.array([1.0]), np.array([3.0]), spec)
    with pytest.raises(ConfigError, match='state_dim'):
        state_spec(load_setup(overrides={'topics': {'joints': ['a', 'b']}}))


@pytest.mark.parametrize(('storage', 'compression'), MODES)
def test_round_trip_pendulum(
    tmp_path: Path, cfg: dict, storage: str, compression: str | None
) -> None:
    data = _pendulum_data()
    stats = write_bag(tmp_path / 'bag', data, cfg, storage=storage, compression=compression)
    assert stats.episodes == 13 and stats.transitions == len(data) and stats.notes == ()
    assert not (tmp_path / 'bag.partial').exists()
    out, problems = read_bag(tmp_path / 'bag', cfg)
    assert problems == []
    _assert_same(out, data)


def test_round_trip_lqr_and_layout(tmp_path: Path) -> None:
    cfg = load_setup(overrides={'system': {'name': 'lqr', 'dt': 1.0}})
    rng = np.random.default_rng(1)
    data = Transitions.concatenate(
        [_episode(rng, 0, 5, 2, 2, True), _episode(rng, 1, 3, 2, 2, False)]
    )
    write_bag(tmp_path / 'lqr', data, cfg)
    _assert_same(read_transitions([tmp_path / 'lqr'], cfg), data)
    with AnyReader([tmp_path / 'lqr']) as r:
        seen = [(c.topic, t, r.deserialize(raw, c.msgtype)) for c, t, raw in r.messages()]
    js = [(t, m) for topic, t, m in seen if topic == '/lqr/joint_states']
    assert (
        js[0][1].name == ['x1', 'x2'] and js[0][1].velocity.size == 0 and js[0][1].effort.size == 0
    )
    assert np.array_equal(js[1][1].position, data.next_states[0])
    assert np.array_equal(js[1][1].effort, data.actions[0])
    assert all(t == m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for t, m in js)
    assert js[1][0] - js[0][0] == 10**9
    cmd_t = [t for topic, t, _ in seen if topic.endswith('commands')]
    assert cmd_t[0] == js[0][0] + 1
    events = [(t, m.data.tolist()) for topic, t, m in seen if topic == '/lqr/episode']
    assert [e for _, e in events] == [[0, EpisodeEvent.START], [0, EpisodeEvent.TERMINATED],
                                      [1, EpisodeEvent.START], [1, EpisodeEvent.TRUNCATED]]
    assert events[1][0] == js[5][0] and events[2][0] == js[5][0] + 10**9


def test_bag_info_and_embedded_config(tmp_path: Path, cfg: dict) -> None:
    data = _pendulum_data()
    write_bag(tmp_path / 'bag', data, cfg, storage='sqlite3', custom_data={'note': 'hi'})
    info = bag_info(tmp_path / 'bag', cfg)
    n, e = len(data), 13
    assert info['storage'] == 'sqlite3' and info['problems'] == []
    assert (info['episodes'], info['transitions']) == (e, n)
    counts = {t: v['count'] for t, v in info['topics'].items()}
    assert counts == {'/pendulum/joint_states': n + e, '/pendulum/effort_controller/commands': n,
                      '/pendulum/reward': n, '/pendulum/episode': 2 * e}
    assert info['duration_s'] == pytest.approx(n * 0.05 + (e - 1) * 1.0)
    custom = bag_custom_data(tmp_path / 'bag')
    assert custom['note'] == 'hi'
    (tmp_path / 'cfg.yaml').write_text(custom[CONFIG_KEY])
    assert load_setup(tmp_path / 'cfg.yaml') == cfg


def test_writer_refuses_existing_and_cleans_up(tmp_path: Path, cfg: dict) -> None:
    data = _pendulum_data()
    (tmp_path / 'taken').mkdir()
    with pytest.raises(BagError, match='exists already'):
        write_bag(tmp_path / 'taken', data, cfg)
    with pytest.raises(BagError, match='needs storage'):
        write_bag(tmp_path / 'x', data, cfg, storage='sqlite3', compression='storage')
    with pytest.raises(BagError, match='state_dim'):
        write_bag(tmp_path / 'x', data, load_setup(overrides={'system': {'name': 'lqr'}}))
    with pytest.raises(RuntimeError), BagWriter(tmp_path / 'half', topic_names(cfg)) as bag:
        bag.write(topic_names(cfg).reward, 5, typestore().serialize_cdr(
            typestore().types['std_msgs/msg/Float64'](data=1.0), 'std_msgs/msg/Float64'))
        raise RuntimeError
    assert sorted(p.name for p in tmp_path.iterdir()) == ['taken']


def test_writer_episode_cuts(tmp_path: Path, cfg: dict) -> None:
    rng = np.random.default_rng(3)
    ep = _episode(rng, 0, 4, 2, 1, False)
    open_end = Transitions(ep.states, ep.actions, ep.rewards, ep.next_states, ep.terminated,
                           np.zeros(4, dtype=bool), ep.episodes)
    stats = write_bag(tmp_path / 'open', open_end, cfg)
    assert 'written as truncated' in stats.notes[0]
    assert read_bag(tmp_path / 'open', cfg)[0].truncated.tolist() == [False, False, False, True]
    jump = Transitions(ep.states, ep.actions, ep.rewards, ep.next_states[::-1], ep.terminated,
                       ep.truncated, ep.episodes)
    with pytest.raises(BagError, match='transition 0: next_state differs'):
        write_bag(tmp_path / 'jump', jump, cfg)
    assert not (tmp_path / 'jump').exists() and not (tmp_path / 'jump.partial').exists()


def test_bag_writer_streams_raw_messages(tmp_path: Path, cfg: dict) -> None:
    names, ts = topic_names(cfg), typestore()
    raw = ts.serialize_cdr(ts.types['std_msgs/msg/Float64'](data=-1.5), 'std_msgs/msg/Float64')
    with BagWriter(tmp_path / 'rec', names, custom_data={'k': 'v'}) as bag:
        for i in range(3):
            bag.write(names.reward, 10 + i, raw)
        bag.add_connection('/extra', 'std_msgs/msg/Float64')
        bag.write('/extra', 20, raw)
        with pytest.raises(BagError, match='not registered'):
            bag.write('/nope', 1, raw)
    assert (
        bag.counts[names.reward] == 3
        and bag.counts['/extra'] == 1
        and bag.counts[names.joint_states] == 0
    )
    info = bag_info(tmp_path / 'rec', cfg)
    assert info['topics']['/extra']['count'] == 1
    assert any('fewer than 2' in p for p in info['problems'])


def test_stock_bag_maps_joints_splits_episodes_and_computes_reward(tmp_path: Path) -> None:
    cfg = load_setup(overrides={'topics': {'namespace': '/'}})
    rng = np.random.default_rng(2)
    x = rng.normal(size=(9, 2))
    u = rng.normal(size=9)
    dt = 50_000_000
    t = [0, dt, 2 * dt, 3 * dt, 4 * dt, 5 * dt, 10 * dt, 11 * dt, 12 * dt]
    effort = [[], [u[1]], [u[2]], [u[3]], [], [u[5]], [u[6]], [u[7]], [u[8]]]
    rows = [
        (t[i], [7.0, x[i, 0]], [8.0, x[i, 1]], [0.0, *e] if e else [])
        for i, e in enumerate(effort)
    ]
    _stock_bag(tmp_path / 'stock', ['extra_joint', 'pendulum_joint'], rows)
    out, problems = read_bag(tmp_path / 'stock', cfg)
    assert problems == [
        'no reward topic /reward: rewards computed by topics.reward_function'
    ]  # said, not silent
    assert out.episodes.tolist() == [0, 0, 0, 1, 2, 2]
    assert (
        out.truncated.tolist() == [False, False, True, True, False, True]
        and not out.terminated.any()
    )
    pairs = [0, 1, 2, 4, 6, 7]
    assert np.array_equal(out.states, x[pairs]) and np.array_equal(
        out.next_states, x[[p + 1 for p in pairs]]
    )
    assert np.array_equal(out.actions[:, 0], u[[p + 1 for p in pairs]])
    th, om = np.arctan2(np.sin(x[pairs, 0]), np.cos(x[pairs, 0])), x[pairs, 1]
    a = np.clip(u[[p + 1 for p in pairs]], -2, 2)
    np.testing.assert_allclose(out.rewards, -(th**2 + 0.1 * om**2 + 0.001 * a**2), rtol=1e-12)
    (tmp_path / 'stock' / 'metadata.yaml').unlink()
    _assert_same(read_bag(tmp_path / 'stock', cfg)[0], out)
    _assert_same(read_bag(tmp_path / 'stock' / 'stock.mcap', cfg)[0], out)


def test_stock_bag_with_nan_state_is_reported(tmp_path: Path) -> None:
    cfg = load_setup(overrides={'topics': {'namespace': '/'}})
    rows = [
        (i * 50_000_000, [0.1 * i], [np.nan if i == 3 else 0.0], [0.5] if i else [])
        for i in range(7)
    ]
    _stock_bag(tmp_path / 'nan', ['pendulum_joint'], rows, commands=False)
    out, problems = read_bag(tmp_path / 'nan', cfg)
    assert len(out) == 4 and out.episodes.tolist() == [0, 0, 1, 1]
    assert '1 x joint_states message(s) with NaN/inf state' in problems


def test_read_errors(tmp_path: Path, cfg: dict) -> None:
    with pytest.raises(BagError, match='bag not found'):
        read_transitions([tmp_path / 'missing'], cfg)
    (tmp_path / 'empty_dir').mkdir()
    with pytest.raises(BagError, match='not a bag'):
        read_bag(tmp_path / 'empty_dir', cfg)
    with Writer(tmp_path / 'no_msgs', version=9, storage_plugin=StoragePlugin.MCAP) as w:
        w.add_connection(
            '/pendulum/joint_states', 'sensor_msgs/msg/JointState', typestore=typestore()
        )
    with pytest.raises(BagError, match='empty'):
        read_bag(tmp_path / 'no_msgs', cfg)
    write_bag(tmp_path / 'cut', _pendulum_data(), cfg)
    mcap = tmp_path / 'cut' / 'cut.mcap'
    mcap.write_bytes(mcap.read_bytes()[: mcap.stat().st_size // 2])
    with pytest.raises(BagError, match='cannot open bag|corrupt'):
        read_bag(tmp_path / 'cut', cfg)
    (tmp_path / 'junk.mcap').write_bytes(b'not an mcap file at all')
    with pytest.raises(BagError, match='cannot open'):
        read_bag(tmp_path / 'junk.mcap', cfg)


def test_missing_topic_and_wrong_joints(tmp_path: Path, cfg: dict) -> None:
    rows = [(i * 50_000_000, [0.0], [0.0], [0.1] if i else []) for i in range(3)]
    _stock_bag(tmp_path / 'robot', ['pendulum_joint'], rows, topic='/robot/joint_states')
    with pytest.raises(BagError) as err:
        read_bag(tmp_path / 'robot', cfg)
    msg = str(err.value)
    assert '\n' not in msg
    for part in (
        '/pendulum/joint_states',
        '/robot/joint_states',
        'topics.joint_states',
        'topics.namespace',
    ):
        assert part in msg
    mapped = load_setup(overrides={'topics': {'namespace': '/robot'}})
    assert len(read_bag(tmp_path / 'robot', mapped)[0]) == 2
    renamed = load_setup(overrides={'topics': {'namespace': '/robot', 'joints': ['elbow']}})
    with pytest.raises(
        BagError,
        match=(
            r"names any of the joints \['elbow'\], they name \['pendulum_joint'\].*topics.joints"
        ),
    ):
        read_bag(tmp_path / 'robot', renamed)
    wrong_type = load_setup(overrides={'topics': {'joint_states': '/effort_controller/commands'}})
    with pytest.raises(BagError, match='expected sensor_msgs/msg/JointState'):
        read_bag(tmp_path / 'robot', wrong_type)


def test_read_transitions_concatenates_bags(tmp_path: Path, cfg: dict) -> None:
    data = _pendulum_data()
    write_bag(tmp_path / 'a', data, cfg)
    write_bag(tmp_path / 'b', data, cfg, storage='sqlite3')
    both = read_transitions([tmp_path / 'a', str(tmp_path / 'b')], cfg)
    _assert_same(both, Transitions.concatenate([data, data]))


def test_a_joint_named_twice_is_refused_not_last_wins(tmp_path: Path) -> None:
    cfg = load_setup(overrides={'topics': {'namespace': '/'}})
    with pytest.raises(BagError, match='more than once'):
        state_from_joint_state(
            ['pendulum_joint', 'pendulum_joint'],
            np.array([1.0, 2.0]),
            np.array([3.0, 4.0]),
            state_spec(cfg),
        )
    rows = [
        (i * 50_000_000, [0.1 * i, 0.2], [0.0, 0.0], [0.5, 0.5] if i else []) for i in range(4)
    ]
    _stock_bag(tmp_path / 'twice', ['pendulum_joint', 'pendulum_joint'], rows)
    with pytest.raises(BagError, match='more than once'):
        read_bag(tmp_path / 'twice', cfg)


def test_an_empty_reward_topic_falls_back_to_the_reward_function_and_says_so(
    tmp_path: Path, cfg: dict
) -> None:
    data = generate(
        cfg, episodes=3, steps=6, seed=0
    )  # the sim's own rewards: the reward function's
    write_bag(tmp_path / 'bag', data, cfg)
    names = topic_names(cfg)
    silent = tmp_path / 'silent'
    with (
        Reader(tmp_path / 'bag') as src,
        Writer(silent, version=9, storage_plugin=StoragePlugin.MCAP) as dst,
    ):
        conns = {
            c.id: dst.add_connection(c.topic, c.msgtype, typestore=typestore())
            for c in src.connections
        }
        for c, t, raw in src.messages():
            if (
                c.topic != names.reward
            ):  # the recorder subscribed, but no reward was ever published
                dst.write(conns[c.id], t, raw)
    out, problems = read_bag(silent, cfg)
    assert len(out) == len(data) and np.allclose(out.rewards, data.rewards)
    assert any(
        'holds no messages: rewards computed by topics.reward_function' in p for p in problems
    )


def test_counts_come_from_the_data_and_unlisted_files_are_named(tmp_path: Path, cfg: dict) -> None:
    write_bag(tmp_path / 'bag', _pendulum_data(), cfg)
    meta = tmp_path / 'bag' / 'metadata.yaml'
    doc = yaml.safe_load(meta.read_text())
    info = doc['rosbag2_bagfile_information']
    topic = topic_names(cfg).joint_states
    for entry in info['topics_with_message_count']:
        if entry['topic_metadata']['name'] == topic:
            true_count, entry['message_count'] = entry['message_count'], 10 ** 6
    meta.write_text(yaml.safe_dump(doc))
    (tmp_path / 'bag' / 'stray.mcap').write_bytes(
        (tmp_path / 'bag' / info['relative_file_paths'][0]).read_bytes()
    )
    report = bag_info(tmp_path / 'bag', cfg)
    assert report['topics'][topic]['count'] == true_count
    assert any(f'metadata counts 1000000 message(s) on {topic}, the bag holds {true_count}' in p
               for p in report['problems'])
    assert any(
        'stray.mcap is not listed in metadata.yaml and was not read' in p
        for p in report['problems']
    )


def test_what_was_flushed_survives_a_kill_and_is_recovered(tmp_path: Path, cfg: dict) -> None:
    """
    The bytes on disk at a SIGKILL give back every flushed message.

    No summary, a pending chunk lost.
    """
    from poem_ros.bags.recover import recover_bag
    names = topic_names(cfg)
    writer = BagWriter(tmp_path / 'live', names)
    writer.start()
    js = typestore().types['sensor_msgs/msg/JointState']
    header = typestore().types['std_msgs/msg/Header']
    time_ = typestore().types['builtin_interfaces/msg/Time']

    def state(k: int) -> object:
        return js(
            header=header(stamp=time_(sec=k, nanosec=0), frame_id=''),
            name=['pendulum_joint'],
            position=np.array([0.1 * k]),
            velocity=np.array([0.0]),
            effort=np.array([]),
        )

    for k in range(3000):
        writer.write_message(names.joint_states, k * 1000, state(k))
    writer.flush()
    for k in range(3000, 3500):  # still in the pending chunk when the process dies
        writer.write_message(names.joint_states, k * 1000, state(k))
    killed = tmp_path / 'killed'
    shutil.copytree(tmp_path / 'live.partial', killed)  # what the disk holds at this instant
    writer.close()
    assert not list(killed.rglob('metadata.yaml'))
    report = recover_bag(killed, tmp_path / 'recovered')
    assert report['messages'] == {names.joint_states: 3000} and report['truncated'] is False
    info = bag_info(tmp_path / 'recovered', cfg)
    assert info['topics'][names.joint_states]['count'] == 3000
    full = bag_info(tmp_path / 'live', cfg)  # the flushes did not harm the finished bag
    assert full['topics'][names.joint_states]['count'] == 3500 and not full['problems'][1:]


def test_a_truncated_mcap_gives_back_its_whole_chunks(tmp_path: Path, cfg: dict) -> None:
    from poem_ros.bags.recover import salvage_mcap
    names = topic_names(cfg)
    writer = BagWriter(tmp_path / 'b', names)
    writer.start()
    for k in range(4):
        writer.write(
            names.reward,
            k,
            typestore().serialize_cdr(
                typestore().types['std_msgs/msg/Float64'](data=k), 'std_msgs/msg/Float64'
            ),
        )
        writer.flush()
    mcap = next((tmp_path / 'b.partial').rglob('*.mcap'))
    data = mcap.read_bytes()
    writer.close()
    cut = tmp_path / 'cut.mcap'
    whole = None
    kept = []
    for end in range(
        len(data), 7, -5
    ):  # cut at (nearly) every offset: never an error, always a prefix
        cut.write_bytes(data[:end])
        part = salvage_mcap(cut)
        whole = whole or part.messages
        assert part.messages == whole[:len(part.messages)]
        kept.append(len(part.messages))
    assert whole is not None and len(whole) == 4 and sorted(set(kept)) == [0, 1, 2, 3, 4]
    with pytest.raises(BagError, match='not an MCAP file'):
        salvage_mcap(tmp_path / 'b' / 'metadata.yaml')
