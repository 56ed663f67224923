# Swing-up pendulum: averager POEM (method averager; its k_g, K, h, tau and H are rules from the data) learns from
# the thesis's 50 x 50 x 3 grid, random-policy episodes, NOPG's 800 grid and mixed logs. The mixture, transition and
# guard keys are those of --method semi / poem (k 70 over (cos, sin, th_dot), sobol-64, 3 mixtures).
# Measurements: docs/results.md.
/**:
  ros__parameters:
    method: averager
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
    averager:
      centres: 800
      neighbours: 8
    optimizer:
      lr: 0.01
      iterations: 200
