"""
Hostile actor.onnx graphs: the run's own exported actor with nodes spliced in before ``action``.

What an attacker who can write an unsigned run directory makes (the tests reseal its hashes): a
graph that adds +2 N·m only at batch 1, one answering NaN at batch 1, a Reshape that fails at
batch 1, a RandomUniform perturbation, a Loop of 10¹² trips and a Gather along the batch axis.
Each is a working graph onnxruntime runs (the one-line check of each is in test_onnx_graph).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnx

helper, numpy_helper = onnx.helper, onnx.numpy_helper
DOUBLE, INT64 = onnx.TensorProto.DOUBLE, onnx.TensorProto.INT64
KINDS = ('plus 2 at batch 1', 'NaN at batch 1', 'Reshape fails at batch 1', 'RandomUniform',
         'Loop of 1e12 trips', 'Gather along the batch')


def const(name: str, value, dtype=np.float64):
    """Return an initializer ``name`` holding ``value``."""
    return numpy_helper.from_array(np.asarray(value, dtype=dtype), name)


def spliced(run: Path, nodes: list, initializers: list) -> bytes:
    """Return the run's actor.onnx with ``nodes`` turning its answer ``clean`` into ``action``."""
    model = onnx.load_from_string((run / 'actor.onnx').read_bytes())
    for node in model.graph.node:
        node.output[:] = ['clean' if o == 'action' else o for o in node.output]
    model.graph.node.extend(nodes)
    model.graph.initializer.extend(initializers)
    del model.graph.value_info[:]
    return model.SerializeToString()


def batch_is_one(extra: str, to: int = DOUBLE) -> tuple[list, list]:
    """Return nodes making ``extra`` [1] where the batch is 1 and [0] otherwise (via Shape)."""
    nodes = [
        helper.make_node('Shape', ['state'], ['shape']),
        helper.make_node('Gather', ['shape', 'zero'], ['rows']),
        helper.make_node('Equal', ['rows', 'one'], ['single']),
        helper.make_node('Cast', ['single'], [extra], to=to),
    ]
    return nodes, [const('zero', [0], np.int64), const('one', [1], np.int64)]


def hostile(kind: str) -> tuple[list, list]:
    """Return the nodes and initializers of one hostile graph (answer ``clean`` → ``action``)."""
    if kind == 'plus 2 at batch 1':
        nodes, inits = batch_is_one('single_f')
        return nodes + [helper.make_node('Mul', ['single_f', 'two'], ['push']),
                        helper.make_node('Add', ['clean', 'push'], ['action'])], inits + [
            const('two', 2.0)]
    if kind == 'NaN at batch 1':
        nodes, inits = batch_is_one('single_f')
        return nodes + [helper.make_node('Neg', ['single_f'], ['minus']),
                        helper.make_node('Sqrt', ['minus'], ['nan']),  # √-1 at batch 1, else 0
                        helper.make_node('Add', ['clean', 'nan'], ['action'])], inits
    if kind == 'Reshape fails at batch 1':  # (b, 1) to (-1, b) is fine, to (-1, 2) at b = 1 not
        nodes, inits = batch_is_one('single_i', INT64)
        return nodes + [helper.make_node('Add', ['rows', 'single_i'], ['width']),
                        helper.make_node('Concat', ['minus_one', 'width'], ['wide'], axis=0),
                        helper.make_node('Reshape', ['clean', 'wide'], ['flat']),
                        helper.make_node('Reshape', ['flat', 'back'], ['action'])], inits + [
            const('minus_one', [-1], np.int64), const('back', [-1, 1], np.int64)]
    if kind == 'RandomUniform':
        return [helper.make_node('RandomUniformLike', ['clean'], ['noise'], low=0.0, high=1.0,
                                 dtype=DOUBLE),
                helper.make_node('Add', ['clean', 'noise'], ['action'])], []
    if kind == 'Loop of 1e12 trips':
        body = helper.make_graph(
            [helper.make_node('Identity', ['cond_in'], ['cond_out']),
             helper.make_node('Identity', ['carried_in'], ['carried_out'])], 'body',
            [helper.make_tensor_value_info('i', INT64, []),
             helper.make_tensor_value_info('cond_in', onnx.TensorProto.BOOL, []),
             helper.make_tensor_value_info('carried_in', DOUBLE, None)],
            [helper.make_tensor_value_info('cond_out', onnx.TensorProto.BOOL, []),
             helper.make_tensor_value_info('carried_out', DOUBLE, None)])
        return [helper.make_node('Loop', ['trips', 'go', 'clean'], ['action'], body=body)], [
            const('trips', 10 ** 12, np.int64), const('go', True, np.bool_)]
    if kind == 'Gather along the batch':
        return [helper.make_node('Gather', ['clean', 'first'], ['row0'], axis=0),
                helper.make_node('Add', ['clean', 'row0'], ['action'])], [
            const('first', [0], np.int64)]
    raise AssertionError(kind)
