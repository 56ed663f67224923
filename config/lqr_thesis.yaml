# LQR of the thesis (POEM.md §10) with the thesis's k 70: x' = Ax + Bu, r = -(x'Qx + u'Ru), gamma 0.5,
# behaviour u = K_b x + N(0, 0.3^2) with K_b = diag(-1.2, -1.1), 2000 trajectories x 20 steps.
# Full covariances with the Taylor integral (thesis variant c; the dynamics are linear, so each component's
# linear expert is exact), GMR's linear reward experts, and the density guard, which stops the gain where the
# data ends. On gains straddling K* its gradient is 75 degrees off; config/lqr.yaml (k 300, reward experts
# in the state, 3 mixtures) is 25.2 / 29.9 / 18.8 degrees there at seeds 0 / 1 / 2 (README).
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
