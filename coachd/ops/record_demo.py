"""``coachd record-demo``: a person moves the arm, the joints are recorded at the control rate.

No daemon runs meanwhile (the driver is the recorder's), and nothing is
commanded on a real arm: the driver is configured but never activated, and
the robot is put into its own hand-guiding mode —

* UR (``ur_rtde``): teach mode (freedrive) through ur-rtde's control
  interface; the driver keeps feeding the RTDE watchdog;
* KUKA (``kuka_fri``): the arm is hand-guided on the robot side (the robot
  application's hand guiding) while the FRI session only monitors: the
  driver answers every monitoring message and never commands;
* CAN motors (``can_mit``): zero torque (Kp = Kd = 0), gravity
  compensated through the description's dynamics;
* MuJoCo: there is no hand, so a jog stands in for it, through the
  simulated servos: scripted — each ``--jog JOINT=RAD`` moves that joint by
  that much from home, all together over the recording (a min-jerk
  profile), as fast as the simulation runs — or from the keyboard
  (``--keyboard``, :mod:`coachd.ops.keyboard_jog`): a person jogs one joint
  at a time in real time and ends the recording with ``q``.

The samples (controller time, measured joints) are written as a
demonstration file (``coachd.learning.demo_file``): joint space, or the
tool's position through the forward kinematics (``--space cartesian``).
Stillness before the motion began and after it ended is trimmed, so
starting the recording and then the motion does not stretch the movement.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from coachd.config.loader import LoadedProfile
from coachd.config.primitive import AXES
from coachd.daemon.setup import SimSetup, sim_setup
from coachd.drivers.base import Driver, JointState
from coachd.drivers.mujoco_sim import MujocoDriver
from coachd.drivers.registry import open_driver
from coachd.errors import CoachdError
from coachd.learning.demo_file import DemonstrationMeta, save_demonstration
from coachd.learning.trajectory import Demonstration
from coachd.ops.keyboard_jog import KeyboardJog, show, terminal_keys

REST_SPEED = 0.01  # rad/s: slower than this on every joint is standing still
MIN_SAMPLES = 10


class RecordingError(CoachdError):
    """The recording could not be made, or holds no movement."""


@dataclass(frozen=True)
class Recorded:
    path: Path
    samples: int
    seconds: float
    trimmed: tuple[int, int]  # samples of stillness cut at the start and the end
    extent: np.ndarray  # per joint: max − min over the recording, rad


def _driver(setup: SimSetup) -> Driver:
    n = setup.robot.n_joints
    if setup.driver == "mujoco":
        return MujocoDriver(setup.robot, setup.loop.period, setup.mujoco, setup.initial_q)
    return open_driver(setup.driver, n_joints=n, period=setup.loop.period, **setup.driver_params)


def _jog_targets(setup: SimSetup, jog: dict[str, float], names: list[str]) -> np.ndarray:
    offset = np.zeros(setup.robot.n_joints)
    for name, rad in jog.items():
        if name not in names:
            raise RecordingError(f"--jog {name}=…: no joint {name!r} (joints: {', '.join(names)})")
        offset[names.index(name)] = rad
    return offset


def trim_stillness(q: np.ndarray, t: np.ndarray) -> tuple[int, int]:
    """First and one-past-last sample of the movement (one still sample kept on each side)."""
    speed = np.max(np.abs(np.diff(q, axis=0)), axis=1) / np.diff(t)
    moving = np.flatnonzero(speed > REST_SPEED)
    if moving.size == 0:
        raise RecordingError("the arm did not move during the recording: nothing to save")
    return int(moving[0]), int(moving[-1]) + 2


def record_demonstration(
    loaded: LoadedProfile,
    out: Path,
    *,
    duration: float,
    space: str = "joint",
    jog: dict[str, float] | None = None,
    keyboard: bool = False,
    stop: Callable[[], bool] = lambda: False,
) -> Recorded:
    setup = sim_setup(loaded, pace=True)
    kin = setup.robot.kinematics()
    period = setup.loop.period
    n_max = round(duration / period) + 1
    t = np.zeros(n_max)
    q = np.zeros((n_max, kin.n_joints))
    state = JointState.zeros(kin.n_joints)
    driver = _driver(setup)
    names = (
        driver.joint_names
        if isinstance(driver, MujocoDriver)
        else [f"q{i}" for i in range(kin.n_joints)]
    )
    simulated = isinstance(driver, MujocoDriver)
    listens = setup.driver == "kuka_fri"  # hand-guided on the robot side, FRI monitors
    hand_guide = getattr(driver, "hand_guide", None)
    if not (simulated or listens) and hand_guide is None:
        raise RecordingError(
            f"the {setup.driver} driver has no hand-guiding mode here yet: record on the "
            "robot's own pendant and load the CSV (docs/operations.md)"
        )
    if simulated and not jog and not keyboard:
        raise RecordingError(
            "in simulation there is no hand: jog the arm with --keyboard, or script the "
            "motion with --jog J=RAD"
        )
    if jog and keyboard:
        raise RecordingError("--jog scripts the motion, --keyboard jogs it by hand: one of them")
    if not simulated and (jog or keyboard):
        raise RecordingError("--jog and --keyboard jog a simulated arm; move a robot by hand")
    n = 0
    with contextlib.ExitStack() as stack:
        keys = stack.enter_context(terminal_keys()) if keyboard else None  # or refused here
        driver.configure()
        stack.callback(driver.shutdown)
        driver.read(state)
        home = state.q.copy()
        if simulated:
            driver.activate()
        elif hand_guide is not None:
            follow = getattr(driver, "follow_motion", None)
            if follow is not None:  # a torque-level drive: compensate gravity while free
                still = np.zeros(kin.n_joints)
                follow(still, still.copy(), kin.model)
            hand_guide(True)
            stack.callback(lambda: driver.health.faulted or hand_guide(False))
        if keys is not None:  # a person at the keyboard, in real time
            lower, upper = setup.limits.joint_lower, setup.limits.joint_upper
            jogger = KeyboardJog(
                names,
                home,
                kin.lower if lower is None else np.asarray(lower),
                kin.upper if upper is None else np.asarray(upper),
            )
            stop_now = stop
            stop = lambda: stop_now() or jogger.finished  # noqa: E731 — q or Enter ends it
        offset = _jog_targets(setup, jog or {}, names) if jog else None
        next_at = time.monotonic()
        next_status = next_at
        advance = getattr(driver, "advance", None)
        while n < n_max and not stop():
            driver.read(state)
            if driver.health.faulted:
                raise RecordingError(f"the robot faulted: {driver.health.faults[-1].message}")
            t[n] = state.t
            q[n] = state.q
            n += 1
            if offset is not None:  # scripted: as fast as the simulation runs
                u = min(n / (n_max - 1), 1.0)
                driver.write(home + offset * (10 - 15 * u + 6 * u * u) * u**3)
                continue
            now = time.monotonic()
            if keys is not None:
                jogger.feed(keys.read(), now)
                driver.write(jogger.step(period, now))
                if now >= next_status:
                    next_status = now + 0.1
                    show(jogger.status(state.q, n * period))
            elif advance is not None:
                advance()
            if listens:  # robot-clocked: the next read waits for the robot
                continue
            next_at += period
            pause = next_at - time.monotonic()
            if pause > 0:
                time.sleep(pause)
        if keys is not None:
            show(f"recorded {n * period:.1f} s\n")
    if n < MIN_SAMPLES:
        raise RecordingError(f"only {n} samples recorded")
    t, q = t[:n], q[:n]
    if np.any(np.diff(t) <= 0):  # a robot clock that repeated a stamp: the host's instead
        t = np.arange(n) * period
    first, end = trim_stillness(q, t)
    t, q = t[first:end] - t[first], q[first:end]
    if space == "cartesian":
        x = np.stack([kin.fk(row).copy() for row in q])
        dims = tuple(AXES[a] for a in setup.robot.task_axes)
        frame = setup.robot.frame
        meta = DemonstrationMeta(setup.robot.name, "cartesian", dims, 1 / period, frame, "m")
    else:
        x = q
        meta = DemonstrationMeta(setup.robot.name, "joint", tuple(names), 1 / period, None, "rad")
    try:
        path = save_demonstration(out, Demonstration(t, x), meta)
    except OSError as exc:
        raise RecordingError(f"{out}: cannot write it: {exc}") from None
    return Recorded(path, t.size, float(t[-1]), (first, n - end), np.ptp(q, axis=0))


def parse_jog(items: list[str]) -> dict[str, float]:
    out: dict[str, float] = {}
    for item in items:
        name, sep, value = item.partition("=")
        try:
            if not sep:
                raise ValueError
            out[name.strip()] = float(value)
        except ValueError:
            raise RecordingError(f"--jog {item!r}: JOINT=RAD, e.g. --jog q1=0.3") from None
    return out
