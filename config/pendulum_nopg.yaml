# NOPG's own pendulum example (Tosatto et al. 2020, public code examples/pendulum_nopg_d_uniform.py):
# 800 one-step transitions on a 20 x 20 grid of (theta, theta_dot) x torques {-2, 2}, gamma 0.97,
# kernel bandwidths by cross-validation (state x 1, action x 50), deterministic MLP 50 ReLU, Adam 1e-2 x 500,
# judged from hanging down. `poem generate pendulum --config config/pendulum_nopg.yaml --grid 20x20x2 --out B`
# then `poem fit B --config config/pendulum_nopg.yaml --out RUN` (method nopg is set here).
/**:
  ros__parameters:
    system:
      name: pendulum
      dt: 0.05
      g: 10.0
      m: 1.0
      l: 1.0
      max_torque: 2.0
      max_speed: 8.0
      episode_steps: 200
    method: nopg
    gamma: 0.97
    initial_state:
      kind: fixed
      value: [3.141592653589793, 0.0]
    data:
      grid: [20, 20, 2]
    nopg:
      state_bandwidth_factor: 1.0
      action_bandwidth_factor: 50.0
      sparse_k: 0
    guard:
      holdout_fraction: 0.0
    policy:
      kind: mlp
      hidden: [50]
      activation: relu
    optimizer:
      lr: 0.01
      iterations: 500
