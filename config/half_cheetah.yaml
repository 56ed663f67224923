# gymnasium's HalfCheetah-v5 as a MuJoCo system (system.task half-cheetah: its own model file, frame skip, reward, termination and
# reset noise; equal to gymnasium's env step for step). The state is every joint's position and velocity; the
# root's position along the ground (rootx) is left out of the model and the actor's input, as gymnasium's
# observation leaves it out. poem generate gym HalfCheetah-v5 writes its D4RL-style logs; poem evaluate runs 10
# gymnasium-seeded episodes of 1000 steps (CORL's evaluation) and prints D4RL's normalised score.
# The learning sections (rollout from 200 000 logged transitions, branched from logged states) and their
# measurements: docs/results.md, "D4RL".
/**:
  ros__parameters:
    method: rollout
    system:
      name: mujoco
      task: half-cheetah
      model: ''
      frame_skip: 5
      dt: 0.05
      episode_steps: 1000
    gamma: 0.99
    initial_state:
      kind: data
    behavior:
      kind: random
    data:
      episodes: 10
      steps: 1000
    evaluate:
      gym_episodes: 10
      gym_steps: 1000
    mixture:
      representation: auto
      max_iter: 100
    policy:
      kind: mlp
      hidden: [64, 64]
    rollout:
      max_transitions: 200000
      components: [30]
      start_states: logged
      starts: 256
      horizon: 20
      start: zero
    optimizer:
      lr: 0.003
      iterations: 1000
