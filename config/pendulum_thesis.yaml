# The thesis's exact pendulum setting (raw states, gamma 0.95, Monte Carlo 2000), kept for reproduction;
# it does not swing up (docs/results.md).
/**:
  ros__parameters:
    system:
      name: pendulum
    gamma: 0.95
    initial_state:
      kind: fixed
      value: [3.141592653589793, 0.0]
    data:
      grid: [50, 50, 3]
    mixture:
      components: [100]
      covariance: block
      representation: raw
      dequantize: false
      action_floor: 'off'
    transition:
      integral: mc
      samples: 2000
    guard:
      holdout_fraction: 0.0
    policy:
      kind: mlp
      hidden: [50]
    optimizer:
      lr: 0.003
      iterations: 400
