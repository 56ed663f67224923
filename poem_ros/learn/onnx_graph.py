"""
Serve only a graph we know: an actor.onnx's structure checked before onnxruntime ever runs it.

The project's exporter (:mod:`~poem_ros.learn.onnx_actor`) turns a linear or MLP actor (POEM's,
NOPG's, d3rlpy's greedy head) into a short straight-line graph. Exported with every activation,
with and without angles, dropped axes, action bounds and offsets, its operators are exactly
:data:`ALLOWED_OPS` (measured on torch 2.13's exporter, opset 20): ``Gather`` (the angle and kept
columns of the state), ``Cos``/``Sin``/``Unsqueeze``/``Concat`` (the features), ``Sub``/``Div``
(the standardiser), ``Gemm``/``MatMul`` (the layers), ``Relu``/``Tanh``/``Elu``/``Sigmoid``
(activations; SiLU is ``Sigmoid`` and ``Mul``), ``Mul``/``Add`` (the action box) and ``Cast``
(d3rlpy's float32 head). :func:`check_graph` refuses anything else, before a session exists:

- an operator outside the list: control flow (``Loop``, ``If``, ``Scan``), random ones
  (``RandomUniform`` …), shape-reading ones (``Shape``, ``Size``, ``Reshape``), any domain but the
  default, model-local functions, subgraph attributes, external or sparse tensors;
- a graph that is not one ``state`` (batch, ds) in and one ``action`` (batch, da) out, float64;
- a tensor whose shape, inferred by ONNX's own strict shape inference from the inputs alone (the
  file's value_info is dropped first), is not the symbolic batch followed by static sizes: so no
  node can mix rows, index or concatenate along the batch, or change rank with the batch; each row
  of the answer is then a function of that row of the input alone, and an answer at batch 1 is
  the answer the gate saw in its batches;
- more than :data:`MAX_NODES` nodes, or more than :data:`MAX_ELEMENTS` entries per row in any
  tensor (a bounded graph answers in bounded time).
"""

from __future__ import annotations

import math
from typing import Any

from poem_ros.errors import RunError

__all__ = ['ALLOWED_OPS', 'MAX_NODES', 'MAX_ELEMENTS', 'parse_model', 'check_graph']

ALLOWED_OPS = frozenset({
    'Add', 'Cast', 'Concat', 'Cos', 'Div', 'Elu', 'Gather', 'Gemm', 'MatMul', 'Mul', 'Relu',
    'Sigmoid', 'Sin', 'Sub', 'Tanh', 'Unsqueeze',
})
"""Every operator the exporter emits for the project's actors, and nothing else."""
MAX_NODES = 10_000
MAX_ELEMENTS = 1 << 22
"""The most entries one row of any tensor may hold (4 M doubles: far beyond any actor's layer)."""
OPSET_RANGE = (13, 24)
_FLOATS = (1, 11)
"""ONNX element types float32 and float64: what a Cast may produce."""
_INSTALL = 'pip install "poem_ros[onnx]" (onnx, onnxruntime, onnxscript)'


def _fail(where: Any, what: str) -> RunError:
    """Return the RunError of a graph that is not one the exporter makes."""
    return RunError(f'{where}: {what}; not a graph poem_ros exports: refused'[:300])


def parse_model(data: bytes, where: Any) -> Any:
    """Return the ONNX ModelProto of ``data``; RunError if onnx is missing or it does not parse."""
    try:
        import onnx  # optional dependency: only a served actor.onnx needs it
    except ImportError as exc:
        raise RunError(f'{where}: checking actor.onnx needs onnx: {_INSTALL} ({exc})') from None
    try:
        return onnx.ModelProto.FromString(bytes(data))
    except Exception as exc:  # noqa: BLE001 - protobuf's own errors: the file is unusable
        raise RunError(f'{where} is not an ONNX model: {type(exc).__name__}'[:300]) from None


def _check_header(model: Any, where: Any) -> None:
    """Refuse functions, other domains or opsets, sparse and external tensors."""
    opsets = {o.domain: o.version for o in model.opset_import}
    if set(opsets) - {'', 'ai.onnx'} or not any(
            OPSET_RANGE[0] <= v <= OPSET_RANGE[1] for v in opsets.values()):
        raise _fail(where, f'it imports opsets {sorted(opsets.items())[:4]}')
    graph = model.graph
    if len(model.functions):
        raise _fail(where, f'it defines {len(model.functions)} local function(s)')
    if len(graph.sparse_initializer):
        raise _fail(where, 'it holds sparse initializers')
    if any(t.data_location == 1 or len(t.external_data) for t in graph.initializer):
        raise _fail(where, 'it refers to external tensor data')
    if len(graph.node) > MAX_NODES:
        raise _fail(where, f'it has {len(graph.node)} nodes (more than {MAX_NODES})')


def _check_nodes(model: Any, where: Any) -> None:
    """Refuse any node outside the allow-list, in another domain, or with a subgraph."""
    import onnx  # parse_model imported it already
    graph = model.graph
    initializers = {t.name for t in graph.initializer}
    for node in graph.node:
        if node.domain not in ('', 'ai.onnx') or node.op_type not in ALLOWED_OPS:
            name = f'{node.domain}.{node.op_type}' if node.domain else node.op_type
            raise _fail(where, f'it uses the operator {name[:60]!r} (only'
                               f' {", ".join(sorted(ALLOWED_OPS))})')
        for attr in node.attribute:
            if attr.type in (onnx.AttributeProto.GRAPH, onnx.AttributeProto.GRAPHS):
                raise _fail(where, f'{node.op_type} carries a subgraph')
        if node.op_type == 'Cast':
            to = next((a.i for a in node.attribute if a.name == 'to'), None)
            if to not in _FLOATS:
                raise _fail(where, f'a Cast to element type {to}, not float32 or float64')
        if node.op_type == 'Gather' and (len(node.input) != 2 or node.input[1] not in
                                         initializers):
            raise _fail(where, 'a Gather whose indices are not constant')


def _dims(value: Any) -> list[Any] | None:
    """Return a tensor's dims (an int, a symbol name, or None where unknown); None: no shape."""
    kind = value.type.WhichOneof('value')
    if kind != 'tensor_type' or not value.type.tensor_type.HasField('shape'):
        return None
    return [d.dim_value if d.WhichOneof('value') == 'dim_value' else (
        d.dim_param or None) for d in value.type.tensor_type.shape.dim]


def _check_signature(model: Any, where: Any, state_dim: int, action_dim: int) -> str:
    """Return the batch symbol if the graph is one float64 state (b, ds) to action (b, da)."""
    graph = model.graph
    ins, outs = list(graph.input), list(graph.output)
    if [i.name for i in ins] != ['state'] or [o.name for o in outs] != ['action']:
        raise _fail(where, f'its inputs are {[i.name[:40] for i in ins][:4]} and outputs'
                           f' {[o.name[:40] for o in outs][:4]}')
    dims_in, dims_out = _dims(ins[0]), _dims(outs[0])
    for value, dims, width in ((ins[0], dims_in, state_dim), (outs[0], dims_out, action_dim)):
        if (value.type.tensor_type.elem_type != 11 or dims is None or len(dims) != 2
                or not isinstance(dims[0], str) or dims[1] != width):
            raise _fail(where, f'{value.name} is not float64 of shape [batch, {width}]')
    return dims_in[0]


def _check_shapes(model: Any, where: Any, batch: str) -> None:
    """Refuse any tensor whose inferred shape is not (batch, static sizes…) or is too wide."""
    import onnx  # parse_model imported it already
    trimmed = onnx.ModelProto()
    trimmed.CopyFrom(model)
    del trimmed.graph.value_info[:]
    try:
        inferred = onnx.shape_inference.infer_shapes(trimmed, strict_mode=True, data_prop=True)
    except Exception as exc:  # noqa: BLE001 - an inconsistent graph: unusable
        raise _fail(where, f'its shapes do not infer ({type(exc).__name__}:'
                           f' {" ".join(str(exc).split())[:120]})') from None
    graph = inferred.graph
    values = {v.name: v for v in [*graph.value_info, *graph.output]}
    for node in graph.node:
        for name in node.output:
            dims = _dims(values[name]) if name in values else None
            ok = (dims is not None and len(dims) >= 1 and dims[0] == batch
                  and all(isinstance(d, int) and d > 0 for d in dims[1:]))
            if not ok:
                raise _fail(where, f'{node.op_type} output {name[:40]!r} has shape {dims} (every'
                                   f' tensor must be [{batch}, static sizes])')
            if math.prod(dims[1:]) > MAX_ELEMENTS:
                raise _fail(where, f'{node.op_type} output {name[:40]!r} holds'
                                   f' {math.prod(dims[1:])} entries per row')


def check_graph(model: Any, where: Any, state_dim: int, action_dim: int) -> None:
    """
    Refuse (RunError naming ``where``) a ModelProto that is not a graph the exporter makes.

    The operators, the header, the signature (``state`` (batch, ``state_dim``) float64 to
    ``action`` (batch, ``action_dim``) float64) and every tensor's inferred shape (module text).
    """
    _check_header(model, where)
    _check_nodes(model, where)
    batch = _check_signature(model, where, state_dim, action_dim)
    _check_shapes(model, where, batch)
