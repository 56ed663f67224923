"""
Follow one parameter through the calls that hand it on, in the order a reader reads them.

A walk starts at ``module:function:parameter`` and reads every call that passes that very name
on (``f(setup)``, ``g(x, cfg=setup)``: into the callee's matching parameter) or calls a method
on it (``setup.override(…)``: into that method's ``self``), depth first in source order, each
function once per parameter. A method called on another object (``system.evaluate(setup)``) is
read in every method of that name in the package, as a reader must look at each; a call the
source cannot resolve at all (a function held in a variable) is counted apart. Handing on a
section (``f(setup.system)``) is not handing on the parameter.

Each step from one function read to the next stays in its room (:func:`poem_ros.house.area`),
climbs to a room on the same floor or above (:func:`poem_ros.house.floors`: back up, where the
reader came from or worse), returns to a room already left, or enters a new one.

``every_call`` reads a function again at every call that hands the parameter to it (not into a
function already being read: no recursion), and counts the reader's way back to the caller after
each callee: the walk a reader makes who follows each call and comes back.
"""

from __future__ import annotations

import ast
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

from poem_ros.house import absolute_module, area, floors, module_name, PACKAGE, read_package

__all__ = ['Step', 'Walk', 'walk']

KINDS = ('stays', 'climbs', 'returns', 'enters')
"""What a move of the reader does: relative to the room it leaves and the rooms read before."""


@dataclass(frozen=True)
class Step:
    """One move of the reader, from function ``came`` to ``went`` (``module:function``)."""

    came: str
    went: str
    kind: str


@dataclass
class Walk:
    """Where a parameter went from its start: what was read, the moves, the calls not followed."""

    start: str
    """The walk's start as given: ``module:function:parameter``."""
    module: str
    """The dotted module it starts in."""
    read: list[str] = field(default_factory=list)
    """The functions read (``module:function``), in reading order, the start first (a function
    again each time the reader reads or comes back to it, with ``every_call``)."""
    steps: list[Step] = field(default_factory=list)
    unresolved: list[str] = field(default_factory=list)
    """The calls (``module:function:line``) that hand the parameter to what cannot be resolved."""

    def counts(self) -> dict[str, int]:
        """Return how many of the reader's moves were of each kind (:data:`KINDS`)."""
        seen = Counter(s.kind for s in self.steps)
        return {k: seen[k] for k in KINDS}

    def functions(self) -> list[str]:
        """Return the functions read, each once, in the order they were first read."""
        return list(dict.fromkeys(self.read))

    def modules(self) -> list[str]:
        """Return the modules the walk reached, in the order it first reached them."""
        out: list[str] = []
        for name in self.read:
            if name.split(':')[0] not in out:
                out.append(name.split(':')[0])
        return out


@dataclass
class _Source:
    """A module's parsed functions (qualified name → def), classes and names bound by imports."""

    functions: dict[str, ast.FunctionDef | ast.AsyncFunctionDef] = field(default_factory=dict)
    classes: set[str] = field(default_factory=set)
    bound: dict[str, tuple[str, str | None]] = field(default_factory=dict)
    """Local name → (module, attribute), or (module, None) where the name is the module itself."""


def _parse(path: Path, name: str, known: set[str]) -> _Source:
    """Return a module's functions, classes and import bindings (late imports too)."""
    tree = ast.parse(path.read_text(encoding='utf-8'), str(path))
    src = _Source()
    for node in tree.body:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            src.functions[node.name] = node
        elif isinstance(node, ast.ClassDef):
            src.classes.add(node.name)
            if any(ast.unparse(b).split('.')[-1] == 'Protocol' for b in node.bases):
                continue  # an interface's stubs: a reader reads what fills it in
            for item in node.body:
                if isinstance(item, (ast.FunctionDef, ast.AsyncFunctionDef)):
                    src.functions[f'{node.name}.{item.name}'] = item
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            mod = absolute_module(name, path.name == '__init__.py', node)
            for a in node.names:
                sub = f'{mod}.{a.name}'
                src.bound[a.asname or a.name] = (sub, None) if sub in known else (mod, a.name)
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.asname:
                    src.bound[a.asname] = (a.name, None)
    return src


def _params(fn: ast.FunctionDef | ast.AsyncFunctionDef,
            method: bool) -> tuple[list[str], set[str]]:
    """Return a function's positional parameter names (``self`` dropped) and all its names."""
    positional = [a.arg for a in fn.args.posonlyargs + fn.args.args]
    if method and positional and positional[0] in ('self', 'cls'):
        positional = positional[1:]
    return positional, set(positional) | {a.arg for a in fn.args.kwonlyargs}


class _Walker:
    """The package's sources and the walk's state: each (function, parameter) is entered once."""

    def __init__(self, root: Path, every_call: bool = False) -> None:
        paths = sorted((root / PACKAGE).rglob('*.py'))
        known = {module_name(root, p) for p in paths}
        self.sources = {module_name(root, p): _parse(p, module_name(root, p), known)
                        for p in paths}
        self.floor = floors(read_package(root))
        self.methods: dict[str, list[tuple[str, str]]] = {}
        for name, src in sorted(self.sources.items()):
            for qual in src.functions:
                if '.' in qual:
                    self.methods.setdefault(qual.split('.', 1)[1], []).append((name, qual))
        self.entered: set[tuple[str, str, str]] = set()
        self.every_call = every_call

    def target(self, module: str, name: str, depth: int = 0) -> tuple[str, str] | None:
        """Return (module, function) that ``module``'s name ``name`` is, following re-exports."""
        src = self.sources.get(module)
        if src is None or depth > 8:
            return None
        if name in src.functions:
            return module, name
        if name in src.classes:
            return (module, f'{name}.__init__') if f'{name}.__init__' in src.functions else None
        if name in src.bound and src.bound[name][1] is not None:
            mod, attr = src.bound[name]
            return self.target(mod, attr or '', depth + 1)
        return None

    def callee(self, module: str, qual: str, call: ast.Call) -> list[tuple[str, str]]:
        """Return the (module, function) pairs a call may run: one where the source says which."""
        func, src = call.func, self.sources[module]
        if isinstance(func, ast.Name):
            if func.id in src.bound:
                mod, attr = src.bound[func.id]
                return _listed(self.target(mod, attr) if attr is not None else None)
            return _listed(self.target(module, func.id))
        if not isinstance(func, ast.Attribute):
            return []
        owner = func.value.id if isinstance(func.value, ast.Name) else None
        if owner in ('self', 'cls') and '.' in qual:
            found = f'{qual.split(".")[0]}.{func.attr}'
            if found in src.functions:
                return [(module, found)]
        if owner in src.bound and src.bound[owner][1] is None:
            return _listed(self.target(src.bound[owner][0], func.attr))
        home = self.home(module, owner) if owner is not None else None
        if home is not None:
            return _listed(self.target(home[0], f'{home[1]}.{func.attr}'))
        return self.methods.get(func.attr, [])

    def home(self, module: str, name: str, depth: int = 0) -> tuple[str, str] | None:
        """Return (module, class) where the class ``name`` seen from ``module`` is defined."""
        src = self.sources.get(module)
        if src is None or depth > 8:
            return None
        if name in src.classes:
            return module, name
        mod, attr = src.bound.get(name, ('', None))
        return self.home(mod, attr, depth + 1) if attr is not None else None

    def handed_to(self, call: ast.Call, param: str, module: str, qual: str) -> list[str]:
        """Return the parameters of the callee ``module:qual`` that receive ``param`` itself."""
        positional, names = _params(self.sources[module].functions[qual], '.' in qual)
        out = [positional[i] for i, a in enumerate(call.args)
               if isinstance(a, ast.Name) and a.id == param and i < len(positional)]
        return out + [k.arg for k in call.keywords
                      if k.arg in names and isinstance(k.value, ast.Name) and k.value.id == param]

    def follow(self, module: str, qual: str, param: str, out: Walk,
               reading: tuple[tuple[str, str, str], ...] = ()) -> None:
        """
        Read ``module:qual``, then (depth first, in source order) each call handing it on.

        ``reading``: the functions being read, the caller's last (:attr:`every_call` only).
        """
        self.entered.add((module, qual, param))
        out.read.append(f'{module}:{qual}')
        reading += ((module, qual, param),)
        calls = sorted((c for c in ast.walk(self.sources[module].functions[qual])
                        if isinstance(c, ast.Call)), key=lambda c: (c.lineno, c.col_offset))
        for call in calls:
            own = _called_on(call, param)
            if not own and not _passes(call, param):
                continue
            found = self.methods.get(own, []) if own else self.callee(module, qual, call)
            if not found:
                out.unresolved.append(f'{module}:{qual}:{call.lineno}')
            for mod, fn in found:
                for target_param in (['self'] if own else self.handed_to(call, param, mod, fn)):
                    went = (mod, fn, target_param)
                    if went not in (reading if self.every_call else self.entered):
                        self.follow(mod, fn, target_param, out, reading)
                        if self.every_call:  # the reader comes back to the call
                            out.read.append(f'{module}:{qual}')

    def steps(self, read: list[str]) -> list[Step]:
        """Return the reader's moves between the functions read, each with its kind."""
        out: list[Step] = []
        seen = {area(read[0].split(':')[0])} if read else set()
        for came, went in zip(read, read[1:]):
            a, b = area(came.split(':')[0]), area(went.split(':')[0])
            if a == b:
                kind = 'stays'
            elif self.floor.get(b, -1) >= self.floor.get(a, -1):
                kind = 'climbs'
            else:
                kind = 'returns' if b in seen else 'enters'
            seen.add(b)
            out.append(Step(came, went, kind))
        return out


def _listed(found: tuple[str, str] | None) -> list[tuple[str, str]]:
    """Return a resolved callee as a list: empty where it was not found."""
    return [] if found is None else [found]


def _called_on(call: ast.Call, param: str) -> str:
    """Return the method's name where a call is ``param.method(…)``, else ''."""
    func = call.func
    return func.attr if (isinstance(func, ast.Attribute) and isinstance(func.value, ast.Name)
                         and func.value.id == param) else ''


def _passes(call: ast.Call, param: str) -> bool:
    """Tell whether a call hands on the name ``param`` itself, by position or keyword."""
    return any(isinstance(a, ast.Name) and a.id == param for a in call.args) or any(
        isinstance(k.value, ast.Name) and k.value.id == param for k in call.keywords)


def walk(root: Path, start: str, every_call: bool = False) -> Walk:
    """
    Return the walk of ``start`` (``path/to/module.py:function:parameter`` or dotted module).

    ``root`` is the folder holding ``poem_ros/``. A method is named ``Class.method``.
    ``every_call``: read as the module's docstring says.
    """
    where, qual, param = start.rsplit(':', 2)
    module = where[:-3].replace('/', '.') if where.endswith('.py') else where
    module = module if module.startswith(f'{PACKAGE}.') else f'{PACKAGE}.{module}'
    walker = _Walker(Path(root), every_call)
    if module not in walker.sources or qual not in walker.sources[module].functions:
        raise ValueError(f'no function {qual} in {module}')
    out = Walk(start, module)
    walker.follow(module, qual, param, out)
    out.steps = walker.steps(out.read)
    return out
