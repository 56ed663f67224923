"""
The `poem` command: generate bags, fit POEM, evaluate, check values and gradients, benchmark.

One module a verb, as ros2bag has them (``poem_ros/cli/<verb>.py``: ``HELP``, ``DESCRIPTION``,
``add_arguments(parser)``, ``main(args)``, and ``epilog()`` where the help lists more); this one
builds the parser from them and dispatches. Every failure the user can cause (a bad bag, config,
run or argument: a :class:`~poem_ros.errors.PoemError`) is one line on stderr and exit 2;
anything else is a bug and keeps its traceback.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
from types import ModuleType
import warnings

from poem_ros.cli import (bag, bench, compare, config, demo, deploy_check, evaluate, fit,
                          generate, gradcheck, reproduce, sweep, value)
from poem_ros.cli.options import Parser
from poem_ros.errors import PoemError

__all__ = ['main', 'build_parser', 'VERBS']

VERBS: dict[str, ModuleType] = {
    'generate': generate,
    'fit': fit,
    'evaluate': evaluate,
    'value': value,
    'gradcheck': gradcheck,
    'bench': bench,
    'demo': demo,
    'deploy-check': deploy_check,
    'compare': compare,
    'reproduce': reproduce,
    'sweep': sweep,
    'bag': bag,
    'config': config,
}
"""Every verb of `poem`, in the order `poem --help` lists them."""

EXAMPLES = """examples:
  poem generate pendulum --config config/pendulum.yaml --out data/grid --grid 50x50x3
  poem fit data/grid --config config/pendulum.yaml --out runs/grid-s0 --seed 0
  poem evaluate runs/grid-s0 --config config/pendulum.yaml --json
  poem generate lqr --config config/lqr.yaml --out data/lqr --episodes 2000 --steps 20 \\
      --behavior noisy-linear
  poem gradcheck --config config/lqr.yaml --data data/lqr --policies 40 --seed 0 --json
  poem bag info data/grid --json
  # sim, recorder, learner, policy server as node processes
  poem demo --out runs/demo --json
  # before the robot moves: its own bag through the policy server, the contract checked
  poem deploy-check runs/grid-s0 robot_bags/today
  # recorder loss and throughput, policy-server latency
  poem bench ros --rate 1000 --duration 60
  # + states streamed at 250 Hz: commands/s, latency p99
  poem bench ros --stream-hz 250 --serve-rate-hz 50
  # the kernel baseline
  poem fit data/nopg800 --config config/pendulum_nopg.yaml --method nopg --out runs/nopg
  # table + plot on the same bags
  poem compare --data data/grid --methods poem,semi --seeds 4 --out runs/compare
  # a grid as Ray Tune trials (--address: a cluster; --resume)
  poem sweep sweep.yaml --out runs/sweep
  # s/iteration and memory vs n, POEM and NOPG
  poem bench scaling --sizes 1000,4000,16000 --out runs/scaling
  # thesis chapter 5 as PNGs + summary.md (drop --quick: full sizes)
  poem reproduce --quick --out runs/report
  # every key, resolved, with its description and range
  poem config show config/pendulum.yaml
"""


def build_parser() -> argparse.ArgumentParser:
    """Return the argument parser with every verb's subcommand."""
    p = Parser(
        prog='poem',
        description=(
            'Learn robot control policies from rosbag2 bags with POEM '
            '(off-policy policy gradients on a Gaussian mixture model of the logged transitions).'
        ),
        epilog=EXAMPLES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = p.add_subparsers(dest='command', required=True, metavar='COMMAND', parser_class=Parser)
    for name, verb in VERBS.items():
        epilog = verb.epilog() if hasattr(verb, 'epilog') else None  # a listing: kept as written
        formatter = argparse.RawDescriptionHelpFormatter if epilog else argparse.HelpFormatter
        verb.add_arguments(sub.add_parser(name, help=verb.HELP, description=verb.DESCRIPTION,
                                          epilog=epilog, formatter_class=formatter))
    p.set_defaults(poem=main)  # `poem bench fuzz` feeds its cases to this very command
    return p


_NOISY = r'(torch|gymnasium|d3rlpy|sklearn)(\.|$)'
"""Third-party modules whose UserWarnings (deprecations, export notes) are not the user's to act
on."""


def _one_line(exc: BaseException) -> str:
    """Return the first line of an exception's message, or its type name."""
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def _silence_stdout() -> None:
    """
    Point stdout at /dev/null.

    The interpreter's last flush then cannot hit the closed pipe again.
    """
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, sys.stdout.fileno())


def main(argv: list[str] | None = None) -> int:
    """Entry point of the `poem` console script."""
    args = build_parser().parse_args(argv)
    warnings.filterwarnings('ignore', category=UserWarning, module=_NOISY)
    logging.basicConfig(level=logging.WARNING, format='poem: warning: %(message)s')
    try:
        return VERBS[args.command].main(args)
    except KeyboardInterrupt:
        print('poem: interrupted', file=sys.stderr)
        return 130
    except BrokenPipeError:
        _silence_stdout()
        return 141
    except PoemError as exc:
        print(f'poem: error: {_one_line(exc)}', file=sys.stderr)
        return 2


if __name__ == '__main__':
    raise SystemExit(main())
