# The thesis's exact pendulum setting (POEM.md §10): raw (th, th_dot) in the mixture, actions
# {-2, 0, 2} as logged, gamma 0.95, Monte-Carlo integral with 2000 fresh draws per component.
# Kept for reproduction: from hanging down it does not swing up (see README, "What it reaches").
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
