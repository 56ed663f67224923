"""
A standing guarantee against hostile input, by seeded fuzzing (`poem bench fuzz`, test/report).

Mutated configs go to ``poem config show``, mutated sweep specs to the spec reader ``poem sweep``
checks before anything runs, bags with a mutated metadata.yaml and truncated or byte-flipped mcap
and sqlite3 files to ``poem bag info``, ``poem bag recover`` and ``poem fit``, FIFOs and devices
where a bag should be, and a run's mutated ``actor.onnx`` (an operator, an attribute, a weight,
the contract, its bytes) or ``gate_states.npz``/``support.npz`` (bytes, a header's shape claim, a
deflate bomb, a pickle), resealed as an attacker would, to the policy server's loader: refused in
one line, or served only where every answer at batch 1 is the weights'. Every case runs in this
process under a deadline and must end with status 0, or with one ``poem: error:`` line and a
non-zero status: never a traceback, never a hang, nothing written outside the case's own folder,
and no finished-looking bag or run after a failure.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager, redirect_stderr, redirect_stdout
from dataclasses import dataclass, field
import io
import json
import os
from pathlib import Path
import shutil
import signal
import traceback
from typing import Any
import zipfile

import numpy as np
from poem_ros.bags import write_bag
from poem_ros.envs.generators import generate
from poem_ros.envs.settings import ReadsSystemSections
from poem_ros.envs.systems import make_system
from poem_ros.errors import PoemError
from poem_ros.learn.actor_gate import load_run_actor, probe_states
from poem_ros.learn.run_seal import seal_run, write_gate_states
from poem_ros.learn.support import write_support
from poem_ros.out_dirs import claim_out
from poem_ros.report.fresh_actor import fresh_actor
from poem_ros.scale.sweep import load_spec
from poem_ros.schema import dump_config
from poem_ros.served_actor import load_served_actor, torch_answer
from poem_ros.settings import load_setup, Setup

__all__ = ['Case', 'Command', 'make_cases', 'run_case', 'fuzz', 'HOSTILE_VALUES']

Command = Callable[[list[str]], int]
"""The `poem` command in this process: ``main(argv)`` returning the exit status."""

HOSTILE_VALUES = (
    '1.0e+308', '-1', '1e20', '.nan', '.inf', '-.inf', 'x', '[]', '{}', '~', 'true', '-0',
    '[1, [2, [3]]]', '"\\0"', '99999999999999999999', '"' + 'a' * 5000 + '"', '0x7fffffff',
    '&a [*a]', '!!binary aGVsbG8=', '!!python/object:os.system {}', '2000000000', '-1e-308',
)
"""Values a mutation puts in place of a key's: huge, negative, non-finite, wrong types, tags."""

BILLION_LAUGHS = ''.join(
    [f'l{i}: &l{i} [' + ', '.join([f'*l{i - 1}'] * 9) + ']\n' if i else 'l0: &l0 [lol]\n'
     for i in range(12)]
)


@dataclass
class Case:
    """One hostile input and the command it is fed to (``argv`` of poem, or a library call)."""

    kind: str
    folder: Path
    argv: list[str]
    out: Path | None = None
    call: Callable[[], Any] | None = None
    note: str = ''


@dataclass
class Outcome:
    """How a case ended: ok, refused (one line), or a failure of the guarantee."""

    case: Case
    status: str
    detail: str = ''
    extra: dict[str, Any] = field(default_factory=dict)


class _Deadline(Exception):
    """The case ran past its deadline (a hang)."""


@contextmanager
def _deadline(seconds: float) -> Iterator[None]:
    """Raise :class:`_Deadline` in this (main) thread after ``seconds``."""
    def fire(signum: int, frame: Any) -> None:
        raise _Deadline()
    old = signal.signal(signal.SIGALRM, fire)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def _mutate_text(text: str, rng: np.random.Generator) -> bytes:
    """One seeded mutation of a YAML document (a value, the structure, or raw bytes)."""
    lines = text.splitlines(keepends=True)
    keyed = [i for i, line in enumerate(lines) if ':' in line and not line.strip().endswith(':')]
    pick = int(rng.integers(10))
    if pick <= 3 and keyed:
        i = int(rng.choice(keyed))
        key = lines[i].split(':', 1)[0]
        lines[i] = f'{key}: {HOSTILE_VALUES[int(rng.integers(len(HOSTILE_VALUES)))]}\n'
        return ''.join(lines).encode()
    if pick == 4:
        return (BILLION_LAUGHS + text).encode()
    if pick == 5:
        depth = int(rng.choice([40, 5000]))
        return (text + 'deep: ' + '[' * depth + ']' * depth + '\n').encode()
    if pick == 6 and lines:
        i = int(rng.integers(len(lines)))
        indent = lines[i][:len(lines[i]) - len(lines[i].lstrip())]
        extra = rng.choice([f'{indent}? [a, b]\n{indent}: 1\n', lines[i],
                            f'{indent}optimizer: 5\n'])
        return ''.join(lines[:i] + [str(extra)] + lines[i:]).encode()
    raw = bytearray(text.encode())
    if pick == 7 and raw:
        return bytes(raw[:int(rng.integers(len(raw)))])
    for _ in range(int(rng.integers(1, 8))):
        if raw:
            raw[int(rng.integers(len(raw)))] = int(rng.integers(256))
    return bytes(raw)


def _mutate_bytes(data: bytes, rng: np.random.Generator) -> bytes:
    """Truncate, flip bytes in, or zero a span of a bag file."""
    raw = bytearray(data)
    pick = int(rng.integers(3))
    if pick == 0:
        return bytes(raw[:int(rng.integers(len(raw)))])
    if pick == 1:
        for _ in range(int(rng.integers(1, 16))):
            raw[int(rng.integers(len(raw)))] = int(rng.integers(256))
        return bytes(raw)
    start = int(rng.integers(len(raw)))
    raw[start:start + int(rng.integers(1, 512))] = bytes(min(512, len(raw) - start))
    return bytes(raw[:len(data)])


def _bag_file(bag: Path) -> Path:
    """Return the one storage file of a bag directory."""
    return next(p for p in sorted(bag.iterdir()) if p.suffix in ('.mcap', '.db3'))


def _base(work: Path) -> dict[str, Path]:
    """Write the valid inputs every case mutates: a config, a sweep spec, two small bags."""
    base = work / 'base'
    if (base / 'ready').is_file():
        return {p.stem: p for p in base.iterdir()}
    shutil.rmtree(base, ignore_errors=True)
    base.mkdir(parents=True)
    tiny = {'mixture': {'components': [4]}, 'optimizer': {'iterations': 2},
            'guard': {'ensemble': 1, 'holdout_fraction': 0.0}, 'method': 'poem'}
    cfg = load_setup(None, overrides=tiny)
    (base / 'config.yaml').write_text(dump_config(cfg))
    made = json.dumps({'grid': [6, 6, 3], 'episodes': None, 'steps': None, 'behavior': None,
                       'seed': 0})
    for storage in ('mcap', 'sqlite3'):
        write_bag(base / storage, generate(cfg, grid=(6, 6, 3), seed=0), cfg, storage=storage,
                  custom_data={'poem_ros.generator': made})
    (base / 'spec.yaml').write_text(
        f'datasets: {{grid: {base / "mcap"}}}\nmethods: [averager, poem]\nseeds: 2\n'
        'variants: {base: {}, fast: {optimizer: {lr: 0.1}}}\niterations: 3\n'
    )
    _base_run(base, cfg)
    (base / 'ready').write_text('')
    return {p.stem: p for p in base.iterdir()}


def _base_run(base: Path, cfg: Setup) -> None:
    """Write the valid run the onnx and npz cases mutate: actor.onnx, gate_states, support."""
    made = fresh_actor(cfg, base, seed=0)
    data = generate(cfg, episodes=4, steps=20, seed=1)
    write_gate_states(made, data.states, data.next_states, seed=0)
    write_support(made, data.states, data.next_states, tuple(make_system(cfg).angles), seed=0)
    seal_run(made)
    made.rename(base / 'run')


GRAPH_OPS = ('Loop', 'If', 'Scan', 'RandomUniformLike', 'RandomNormalLike', 'Shape', 'Size',
             'Reshape', 'Identity', 'Neg', 'Abs', 'Sqrt', 'Log', 'Exp', 'Tanh', 'Relu', 'Add')
"""Operators a graph mutation puts in: control flow, random, shape-reading and plain ones."""


def _mutate_graph(data: bytes, rng: np.random.Generator) -> bytes:
    """One seeded mutation of an actor.onnx: an operator, attribute, weight or the contract."""
    import onnx  # the run cases exist only where the onnx extra is installed
    model = onnx.ModelProto.FromString(data)
    nodes = model.graph.node
    pick = int(rng.integers(5))
    if pick == 0:  # one node becomes another operator
        nodes[int(rng.integers(len(nodes)))].op_type = str(rng.choice(GRAPH_OPS))
    elif pick == 1:  # action = clean + op(clean)
        for node in nodes:
            node.output[:] = ['clean' if o == 'action' else o for o in node.output]
        nodes.extend([onnx.helper.make_node(str(rng.choice(GRAPH_OPS)), ['clean'], ['extra']),
                      onnx.helper.make_node('Add', ['clean', 'extra'], ['action'])])
    elif pick == 2:  # an axis or transpose flag moved onto the batch
        attrs = [a for n in nodes for a in n.attribute if a.type == onnx.AttributeProto.INT]
        if attrs:
            attrs[int(rng.integers(len(attrs)))].i = int(rng.choice([0, 1, -1, 7, 1 << 40]))
    elif pick == 3 and len(model.graph.initializer):  # a weight changed
        t = model.graph.initializer[int(rng.integers(len(model.graph.initializer)))]
        values = onnx.numpy_helper.to_array(t).copy()
        values.flat[int(rng.integers(values.size))] += float(rng.choice([1e-3, 2.0, np.nan]))
        t.CopyFrom(onnx.numpy_helper.from_array(values, t.name))
    else:  # a contract key of the plain metadata lies (dt, the action box, the joints)
        props = [p for p in model.metadata_props if p.key in ('dt', 'action_low', 'joints')]
        if props:
            props[int(rng.integers(len(props)))].value = str(rng.choice(['0.002', '-200.0',
                                                                         'elbow', '']))
    return model.SerializeToString()


def _mutate_npz(data: bytes, rng: np.random.Generator) -> bytes:
    """One seeded mutation of an .npz: its bytes, a header's shape claim, a bomb, a pickle."""
    pick = int(rng.integers(4))
    if pick == 0:
        return _mutate_bytes(data, rng)
    if pick == 1:  # np.savez stores its members: the header's shape text is in the bytes
        return data.replace(b"'shape': (", b"'shape': (1000000000000, ", 1)
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, 'w', zipfile.ZIP_DEFLATED) as z:
        for name in ('states.npy', 'next_states.npy'):
            member = io.BytesIO()
            if pick == 2:  # 80 MB of zeros in about 80 kB
                np.save(member, np.zeros((5 << 20, 2)))
            else:
                np.save(member, np.array([{'code': 'runs'}], dtype=object), allow_pickle=True)
            z.writestr(name, member.getvalue())
    return buf.getvalue()


def _run_case(base: Path, folder: Path, rng: np.random.Generator, kind: str,
              cfg: ReadsSystemSections) -> Case:
    """Copy the base run, mutate its actor.onnx or an .npz, reseal it, and load it to serve."""
    run = folder / 'run'
    shutil.copytree(base / 'run', run)
    if kind == 'onnx':
        target = run / 'actor.onnx'
        raw = target.read_bytes()
        target.write_bytes(_mutate_graph(raw, rng) if rng.random() < 0.8 else
                           _mutate_bytes(raw, rng))
    else:
        target = run / str(rng.choice(['gate_states.npz', 'support.npz']))
        target.write_bytes(_mutate_npz(target.read_bytes(), rng))
    seal_run(run)  # the attacker recomputes the hashes of an unsigned run
    return Case(kind, folder, ['(load_served_actor)', str(target)],
                call=lambda: _serve_or_refuse(run, cfg))


def _serve_or_refuse(run: Path, cfg: ReadsSystemSections) -> None:
    """
    Load ``run`` as the server does (onnxruntime); a served actor must answer as its weights do.

    PoemError: refused (one line). A served actor answering anything else at batch 1 raises a
    RuntimeError, which the fuzzer counts as a failure.
    """
    system = make_system(cfg)
    served = load_served_actor(run, system, probe_states(*system.state_box()), 'onnxruntime',
                               period=float(cfg.system.dt))
    states = np.random.default_rng(7).uniform(*system.state_box(), size=(32, system.state_dim))
    want = torch_answer(load_run_actor(run)[0])(states)
    got = np.vstack([served.answer(x.reshape(1, -1)) for x in states])
    if not np.allclose(got, want, atol=1e-6, rtol=0.0):
        raise RuntimeError(f'{run} was served and answers up to {np.nanmax(np.abs(got - want))}'
                           ' away from its weights at batch 1')


def _bag_case(base: dict[str, Path], folder: Path, rng: np.random.Generator,
              kind: str) -> Path:
    """Copy a base bag into ``folder`` and mutate its metadata.yaml or its storage file."""
    storage = 'mcap' if kind != 'sqlite3' else 'sqlite3'
    bag = folder / 'bag'
    shutil.copytree(base[storage], bag)
    if kind == 'metadata':
        meta = bag / 'metadata.yaml'
        meta.write_bytes(_mutate_text(meta.read_text(), rng))
    else:
        target = _bag_file(bag)
        target.write_bytes(_mutate_bytes(target.read_bytes(), rng))
    return bag


def _special_cases(work: Path) -> list[Case]:
    """Return cases with FIFOs and devices where a bag should be (refused, never waited on)."""
    folder = work / 'special'
    shutil.rmtree(folder, ignore_errors=True)
    folder.mkdir(parents=True)
    fifo = folder / 'fifo.mcap'
    os.mkfifo(fifo)
    holder = folder / 'bag_with_fifo'
    holder.mkdir()
    os.mkfifo(holder / 'bag_0.mcap')
    cases = []
    for target in (fifo, holder, Path('/dev/null'), Path('/dev/zero')):
        cases.append(Case('special', folder, ['bag', 'info', str(target)]))
        out = folder / f'recovered-{target.name}'
        cases.append(Case('special', folder, ['bag', 'recover', str(target), '--out', str(out)],
                          out))
    return cases


def make_cases(work: Path, n: int, seed: int = 0, fit_share: float = 0.05) -> list[Case]:
    """
    Return ``n`` seeded cases (plus the FIFO and device ones) with their inputs under ``work``.

    About ``fit_share`` of the bag cases also run ``poem fit`` (seconds each, not milliseconds).
    """
    base = _base(work)
    rng = np.random.default_rng(seed)
    cases = _special_cases(work)
    kinds = ('config', 'spec', 'metadata', 'mcap', 'sqlite3', 'onnx', 'npz')
    cfg = load_setup(base['config'])
    for i in range(n):
        kind = kinds[i % len(kinds)]
        folder = work / f'case_{i:05d}'
        shutil.rmtree(folder, ignore_errors=True)
        folder.mkdir()
        if kind == 'config':
            path = folder / 'config.yaml'
            path.write_bytes(_mutate_text(base['config'].read_text(), rng))
            cases.append(Case(kind, folder, ['config', 'show', '--config', str(path)]))
        elif kind in ('onnx', 'npz'):
            cases.append(_run_case(work / 'base', folder, rng, kind, cfg))
        elif kind == 'spec':
            path = folder / 'spec.yaml'
            path.write_bytes(_mutate_text(base['spec'].read_text(), rng))
            cases.append(Case(kind, folder, ['(load_spec)', str(path)],
                              call=lambda p=path: load_spec(p)))
        else:
            bag = _bag_case(base, folder, rng, kind)
            cases.append(Case(kind, folder, ['bag', 'info', str(bag)]))
            out = folder / 'recovered'
            cases.append(Case(kind, folder, ['bag', 'recover', str(bag), '--out', str(out)], out))
            if rng.random() < fit_share:
                run = folder / 'run'
                cases.append(Case(kind, folder, ['fit', str(bag), '--config',
                                                 str(base['config']), '--out', str(run),
                                                 '--threads', '1', '--quiet'], run))
    return cases


def _snapshot(folder: Path) -> dict[str, tuple[int, int]]:
    """Every path under ``folder`` with its size and mtime (nothing opened)."""
    out = {}
    for root, dirs, files in os.walk(folder):
        for name in dirs + files:
            p = os.path.join(root, name)
            st = os.lstat(p)
            out[p] = (st.st_size, st.st_mtime_ns)
    return out


def _finished(out: Path | None) -> bool:
    """Whether ``out`` looks like a finished bag or run."""
    return out is not None and any((out / f).is_file() for f in ('metadata.yaml', 'summary.json'))


def run_case(case: Case, command: Command, deadline: float = 30.0) -> Outcome:
    """Run one case in this process through ``command`` under ``deadline`` s; judge its end."""
    before = _snapshot(case.folder)
    err, rc = io.StringIO(), None
    try:
        with _deadline(deadline), redirect_stdout(io.StringIO()), redirect_stderr(err):
            if case.call is not None:
                try:
                    case.call()
                    rc = 0
                except PoemError as exc:
                    print(f'poem: error: {exc}', file=err)
                    rc = 2
            else:
                try:
                    rc = command(case.argv)
                except SystemExit as exc:  # argparse refusing an argument: one usage line
                    rc = int(exc.code or 0)
    except _Deadline:
        return Outcome(case, 'hang', f'still running after {deadline:g} s')
    except Exception as exc:  # noqa: BLE001 - any escape is what the fuzzer looks for
        frame = traceback.extract_tb(exc.__traceback__)[-1]
        return Outcome(case, 'traceback', f'{type(exc).__name__}: {str(exc)[:200]}',
                       {'where': f'{frame.filename}:{frame.lineno}'})
    after = _snapshot(case.folder)
    inside = str(case.out) if case.out is not None else None
    changed = [p for p in after if after[p] != before.get(p)
               and not (inside and (p == inside or p.startswith(inside + os.sep)
                                    or p.startswith(inside + '.')))]
    if changed or any(p not in after for p in before):
        return Outcome(case, 'outside', f'wrote {changed[:3]} outside {case.out}')
    if rc != 0:
        lines = [x for x in err.getvalue().splitlines() if x.strip()]
        if 'Traceback' in err.getvalue() or not lines or 'error' not in lines[-1]:
            return Outcome(case, 'traceback', err.getvalue()[-300:])
        if _finished(case.out):
            return Outcome(case, 'finished-looking', f'status {rc} but {case.out} looks finished')
        return Outcome(case, 'refused', lines[-1][:200])
    return Outcome(case, 'ok')


def fuzz(work: Path, n: int, command: Command, seed: int = 0, deadline: float = 30.0,
         log: Callable[[str], None] = lambda _: None) -> dict[str, Any]:
    """
    Make the cases and run each through ``command``; counts by outcome, every failure.

    ``work`` must be new, empty or a folder an earlier fuzz wrote (:func:`claim_out`): the cases
    replace its ``base``, ``special`` and ``case_*`` folders whole.
    """
    claim_out(work, 'bench-fuzz')
    cases = make_cases(work, n, seed)
    counts: dict[str, int] = {}
    failures = []
    for i, case in enumerate(cases):
        outcome = run_case(case, command, deadline)
        counts[outcome.status] = counts.get(outcome.status, 0) + 1
        if outcome.status not in ('ok', 'refused'):
            failures.append({'kind': case.kind, 'argv': case.argv, 'status': outcome.status,
                             'detail': outcome.detail, **outcome.extra})
            log(f'{outcome.status}: {case.kind} {" ".join(case.argv)}: {outcome.detail}')
        if (i + 1) % 50 == 0:
            log(f'{i + 1}/{len(cases)} cases: {counts}')
    return {'cases': len(cases), 'seed': seed, 'counts': counts, 'failures': failures}
