# The starting point for any robot: fill in the system section (your joints, limits and reward), record
# episodes of any behaviour, `poem fit BAGS --config config/robot.yaml --out RUN`. The learning sections below
# (method rollout: policy search through rollouts of the mixture's local linear dynamics, held to the data's
# support, from an LQR on the learned model) are the ones the arm suite measures unchanged on a 2-joint reacher,
# a 3-link arm under gravity and a 7-joint arm (docs/results.md, "Robots with many joints"; `poem bench arms`).
/**:
  ros__parameters:
    method: rollout
    system:
      name: robot
      # JointState names, in state order; the state is each field over every joint
      joints: [joint_1, joint_2]
      state_fields: [position, velocity]
      angle_joints: []          # continuous joints (no limits): (cos, sin) in the model
      action_low: [-1.0, -1.0]  # one per actuator, in command order
      action_high: [1.0, 1.0]
      state_low: [-3.0, -3.0, -5.0, -5.0]   # the box an actor is checked on before it is served
      state_high: [3.0, 3.0, 5.0, 5.0]
      dt: 0.05
      # r = -Σ w (x - target)² - Σ c u² (or a reward topic: topics.reward)
      reward_target: [0.0, 0.0, 0.0, 0.0]
      reward_state_weights: [1.0, 1.0, 0.1, 0.1]
      reward_action_weights: [0.001, 0.001]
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
