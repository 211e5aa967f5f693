# sim-ur5 on a UR e-Series controller (or `coachd emulate ur`) over RTDE.
extends: sim-ur5
description: UR5 over RTDE (servoJ at 500 Hz)

driver:
  type: ur_rtde
  host: 127.0.0.1               # the controller's address
  controller: e-series          # 500 Hz; a CB3 allows 125
  lookahead: 0.1                # servoJ: s
  gain: 300

loop:
  rate: 500
