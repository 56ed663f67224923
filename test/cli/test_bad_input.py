"""
Bad input to `poem`: one clear line on stderr, a non-zero exit, no traceback.

No finished-looking run.

Covers a missing, empty or corrupt bag, a bag without the layout topics, NaN/inf states, a k the
data cannot support, a singular system, argparse misuse, an unknown config key and an existing
run directory. Each calls the entry point in this process (test/poem_cli.py); the two cases that
need torch and a fitted mixture (marked slow) run as subprocesses in the background once the first
of them asks, overlapping what follows; a closed stdout and a missing d3rlpy are tried in
subprocesses of their own.
"""

from __future__ import annotations

from collections.abc import Iterator
from concurrent.futures import Future, ThreadPoolExecutor
import json
import os
from pathlib import Path
import shutil
import subprocess
import sys

import numpy as np
from poem_cli import poem_here
import pytest
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import get_typestore, Stores

ENV = {**os.environ, 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}

TINY_YAML = """\
/**:
  ros__parameters:
    mixture:
      components: [4]
    optimizer:
      iterations: 3
"""

UNKNOWN_KEY_YAML = """\
/**:
  ros__parameters:
    mixture:
      foo: 1
"""

# An LQR whose input does nothing (B = 0) and whose A is unstable even discounted: no
# stabilising Riccati solution exists, so the true-system evaluation cannot be solved.
SINGULAR_LQR_YAML = """\
/**:
  ros__parameters:
    system:
      name: lqr
      dt: 1.0
      state_dim: 2
      action_dim: 2
      A: [2.0, 0.0, 0.0, 2.0]
      B: [0.0, 0.0, 0.0, 0.0]
      episode_steps: 5
    gamma: 0.5
    initial_state:
      kind: uniform
      low: [-1.0, -1.0]
      high: [1.0, 1.0]
    behavior:
      kind: noisy-linear
      gain: [-1.2, 0.0, 0.0, -1.1]
    mixture:
      components: [4]
    guard:
      holdout_fraction: 0.0
    policy:
      kind: linear
    optimizer:
      iterations: 3
"""


def poem_process(cwd: Path, *args: object) -> subprocess.CompletedProcess[str]:
    """Run `python -m poem_ros.cli.main ARGS` in cwd as a subprocess and capture its output."""
    return subprocess.run(
        [sys.executable, '-m', 'poem_ros.cli.main', *map(str, args)],
        cwd=cwd,
        env=ENV,
        capture_output=True,
        text=True,
        timeout=300,
    )


def poem(cwd: Path, *args: object) -> subprocess.CompletedProcess[str]:
    """Run `poem ARGS` in this process in cwd (:func:`poem_cli.poem_here`)."""
    return poem_here(cwd, *args)


def ok(result: subprocess.CompletedProcess[str]) -> subprocess.CompletedProcess[str]:
    """Assert exit 0 (showing stderr otherwise) and pass the result on."""
    assert result.returncode == 0, f'{result.args} exited {result.returncode}:\n{result.stderr}'
    return result


def one_error_line(result: subprocess.CompletedProcess[str], *fragments: str) -> str:
    """
    Assert a non-zero exit and exactly one non-empty stderr line, without a traceback.

    Holding every fragment; return the line.
    """
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert result.returncode != 0, f'{result.args} succeeded:\n{result.stdout}'
    assert 'Traceback' not in result.stderr, result.stderr
    assert len(lines) == 1, f'{result.args} printed {len(lines)} stderr lines:\n{result.stderr}'
    for fragment in fragments:
        assert fragment in lines[0], (fragment, lines[0])
    return lines[0]


def no_finished_run(run: Path) -> None:
    """Nothing at RUN, and a RUN.partial (if any) holds no summary.json or actor.pt2."""
    assert not run.exists(), sorted(p.name for p in run.iterdir())
    partial = run.with_name(run.name + '.partial')
    assert not (partial / 'summary.json').exists() and not (partial / 'actor.pt2').exists()


def fit_fails(
    work: Path, bag: object, out: str, *fragments: str, extra: tuple[object, ...] = ()
) -> str:
    """`poem fit BAG --out OUT` fails with one line holding the fragments and leaves no run."""
    line = one_error_line(poem(work, 'fit', bag, '--out', out, '--quiet', *extra), *fragments)
    no_finished_run(work / out)
    return line


@pytest.fixture(scope='module')
def work(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Return this module's working directory, with the configs written."""
    path = tmp_path_factory.mktemp('bad')
    (path / 'tiny.yaml').write_text(TINY_YAML)
    (path / 'unknown-key.yaml').write_text(UNKNOWN_KEY_YAML)
    (path / 'singular.yaml').write_text(SINGULAR_LQR_YAML)
    return path


@pytest.fixture(scope='module')
def grid_bag(work: Path) -> Path:
    """Return a valid 6x6x3 pendulum grid bag (108 transitions)."""
    ok(
        poem(
            work,
            'generate',
            'pendulum',
            '--config',
            'tiny.yaml',
            '--out',
            'grid',
            '--grid',
            '6x6x3',
        )
    )
    return work / 'grid'


def _singular_run(work: Path) -> list[subprocess.CompletedProcess[str]]:
    """Generate and fit (model only: it succeeds) the LQR whose true system is singular."""
    return [poem_process(work, 'generate', 'lqr', '--config', 'singular.yaml', '--out',
                         'singular-bag', '--episodes', 20, '--steps', 5, '--behavior',
                         'noisy-linear'),
            poem_process(work, 'fit', 'singular-bag', '--config', 'singular.yaml', '--out',
                         'singular-run', '--components', 4, '--iterations', 3, '--quiet')]


@pytest.fixture(scope='module')
def slow(work: Path, grid_bag: Path) -> Iterator[dict[str, Future]]:
    """
    Yield the slow commands.

    Started one after the other in the background when the first test that needs them begins.
    """
    with ThreadPoolExecutor(1) as pool:
        yield {
            'singular': pool.submit(_singular_run, work),
            'k500': pool.submit(
                poem_process,
                work,
                'fit',
                grid_bag.name,
                '--out',
                'run-k500',
                '--quiet',
                '--config',
                'tiny.yaml',
                '--components',
                500,
                '--iterations',
                3,
            ),
        }


def _typestore():
    """Return the ROS 2 Jazzy message types of rosbags."""
    return get_typestore(Stores.ROS2_JAZZY)


def _chatter_bag(path: Path) -> None:
    """Write a well-formed bag holding only an unrelated std_msgs/String topic."""
    ts = _typestore()
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conn = w.add_connection('/chatter', 'std_msgs/msg/String', typestore=ts)
        for i in range(5):
            msg = ts.types['std_msgs/msg/String'](data=f'hello {i}')
            w.write(conn, i * 100_000_000, ts.serialize_cdr(msg, 'std_msgs/msg/String'))


def _pendulum_bag_of(path: Path, value: float) -> None:
    """
    Write a bag in the pendulum layout whose every joint state is ``value``.

    4 episodes of 3 steps.
    """
    ts = _typestore()
    t_ = ts.types

    def header(t: int) -> object:
        stamp = t_['builtin_interfaces/msg/Time'](sec=t // 10**9, nanosec=t % 10**9)
        return t_['std_msgs/msg/Header'](stamp=stamp, frame_id='')

    def joint_state(t: int, effort: list[float]) -> object:
        return t_['sensor_msgs/msg/JointState'](
            header=header(t),
            name=['pendulum_joint'],
            position=np.array([value]),
            velocity=np.array([value]),
            effort=np.array(effort, np.float64),
        )

    def array(kind: str, data: np.ndarray) -> object:
        return t_[kind](
            layout=t_['std_msgs/msg/MultiArrayLayout'](dim=[], data_offset=0), data=data
        )

    types = {
        '/pendulum/joint_states': 'sensor_msgs/msg/JointState',
        '/pendulum/effort_controller/commands': 'std_msgs/msg/Float64MultiArray',
        '/pendulum/reward': 'std_msgs/msg/Float64',
        '/pendulum/episode': 'std_msgs/msg/Int64MultiArray',
    }
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conns = {
            topic: w.add_connection(topic, kind, typestore=ts) for topic, kind in types.items()
        }

        def put(topic: str, t: int, msg: object) -> None:
            w.write(conns[topic], t, ts.serialize_cdr(msg, types[topic]))

        t = 0
        for ep in range(4):
            put('/pendulum/joint_states', t, joint_state(t, []))
            put(
                '/pendulum/episode',
                t,
                array('std_msgs/msg/Int64MultiArray', np.array([ep, 0], np.int64)),
            )
            for _ in range(3):
                put(
                    '/pendulum/effort_controller/commands',
                    t + 1,
                    array('std_msgs/msg/Float64MultiArray', np.array([1.0])),
                )
                t += 50_000_000
                put('/pendulum/joint_states', t, joint_state(t, [1.0]))
                put('/pendulum/reward', t, t_['std_msgs/msg/Float64'](data=-1.0))
            put(
                '/pendulum/episode',
                t,
                array('std_msgs/msg/Int64MultiArray', np.array([ep, 2], np.int64)),
            )
            t += 10**9


def test_missing_bag(work: Path) -> None:
    fit_fails(work, 'no-such-bag', 'run-missing', 'bag not found', 'no-such-bag')
    one_error_line(
        poem(work, 'bag', 'info', 'no-such-bag', '--json'), 'bag not found', 'no-such-bag'
    )


def test_value_of_an_actor_that_is_not_a_run(work: Path, grid_bag: Path) -> None:
    one_error_line(poem(work, 'value', '--data', grid_bag, '--actor', 'no-such-run', '--json'),
                   'no-such-run', 'is not a finished run directory')


def test_empty_directory_is_not_a_bag(work: Path) -> None:
    one_error_line(
        poem(work, 'compare', '--data', grid_bag.name, '--reference', 'oracle', '--out', 'cmp'),
        '--reference takes LABEL=SCORE',
    )
    (work / 'empty').mkdir()
    fit_fails(work, 'empty', 'run-empty', 'empty', 'is not a bag')


@pytest.mark.parametrize('damage', ['garbage', 'truncated', 'truncated-file'])
def test_corrupt_bag(work: Path, grid_bag: Path, damage: str) -> None:
    mcap = grid_bag / 'grid.mcap'
    if damage == 'truncated-file':
        bag = work / 'cut.mcap'
        bag.write_bytes(mcap.read_bytes()[:5000])
    else:
        bag = work / damage
        bag.mkdir()
        shutil.copy(grid_bag / 'metadata.yaml', bag / 'metadata.yaml')
        data = (
            os.urandom(4096)
            if damage == 'garbage'
            else mcap.read_bytes()[: mcap.stat().st_size // 2]
        )
        (bag / 'grid.mcap').write_bytes(data)
    fit_fails(work, bag.name, f'run-{damage}', bag.name, 'corrupt')


def test_bag_without_the_layout_topics(work: Path) -> None:
    _chatter_bag(work / 'chatter')
    line = fit_fails(
        work, 'chatter', 'run-chatter', 'chatter', 'has no topic /pendulum/joint_states'
    )
    assert '/chatter (std_msgs/msg/String)' in line


@pytest.mark.parametrize('value', [float('nan'), float('inf')], ids=['nan', 'inf'])
def test_bag_of_only_non_finite_states(work: Path, value: float) -> None:
    name = f'bad-{value}'
    _pendulum_bag_of(work / name, value)
    fit_fails(work, name, f'run-{value}', 'no transitions could be extracted', name, 'NaN/inf')


@pytest.mark.slow
def test_k_the_data_cannot_support(work: Path, slow: dict[str, Future]) -> None:
    one_error_line(slow['k500'].result(), 'cannot support 500 components')
    no_finished_run(work / 'run-k500')


@pytest.mark.slow
def test_singular_system(work: Path, slow: dict[str, Future]) -> None:
    for result in slow['singular'].result():
        ok(result)
    # judging the actor needs the true optimum: a Riccati equation without a stabilising solution
    line = one_error_line(poem(work, 'evaluate', 'singular-run', '--json'), 'singular')
    assert line.startswith('poem: error: ')


@pytest.mark.parametrize(
    'args, sub, fragment',
    [
        (
            ['generate', 'pendulum', '--out', 'g', '--grid', '50x50'],
            'generate',
            'three positive sizes',
        ),
        (['fit', '--out', 'run-nobag'], 'fit', 'required: bags'),
        (['bag'], 'bag', 'required: ACTION'),
        (['frobnicate'], '', "invalid choice: 'frobnicate'"),
    ],
    ids=['grid-of-two', 'fit-without-bag', 'bag-without-action', 'unknown-command'],
)
def test_wrong_command_line(work: Path, args: list[str], sub: str, fragment: str) -> None:
    result = poem(work, *args)
    prog = f'poem {sub}'.strip()
    line = one_error_line(result, fragment)
    assert result.returncode == 2
    assert line.startswith(f'{prog}: error: ') and line.endswith(f'(see {prog} --help)')
    assert not (work / 'g').exists() and not (work / 'run-nobag').exists()


def test_unknown_config_key(work: Path, grid_bag: Path) -> None:
    line = fit_fails(work, grid_bag.name, 'run-unknown-key', "unknown config key 'mixture.foo'",
                     extra=('--config', 'unknown-key.yaml'))
    for valid in ('components', 'covariance', 'ridge'):
        assert valid in line


def test_existing_run_directory_is_refused(work: Path, grid_bag: Path) -> None:
    run = work / 'run-exists'
    run.mkdir()
    (run / 'notes.txt').write_text('mine')
    one_error_line(
        poem(work, 'fit', grid_bag.name, '--out', run.name, '--quiet', '--config', 'tiny.yaml'),
        'run-exists',
        'exists already',
    )
    assert sorted(p.name for p in run.iterdir()) == ['notes.txt']
    assert not (work / 'run-exists.partial').exists()


def test_closed_stdout_is_no_traceback(work: Path, grid_bag: Path) -> None:
    cmd = [sys.executable, '-m', 'poem_ros.cli.main', 'bag', 'info', grid_bag.name, '--json']
    proc = subprocess.Popen(
        cmd, cwd=work, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    proc.stdout.close()  # the reader of a pipe (`| head`) went away before anything was written
    err = proc.stderr.read()
    proc.wait(timeout=300)
    assert 'Traceback' not in err and 'Exception ignored' not in err, err
    assert proc.returncode != 0


def test_compare_refuses_an_unknown_method_and_a_bad_config_for(
    work: Path, grid_bag: Path
) -> None:
    one_error_line(
        poem(work, 'compare', '--data', grid_bag.name, '--methods', 'poem,sac', '--out', 'cmp'),
        'unknown method(s) sac',
        'poem, nopg, semi, averager, rollout, td3bc, iql, cql, bc',
    )
    one_error_line(
        poem(work, 'compare', '--data', grid_bag.name, '--config-for', 'nopg', '--out', 'cmp'),
        '--config-for takes METHOD=FILE',
    )
    one_error_line(
        poem(work, 'compare', '--data', 'missing-bag', '--out', 'cmp'),
        'bag not found: missing-bag',
    )
    one_error_line(poem(work, 'compare', '--out', 'cmp'), 'needs --data BAG')
    one_error_line(
        poem(work, 'compare', '--merge', 'nowhere', '--out', 'cmp'), 'no compare.json in nowhere'
    )
    (work / 'no-bags-here').mkdir(exist_ok=True)
    one_error_line(poem(work, 'compare', '--suite', 'no-bags-here', '--out', 'cmp'),
                   'no bags (directories with metadata.yaml)')
    one_error_line(
        poem(work, 'compare', '--suite', 'nothing', '--out', 'cmp'),
        '--suite nothing is not a directory',
    )
    assert not (work / 'cmp').exists()


def test_generate_suite_refuses_other_options_and_other_systems(work: Path) -> None:
    one_error_line(
        poem(work, 'generate', 'pendulum', '--suite', '--grid', '10x10x3', '--out', 'suite'),
        '--suite makes its own datasets',
    )
    one_error_line(
        poem(work, 'generate', 'lqr', '--suite', '--out', 'suite'),
        "the dataset suite is the pendulum's",
    )
    assert not (work / 'suite').exists()


def test_unknown_method_in_config_is_one_line(work: Path, grid_bag: Path) -> None:
    (work / 'method.yaml').write_text('/**:\n  ros__parameters:\n    method: sac\n')
    fit_fails(
        work,
        grid_bag.name,
        'run-method',
        "'method' must be one of poem, nopg, semi, averager, rollout, td3bc",
        extra=('--config', 'method.yaml'),
    )


def test_a_baseline_without_d3rlpy_names_the_extra(work: Path, grid_bag: Path) -> None:
    without = (
        "import sys; sys.modules['d3rlpy'] = None; from poem_ros.cli.main import main;"
        ' sys.exit(main())'
    )
    result = subprocess.run(
        [
            sys.executable,
            '-c',
            without,
            'fit',
            grid_bag.name,
            '--method',
            'iql',
            '--out',
            'run-iql',
            '--quiet',
        ],
        cwd=work,
        env=ENV,
        capture_output=True,
        text=True,
        timeout=300,
    )
    one_error_line(result, 'pip install "poem_ros[baselines]"')
    no_finished_run(work / 'run-iql')


def test_bench_refuses_no_policies(work: Path) -> None:
    one_error_line(
        poem(work, 'bench', '--policies', '0', '--json'), 'argument --policies: must be at least 1'
    )


def test_bench_arms_refuses_an_unknown_arm_log_or_method(work: Path) -> None:
    one_error_line(poem(work, 'bench', 'arms', '--arms', 'arm9'),
                   '--arms takes a comma list of reacher, arm3, arm7', 'arm9')
    one_error_line(poem(work, 'bench', 'arms', '--logs', 'teleop'), '--logs', 'teleop')
    one_error_line(poem(work, 'bench', 'arms', '--methods', 'sac'), '--methods', 'sac')
    one_error_line(poem(work, 'bench', 'arms', '--seeds', 'a'), '--seeds takes a comma list')


def test_fit_refuses_zero_threads(work: Path, grid_bag: Path) -> None:
    fit_fails(work, grid_bag.name, 'run-threads', 'argument --threads: must be at least 1',
              extra=('--threads', '0'))


def test_fit_iterations_are_a_d3rlpy_baselines_gradient_steps(work: Path, grid_bag: Path) -> None:
    pytest.importorskip('d3rlpy')
    ok(poem(work, 'fit', grid_bag.name, '--method', 'bc', '--iterations', '30', '--threads', '1',
            '--out', 'run-bc-steps', '--quiet'))
    summary = json.loads((work / 'run-bc-steps' / 'summary.json').read_text())
    assert summary['iterations'] == 30


@pytest.mark.slow
def test_a_run_is_judged_on_its_own_system_only(
    work: Path, slow: dict[str, Future], grid_bag: Path
) -> None:
    for result in slow['singular'].result():
        ok(result)
    one_error_line(poem(work, 'evaluate', 'singular-run', '--config', 'tiny.yaml', '--json'),
                   'singular-run learned on lqr (2 state entries, 2 actions)',
                   'this config describes pendulum (2 state entries, 1 actions)',
                   'judge a run on its own system')
    one_error_line(poem(work, 'value', '--config', 'tiny.yaml', '--data', grid_bag, '--actor',
                        'singular-run', '--json'),
                   'singular-run learned on lqr', 'judge a run on its own system')


def _quick(work: Path, *args: object) -> subprocess.CompletedProcess[str]:
    """Run `poem ARGS` like :func:`poem`, but 5 minutes at most (1 s here idle): a hang fails."""
    return poem_here(work, *args, deadline=300.0)


def test_bag_readers_refuse_a_fifo_and_a_device_in_one_line(work: Path) -> None:
    os.mkfifo(work / 'pipe.mcap')
    held = work / 'held'
    held.mkdir()
    os.symlink('/dev/zero', held / 'bag_0.mcap')
    for args, fragment in [
        (('bag', 'info', 'pipe.mcap'), 'pipe.mcap is a FIFO (named pipe), not a bag'),
        (('bag', 'info', '/dev/null'), '/dev/null is a character device, not a bag'),
        (('bag', 'info', 'held'), 'bag_0.mcap is a character device, not a regular file'),
        (('fit', 'pipe.mcap', '--out', 'run-fifo', '--quiet'), 'pipe.mcap is a FIFO'),
        (('bag', 'recover', 'pipe.mcap', '--out', 'rec-fifo'), 'pipe.mcap is a FIFO'),
        (('bag', 'recover', '/dev/zero', '--out', 'rec-fifo'), 'is a character device'),
        (('bag', 'recover', 'held', '--out', 'rec-fifo'), 'bag_0.mcap is a character device'),
    ]:
        one_error_line(_quick(work, *args), fragment)
    no_finished_run(work / 'run-fifo')
    assert not (work / 'rec-fifo').exists() and not (work / 'rec-fifo.partial').exists()


def test_bag_recover_with_nothing_to_salvage_fails_and_writes_no_bag(
    work: Path, grid_bag: Path
) -> None:
    data = (grid_bag / 'grid.mcap').read_bytes()
    (work / 'cut.mcap').write_bytes(data[:200])  # inside the grid bag's only chunk
    one_error_line(_quick(work, 'bag', 'recover', 'cut.mcap', '--out', 'rec-cut'),
                   'nothing to recover from cut.mcap', 'inside the Chunk record', 'no bag written')
    assert not (work / 'rec-cut').exists() and not (work / 'rec-cut.partial').exists()


def test_bag_recover_of_malformed_records_is_one_line(work: Path) -> None:
    def record(op: int, content: bytes) -> bytes:
        return bytes([op]) + len(content).to_bytes(8, 'little') + content

    def string(s: bytes) -> bytes:
        return len(s).to_bytes(4, 'little') + s

    schema = record(3, b'\x01\x00' + string(b'std_msgs/msg/Float64') + string(b'ros2msg')
                    + string(b''))
    channel = record(4, b'\x01\x00\x01\x00' + string(b'/r') + string(b'cdr') + bytes(4))
    message = record(5, b'\x07\x00' + bytes(20) + b'\x00\x01\x00\x00' + bytes(8))
    (work / 'ch7.mcap').write_bytes(b'\x89MCAP0\r\n' + schema + channel + message)
    one_error_line(_quick(work, 'bag', 'recover', 'ch7.mcap', '--out', 'rec-ch7'),
                   'malformed MCAP Message record', 'channel 7, which no Channel record')
    assert not (work / 'rec-ch7').exists()


def test_bag_info_of_hostile_metadata_or_stored_config_is_one_line(
    work: Path, grid_bag: Path
) -> None:
    import yaml
    laughs = '[&a [lol,lol,lol,lol,lol,lol,lol,lol,lol], ' + ', '.join(
        f'&{c} [{",".join(["*" + p] * 9)}]' for p, c in zip('abcde', 'bcdef')) + ']'
    meta = (grid_bag / 'metadata.yaml').read_text()
    doc = yaml.safe_load(meta)
    doc['rosbag2_bagfile_information']['custom_data']['poem_ros.config'] = (
        f'/**:\n  ros__parameters:\n    topics:\n      joints: {laughs}\n')
    cases = {'laughs-config': yaml.safe_dump(doc), 'deep-meta': meta + 'x: ' + '[' * 5000 + '\n',
             'list-custom': meta.replace('  custom_data:\n', '  custom_data: [a]\n  xcustom:\n')}
    fragments = {'laughs-config': ('its stored config', 'YAML aliases', '--config FILE'),
                 'deep-meta': ('unreadable metadata.yaml', 'nested more than 32 levels'),
                 'list-custom': ('custom_data must be a mapping',)}
    for name, text in cases.items():
        shutil.copytree(grid_bag, work / name)
        (work / name / 'metadata.yaml').write_text(text)
        one_error_line(_quick(work, 'bag', 'info', name), *fragments[name])


@pytest.mark.parametrize(
    'args, fragment',
    [
        (['generate', 'pendulum', '--episodes', '-1'], 'argument --episodes: must be at least 1'),
        (['generate', 'pendulum', '--steps', '1e20'], 'argument --steps: must be an integer, got'),
        (['generate', 'pendulum', '--grid', '1000000x1000000x3'],
         'each size of the grid must be at most 10000, got 1000000'),
        (['generate', 'pendulum', '--seed', '4294967296'], 'must be at most 4294967295'),
        (['fit', 'grid', '--seed', '-1'], 'argument --seed: must be at least 0, got -1'),
        (['fit', 'grid', '--iterations', '100000000000000000000'],
         'argument --iterations: must be at most 10000000'),
        (['compare', '--data', 'grid', '--seeds', '1000000000'], 'must be at most 1000'),
        (['bench', 'ros', '--rate', 'nan'], 'argument --rate: must be finite, got nan'),
        (['demo', '--timeout', 'inf'], 'argument --timeout: must be finite, got inf'),
        (['sweep', 'spec.yaml', '--threads', '0'], 'argument --threads: must be at least 1'),
    ],
    ids=['episodes', 'steps', 'grid', 'generate-seed', 'fit-seed', 'iterations', 'seeds', 'rate',
         'timeout', 'threads'],
)
def test_numbers_out_of_range_are_usage_lines(work: Path, args: list[str], fragment: str) -> None:
    result = _quick(work, *args, '--out', 'range-out')
    one_error_line(result, fragment)
    assert result.returncode == 2 and not (work / 'range-out').exists()


def test_data_beyond_memory_is_refused_before_it_is_allocated(work: Path) -> None:
    one_error_line(_quick(work, 'generate', 'pendulum', '--grid', '10000x10000x10000', '--out',
                          'mem-grid'), 'the grid needs', 'GB of memory available')
    one_error_line(_quick(work, 'generate', 'pendulum', '--episodes', '1000000', '--steps',
                          '1000000', '--out', 'mem-episodes'),
                   'the data (1000000 episodes of 1000000 steps) needs', 'GB of memory available')
    assert not (work / 'mem-grid').exists() and not (work / 'mem-episodes').exists()


def test_config_show_of_hostile_yaml_is_one_line_at_once(work: Path) -> None:
    head = '/**:\n  ros__parameters:\n'
    laughs = ['    optimizer: &a0 {lr: 0.1, iterations: 3}']
    laughs += [f'    l{i}: &a{i} {{p: *a{i - 1}, q: *a{i - 1}, r: *a{i - 1}}}'
               for i in range(1, 12)]
    cases = {
        'laughs.yaml': (head + '\n'.join(laughs) + '\n', 'YAML aliases (*a0) are not accepted'),
        'nested.yaml': (head + '    gamma: ' + '[' * 5000 + ']' * 5000 + '\n', 'more than 32'),
        'lr.yaml': (head + '    optimizer.lr: 1.0e+308\n', "'optimizer.lr' must be at most 10"),
        'both.yaml': (head + '    optimizer: 5\n    optimizer.lr: 0.1\n', 'value and as the'),
        'key.yaml': (head + '    ? [a, b]\n    : 1\n', 'a key must be a plain value, not a list'),
    }
    for name, (text, fragment) in cases.items():
        (work / name).write_text(text)
        one_error_line(_quick(work, 'config', 'show', name), fragment)
    (work / 'latin1.yaml').write_bytes(head.encode() + b'    gamma: 0.9  # caf\xe9\n')
    one_error_line(_quick(work, 'config', 'show', 'latin1.yaml'), 'latin1.yaml is not UTF-8')


def test_compare_merge_of_what_is_no_compare_result_is_one_line(work: Path) -> None:
    cell = {'dataset': 'g', 'method': 'poem', 'seed': 0, 'wall_s': 1.0}
    files = {
        'empty.json': ('{}', 'it names no score'),
        'pair.json': ('[1, 2]', 'it holds a list, not a mapping'),
        'text.json': ('not json', 'is not JSON'),
        'deep.json': ('[' * 100_000 + ']' * 100_000, 'is not JSON'),
        'cell.json': (json.dumps({'score': 'gym_mean_200', 'methods': ['poem'],
                                  'datasets': {'g': 'g'}, 'cells': [cell]}),
                      "a cell's gym_mean_200 is not a number"),
    }
    for name, (text, fragment) in files.items():
        (work / name).write_text(text)
        one_error_line(_quick(work, 'compare', '--merge', name, '--out', 'merged'), name,
                       fragment)
    assert not (work / 'merged').exists()
