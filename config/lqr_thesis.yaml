# The thesis's LQR at the thesis's k 70 with GMR's linear reward experts (docs/results.md).
/**:
  ros__parameters:
    system:
      name: lqr
      dt: 1.0
      state_dim: 2
      action_dim: 2
      A: [1.2, 0.0, 0.0, 1.1]
      B: [1.0, 0.0, 0.0, 1.0]
      Q: [0.4, 0.0, 0.0, 0.8]
      R: [1.0, 0.0, 0.0, 1.0]
      episode_steps: 20
    gamma: 0.5
    initial_state:
      kind: uniform
      value: [0.0, 0.0]
      low: [-1.0, -1.0]
      high: [1.0, 1.0]
    behavior:
      kind: noisy-linear
      gain: [-1.2, 0.0, 0.0, -1.1]
      noise_std: 0.3
    data:
      episodes: 2000
      steps: 20
      initial_low: [-1.0, -1.0]
      initial_high: [1.0, 1.0]
    mixture:
      components: [70]
      covariance: full
    transition:
      integral: taylor
    guard:
      holdout_fraction: 0.0
      density_weight: 1.0
      density_quantile: 0.05
    policy:
      kind: linear
      gain_structure: diagonal
    optimizer:
      lr: 0.01
      iterations: 300
    gradcheck:
      gain_mean: [-1.2, -1.1]
      gain_std: [0.3, 0.3]
      policies: 40
    evaluate:
      value_grid: 11
