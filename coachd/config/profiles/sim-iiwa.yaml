# The KUKA LBR iiwa 14 R820 in MuJoCo at the FRI's fastest rate: a Cartesian
# reach executed through per-cycle inverse kinematics. The base of iiwa-fri.
description: KUKA LBR iiwa 14 in MuJoCo, Cartesian DMP through IK, 1 kHz

robot:
  description: iiwa14           # coachd/robots/descriptions/iiwa14.urdf, frame "flange"
  home: [0.0, 0.5, 0.0, -1.2, 0.0, 0.8, 0.0]

driver:
  type: mujoco

loop:
  rate: 1000

limits:
  velocity: [1.48353, 1.48353, 1.745329, 1.308997, 2.268928, 2.356194, 2.356194]  # the URDF's
  acceleration: 10.0
  jerk: 200.0
  workspace: {min: [-1.0, -1.0, 0.05], max: [1.0, 1.0, 1.4]}

primitive:
  type: dmp
  space: cartesian
  n_basis: 10
  duration: 1.0
  initial: reach
  goal_offset: [0.1, 0.15, -0.1]  # m from the flange at home

task:
  kind: none                    # no learning task yet: roll-outs repeat the reach

learner:
  coach: {error_magnitude: 0.05}

bus:
  robot: iiwa
