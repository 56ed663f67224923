"""
README's "Your robot in six steps" as written, on a robot the project does not ship.

A 2-link arm under gravity written here in MJCF, config/robot_mujoco.yaml with only its model,
joints, target and start box changed: `poem generate mujoco` logs it, `poem fit` learns it,
`poem evaluate --references` judges the actor against zero torque and a true-physics LQR on the
same starts, and `poem deploy-check` replays a fresh bag of its states through the served actor.
"""

from __future__ import annotations

import json
from pathlib import Path

from poem_cli import poem_here
from poem_ros.settings import load_setup, packaged_config
import pytest
import yaml

pytest.importorskip('mujoco')

_ARM = """<mujoco model="planar2">
  <option gravity="0 0 -9.81" timestep="0.01"/>
  <default><joint armature="0.1" damping="0.5"/></default>
  <worldbody>
    <body name="upper">
      <joint name="shoulder" type="hinge" axis="0 1 0" range="-3 3" limited="true"/>
      <geom type="capsule" fromto="0 0 0 0.3 0 0" size="0.03" mass="1"/>
      <body name="fore" pos="0.3 0 0">
        <joint name="elbow" type="hinge" axis="0 1 0" range="-3 3" limited="true"/>
        <geom type="capsule" fromto="0 0 0 0.3 0 0" size="0.025" mass="0.5"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="shoulder_motor" joint="shoulder" ctrlrange="-10 10" ctrllimited="true"/>
    <motor name="elbow_motor" joint="elbow" ctrlrange="-5 5" ctrllimited="true"/>
  </actuator>
</mujoco>
"""


def _my_arm(folder: Path) -> Path:
    """Write the arm's MJCF and step 1's config: the template, this robot's system filled in."""
    (folder / 'arm2.xml').write_text(_ARM)
    tree = yaml.safe_load(packaged_config('robot_mujoco.yaml').read_text())
    params = tree['/**']['ros__parameters']
    params['system'].update(model=str(folder / 'arm2.xml'), joints=['shoulder', 'elbow'],
                            reward_target=[0.5, -0.5, 0.0, 0.0])
    params['data'].update(initial_low=[0.3, -0.7, -0.1, -0.1], initial_high=[0.7, -0.3, 0.1, 0.1])
    params['data']['episodes'] = 20
    params['evaluate']['gym_episodes'] = 8
    config = folder / 'my_arm.yaml'
    config.write_text(yaml.safe_dump(tree))
    return config


@pytest.mark.slow
def test_the_six_steps_run_as_written_on_a_robot_the_project_does_not_ship(tmp_path: Path) -> None:
    config = _my_arm(tmp_path)
    assert load_setup(config).system.model.endswith('arm2.xml')

    def poem(*args: object) -> str:
        done = poem_here(tmp_path, *args)
        assert done.returncode == 0, done.stderr
        return done.stdout

    assert 'wrote 1000 transitions' in poem('generate', 'mujoco', '--config', config, '--out',
                                            'bags/b0')
    fitted = poem('fit', 'bags/b0', '--config', config, '--out', 'runs/r0', '--seed', '0',
                  '--quiet')
    assert "the model's estimate of the γ 0.98-discounted return" in fitted
    judged = json.loads(poem('evaluate', 'runs/r0', '--config', config, '--references', '--json'))
    refs = judged['references']
    assert refs['zero'] < 0 and refs['lqr'] >= refs['expert']
    assert judged['cost_ratio_lqr'] == pytest.approx(judged['gym_mean_50'] / refs['lqr'])
    assert judged['gym_mean_50'] > refs['zero']   # the learned arm does better than letting go
    poem('generate', 'mujoco', '--config', config, '--out', 'bags/today', '--seed', '1',
         '--episodes', '2')
    checked = poem('deploy-check', 'runs/r0', 'bags/today', '--config', config)
    assert 'deploy check: passed' in checked
    names = ['shoulder.position', 'elbow.position', 'shoulder.velocity', 'elbow.velocity']
    assert f'4 inputs {names}' in checked
