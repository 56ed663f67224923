"""`poem bench`: speed and accuracy: integrals, ROS nodes, scaling, EM, arms, gate, fuzz."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
import sys
import tempfile

from poem_ros.cli.common import emit, load_config, progress_lines
from poem_ros.cli.options import integers, MAX_HZ, MAX_SECONDS, number, SECONDS, SEED, THREADS
from poem_ros.errors import UsageError
from poem_ros.learn.settings import ESTIMATORS, METHODS
from poem_ros.schema import SEED_MAX
from poem_ros.settings import packaged_config

HELP = 'time and accuracy of each transition integral; mixture fit speed'
DESCRIPTION = None

MAX_SIZE = 10**9
"""The most transitions a benchmark size (--sizes) may name."""


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Add the target and every target's options (each option's help names its targets)."""
    _target_options(p)
    _ros_options(p)
    _scaling_options(p)
    _integral_options(p)


def _target_options(p: argparse.ArgumentParser) -> None:
    """Add the target, and the options of arms, gate and fuzz."""
    p.add_argument(
        'target',
        nargs='?',
        choices=['integrals', 'ros', 'scaling', 'em', 'arms', 'gate', 'fuzz', 'read'],
        default='integrals',
        help=(
            'integrals (default): the transition integrals and the mixture fit; ros: recorder loss'
            ' and throughput at --rate Hz, policy-server latency (node processes over DDS);'
            ' scaling: seconds per gradient step against n; em: EM on millions of transitions,'
            ' whole vs sharded vs Ray; arms: the arm suite (2-, 3- and 7-joint MuJoCo arms from'
            " random, demonstrated and mixed logs, config/robot.yaml's learning sections) against"
            ' zero action, the expert and the LQR on the true physics; gate: the policy'
            " server's load-gate figures of each run under --runs (at a limit on the grid and on"
            ' the logged states, back-and-forth chatter) beside those of a hostile comb; fuzz:'
            ' --cases seeded mutations of configs, sweep specs, metadata.yaml and mcap/sqlite3'
            ' bags (and FIFOs) fed to config show, the sweep spec reader, bag info, bag recover'
            ' and fit: each must end in status 0 or one error line, never a traceback or a hang;'
            " read BAG: messages/s of rosbags' raw record iteration, of rosbags iterating and"
            " deserialising, and of poem's read to transitions, on the same bag in one run"
            " (--config: the bag's stored config, else the defaults)"
        ),
    )
    p.add_argument('bag', nargs='?', type=Path, help='read: the bag timed')
    p.add_argument('--cases', type=number(int, minimum=1, maximum=1_000_000), default=500,
                   help='fuzz: mutated inputs (default 500; each bag one also runs bag recover)')
    p.add_argument(
        '--runs', default='runs',
        help='gate: runs, or directories searched for runs (comma list, default runs)',
    )
    p.add_argument(
        '--arms',
        default='reacher,arm3,arm7',
        help=(
            'arms: which arms (comma list of reacher, arm3, arm7 and config files: a MuJoCo model'
            ' of your own robot with system.task quadratic, as config/robot_mujoco.yaml; its'
            ' data, evaluate and learning sections are used as written). --config FILE is the'
            ' same as --arms FILE'
        ),
    )
    p.add_argument(
        '--logs', default='random,noisy-energy,mixed', help='arms: which logs of each (comma list)'
    )
    p.add_argument('--seeds', default='0', help='arms: seeds (comma list, default 0)')
    p.add_argument(
        '--width',
        type=number(float, above=0.0, maximum=3.2),
        help=(
            'arms: start box of the logs and of the judged episodes, target ± WIDTH rad on every'
            " joint (velocities ± 0.1); default: each arm's own box (e.g. 0.5 for the wide case)"
        ),
    )
    p.add_argument(
        '--transitions',
        type=number(int, minimum=1, maximum=10**8),
        help="arms: logged transitions of each log (default: each arm's own episodes)",
    )
    p.add_argument(
        '--baseline-steps',
        type=number(int, 'baselines.steps'),
        default=15000,
        help='arms: gradient steps of the d3rlpy methods among --methods (default 15000)',
    )


def _ros_options(p: argparse.ArgumentParser) -> None:
    """Add the config, the seed and the options of ros."""
    p.add_argument('--config', type=Path)
    p.add_argument('--seed', type=SEED, default=0)
    p.add_argument(
        '--rate',
        type=number(float, above=0.0, maximum=MAX_HZ),
        default=1000.0,
        help='ros: state+command+reward messages per second',
    )
    p.add_argument('--duration', type=SECONDS, default=60.0, help='ros: seconds of publishing')
    p.add_argument(
        '--stream-hz',
        type=number(float, minimum=0.0, maximum=MAX_HZ),
        default=0.0,
        help=(
            'ros: also stream states at this rate to a policy server for --stream-seconds and'
            ' count the commands per second and its latency percentiles (default 0: not run)'
        ),
    )
    p.add_argument(
        '--serve-rate-hz',
        type=number(float, 'policy_server.rate_hz'),
        default=0.0,
        help='ros: policy_server.rate_hz of the streamed server (0: one command per state)',
    )
    p.add_argument(
        '--stream-seconds',
        type=number(float, above=1.0, maximum=MAX_SECONDS),
        default=10.0,
        help='ros: seconds of streaming (default 10)',
    )
    p.add_argument(
        '--latency-states',
        type=number(int, minimum=1, maximum=10**6),
        default=2000,
        help='ros: states sent to the policy server, on each backend (torch, onnxruntime; the'
        " same run): 'policy_server' is the config's backend, 'policy_server_backends' both",
    )
    p.add_argument(
        '--actor',
        type=Path,
        help='ros: the run (with its actor.state.pt) served; default a fresh actor of the config',
    )
    p.add_argument(
        '--out',
        type=Path,
        help=(
            'ros: where bags and logs go (default a temporary directory); '
            'scaling: where scaling.json/.png go (default .); em: em.json and '
            'the mixtures (default em-bench); fuzz: where the cases are written and kept'
            ' (a new or empty folder, or one an earlier fuzz wrote; default a temporary'
            ' directory)'
        ),
    )


def _scaling_options(p: argparse.ArgumentParser) -> None:
    """Add the options of scaling and em."""
    p.add_argument(
        '--sizes',
        help=(
            'scaling, em: numbers of transitions n (comma list; default scaling '
            '1000,4000,16000,64000,256000, em 1000000,4000000)'
        ),
    )
    p.add_argument(
        '--em-modes',
        default='whole,sharded,ray',
        help=(
            'em: whole (in memory), sharded (a memory map, '
            'shard by shard), ray (shards on Ray workers)'
        ),
    )
    p.add_argument(
        '--shard-rows',
        type=number(int, minimum=1, maximum=10**9),
        default=250000,
        help='em: rows per shard (default 250000)',
    )
    p.add_argument(
        '--em-iterations',
        type=number(int, 'mixture.max_iter'),
        default=10,
        help='em: EM steps timed (no early stop; default 10)',
    )
    p.add_argument(
        '--workers',
        type=number(int, minimum=1, maximum=4096),
        default=2,
        help='em: Ray workers (CPUs) of the ray mode (default 2)',
    )
    p.add_argument(
        '--methods',
        help=(
            f"scaling: methods measured, from {', '.join(ESTIMATORS)} (default averager,poem,nopg;"
            ' the averager at k_g 40, without its value-iteration start: the step is what is'
            f" timed); arms: methods fitted, from {', '.join(METHODS)} (default rollout)"
        ),
    )
    p.add_argument(
        '--steps',
        type=number(int, minimum=1, maximum=10**4),
        default=3,
        help='scaling: gradient steps timed per size (the fastest counts)',
    )
    p.add_argument(
        '--cap',
        type=SECONDS,
        default=120.0,
        help='scaling: stop growing n for a method once one step takes longer (seconds)',
    )
    p.add_argument(
        '--threads', type=THREADS, default=2, help='scaling: torch threads of each measurement'
    )
    p.add_argument(
        '--nopg-sparse-k',
        type=number(int, 'nopg.sparse_k'),
        default=50,
        help='scaling: NOPG keeps the k largest entries of each row of P (0: dense P and LU)',
    )


def _integral_options(p: argparse.ArgumentParser) -> None:
    """Add the options of the integrals, --quick and --json."""
    p.add_argument(
        '--policies',
        type=number(int, minimum=1, maximum=10**4),
        default=3,
        help=(
            'integrals: fresh seeded policies the angle and P error are averaged over (--quick: 1)'
        ),
    )
    p.add_argument('--reference-samples', type=number(int, 'transition.samples'), default=20000,
                   help='common random draws per component of the reference integral')
    p.add_argument(
        '--mixture-components',
        type=number(int, 'mixture.components'),
        default=50,
        help='k of the timed mixture fit',
    )
    p.add_argument(
        '--quick', action='store_true', help='small data and reference (seconds, for smoke tests)'
    )
    p.add_argument('--json', action='store_true')


def main(a: argparse.Namespace) -> int:
    """Run the benchmark --target names."""
    return TARGETS[a.target](a)


def _integrals(a: argparse.Namespace) -> int:
    """Time the transition integrals and the mixture fit on the config's own data."""
    # torch: loaded when the verb runs, so `poem --help` starts at once
    from poem_ros.learn.run import limit_threads
    from poem_ros.report.bench import integral_figures
    limit_threads()
    cfg = load_config(a.config)
    emit(integral_figures(cfg, a.seed, a.quick, a.policies, a.reference_samples,
                          a.mixture_components), a.json)
    return 0


def _ros(a: argparse.Namespace) -> int:
    """Measure the recorder's loss and throughput and the policy server's latency over DDS."""
    # torch and rclpy: loaded when the verb runs, so `poem --help` starts at once
    from poem_ros.report.fresh_actor import fresh_actor
    from poem_ros.nodes.bench import bench_policy_server, bench_policy_stream, bench_recorder
    cfg = load_config(a.config)
    with tempfile.TemporaryDirectory(prefix='poem-bench-ros-') as tmp:
        out = a.out or Path(tmp)
        out.mkdir(parents=True, exist_ok=True)
        actor = a.actor if a.actor is not None else fresh_actor(cfg, out, a.seed)
        backends = {
            backend: bench_policy_server(cfg, actor, out / f'policy_server_{backend}',
                                         a.latency_states, backend)
            for backend in ('torch', 'onnxruntime')
        }
        result = {
            'recorder': bench_recorder(cfg, out / 'recorder', a.rate, a.duration),
            'policy_server': backends[cfg.policy_server.backend],
            'policy_server_backends': backends,
        }
        if a.stream_hz > 0:
            result['policy_stream'] = bench_policy_stream(
                cfg, actor, out / 'policy_stream', a.stream_hz, a.serve_rate_hz, a.stream_seconds
            )
    emit(result, a.json)
    return 0


def _sizes(text: str) -> list[int]:
    """--sizes as numbers, each at most :data:`MAX_SIZE`."""
    sizes = integers(text, ',')
    if sizes is None:
        raise UsageError(f'--sizes takes a comma list of numbers, got {text!r}')
    if max(sizes) > MAX_SIZE:
        raise UsageError(f'--sizes takes numbers up to {MAX_SIZE}, got {max(sizes)}')
    return sizes


def _em(a: argparse.Namespace) -> int:
    """Time EM on millions of transitions: whole, sharded and on Ray."""
    # torch: loaded when the verb runs, so `poem --help` starts at once
    from poem_ros.report.em_scale import EM_MODES, em_scale
    sizes = _sizes(a.sizes or '1000000,4000000')
    modes = [m.strip() for m in a.em_modes.split(',') if m.strip()]
    if any(m not in EM_MODES for m in modes) or not modes:
        raise UsageError(
            f"--em-modes takes a comma list of {', '.join(EM_MODES)}, got {a.em_modes!r}"
        )
    if min(sizes) < 10 * a.mixture_components:
        raise UsageError(
            f'bench em needs sizes of at least 10 rows per component (--mixture-components'
            f' {a.mixture_components}: {10 * a.mixture_components}), got {min(sizes)}'
        )
    out = a.out or Path('em-bench')
    result = em_scale(sizes, modes, a.mixture_components, a.shard_rows, a.em_iterations,
                      a.workers, a.seed, out, a.threads, progress_lines(a.json))
    (out / 'em.json').write_text(json.dumps(result, indent=2, default=float))
    print(json.dumps(result, default=float) if a.json else f"wrote {out / 'em.json'}")
    return 0


def _scaling(a: argparse.Namespace) -> int:
    """Measure seconds per gradient step and memory against n."""
    # torch: loaded when the verb runs, so `poem --help` starts at once
    from poem_ros.report.scaling import plot_scaling, scaling, step_overrides
    config = a.config if a.config is not None else packaged_config('pendulum.yaml')
    load_config(config)
    sizes = _sizes(a.sizes or '1000,4000,16000,64000,256000')
    methods = [m.strip() for m in (a.methods or 'averager,poem,nopg').split(',') if m.strip()]
    if not sizes or min(sizes) < 10 or any(m not in ESTIMATORS for m in methods):
        raise UsageError(
            f"--sizes needs numbers >= 10 and --methods names from {', '.join(ESTIMATORS)}"
        )
    result = scaling(config, methods, sizes, a.steps, a.seed, step_overrides(a.nopg_sparse_k),
                     a.cap, a.threads, progress_lines(a.json))
    out = a.out or Path('.')
    out.mkdir(parents=True, exist_ok=True)
    (out / 'scaling.json').write_text(json.dumps(result, indent=2, default=float))
    result['plot'] = str(plot_scaling(result, out / 'scaling.png'))
    if a.json:
        print(json.dumps(result, default=float))
    else:
        print(f"wrote {out / 'scaling.json'} and {result['plot']}")
    return 0


def _gate(a: argparse.Namespace) -> int:
    """Print the load-gate figures of the runs under --runs, and the comb's beside each."""
    # torch: loaded when the verb runs, so `poem --help` starts at once
    from poem_ros.report.gate import bench_gate, find_runs, gate_table
    runs = find_runs(Path(x.strip()) for x in a.runs.split(',') if x.strip())
    if not runs:
        raise UsageError(f'no run (a directory with summary.json) under {a.runs}')
    rows = bench_gate(runs)
    print(json.dumps(rows, default=float) if a.json else gate_table(rows))
    return 0


def _fuzz(a: argparse.Namespace) -> int:
    """Fuzz the readers of untrusted input; status 1 if any case broke the guarantee."""
    # torch: loaded when the verb runs, so `poem --help` starts at once
    from poem_ros.learn.run import limit_threads
    from poem_ros.report.fuzz import fuzz
    limit_threads()
    with tempfile.TemporaryDirectory(prefix='poem-fuzz-') as tmp:
        work = a.out or Path(tmp)
        result = fuzz(work, a.cases, a.poem, a.seed,  # the cases run through poem's own main
                      log=lambda line: print(line, file=sys.stderr))
    if a.json:
        print(json.dumps(result))
    else:
        print(f"{result['cases']} cases (seed {result['seed']}): "
              + ', '.join(f'{k} {v}' for k, v in sorted(result['counts'].items())))
        for f in result['failures']:
            print(f"  {f['status']}: {f['kind']}: {' '.join(f['argv'])}: {f['detail']}")
    return 1 if result['failures'] else 0


def _arms(a: argparse.Namespace) -> int:
    """Run the arm suite and print its table (arms.json under --out, default arms-bench)."""
    # torch: loaded when the verb runs, so `poem --help` starts at once
    from poem_ros.learn.run import limit_threads
    from poem_ros.report.arms import arms_table, bench_arms, check_choices
    arms, logs, methods = ([x.strip() for x in text.split(',') if x.strip()]
                           for text in (a.arms, a.logs, a.methods or 'rollout'))
    if a.config is not None:
        arms = [str(a.config)]
    for arm in arms:
        if Path(arm).suffix in ('.yaml', '.yml') and not Path(arm).is_file():
            raise UsageError(f'--arms: no config file {arm}')
    check_choices(arms, logs, methods)
    seeds = integers(a.seeds, ',')
    if not seeds or max(seeds) > SEED_MAX:
        raise UsageError(
            f'--seeds takes a comma list of integers from 0 to {SEED_MAX}, got {a.seeds!r}'
        )
    out = a.out or Path('arms-bench')
    if out.exists() and any(out.iterdir()):
        raise UsageError(f'{out} exists and is not empty; choose another --out')
    limit_threads()
    result = bench_arms(out, arms, logs, seeds, methods, a.baseline_steps, progress_lines(a.json),
                        width=a.width, transitions=a.transitions)
    if a.json:
        print(json.dumps(result, default=float))
    else:
        print(arms_table(result))
        print(f"wrote {out / 'arms.json'}")
    return 0


def _read(a: argparse.Namespace) -> int:
    """Time rosbags' raw iteration, rosbags' deserialisation and poem's read on one bag."""
    # the bag reader and rosbags: loaded when the verb runs, so `poem --help` starts at once
    from poem_ros.cli.bag import config_from_bag
    from poem_ros.report.read_bench import bench_read, read_table
    if a.bag is None:
        raise UsageError('poem bench read needs the bag to time: poem bench read BAG')
    cfg = config_from_bag(a.bag) if a.config is None else load_config(a.config)
    result = bench_read(a.bag, cfg)
    print(json.dumps(result) if a.json else read_table(result))
    return 0


TARGETS = {
    'integrals': _integrals,
    'ros': _ros,
    'scaling': _scaling,
    'em': _em,
    'arms': _arms,
    'gate': _gate,
    'fuzz': _fuzz,
    'read': _read,
}
