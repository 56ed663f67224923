# The thesis's LQR (gamma 0.5, noisy-linear behaviour, 2000 x 20 steps) with a model whose gradient points
# the right way around K* (k 300, full covariances, Taylor integral, state reward experts, 3 mixtures). docs/results.md.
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
      components: [300]
      covariance: full
      reward_experts: state
    transition:
      integral: taylor
    guard:
      holdout_fraction: 0.0
      ensemble: 3
      density_weight: 0.3
      density_quantile: 0.05
    policy:
      kind: linear
      gain_structure: diagonal
    averager:
      input_guard: never
    optimizer:
      lr: 0.01
      iterations: 300
    gradcheck:
      gain_mean: [-1.2, -1.1]
      gain_std: [0.3, 0.3]
      policies: 40
    evaluate:
      value_grid: 11
