"""
The package's shape from its source: imports, circles, floors, sizes (scripts/house_report.py).

A room is a sub-package (``envs``) or a module at the top (``settings``); a room's floor is one
above the highest room its run-time imports reach. Imports made only for type annotations (in an
``if TYPE_CHECKING:`` block) never run, but a reader follows them like any other: they count for
circles and for the imports that climb back up a floor.
"""

from __future__ import annotations

import ast
from dataclasses import dataclass, field
from pathlib import Path

PACKAGE = 'poem_ros'


@dataclass(frozen=True)
class Import:
    """One `import`/`from … import` of a poem_ros module inside a poem_ros module."""

    source: str
    target: str
    line: int
    in_function: bool
    typing_only: bool = False
    """Made in an ``if TYPE_CHECKING:`` block: for annotations, never run."""


@dataclass
class Module:
    """A module's name, size, functions (name → lines) and imports of poem_ros."""

    name: str
    path: Path
    lines: int
    functions: dict[str, int] = field(default_factory=dict)
    imports: list[Import] = field(default_factory=list)
    outside: list[tuple[int, str]] = field(default_factory=list)
    unexplained: list[int] = field(default_factory=list)
    """Lines of function-level imports with no ``#`` reason on them or just above their block."""


def module_name(root: Path, path: Path) -> str:
    """Return the dotted name of a file under ``root`` (the folder holding `poem_ros`)."""
    parts = list(path.relative_to(root).with_suffix('').parts)
    if parts[-1] == '__init__':
        parts.pop()
    return '.'.join(parts)


def absolute_module(name: str, is_package: bool, node: ast.ImportFrom) -> str:
    """Return the absolute module that a relative `from .x import y` names."""
    if not node.level:
        return node.module or ''
    base = name.split('.')
    base = base if is_package else base[:-1]
    base = base[:len(base) - node.level + 1]
    return '.'.join(base + ([node.module] if node.module else []))


def _targets(node: ast.Import | ast.ImportFrom, name: str, is_package: bool,
             known: set[str]) -> list[str]:
    """Return the poem_ros modules an import brings in (`from pkg import mod`: the module)."""
    if isinstance(node, ast.Import):
        return [a.name for a in node.names if a.name.split('.')[0] == PACKAGE]
    mod = absolute_module(name, is_package, node)
    if mod.split('.')[0] != PACKAGE:
        return []
    subs = [f'{mod}.{a.name}' for a in node.names if f'{mod}.{a.name}' in known]
    return subs or [mod]


def _type_checking(node: ast.AST) -> bool:
    """Tell whether a node is an `if TYPE_CHECKING:` block: imports for annotations, never run."""
    if not isinstance(node, ast.If):
        return False
    test = node.test
    return (isinstance(test, ast.Name) and test.id == 'TYPE_CHECKING') or (
        isinstance(test, ast.Attribute) and test.attr == 'TYPE_CHECKING')


def _explained(lines: list[str], node: ast.stmt, block_start: int) -> bool:
    """Tell whether an import has a ``#`` reason on its lines or just above its import block."""
    own = lines[node.lineno - 1:node.end_lineno or node.lineno]
    return any('#' in line for line in own) or (
        block_start > 1 and lines[block_start - 2].strip().startswith('#'))


def _walk(tree: ast.AST, mod: Module, is_package: bool, known: set[str],
          lines: list[str]) -> None:
    """Collect a module's functions with their lengths and its imports (for annotations too)."""
    def visit(node: ast.AST, scope: str, in_function: bool, typing_only: bool = False) -> None:
        block_start = 0
        for child in ast.iter_child_nodes(node):
            is_import = isinstance(child, (ast.Import, ast.ImportFrom))
            block_start = (block_start or child.lineno) if is_import else 0
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)):
                qual = f'{scope}{child.name}'
                mod.functions[qual] = (child.end_lineno or child.lineno) - child.lineno + 1
                visit(child, qual + '.', True, typing_only)
            elif isinstance(child, ast.ClassDef):
                visit(child, f'{scope}{child.name}.', in_function, typing_only)
            elif is_import:
                targets = _targets(child, mod.name, is_package, known)
                mod.imports += [Import(mod.name, t, child.lineno, in_function, typing_only)
                                for t in targets]
                if in_function and not targets:
                    name = child.module if isinstance(child, ast.ImportFrom) else (
                        child.names[0].name)
                    mod.outside.append((child.lineno, name or ''))
                if in_function and not _explained(lines, child, block_start):
                    mod.unexplained.append(child.lineno)
            else:
                visit(child, scope, in_function, typing_only or _type_checking(child))
    visit(tree, '', False)


def read_package(root: Path) -> dict[str, Module]:
    """Every module of the package under `root` (the folder holding `poem_ros/`), parsed."""
    paths = sorted((root / PACKAGE).rglob('*.py'))
    known = {module_name(root, p) for p in paths}
    modules: dict[str, Module] = {}
    for path in paths:
        text = path.read_text(encoding='utf-8')
        lines = text.splitlines()
        mod = Module(module_name(root, path), path, len(lines))
        _walk(ast.parse(text, str(path)), mod, path.name == '__init__.py', known, lines)
        modules[mod.name] = mod
    return modules


def area(module: str) -> str:
    """Return the sub-package of a module (`poem_ros.core.mixture`: `core`)."""
    parts = module.split('.')
    return parts[1] if len(parts) > 1 else PACKAGE


def area_edges(modules: dict[str, Module], typing: bool = True) -> dict[tuple[str, str], int]:
    """Return the imports between rooms: (from, to) → how many; ``typing``: type-only ones too."""
    edges: dict[tuple[str, str], int] = {}
    for mod in modules.values():
        for imp in mod.imports:
            if imp.typing_only and not typing:
                continue
            a, b = area(imp.source), area(imp.target)
            if a != b:
                edges[a, b] = edges.get((a, b), 0) + 1
    return edges


def cycles(edges: set[tuple[str, str]]) -> list[list[str]]:
    """Return the strongly connected groups of over one node (Tarjan), sorted; none: acyclic."""
    graph: dict[str, list[str]] = {}
    for a, b in edges:
        graph.setdefault(a, []).append(b)
        graph.setdefault(b, [])
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    found: list[list[str]] = []

    def strong(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                strong(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            group = []
            while True:
                w = stack.pop()
                on.discard(w)
                group.append(w)
                if w == v:
                    break
            if len(group) > 1:
                found.append(sorted(group))

    for v in sorted(graph):
        if v not in index:
            strong(v)
    return sorted(found)


def module_cycles(modules: dict[str, Module], typing: bool = True) -> list[list[str]]:
    """Return the import circles between modules: imports in functions and type-only ones too."""
    return cycles({(i.source, i.target) for m in modules.values() for i in m.imports
                   if i.source != i.target and i.target in modules
                   and (typing or not i.typing_only)})


def floors(modules: dict[str, Module]) -> dict[str, int]:
    """
    Return each room's floor: 0 for a room that imports no other, else one above its highest.

    Counted over the imports that run; the rooms of a run-time circle share one floor.
    """
    edges = set(area_edges(modules, typing=False))
    rooms = sorted({area(m) for m in modules} | {r for e in edges for r in e})
    together = {r: frozenset([r]) for r in rooms}
    for group in cycles(edges):
        for r in group:
            together[r] = frozenset(group)
    below: dict[frozenset[str], set[frozenset[str]]] = {g: set() for g in together.values()}
    for a, b in edges:
        if together[a] != together[b]:
            below[together[a]].add(together[b])
    floor: dict[frozenset[str], int] = {}

    def height(group: frozenset[str]) -> int:
        if group not in floor:
            floor[group] = 1 + max((height(g) for g in below[group]), default=-1)
        return floor[group]
    return {r: height(together[r]) for r in rooms}


def back_up(modules: dict[str, Module]) -> list[Import]:
    """Return the imports (type-only ones too) of a room on its own floor or one above it."""
    floor = floors(modules)
    return sorted((i for m in modules.values() for i in m.imports
                   if area(i.source) != area(i.target)
                   and floor[area(i.target)] >= floor[area(i.source)]),
                  key=lambda i: (i.source, i.line, i.target))
