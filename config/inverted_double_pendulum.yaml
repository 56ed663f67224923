# gymnasium's InvertedDoublePendulum-v5 as a MuJoCo system: cart slider + two hinges (state: 3 positions, 3
# velocities), one actuator in [-1, 1], five 0.01 s physics steps a control step, gymnasium's reward (10 alive - tip
# distance - joint speeds) and termination (tip at or below 1 m). poem evaluate runs gymnasium-seeded episodes in
# the model (equal to gymnasium's own env to 1e-9). Measurements: docs/results.md, "MuJoCo".
/**:
  ros__parameters:
    method: averager
    system:
      name: mujoco
      task: inverted-double-pendulum
      model: ''
      frame_skip: 5
      dt: 0.05
      episode_steps: 1000
    gamma: 0.98
    initial_state:
      kind: data
    behavior:
      kind: noisy-energy
      noise_std: 0.1
      slip: 0.02
    data:
      episodes: 40
      steps: 200
    evaluate:
      gym_episodes: 20
      gym_steps: 1000
    mixture:
      representation: auto
    averager:
      centres: 3000
    policy:
      kind: linear
      gain_structure: full
    optimizer:
      lr: 0.003
      iterations: 200
