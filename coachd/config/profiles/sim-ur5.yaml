# The Universal Robots UR5 in MuJoCo at the e-Series RTDE rate: a joint-space
# reach. The base of ur5-rtde.
description: UR5 in MuJoCo, joint-space DMP, 500 Hz

robot:
  description: ur5              # example-robot-data's ur5_robot.urdf, frame "tool0"
  home: [0.0, -1.2, 1.5, -1.8, -1.57, 0.0]

driver:
  type: mujoco

loop:
  rate: 500

limits:
  velocity: 3.0
  acceleration: 15.0
  jerk: 500.0
  workspace: {min: [-1.0, -1.0, -0.1], max: [1.0, 1.0, 1.2]}

primitive:
  type: dmp
  space: joint
  n_basis: 10
  duration: 1.5
  initial: reach
  goal_offset: [0.4, -0.3, 0.3, 0.2, 0.3, 0.5]  # rad from home

task:
  kind: none

learner:
  coach: {error_magnitude: 0.05}

bus:
  robot: ur5
