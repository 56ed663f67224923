"""`poem deploy-check RUN BAG`: a run's contract and served commands on the robot's states."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
import tempfile

from poem_ros.cli.common import load_config, progress_lines
from poem_ros.cli.options import number
from poem_ros.cli.progress import Progress
from poem_ros.out_dirs import claim_out

HELP = "before a robot moves: replay the robot's bag through the policy server, check the contract"
DESCRIPTION = (
    "Replays the states of BAG (the robot's own joint_states) one at a time through a policy"
    ' server serving RUN, over topics, and compares every command it sends with the offline'
    ' actor on the same state, through the same limits (largest difference at most'
    ' --tolerance). Checks the contract against the bag: the state rate against system.dt, the'
    ' joints and their order, the logged commands against the action box, the states against'
    " the data the run was fitted on, and actor.onnx's contract against the run. Prints one"
    ' line per check; exit 0 when every check passes, 1 naming the checks that failed, 2 on'
    ' unusable input.'
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Add the run, the bag and the options."""
    p.add_argument('run', type=Path, help='a finished run directory (poem fit, the learner)')
    p.add_argument('bag', type=Path, help="a bag of the robot's joint_states (any rosbag2 bag)")
    p.add_argument(
        '--config',
        type=Path,
        help="the robot's parameter file: its topics and policy_server sections (limits, rate,"
        " backend) replace the run's; every other key is the run's own (default: RUN/config.yaml)",
    )
    p.add_argument('--backend', choices=['torch', 'onnxruntime'],
                   help="policy_server.backend of the served actor (default: the config's)")
    p.add_argument('--states', type=number(int, minimum=1, maximum=10**6), default=2000,
                   help='the first this many usable states are replayed (default 2000)')
    p.add_argument('--tolerance', type=number(float, minimum=0.0, maximum=1.0), default=1e-6,
                   help='largest difference of a sent and an offline command (default 1e-6)')
    p.add_argument('--max-outside', type=number(float, minimum=0.0, maximum=1.0), default=0.05,
                   help="largest share of the bag's states outside the run's data (default 0.05)")
    p.add_argument('--out', type=Path,
                   help="where the server's parameters and log go: a new or empty folder, or one"
                   ' an earlier deploy-check wrote (default a temporary directory)')
    p.add_argument('--json', action='store_true', help='print the result as one JSON object')
    p.add_argument('--cache', type=Path, metavar='DIR',
                   help="keep the bag's states and commands as read under DIR (Arrow IPC, beside"
                   " poem fit --cache's transitions) and take them from there while the bag's"
                   ' files and the reading settings are unchanged; a cache that is not current is'
                   ' refused in one warning and the bag read again')


def main(a: argparse.Namespace) -> int:
    """Run the check and print its report; 0 when it passed, 1 when a check failed."""
    # torch and rclpy: loaded when the verb runs, so `poem --help` starts at once
    from poem_ros.learn.run import limit_threads
    from poem_ros.nodes.deploy_check import deploy_check
    limit_threads()
    cfg = load_config(a.run / 'config.yaml')
    if a.config is not None:
        robot = load_config(a.config).to_tree()
        cfg = cfg.override({k: robot[k] for k in ('topics', 'policy_server')})
    backend = a.backend or cfg.policy_server.backend
    say = progress_lines(a.json)
    bar: list[Progress] = []

    def progress(done: int, total: int) -> None:
        if a.json:
            return
        if not bar:
            bar.append(Progress(total, 'replaying', 'state'))
        bar[0].update(done)
        if done >= total:
            bar[0].close()

    if a.out is not None:
        claim_out(a.out, 'deploy-check')
    with tempfile.TemporaryDirectory(prefix='poem-deploy-check-') as tmp:
        out = a.out or Path(tmp)
        say(f'serving {a.run} on {backend}, replaying {a.bag}')
        result = deploy_check(a.run, a.bag, cfg, out, backend, a.states, a.tolerance,
                              a.max_outside, progress, a.cache)
    print(json.dumps(result, default=float) if a.json else result['report'])
    return 0 if result['ok'] else 1
