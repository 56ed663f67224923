"""
A fresh sealed run of a config's untrained actor: what latency benches and the fuzzer serve.

Its weights are a seeded initialisation: the serving path, not the policy, is what they exercise.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from poem_ros.atomic import atomic_write_text
from poem_ros.core.policies import export_actor, save_state
from poem_ros.envs.generators import generate
from poem_ros.envs.systems import make_system
from poem_ros.learn.objective import make_actor
from poem_ros.learn.onnx_actor import export_onnx
from poem_ros.learn.run_seal import seal_run
from poem_ros.schema import dump_config

if TYPE_CHECKING:
    from poem_ros.settings import Setup

__all__ = ['fresh_actor']


def fresh_actor(cfg: Setup, out: Path, seed: int) -> Path:
    """
    Write a sealed run of the config's untrained actor under ``out``/actor for the server to serve.

    Its weights are a seeded initialisation on four short episodes: the latency, not the policy,
    is what is measured. The run is complete: config.yaml and, where the onnx packages are
    installed, actor.onnx beside the actor files.
    """
    data = generate(cfg, episodes=4, steps=10, seed=seed)
    system = make_system(cfg)
    sm = system.state_map(cfg.mixture.representation)
    module, spec, scale = make_actor(system, cfg.policy, cfg.behavior.gain, sm, data, seed)
    actor = out / 'actor'
    actor.mkdir(exist_ok=True)
    save_state(module, spec, sm, scale, actor / 'actor.state.pt')
    export_actor(module, spec['state_dim'], actor / 'actor.pt2')
    atomic_write_text(actor / 'config.yaml', dump_config(cfg))
    export_onnx(actor, cfg, lambda _: None)
    seal_run(actor)
    return actor
