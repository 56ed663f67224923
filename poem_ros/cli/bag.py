"""`poem bag`: inspect, export and recover bags."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

from poem_ros.bags import bag_info
from poem_ros.bags.metadata import bag_config_text, bag_custom_data
from poem_ros.bags.recover import recover_bag
from poem_ros.cli.common import add_cache_option, emit, load_config, read_bags
from poem_ros.cli.options import Parser
from poem_ros.envs.systems import make_system
from poem_ros.errors import BagError
from poem_ros.settings import load_setup, setup_from_text

if TYPE_CHECKING:
    from poem_ros.settings import Setup

HELP = 'inspect or convert bags'
DESCRIPTION = None


def add_arguments(bag: argparse.ArgumentParser) -> None:
    """Add the actions info, export and recover with their options."""
    bsub = bag.add_subparsers(
        dest='bag_command', required=True, metavar='ACTION', parser_class=Parser
    )
    bi = bsub.add_parser(
        'info', help='topics, counts, duration, episodes, extractable transitions, problems'
    )
    bi.add_argument('bag', type=Path)
    bi.add_argument('--config', type=Path)
    bi.add_argument('--json', action='store_true')
    bi.add_argument('--cache', type=Path, metavar='DIR',
                    help="also say whether DIR holds the bag's current transitions (--cache of"
                         ' poem fit and bag export) and its state log (--cache of deploy-check)')
    bx = bsub.add_parser(
        'export',
        help=(
            'write the extracted transitions for other tools: an .npz of arrays, '
            "d3rlpy's MDPDataset (.h5) or a Minari dataset (raw states)"
        ),
        description=(
            'The transitions BAG holds (as poem fit reads them) written to OUT: --format npz '
            '(default) holds states, actions, rewards, next_states, terminated, truncated, '
            "episodes; --format d3rlpy is d3rlpy's MDPDataset (ReplayBuffer.load reads it; "
            'the optional extra poem_ros[baselines]); --format minari makes OUT a Minari '
            'datasets directory holding the dataset --dataset-id (default '
            'poem_ros/<bag name>-v0; MINARI_DATASETS_PATH=OUT minari.load_dataset(id) reads '
            "it; pip install 'minari[hdf5]')."
        ),
    )
    bx.add_argument('bag', type=Path)
    bx.add_argument('--config', type=Path)
    bx.add_argument('--out', type=Path, required=True)
    bx.add_argument('--format', choices=('npz', 'd3rlpy', 'minari'), default='npz')
    bx.add_argument('--dataset-id', help='minari: the dataset id (default poem_ros/<bag name>-v0)')
    add_cache_option(bx)
    br = bsub.add_parser(
        'recover',
        help=(
            'salvage what an unfinished mcap or sqlite3 bag holds (a killed recorder, '
            'a full disk) into a new, finished bag'
        ),
        description=(
            'Reads the MCAP records of BAG (a bag_NNNN.partial directory, one .mcap or one '
            '.db3) from the start and keeps every chunk that reached the disk whole, or reads '
            "a sqlite3 bag's committed rows (from a copy: the source's journal is never "
            'rolled back in place), and writes them as the finished bag OUT; BAG is left as '
            'it is. A recorder flushes whole chunks (commits, with sqlite3) every '
            'recorder.flush_every_s seconds, so at most that much is lost.'
        ),
    )
    br.add_argument('bag', type=Path)
    br.add_argument('--out', type=Path, required=True, help='the new bag directory')
    br.add_argument('--json', action='store_true')


def main(a: argparse.Namespace) -> int:
    """Run the bag action."""
    if a.bag_command == 'recover':
        emit(recover_bag(a.bag, a.out), a.json)
        return 0
    cfg = config_from_bag(a.bag) if a.config is None else load_config(a.config)
    if a.bag_command == 'info':
        emit(bag_info(a.bag, cfg, a.cache), a.json)
        return 0
    return _export(a, cfg)


def _export(a: argparse.Namespace, cfg: Setup) -> int:
    """Write the bag's transitions as an .npz, d3rlpy's MDPDataset or a Minari dataset."""
    data = read_bags([a.bag], cfg, cache=a.cache)
    if a.format == 'd3rlpy':
        # d3rlpy: an optional extra (poem_ros[baselines]), loaded only for this format
        from poem_ros.baselines.offline_rl import export_d3rlpy
        export_d3rlpy(data, a.out)
    elif a.format == 'minari':
        # minari: an optional extra, loaded only for this format
        from poem_ros.baselines.minari_export import export_minari, minari_id
        system = make_system(cfg)
        dataset_id = a.dataset_id or minari_id(a.bag.resolve().name)
        where = export_minari(
            data, a.out, dataset_id, system.state_box(), (system.action_low, system.action_high)
        )
        print(f'wrote {len(data)} transitions to the Minari dataset {dataset_id} in {where} '
              f'(MINARI_DATASETS_PATH={a.out} minari.load_dataset({dataset_id!r}))')
        return 0
    else:
        data.to_npz(str(a.out))
    print(f'wrote {len(data)} transitions in {data.num_episodes} episodes to {a.out} ({a.format})')
    return 0


def config_from_bag(bag: Path) -> Setup:
    """
    Return the config a poem_ros bag carries, else the defaults.

    A stock bag of the default topics, or one whose metadata cannot be read: bag info then says
    what it can. A stored config the bounded YAML loader refuses (aliases, deep nesting) is a
    BagError line, not a fallback to the defaults.
    """
    try:
        custom = bag_custom_data(bag)
    except BagError:
        custom = {}
    text = bag_config_text(custom, bag)
    return (
        setup_from_text(text, f'{bag} (custom data poem_ros.config)') if text else load_setup(None)
    )
