# The paper's headline experiment (§6.2.2): the iiwa 14 in MuJoCo holds a cup
# on a stick, a ball hangs from it on a string; a Cartesian ProMP of the
# rim's centre (the cup held upright by the IK) learns to toss the ball into
# the cup, by COACH + PI². The simulation publishes the ball's and the rim's
# positions as a motion-capture system would (`observation`, 120 Hz); the
# learner computes eq. 9-10 from them. `coachd demo --task ball-in-a-cup`
# runs it. The small cup: --set task.cup=small; from scratch:
# --set task.start=scratch.
description: KUKA LBR iiwa 14 in MuJoCo, ball-in-a-cup (cup, string, ball), 500 Hz

robot:
  description: iiwa14           # + stick, cup, string and ball (task.kind ball_in_cup)
  home: [0.0, -0.1597, 0.0, -1.5155, 0.0, 0.215, 0.0]  # the rim at (0.65, 0, 0.90), cup upright

driver:
  type: mujoco
  substeps: 1                   # 2 ms physics steps: a 3 m/s ball moves 6 mm, under the 8 mm wall

loop:
  rate: 500
  settle_time: 0.5              # s the cup holds still after the movement: a ball in flight lands

limits:
  velocity: [1.48353, 1.48353, 1.745329, 1.308997, 2.268928, 2.356194, 2.356194]  # the URDF's
  acceleration: 10.0
  jerk: 1000.0                  # rad/s³: at 200 (sim-iiwa's) Ruckig rounds the toss off (docs/ball_in_cup.md)
  # the rim's centre: the demonstrated swing (10 seeds: x 0.56-0.70, y -0.25-0.20, z 0.85-0.95 m)
  # with room for exploration and a few corrections, nothing more
  workspace: {min: [0.40, -0.45, 0.70], max: [0.90, 0.45, 1.15]}

primitive:
  type: promp
  space: cartesian
  n_basis: 36                   # 0.12 s apart: a correction at the catch leaves the toss alone
  duration: 4.2                 # s: the swing, the toss and the catch
  dt: 0.02                      # 50 Hz policy samples
  initial: task                 # the task's start (task.start)

task:
  kind: ball_in_cup
  cup: big
  start: demo

learner:
  method: hybrid
  exploration_std: 0.005        # m of the rim per weight: moves the landing ~7 cm rms, inside eq. 9's 1/sqrt(alpha) = 10 cm
  exploration: adapt            # then follows the roll-outs (PI²-CMA): widens from a still cup, narrows around a catch
  coach:
    error_magnitude: 0.05       # m: a press moves the cup by up to a cup's size
    delay_min: 0.35             # s: a choice reaction about a fast ball
    delay_max: 0.50
    delay_window: fixed

bus:
  robot: iiwa

telemetry:
  # one state per policy sample (50 Hz): the learner records one credit sample per state,
  # and COACH's credit buffer holds delay_max / dt + 2 of them — at 100 Hz it would span
  # only 0.27 s, short of the 0.35-0.50 s window, and no press could ever be credited
  state_rate: 50
