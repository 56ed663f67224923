"""
A MuJoCo model as a System.

gymnasium's InvertedDoublePendulum-v5 to 1e-9, any MJCF with the quadratic task.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from poem_ros.envs.generators import generate
from poem_ros.envs.systems import make_system
from poem_ros.errors import ConfigError
from poem_ros.settings import load_setup, packaged_config
import pytest

gym = pytest.importorskip('gymnasium')
pytest.importorskip('mujoco')

ARM_XML = """<mujoco>
  <compiler angle="radian"/>
  <option timestep="0.01"/>
  <worldbody>
    <body name="upper" pos="0 0 1">
      <joint name="shoulder" type="hinge" axis="0 1 0" range="-2 2" limited="true" damping="0.1"/>
      <geom type="capsule" fromto="0 0 0 0.5 0 0" size="0.04"/>
      <body name="lower" pos="0.5 0 0">
        <joint name="elbow" type="hinge" axis="0 1 0" damping="0.1"/>
        <geom type="capsule" fromto="0 0 0 0.4 0 0" size="0.03"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor joint="shoulder" ctrlrange="-3 3" ctrllimited="true"/>
    <motor joint="elbow" ctrlrange="-2 2" ctrllimited="true"/>
  </actuator>
</mujoco>
"""


@pytest.fixture(scope='module')
def idp():
    cfg = load_setup(packaged_config('inverted_double_pendulum.yaml'),
                     overrides={'evaluate': {'gym_episodes': 3, 'gym_steps': 150}})
    return cfg, make_system(cfg)


def _gym_env():
    return gym.make('InvertedDoublePendulum-v5').unwrapped


def test_a_step_is_gymnasiums_step_to_1e9(idp) -> None:
    cfg, system = idp
    assert (
        system.joints == ('slider', 'hinge', 'hinge2')
        and system.state_dim == 6
        and system.action_dim == 1
    )
    assert (
        system.action_low.tolist() == [-1.0]
        and system.action_high.tolist() == [1.0]
        and system.angles == (1, 2)
    )
    rng = np.random.default_rng(0)
    x = np.c_[rng.uniform(-0.5, 0.5, (40, 3)), rng.normal(0, 1, (40, 3))]
    u = rng.uniform(-1.5, 1.5, (40, 1))  # beyond the ctrlrange too: both clamp
    nxt, r, ended = system.advance(x, u)
    env = _gym_env()
    for i in range(len(x)):
        env.reset(seed=i)
        env.set_state(x[i, :3], x[i, 3:])
        _, reward, terminated, _, _ = env.step(np.clip(u[i], -1, 1))
        np.testing.assert_allclose(nxt[i], np.r_[env.data.qpos, env.data.qvel], rtol=0, atol=1e-9)
        assert r[i] == pytest.approx(reward, abs=1e-9) and ended[i] == terminated
    assert ended.any() and not ended.all()


def test_evaluation_is_gymnasiums_own_episodes(idp) -> None:
    cfg, system = idp
    gain = np.array([[0.3, -2.0, 1.0, 0.1, -0.2, 0.05]])

    def policy(s: np.ndarray) -> np.ndarray:
        return np.tanh(np.asarray(s).reshape(-1, 6) @ gain.T)

    for pol in (policy, system.swing_up_policy()):
        ours = system.evaluate(pol)
        env, returns = _gym_env(), []
        for seed in range(3):
            env.reset(seed=seed)
            total = 0.0
            for _ in range(150):
                s = np.r_[env.data.qpos, env.data.qvel]
                _, r, terminated, _, _ = env.step(pol(s[None])[0])
                total += r
                if terminated:
                    break
            returns.append(total)
        np.testing.assert_allclose(ours['returns'], returns, rtol=0, atol=1e-9)
        assert ours[system.score()] == pytest.approx(np.mean(returns), abs=1e-9)
    assert (
        system.evaluate(system.swing_up_policy())['mean_length'] == 150
    )  # the expert balances


def test_generated_episodes_end_where_the_pole_falls(idp) -> None:
    cfg, _ = idp
    data = generate(cfg, episodes=12, steps=60, behavior='random', seed=1)
    ends = np.flatnonzero(np.r_[data.episodes[1:] != data.episodes[:-1], True])
    assert data.num_episodes == 12 and data.terminated.sum() + data.truncated.sum() == 12
    assert np.array_equal(np.flatnonzero(data.terminated | data.truncated), ends)
    assert data.terminated.sum() >= 10  # random pushes topple it within 60 steps
    assert np.all(data.rewards[data.terminated] < 1.0) and np.all(
        data.rewards[~data.terminated] > 8.0
    )


def test_any_mjcf_with_the_quadratic_task(tmp_path: Path) -> None:
    model = tmp_path / 'arm.xml'
    model.write_text(ARM_XML)
    over = {
        'system': {
            'name': 'mujoco',
            'task': 'quadratic',
            'model': str(model),
            'frame_skip': 2,
            'dt': 0.02,
            'reward_target': [1.0, 0.0, 0.0, 0.0],
        },
        'initial_state': {'kind': 'data'},
        'data': {'initial_low': [-0.1] * 4, 'initial_high': [0.1] * 4},
    }
    system = make_system(load_setup(overrides=over))
    assert system.joints == ('shoulder', 'elbow') and system.angles == (1,)
    assert system.action_low.tolist() == [-3.0, -2.0] and system.action_high.tolist() == [3.0, 2.0]
    low, high = system.state_box()
    assert low.tolist() == [-2.0, -np.pi, -10.0, -10.0] and high.tolist() == [
        2.0,
        np.pi,
        10.0,
        10.0,
    ]
    nxt, r = system.step(np.zeros((2, 4)), np.array([[3.0, 0.0], [-3.0, 0.0]]))
    assert nxt[0, 2] > nxt[1, 2]  # the shoulder pushed either way (against gravity)
    np.testing.assert_allclose(
        r,
        -((nxt[:, 0] - 1.0) ** 2)
        - nxt[:, 1] ** 2
        - 0.1 * (nxt[:, 2:] ** 2).sum(axis=1)
        - 1e-3 * 9.0,
        rtol=1e-12,
    )
    with pytest.raises(ConfigError, match='set system.dt 0.02'):
        make_system(load_setup(overrides={**over, 'system': {**over['system'], 'dt': 0.05}}))
    with pytest.raises(ConfigError, match='is not a file'):
        make_system(
            load_setup(
                overrides={**over, 'system': {**over['system'], 'model': str(tmp_path / 'no.xml')}}
            )
        )
    (tmp_path / 'bad.xml').write_text('<mujoco><worldbody><body><joint/></body></worldbody>')
    with pytest.raises(ConfigError, match='MuJoCo cannot load'):
        make_system(
            load_setup(
                overrides={
                    **over,
                    'system': {**over['system'], 'model': str(tmp_path / 'bad.xml')},
                }
            )
        )


def test_the_sim_runs_mujoco_episodes_that_end_when_the_pole_falls(idp) -> None:
    from poem_ros.envs.simulator import EpisodeSim
    cfg, system = idp
    sim = EpisodeSim(system, cfg.sim.seed, cfg.sim.terminate_above, log=True)
    for _ in range(2):
        state = sim.reset()
        assert state.shape == (6,) and np.all(np.abs(state) <= 0.1 + 1e-12)
        steps = [sim.step(np.array([1.0])) for _ in range(100) if sim.running]
        assert steps[-1].terminated and all(not s.done for s in steps[:-1])
    log = sim.transitions()
    assert log.num_episodes == 2 and log.terminated.sum() == 2
    np.testing.assert_allclose(
        system.step(log.states, log.actions)[0], log.next_states, rtol=0, atol=1e-12
    )


def _shipped(model: str, **system) -> dict:
    """Return the overrides of a shipped arm with the quadratic task."""
    return {'system': {'name': 'mujoco', 'task': 'quadratic', 'model': model, **system},
            'initial_state': {'kind': 'data'}}


def test_system_joints_select_the_state_and_the_reward() -> None:
    over = _shipped('pusher_arm', frame_skip=5, dt=0.05,
                    joints=['r_elbow_flex_joint', 'r_shoulder_pan_joint'],
                    reward_target=[-1.0, 0.5, 0.0, 0.0])
    system = make_system(load_setup(overrides=over))
    assert system.joints == ('r_elbow_flex_joint', 'r_shoulder_pan_joint')
    assert system.state_dim == 4 and system.action_dim == 7
    nxt, r = system.step(np.zeros((1, 4)), np.zeros((1, 7)))
    np.testing.assert_allclose(r, -((nxt[0, 0] + 1.0) ** 2) - (nxt[0, 1] - 0.5) ** 2
                               - 0.1 * (nxt[0, 2:] ** 2).sum(), rtol=1e-12)
    bad = _shipped('pusher_arm', frame_skip=5, dt=0.05, joints=['r_elbow_flex_joint', 'elbow'])
    with pytest.raises(ConfigError, match=r"system.joints names \['elbow'\], which"):
        make_system(load_setup(overrides=bad))


def test_a_shipped_model_is_named_without_a_path() -> None:
    from poem_ros.envs.mujoco_system import shipped_models
    assert {'reacher_arm', 'arm3_gravity', 'pusher_arm'} <= set(shipped_models())
    with pytest.raises(ConfigError, match='nor a model the package ships'):
        make_system(load_setup(overrides=_shipped('no_such_arm')))


def test_the_expert_drives_to_the_reward_target_with_the_tasks_weights() -> None:
    target = [0.3, -0.4, 0.2, 0.0, 0.0, 0.0]
    cfg = load_setup(overrides={**_shipped('arm3_gravity', frame_skip=2, dt=0.02,
                                           reward_target=target),
                                'evaluate': {'gym_episodes': 4, 'gym_steps': 150}})
    system = make_system(cfg)
    expert = system.swing_up_policy()
    out = system.rollouts(expert, system.starts(4), 150)
    zero = system.rollouts(lambda x: np.zeros((len(x), 3)), system.starts(4), 150)
    assert out['rewards'].sum(1).mean() > 10 * zero['rewards'].sum(1).mean()
    x = system.starts(1)
    for _ in range(150):
        x = system.step(x, expert(x))[0]
    np.testing.assert_allclose(x[0, :3], target[:3], atol=0.02)  # held against gravity


def test_an_unsolvable_riccati_equation_names_the_joints_no_actuator_moves() -> None:
    reacher = Path(gym.__file__).parent / 'envs' / 'mujoco' / 'assets' / 'reacher.xml'
    cfg = load_setup(overrides={**_shipped(str(reacher), frame_skip=2, dt=0.02),
                                'behavior': {'kind': 'noisy-energy'}})
    with pytest.raises(ConfigError, match=r"joints \['target_x', 'target_y'\] are moved by no"):
        generate(cfg, episodes=1, steps=2, seed=0)


def test_a_free_body_is_left_out_by_naming_the_joints(tmp_path: Path) -> None:
    model = tmp_path / 'arm_ball.xml'
    model.write_text(ARM_XML.replace(
        '  </worldbody>',
        '    <body name="ball" pos="2 0 1"><freejoint/><geom type="sphere" size="0.1"/></body>\n'
        '  </worldbody>'))
    over = {'system': {'name': 'mujoco', 'task': 'quadratic', 'model': str(model),
                       'frame_skip': 2, 'dt': 0.02}, 'initial_state': {'kind': 'data'}}
    with pytest.raises(ConfigError, match='name them in system.joints'):
        make_system(load_setup(overrides=over))
    over['system']['joints'] = ['elbow', 'shoulder']
    system = make_system(load_setup(overrides=over))
    assert system.joints == ('elbow', 'shoulder') and system.state_dim == 4
    assert np.isfinite(system.step(np.zeros((1, 4)), np.ones((1, 2)))[0]).all()
