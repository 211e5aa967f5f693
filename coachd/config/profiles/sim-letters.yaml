# §6.1: a 3-DoF planar arm draws a letter (Hershey cursive) with a Cartesian
# ProMP through IK at 100 Hz; COACH alone, as in the paper. Another letter:
#   --set task.letter=c
description: 3-DoF planar arm draws a letter (the paper's §6.1), 100 Hz

robot:
  description: planar_3dof      # links 0.45, 0.35, 0.2 m
  # no home: the drawing arm's IK pose at the letter's start

driver:
  type: mujoco
  substeps: 20                  # 0.5 ms physics steps

loop:
  rate: 100                     # the letters' 10 ms sample grid

limits:
  velocity: 3.0
  acceleration: 30.0
  jerk: 1000.0
  workspace: {min: [0.25, -0.1, -0.1], max: [0.85, 0.5, 0.1]}  # the drawing area ± 0.3 m

primitive:
  type: promp
  space: cartesian
  n_basis: 30
  duration: 3.0
  initial: task                 # fitted to a noisy synthetic demonstration

task:
  kind: letter
  letter: a

learner:
  method: coach
  coach:
    error_magnitude: 0.05       # letter units (glyph height 1); 0.2 to reuse another letter
    credit_at_press: 0.0        # 1.0 moves the pen where it is too, but learns worse (docs/learning.md)

teacher:                        # like bench/letters.py's first participant
  feedback_probability: 0.8
  delay_min: 0.15
  delay_max: 0.25
  dead_band: 0.01
  wrong_sign_probability: 0.02

bus:
  robot: sim
