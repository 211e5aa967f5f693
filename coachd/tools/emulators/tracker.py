"""A motion-capture system for ball-in-a-cup on an arm that does not simulate the ball.

``coachd emulate tracker --profile iiwa-fri-ball-in-cup`` stands in for the
lab's OptiTrack and its bus bridge when the arm is the FRI emulator (or the
plain MuJoCo arm of ``sim-iiwa-ball-in-cup``): it simulates the cup, the
string and the ball in MuJoCo (the toy of :mod:`coachd.robots.ball_in_cup`),
with the arm — and so the cup — kinematically following the joints the
daemon *measured*, read from its ``state`` stream, and publishes the
tracked ball, rim and string anchor as ``observation`` messages at 120 Hz,
best effort, exactly what a motion-capture bridge sends (docs/protocol.md).
The learner treats it as it treats any tracker. With ``bus.security`` it
logs in as ``<robot>-tracker``, as a lab's bridge does: the only identity
besides the daemon that the access control lets put ``observation``.

How the arm is followed. States arrive at the profile's ``telemetry.state_rate``
(50 Hz for ball-in-a-cup), stamped with the daemon's wall clock. The
simulation runs ``lag`` seconds behind the wall clock (two state periods
and a margin for the bus), so that every instant it simulates lies between
two states it already holds; the joints are interpolated there by a cubic
Hermite curve through the neighbouring states (Catmull-Rom tangents), which
gives the ball smooth joint velocities rather than a jerk at every state.
Each frame is stamped with the instant it shows (``captured_at``), not the
instant it is sent, as a tracker stamps exposures: the learner maps frames
onto the roll-out with the daemon's own clock. Late states are held at the
newest one. A simulation that fell behind (the machine was busy) catches up
in a burst, its frames still stamped with the instants they show; one that
fell more than ``MAX_BEHIND`` behind jumps to the present, and the ball —
whose flight it can no longer know — is reported occluded until the next
roll-out steadies it.

The ball is steadied — hung at rest under the cup — at the start of every
roll-out (a state that begins executing), as a person in the lab does
before each try, and when the tracker starts.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections import deque
from dataclasses import dataclass

import mujoco
import numpy as np
from numpy.typing import NDArray

from coachd.bus.messages import Observation, State
from coachd.drivers.mujoco_ball_in_cup import MOCAP_RATE, TRACKED_BODIES
from coachd.errors import ParameterError
from coachd.robots.ball_in_cup import BallInCupModel, BallInCupRobot

FloatArray = NDArray[np.float64]
BUS_MARGIN = 0.03  # s: how late a state may arrive over the bus and still be in time
MAX_STATES = 128  # states kept for the interpolation: 2.5 s at 50 Hz
MAX_BEHIND = 1.0  # s: further behind than this, the simulation jumps to the present


@dataclass(frozen=True)
class Sample:
    stamp: float  # the daemon's wall clock, s
    q: FloatArray
    executing: bool


class JointFollower:
    """The measured joints at any recent instant: Hermite curves through the states."""

    def __init__(self) -> None:
        self.states: deque[Sample] = deque(maxlen=MAX_STATES)

    def add(self, st: State) -> None:
        if self.states and st.stamp <= self.states[-1].stamp:
            return  # an older or repeated state (reordered on the bus): the newer one counts
        self.states.append(Sample(st.stamp, np.array(st.q, dtype=float), bool(st.executing)))

    @property
    def newest(self) -> float:
        return self.states[-1].stamp if self.states else -np.inf

    def _tangent(self, i: int) -> FloatArray:
        s = self.states
        lo, hi = max(i - 1, 0), min(i + 1, len(s) - 1)
        if hi == lo:
            return np.zeros_like(s[i].q)
        return (s[hi].q - s[lo].q) / (s[hi].stamp - s[lo].stamp)

    def at(self, t: float) -> tuple[FloatArray, FloatArray, bool]:
        """Joints, joint velocities and the executing flag at wall clock ``t``."""
        s = self.states
        if t >= s[-1].stamp or len(s) == 1:  # no newer state yet: held
            return s[-1].q.copy(), np.zeros_like(s[-1].q), s[-1].executing
        if t <= s[0].stamp:
            return s[0].q.copy(), np.zeros_like(s[0].q), s[0].executing
        i = len(s) - 2
        while s[i].stamp > t:
            i -= 1
        a, b = s[i], s[i + 1]
        h = b.stamp - a.stamp
        u = (t - a.stamp) / h
        ma, mb = self._tangent(i) * h, self._tangent(i + 1) * h
        u2, u3 = u * u, u * u * u
        h00, h10, h01, h11 = 2 * u3 - 3 * u2 + 1, u3 - 2 * u2 + u, 3 * u2 - 2 * u3, u3 - u2
        d00, d10, d01, d11 = 6 * u2 - 6 * u, 3 * u2 - 4 * u + 1, 6 * u - 6 * u2, 3 * u2 - 2 * u
        q = h00 * a.q + h10 * ma + h01 * b.q + h11 * mb
        qd = (d00 * a.q + d10 * ma + d01 * b.q + d11 * mb) / h
        return q, qd, a.executing


class TrackerEmulator:
    """The toy in MuJoCo behind the measured arm; frames of the tracked points at ``rate``."""

    def __init__(self, robot: BallInCupRobot, rate: float = MOCAP_RATE, lag: float = 0.07):
        if not rate > 0 or not lag > 0:
            raise ParameterError("the tracker's rate and lag must be > 0")
        self.toy = BallInCupModel(robot.toy, robot)
        self.rate = float(rate)
        self.lag = float(lag)
        self.follower = JointFollower()
        self.frame = 0
        self.steadied = 0  # times the ball was hung at rest (the tracker's start, each roll-out)
        self.jumps = 0  # times the simulation fell behind and jumped to the present
        self._t: float | None = None  # wall clock the simulation shows
        self._next_frame = 0.0
        self._executing = False
        self.positions = np.zeros((len(TRACKED_BODIES), 3))
        self.tracked = np.ones(len(TRACKED_BODIES), dtype=bool)

    def on_state(self, st: State) -> None:
        self.follower.add(st)

    def _steady(self, q: FloatArray) -> None:
        self.toy.reset(q)
        self.tracked[0] = True
        self.steadied += 1

    def advance(self, now: float) -> list[Observation]:
        """Simulate up to ``now − lag``; the frames that fell due on the way."""
        f = self.follower
        if not f.states:
            return []
        target = now - self.lag
        toy, dt = self.toy, self.toy.dt
        if self._t is None or target - self._t > MAX_BEHIND:
            q, _, self._executing = f.at(target)
            if self._t is None:  # the tracker starts: the ball hangs at rest
                self._steady(q)
            else:
                self.jumps += 1
                self.toy.reset(q)
                self.tracked[0] = False  # the ball's flight was missed: occluded, not made up
            self._t = target
            self._next_frame = target
        frames: list[Observation] = []
        m, d = toy.model, toy.data
        while self._t + dt <= target:
            t = self._t + dt
            q, qd, executing = f.at(t)
            if executing and not self._executing:  # a roll-out begins: the ball steadied
                self._steady(q)
            self._executing = executing
            d.qpos[toy.arm_qadr] = q
            d.qvel[toy.arm_dadr] = qd
            mujoco.mj_step(m, d)
            self._t = t
            if t >= self._next_frame:
                self._next_frame = max(self._next_frame + 1.0 / self.rate, t)
                frames.append(self._capture(t, q))
        return frames

    def _capture(self, t: float, q: FloatArray) -> Observation:
        toy, d = self.toy, self.toy.data
        d.qpos[toy.arm_qadr] = q  # the arm where it was measured, the ball where it flew
        mujoco.mj_kinematics(toy.model, d)
        self.positions[0] = toy.ball()
        self.positions[1] = toy.rim()
        self.positions[2] = d.site_xpos[toy.anchor_site]
        self.frame += 1
        return Observation(
            frame=self.frame,
            captured_at=t,
            bodies=TRACKED_BODIES,
            positions=self.positions.copy(),
            tracked=self.tracked.copy(),
        )


def add_parser(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    from coachd.config.cli import add_profile_args

    p = sub.add_parser(
        "tracker",
        help="a motion-capture system for ball-in-a-cup: ball and string in MuJoCo behind the "
        "measured arm, observation messages at 120 Hz",
    )
    add_profile_args(p)
    p.add_argument(
        "--bus",
        default=None,
        metavar="ENDPOINT",
        help="the daemon's Zenoh endpoint (default: the profile's bus.endpoint, else "
        "$COACHD_BUS, else tcp/127.0.0.1:17447)",
    )
    p.add_argument("--rate", type=float, default=MOCAP_RATE, help="frames per second")
    p.add_argument(
        "--lag",
        type=float,
        default=None,
        help="s the simulation runs behind the wall clock (default: two state periods "
        f"+ {BUS_MARGIN:g} s)",
    )
    p.add_argument("--duration", type=float, default=None, help="stop after S seconds")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from coachd.bus.session import open_bus
    from coachd.config.cli import profile_from_args
    from coachd.config.errors import Problem, ProfileError
    from coachd.daemon.setup import bus_dims, sim_setup
    from coachd.launch.signals import interrupt_on_signals
    from coachd.wiring import bus_config

    loaded = profile_from_args(args)
    setup = sim_setup(loaded, pace=False)
    robot = setup.robot
    if not isinstance(robot, BallInCupRobot):
        kind = loaded.profile.task.kind
        why = f"{kind!r}: the tracker emulator tracks ball-in-a-cup (kind ball_in_cup)"
        raise ProfileError([Problem(str(loaded.path), "task.kind", why)])
    state_rate = min(loaded.profile.telemetry.state_rate, loaded.profile.loop.rate)
    lag = args.lag if args.lag is not None else 2.0 / state_rate + BUS_MARGIN
    tracker = TrackerEmulator(robot, args.rate, lag)
    period = 1.0 / (2 * args.rate)  # wake twice per frame: each frame leaves on time
    with (
        interrupt_on_signals(),
        open_bus(bus_config(loaded.profile, args.bus), "tracker", bus_dims(setup)) as bus,
    ):
        bus.publisher(Observation)
        box = bus.inbox(State, capacity=256)
        end = None if args.duration is None else time.monotonic() + args.duration
        sent = 0
        try:
            while end is None or time.monotonic() < end:
                for st in box.poll():
                    tracker.on_state(st)
                for obs in tracker.advance(time.time()):
                    bus.send(obs)
                    sent += 1
                time.sleep(period)
        except KeyboardInterrupt:
            pass
        report = {
            "frames": sent,
            "states": len(tracker.follower.states),
            "steadied": tracker.steadied,
            "jumps": tracker.jumps,
            "lag": lag,
        }
    json.dump(report, sys.stdout)
    sys.stdout.write("\n")
    return 0
