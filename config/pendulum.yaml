# Swing-up pendulum (gymnasium Pendulum-v1 dynamics), learned from the thesis's uniform grid
# (50 angles x 50 velocities x actions {-2, 0, 2} = 7500 one-step transitions).
# The thesis's exact setting is config/pendulum_thesis.yaml; this file is the one that learns:
# mixture of 70 components over (cos th, sin th, th_dot), gamma 0.98, dequantised grid actions, unscented integral,
# and an ensemble of 3 mixtures (seeds) with the pessimistic objective mean - 1.0 * spread.
# transition.integral: sobol-64 is far closer to the exact integral (poem bench) and, over seeds 0-5, clears -500
# in 4 (worst -571) against unscented's 3 (worst -921), at 4.6x the time a fit; not yet the default here
# (README, What it reaches).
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
    gamma: 0.98
    initial_state:
      kind: fixed
      value: [3.141592653589793, 0.0]
      low: [-3.141592653589793, -1.0]
      high: [3.141592653589793, 1.0]
    behavior:
      kind: random
      gain: [-1.0, -0.3]
      noise_std: 0.5
    data:
      grid: [50, 50, 3]
      episodes: 80
      steps: 200
      initial_low: [-3.141592653589793, -1.0]
      initial_high: [3.141592653589793, 1.0]
    mixture:
      components: [70]
      covariance: block
      representation: auto
      dequantize: true
      tol: 1.0e-6
    transition:
      integral: unscented
      samples: 2000
    guard:
      holdout_fraction: 0.0
      ensemble: 3
      pessimism: 1.0
    policy:
      kind: mlp
      hidden: [50]
      activation: relu
    optimizer:
      lr: 0.01
      iterations: 400
