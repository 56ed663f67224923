# Your robot with a truth: config/robot.yaml's learning sections on a MuJoCo model of the robot, so that
# `poem generate mujoco` can log episodes from it and `poem evaluate --references` can judge a learned actor
# against zero torque and an LQR on the true physics (docs/robots.md, "Judging an actor"). Filled in here for
# the shipped 2-joint reacher_arm; put your own MJCF (or URDF) under system.model and its joints below.
# Bags alone are enough to learn and deploy (config/robot.yaml); the model is what judging needs.
/**:
  ros__parameters:
    method: rollout
    system:
      name: mujoco
      model: reacher_arm        # an MJCF or URDF path, or a shipped model: reacher_arm, arm3_gravity, pusher_arm
      joints: [joint0, joint1]  # the model's joints of the state and the reward, in state order
      task: quadratic           # the reward below, on the model's state
      frame_skip: 2             # physics steps per control step: dt = the model's timestep x frame_skip
      dt: 0.02
      episode_steps: 50         # control steps of an episode the sim node runs
      # r = -Σ w (x' - target)² - Σ c u², paid on the state each step reaches; commands are limited to the
      # model's actuator ctrlrange (system.action_low/high are not read under mujoco)
      reward_target: [1.0, 0.5, 0.0, 0.0]
      reward_state_weights: [1.0, 1.0, 0.1, 0.1]
      reward_action_weights: [0.001, 0.001]
    data:
      episodes: 40              # poem generate mujoco: episodes x steps logged
      steps: 50
      # the box the logged episodes and the judged ones start in (positions, then velocities)
      initial_low: [0.5, 0.0, -0.1, -0.1]
      initial_high: [1.5, 1.0, 0.1, 0.1]
    behavior:
      kind: random              # what moves the arm in the log: random, noisy-energy (the expert, noisy), mixed
    evaluate:
      gym_episodes: 20          # poem evaluate: episodes, each from a start drawn in data.initial_low/high
      gym_steps: 50
    teleop:
      axes: [1, 3]              # the gamepad's Joy axis of each action (the teleop node), in command order
    gamma: 0.98
    initial_state:
      kind: data
    mixture:
      representation: auto
    rollout:
      components: [1, 3, 10, 30]
      horizon: auto
      starts: 64
      support_quantile: 0.01
      reward_focus: 3.0
      start: lqr
    policy:
      kind: linear
      gain_structure: full
      offset: true
    optimizer:
      lr: 0.001
      iterations: 50
