# Swing-up pendulum (gymnasium Pendulum-v1 dynamics), learned from the thesis's uniform grid
# (50 angles x 50 velocities x actions {-2, 0, 2} = 7500 one-step transitions).
# The thesis's exact setting is config/pendulum_thesis.yaml; this file is the one that learns:
# mixture of 70 components over (cos th, sin th, th_dot), gamma 0.98, dequantised grid actions, the sobol-64
# transition integral (64 moment-matched scrambled Sobol points, one set for every component; poem bench puts
# its gradient 2.5 / 7.5 degrees from the reference, against Monte Carlo-2000's 4.3 / 4.4, at 1/45 of the time),
# an ensemble of 3 mixtures (seeds) with the pessimistic objective mean - 1.0 * spread, and method: semi, the
# semi-gradient of POEM's closed-form critic (mean over the logged states of Q(s, pi(s)), Q held fixed).
# Over seeds 0-9 it clears -500 at 8 (seeds 0-5, 8, 9: -424 ... -458; seeds 6, 7: -1765, -597). The exact
# gradient (--method poem) on the same mixtures clears it at 6 (seeds 2 and 5 swing up a pump late, 6 and 7 fail
# as with the semi-gradient): the mixture values the upright pendulum at -222 where the truth is 0 (poem value --actor),
# so J-hat cannot tell an on-time swing-up from a late one (README, What it reaches).
/**:
  ros__parameters:
    method: semi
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
      integral: sobol-64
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
