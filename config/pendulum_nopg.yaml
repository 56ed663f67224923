# NOPG's own pendulum example (20 x 20 x {-2, 2} grid, gamma 0.97, method nopg): poem generate pendulum
# --config config/pendulum_nopg.yaml --grid 20x20x2 --out B, then poem fit B --config ... (docs/results.md).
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
