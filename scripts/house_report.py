#!/usr/bin/env python3
"""Print the package's shape: the import graph between rooms, floors, circles, imports back up, sizes.

    python3 scripts/house_report.py [ROOT]      # ROOT: a checkout (default: this one)
    python3 scripts/house_report.py [ROOT] --walk learn/averager.py:build_averager_problem:setup
        # where one parameter goes (poem_ros/parameter_walks.py); --walk may be given again;
        # --every-call: read a function at each call handing it on, and come back after each
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from poem_ros.house import (area_edges, back_up, cycles, floors, module_cycles,  # noqa: E402
                            read_package)
from poem_ros.parameter_walks import walk  # noqa: E402


def print_walk(root: Path, start: str, every_call: bool = False) -> None:
    """Print one parameter's walk: the moves by kind, the functions read, what was not resolved."""
    w = walk(root, start, every_call)
    counts = ', '.join(f'{n} {k}' for k, n in w.counts().items())
    how = ' (every call, and back)' if every_call else ''
    print(f'walk {start}{how}: {len(w.functions())} functions in {len(w.modules())} modules; moves:'
          f' {counts}; {len(w.unresolved)} calls not resolved')
    for step in w.steps:
        print(f'  {step.kind:7s} {step.came} -> {step.went}')
    for where in w.unresolved:
        print(f'  not resolved: {where}')


def main(argv: list[str]) -> int:
    """Print the report for the checkout named on the command line (this one by default)."""
    every_call = '--every-call' in argv
    argv = [a for a in argv if a != '--every-call']
    walks = [argv[i + 1] for i, a in enumerate(argv[:-1]) if a == '--walk']
    rest = [a for i, a in enumerate(argv) if a != '--walk' and (i == 0 or argv[i - 1] != '--walk')]
    root = Path(rest[0]) if rest else Path(__file__).resolve().parents[1]
    if walks:
        for start in walks:
            print_walk(root, start, every_call)
        return 0
    modules = read_package(root)
    edges = area_edges(modules)
    print(f'lines of poem_ros: {sum(m.lines for m in modules.values())} in {len(modules)} modules')
    print('\nimports between sub-packages (from -> to: count):')
    for (a, b), n in sorted(edges.items()):
        print(f'  {a:10s} -> {b:10s} {n:3d}')
    floor = floors(modules)
    print(f'\n{len(floor)} rooms on {max(floor.values()) + 1} floors (imports that run):')
    for level in sorted(set(floor.values()), reverse=True):
        print(f'  {level:2d}: {" ".join(sorted(r for r, f in floor.items() if f == level))}')
    print(f'\nroom circles, type-only imports counted: {cycles(set(edges)) or "none"}')
    print(f'room circles of imports that run: {cycles(set(area_edges(modules, False))) or "none"}')
    print(f'module circles, type-only imports counted: {module_cycles(modules) or "none"}')
    up = back_up(modules)
    pairs = sorted({(i.source.split('.')[1], i.target.split('.')[1]) for i in up})
    print(f'imports back up a floor: {len(up)} ({len(pairs)} room pairs: {pairs})')
    for i in up:
        print(f'  {i.source}:{i.line} -> {i.target}{" (type-only)" if i.typing_only else ""}')
    inner = [(m.name, i.line, i.target) for m in modules.values() for i in m.imports if i.in_function]
    outside = [(m.name, line, what) for m in modules.values() for line, what in m.outside]
    print(f'\nfunction-level imports: {len(inner)} of poem_ros, {len(outside)} of other packages')
    for name, line, what in sorted(inner):
        print(f'  {name}:{line} poem_ros {what}')
    for name, line, what in sorted(outside):
        print(f'  {name}:{line} {what}')
    unexplained = sorted((m.name, line) for m in modules.values() for line in m.unexplained)
    print(f'function-level imports without a # reason: {len(unexplained)}')
    for name, line in unexplained:
        print(f'  {name}:{line}')
    print('\nten largest modules:')
    for m in sorted(modules.values(), key=lambda m: -m.lines)[:10]:
        print(f'  {m.lines:5d} {m.path.relative_to(root)}')
    funcs = sorted(((n, m.name, f) for m in modules.values() for f, n in m.functions.items()), reverse=True)
    print('\nten longest functions:')
    for n, name, f in funcs[:10]:
        print(f'  {n:5d} {name}:{f}')
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
