"""Ball-in-a-cup on the iiwa 14 (paper §6.2.2, eq. 9–10).

* **Policy**: a ProMP (eq. 4) of the end effector's Cartesian position —
  the paper's "the policy computes the trajectory of the end effector" —
  where the end effector is the cup: the centre of its rim (x, y, z), a
  fixed offset from the flange (the stick). 36 basis functions over 4.2 s.
* **Orientation held**: the cup stays upright (its axis vertical, the rim
  horizontal). Eq. 9–10 are written for a horizontal rim plane, and a
  tilted cup would spill the ball; the rotation about the cup's own axis is
  left free (:class:`UprightCupIK`), since a round cup turned about its
  axis is the same cup — this leaves the 7-DoF arm two redundant degrees of
  freedom and lets a lateral swing come from the base joint. A teacher's
  "a bit more left" moves the cup exactly that way.
* **Execution**: per policy sample (50 Hz) inverse kinematics of the rim
  position with the cup upright (damped least squares seeded with the
  previous sample's joints, a null-space pull to the start posture); between
  samples cubic Hermite joint targets, followed at the physics rate by a
  motion filter that bounds joint acceleration (10 rad/s², the sim-iiwa
  profile's) and speed (the URDF's) as the daemon's Ruckig filter does; the
  executed joints are prescribed to MuJoCo (:mod:`coachd.robots.ball_in_cup`).
  After the movement the arm is commanded to hold still for ``settle``
  seconds so that a ball in flight lands.
* **Observations**: what a motion-capture system reports — the ball's and the
  rim's positions with time stamps at ``mocap_rate`` (120 Hz, an OptiTrack
  default); the cost and the catch are computed from them only, so a lab's
  tracker can stand in for the simulation (:func:`ball_path_from_frames`
  reads the bus's ``observation`` frames).
* **Cost** (−1 × reward, as the paper): at the first moment t_c the ball
  crosses the rim plane going down, eq. 9 exp(−α((x_c−x_b)² + (y_c−y_b)²));
  if the ball never reaches the rim plane, eq. 10 (z_b − z_c)/(l_s + l_c)
  at its highest point t_h. Both moments are found between samples (linear
  interpolation of the crossing, a parabola through the three samples
  around the highest one — exact for a ball in free flight), so the same
  movement costs the same at any sampling rate. The cost goes on the policy's
  last sample: eq. 9-10 are one number for the whole movement (eq. 10 is a
  maximum over it, and what comes after t_c or t_h can still change it — a
  higher swing, an earlier crossing), so PI² weighs every step by the
  roll-out's outcome. A ball that rose above the rim but had not come down by
  the end of the recording scores 0 (the boundary of both terms).
* **Catch**: a separate event, the ball inside the cup at the end of the
  recording (centre within the inner radius and below the rim).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from functools import cached_property
from typing import Literal, Protocol

import mujoco
import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from coachd.errors import ParameterError
from coachd.learning.promp import ProMP
from coachd.learning.tasks.base import CostBreakdown, Task
from coachd.learning.trajectory import Trajectory
from coachd.robots.ball_in_cup import (
    CUPS,
    BallInCupModel,
    ToyParams,
    flange_to_rim,
    upright_tool_task,
)
from coachd.robots.models import iiwa14

FloatArray = NDArray[np.float64]

#: how the hybrid judges a correction before it spends a guided roll-out on it: against
#: what PS's own roll-outs gain, not 1 % of the cost (HybridConfig.gain_reference). Eq.
#: 9-10's cost is signed (−1…1), with no natural zero, and near a still policy eq. 10 is
#: second-order flat — the ball rises ~ Lθ²/2 for a swing θ — so a press that starts a
#: swing gains 0.01-0.4 % (measured from scratch, docs/ball_in_cup.md)
GAIN_REFERENCE: Literal["relative", "exploration"] = "exploration"
#: what PI²-CMA adapts its exploration from (LearnerSettings.adapt_from): every sample,
#: the human-guided ones included. From the noise-explored ones alone the hybrid, whose
#: guided roll-outs are often a batch's best, narrows its exploration later than PS
#: alone (demonstration, big cup, 10 seeds: executed roll-outs reliable from a median
#: of 46 against 36.5 with "all"; bench/ball_in_cup_probes.py). PS alone has no guided
#: samples: the same either way
ADAPT_FROM: Literal["explored", "all"] = "all"
#: rim centre at the start of the movement (world, m): in front of the robot,
#: high enough that the hanging ball (0.51 m below the rim) swings freely
START_RIM = (0.65, 0.0, 0.90)
#: bandwidth of the simulated motion filter's tracking (rad/s): ~8 Hz, critically damped
TRACKING_OMEGA = 50.0
#: posture the IK starts from and is pulled toward in its null space
SEED_POSTURE = (0.0, 0.6, 0.0, -1.3, 0.0, -0.6, 0.0)


# --------------------------------------------------------------------------- cost


@dataclass(frozen=True)
class BallPath:
    """Tracked positions of one roll-out: what a mocap system streams.

    ``t`` in seconds from the start of the movement, ``ball`` and ``rim``
    ``(n, 3)`` in metres (the rim's centre), ``rim_hits`` the times the ball
    touched the cup's wall (the simulation knows; with a tracker, a jump of
    the ball's velocity near the rim gives it).
    """

    t: FloatArray
    ball: FloatArray
    rim: FloatArray
    rim_hits: FloatArray = field(default_factory=lambda: np.zeros(0))

    def __post_init__(self) -> None:
        n = self.t.shape[0]
        if self.t.ndim != 1 or n < 3 or np.any(np.diff(self.t) <= 0):
            raise ParameterError("a ball path needs >= 3 strictly increasing time stamps")
        for name in ("ball", "rim"):
            a = getattr(self, name)
            if a.shape != (n, 3) or not np.all(np.isfinite(a)):
                raise ParameterError(f"ball path: {name} must be finite, shape ({n}, 3)")

    def resampled(self, rate: float) -> BallPath:
        """The same path at another sampling rate (linear interpolation)."""
        t = np.arange(self.t[0], self.t[-1] + 1e-12, 1.0 / rate)

        def interp(a: FloatArray) -> FloatArray:
            return np.stack([np.interp(t, self.t, a[:, k]) for k in range(3)], axis=1)

        return BallPath(t, interp(self.ball), interp(self.rim), self.rim_hits)


#: names of the tracked bodies in observation messages (a lab's tracker is configured so)
BALL_BODY = "ball"
RIM_BODY = "cup_rim"


class TrackedFrame(Protocol):
    """One tracker frame: what :class:`coachd.bus.messages.Observation` offers."""

    @property
    def captured_at(self) -> float: ...

    def position(self, body: str) -> FloatArray | None: ...


def ball_path_from_frames(frames: Iterable[TrackedFrame], t0: float) -> BallPath:
    """The ball path of a roll-out from tracker frames; ``t0`` = wall clock of its start.

    Frames in any order, repeated or with the ball or the rim occluded are
    handled: sorted, de-duplicated by time, occluded frames left out (the
    cost interpolates across the gap).
    """
    seen: dict[float, tuple[FloatArray, FloatArray]] = {}
    for f in frames:
        ball, rim = f.position(BALL_BODY), f.position(RIM_BODY)
        if ball is not None and rim is not None:
            seen[float(f.captured_at) - t0] = (np.asarray(ball, float), np.asarray(rim, float))
    if len(seen) < 3:
        raise ParameterError(
            f"need >= 3 frames with both {BALL_BODY!r} and {RIM_BODY!r} tracked, got {len(seen)}"
        )
    t = np.array(sorted(seen))
    return BallPath(t, np.array([seen[k][0] for k in t]), np.array([seen[k][1] for k in t]))


@dataclass(frozen=True)
class Outcome:
    """What happened in one roll-out, from its ball path."""

    reward: float  # eq. 9 or eq. 10
    term: str  # "rim_crossing" (eq. 9) | "height" (eq. 10) | "in_flight"
    event_time: float  # t_c, t_h, or the end of the recording
    miss: FloatArray  # (x_c − x_b, y_c − y_b) at t_c; zeros otherwise
    peak_height: float  # max (z_b − z_c), m
    caught: bool

    @property
    def cost(self) -> float:
        return -self.reward


def rim_crossing(path: BallPath) -> tuple[float, FloatArray] | None:
    """First downward crossing of the rim plane: (t_c, x_c − x_b at t_c), interpolated."""
    h = path.ball[:, 2] - path.rim[:, 2]
    down = np.nonzero((h[:-1] > 0.0) & (h[1:] <= 0.0))[0]
    if down.size == 0:
        return None
    i = int(down[0])
    s = h[i] / (h[i] - h[i + 1])
    t = path.t[i] + s * (path.t[i + 1] - path.t[i])
    rel = path.rim[:, :2] - path.ball[:, :2]
    return float(t), rel[i] + s * (rel[i + 1] - rel[i])


def highest_point(path: BallPath) -> tuple[float, float]:
    """(t_h, max z_b − z_c): the highest sample refined by a parabola through its neighbours."""
    h = path.ball[:, 2] - path.rim[:, 2]
    i = int(np.argmax(h))
    if 0 < i < h.size - 1:
        t0, t1, t2 = path.t[i - 1 : i + 2]
        h0, h1, h2 = h[i - 1 : i + 2]
        # parabola through three (possibly unevenly spaced) points
        denom = (t0 - t1) * (t0 - t2) * (t1 - t2)
        a = (t2 * (h1 - h0) + t1 * (h0 - h2) + t0 * (h2 - h1)) / denom
        b = (t2 * t2 * (h0 - h1) + t1 * t1 * (h2 - h0) + t0 * t0 * (h1 - h2)) / denom
        if a < 0:
            tv = -b / (2 * a)
            if t0 <= tv <= t2:
                c = h1 - a * t1 * t1 - b * t1
                return float(tv), float(a * tv * tv + b * tv + c)
    return float(path.t[i]), float(h[i])


def is_caught(path: BallPath, cup_inner_radius: float, cup_depth: float) -> bool:
    """Ball inside the cup at the end: within the inner radius, below the rim, above the bottom."""
    rel = path.ball[-1] - path.rim[-1]
    radial = float(np.hypot(rel[0], rel[1]))
    return radial < cup_inner_radius and -cup_depth - 0.01 < rel[2] < 0.0


def outcome(path: BallPath, *, alpha: float, hanging_distance: float, cup: ToyParams) -> Outcome:
    """Eq. 9 at the downward rim crossing, else eq. 10 at the highest point (rate-independent)."""
    t_h, peak = highest_point(path)
    caught = is_caught(path, cup.cup.inner_radius, cup.cup.depth)
    crossing = rim_crossing(path)
    if crossing is not None:
        t_c, miss = crossing
        reward = float(np.exp(-alpha * float(miss @ miss)))
        return Outcome(reward, "rim_crossing", t_c, miss, peak, caught)
    if peak > 0.0:  # above the rim, not down again when the recording stopped
        return Outcome(0.0, "in_flight", float(path.t[-1]), np.zeros(2), peak, caught)
    return Outcome(peak / hanging_distance, "height", t_h, np.zeros(2), peak, caught)


# --------------------------------------------------------------------------- IK


class UprightCupIK:
    """Joint positions that put the rim centre at a position with the cup upright.

    Five constraints: the rim's position (3) and the cup's axis vertical (2);
    the rotation about the cup's own axis is left free, since a round cup
    is the same cup turned about its axis — the iiwa keeps two redundant
    degrees of freedom, and a lateral swing can come from the base joint
    turning the whole arm. Damped least squares seeded with the previous
    sample's joints (one or two iterations suffice), with a small null-space
    pull toward the seed posture so the elbow does not drift.
    """

    def __init__(self, rim_offset: FloatArray, frame: str = "flange"):
        self.model = pin.buildModelFromXML(iiwa14().urdf)
        self.data = self.model.createData()
        self.fid = self.model.getFrameId(frame)
        self.offset = np.asarray(rim_offset, dtype=float)  # rim centre in the flange frame
        self.axis = -np.array([1.0, 0.0, 0.0])  # cup axis in the flange frame (−x_flange)
        self.lower = np.array(self.model.lowerPositionLimit)
        self.upper = np.array(self.model.upperPositionLimit)
        self.velocity_limit = np.array(self.model.velocityLimit)
        self.rest = np.array(SEED_POSTURE)
        self._damping = 1e-6 * np.eye(5)

    def _task(self, q: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Rim position, cup axis (world), and the 5×7 task Jacobian at ``q``."""
        return upright_tool_task(self.model, self.data, self.fid, self.offset, self.axis, q)

    def rim(self, q: FloatArray) -> FloatArray:
        return self._task(q)[0]

    def solve(
        self, position: FloatArray, seed: FloatArray, *, iterations: int = 3, tol: float = 1e-6
    ) -> tuple[FloatArray, float]:
        q = np.array(seed, dtype=float)
        err = np.inf
        for it in range(iterations + 1):
            rim, axis, jac = self._task(q)
            # axis × up = (a_y, −a_x, 0): the small rotation that sets the axis upright
            e = np.array([*(position - rim), axis[1], -axis[0]])
            err = float(np.linalg.norm(e))
            if err < tol or it == iterations:
                break
            pinv = jac.T @ np.linalg.inv(jac @ jac.T + self._damping)
            pull = self.rest - q
            dq = pinv @ (e - 0.2 * (jac @ pull)) + 0.2 * pull
            q = np.minimum(np.maximum(q + dq, self.lower), self.upper)
        return q, err

    def joint_velocity(
        self, q: FloatArray, rim_velocity: FloatArray, null_velocity: FloatArray
    ) -> FloatArray:
        """q̇ = J⁺ [ẋ; 0, 0] + N q̇_null: the task part exact, the redundant part from the IK path."""
        jac = self._task(q)[2]
        pinv = jac.T @ np.linalg.inv(jac @ jac.T + 1e-8 * np.eye(5))
        twist = np.concatenate([rim_velocity, np.zeros(2)])
        return pinv @ twist + null_velocity - pinv @ (jac @ null_velocity)


# --------------------------------------------------------------------------- simulation


@dataclass
class LimitUse:
    """What a roll-out asked of the arm and how closely the limited arm followed.

    ``velocity`` and ``acceleration`` are the largest joint speed and
    acceleration the policy *asked for*, as fractions of the limits; the
    executed motion never exceeds them (the motion filter clips), and
    ``tracking`` is the largest joint lag that clipping caused, rad.
    """

    velocity: float = 0.0
    acceleration: float = 0.0
    ik_error: float = 0.0
    tracking: float = 0.0


class BallInCupSimulation:
    """Steps the toy in lock-step with the policy's samples (COACH changes w mid-way)."""

    def __init__(self, task: BallInCupTask):
        self.task = task
        self.toy = BallInCupModel(task.toy)
        self.ik = task.ik
        self.substeps = max(1, round(task.dt / self.toy.dt))
        self._h = task.dt / self.substeps
        s = np.arange(1, self.substeps + 1) / self.substeps
        # Hermite basis (h00, h10, h01, h11) and its derivatives in s, per substep
        self._hermite = np.stack(
            [2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s, -2 * s**3 + 3 * s**2, s**3 - s**2],
            axis=1,
        )
        self._hermite_d = np.stack(
            [6 * s**2 - 6 * s, 3 * s**2 - 4 * s + 1, -6 * s**2 + 6 * s, 3 * s**2 - 2 * s], axis=1
        )
        self._hermite_dd = np.stack([12 * s - 6, 6 * s - 4, 6 - 12 * s, 6 * s - 2], axis=1)

    def begin(self, first: FloatArray | None = None) -> None:
        """Arm at the movement's first sample (the start pose if None), the ball hanging still."""
        self.q0 = self.task.start_joints.copy()
        if first is not None:
            self.q0 = self.ik.solve(first, self.q0, iterations=50)[0]
        self.toy.reset(self.q0)
        self.q_prev = self.q0.copy()
        self.qd_prev = np.zeros(7)
        self.q_exec = self.q0.copy()
        self.qd_exec = np.zeros(7)
        self.t = 0.0
        self.samples_t: list[float] = [0.0]
        self.samples_ball: list[FloatArray] = [self.toy.ball().copy()]
        self.samples_rim: list[FloatArray] = [self.toy.rim().copy()]
        self.hits: list[float] = []
        self.limits = LimitUse()
        self.joints: list[FloatArray] = [self.q0.copy()]
        self._started = False

    def step_to(self, x: FloatArray, xd: FloatArray) -> None:
        """Move the rim to the next policy sample ``x`` (velocity ``xd``)."""
        if not self._started:  # sample 0 is the start; the arm is already there
            self._started = True
            return
        q, err = self.ik.solve(x, self.q_prev)
        qd = self.ik.joint_velocity(q, xd, (q - self.q_prev) / self.task.dt)
        self._advance(q, qd, err)

    def hold(self, duration: float) -> None:
        """Command the last sample's joints at rest for ``duration`` seconds."""
        q, zero = self.q_prev.copy(), np.zeros(7)
        for _ in range(round(duration / self.task.dt)):
            self._advance(q, zero, 0.0)

    def _advance(self, q: FloatArray, qd: FloatArray, err: float) -> None:
        """Physics steps to the next sample: Hermite target, limited tracking, MuJoCo step."""
        toy, dt, h = self.toy, self.task.dt, self._h
        lim = self.limits
        lim.ik_error = max(lim.ik_error, err)
        # cubic Hermite between the samples (positions and velocities), all substeps at once
        ends = np.stack([self.q_prev, dt * self.qd_prev, q, dt * qd])  # (4, 7)
        qs = self._hermite @ ends
        vs = (self._hermite_d @ ends) / dt
        acc = (self._hermite_dd @ ends) / (dt * dt)
        vmax, amax = self.ik.velocity_limit, self.task.acceleration_limit
        lim.velocity = max(lim.velocity, float(np.max(np.abs(vs) / vmax)))
        lim.acceleration = max(lim.acceleration, float(np.max(np.abs(acc))) / amax)
        model, data, qadr, dadr = toy.model, toy.data, toy.arm_qadr, toy.arm_dadr
        qe, ve = self.q_exec, self.qd_exec
        kp, kd = TRACKING_OMEGA**2, 2.0 * TRACKING_OMEGA
        at_rest = not np.any(ve) and not np.any(qd) and np.array_equal(qe, q)
        lag = np.empty((self.substeps, 7))
        for k in range(self.substeps):
            if not at_rest:
                # the motion filter: track the target with bounded acceleration and speed
                a = acc[k] + kp * (qs[k] - qe) + kd * (vs[k] - ve)
                a = np.minimum(np.maximum(a, -amax), amax)
                ve = np.minimum(np.maximum(ve + a * h, -vmax), vmax)
                qe = qe + ve * h
                lag[k] = qs[k] - qe
            data.qpos[qadr] = qe
            data.qvel[dadr] = ve
            mujoco.mj_step(model, data)
            if data.ncon and toy.rim_contact():
                self.hits.append(self.t + (k + 1) * h)
        if not at_rest:
            lim.tracking = max(lim.tracking, float(np.abs(lag).max()))
        else:
            ve = np.zeros(7)
        self.q_exec, self.qd_exec = qe, ve
        self.t += dt
        self.q_prev, self.qd_prev = q.copy(), qd.copy()
        self.joints.append(qe.copy())
        data.qpos[qadr] = qe
        data.qvel[dadr] = ve
        mujoco.mj_kinematics(model, data)
        self.samples_t.append(self.t)
        self.samples_ball.append(toy.ball().copy())
        self.samples_rim.append(toy.rim().copy())

    def ball_now(self) -> FloatArray:
        return self.toy.ball()

    def rim_now(self) -> FloatArray:
        return self.toy.rim()

    def path(self) -> BallPath:
        """Everything recorded so far, resampled at the mocap rate."""
        full = BallPath(
            np.array(self.samples_t),
            np.array(self.samples_ball),
            np.array(self.samples_rim),
            np.array(self.hits),
        )
        return full.resampled(self.task.mocap_rate)


# --------------------------------------------------------------------------- task


@dataclass(frozen=True)
class BallInCupTask(Task):
    cup: str = "big"
    duration: float = 4.2  # s of movement: the swing, the toss and the catch
    dt: float = 0.02  # policy sample period (50 Hz, the rate of the public COACH code)
    n_basis: int = 36  # 0.12 s apart: a correction at the catch leaves the toss alone
    alpha: float = 100.0  # eq. 9, 1/m²
    settle: float = 0.5  # s the arm holds still after the movement
    mocap_rate: float = 120.0  # Hz
    acceleration_limit: float = 10.0  # rad/s², the sim-iiwa profile's

    task_axes = ("x", "y", "z")

    def __post_init__(self) -> None:
        if self.cup not in CUPS:
            raise ParameterError(f"cup must be one of {sorted(CUPS)}, got {self.cup!r}")
        if not (self.duration > 0 and 0 < self.dt <= self.duration / 10):
            raise ParameterError("need duration > 0 and 0 < dt <= duration / 10")
        if self.alpha <= 0 or self.settle < 0 or self.mocap_rate <= 0:
            raise ParameterError("alpha, mocap_rate must be > 0 and settle >= 0")

    @cached_property
    def toy(self) -> ToyParams:
        return ToyParams(cup=CUPS[self.cup])

    @cached_property
    def ik(self) -> UprightCupIK:
        return UprightCupIK(flange_to_rim(self.toy))

    @cached_property
    def start_rim(self) -> FloatArray:
        return np.array(START_RIM)

    @cached_property
    def start_joints(self) -> FloatArray:
        q, err = self.ik.solve(self.start_rim, np.array(SEED_POSTURE), iterations=200)
        if err > 1e-5:
            raise ParameterError(f"the start pose is out of the iiwa's reach (IK error {err:.3g})")
        return q

    @property
    def reference(self) -> BallInCupTask:
        return self

    def primitive(self) -> ProMP:
        return ProMP(("x", "y", "z"), duration=self.duration, dt=self.dt, n_basis=self.n_basis)

    def initial_primitive(self) -> ProMP:
        """From scratch: a policy that does not move (the cup held at the start)."""
        p = self.primitive()
        p.weights = np.repeat(self.start_rim[:, None], self.n_basis, axis=1)
        return p

    def task_positions(self, x: FloatArray) -> FloatArray:
        return x

    def simulation(self) -> BallInCupSimulation:
        return self._simulation

    @cached_property
    def _simulation(self) -> BallInCupSimulation:
        return BallInCupSimulation(self)

    def simulate(self, trajectory: Trajectory) -> BallInCupSimulation:
        """Open-loop execution of a whole rim trajectory, then the settling time."""
        sim = self.simulation()
        sim.begin(trajectory.x[0])
        for i in range(trajectory.t.shape[0]):
            sim.step_to(trajectory.x[i], trajectory.xd[i])
        sim.hold(self.settle)
        return sim

    def outcome(self, path: BallPath) -> Outcome:
        return outcome(
            path, alpha=self.alpha, hanging_distance=self.toy.hanging_distance, cup=self.toy
        )

    def cost_of(self, path: BallPath, n_samples: int) -> tuple[CostBreakdown, Outcome]:
        out = self.outcome(path)
        steps = np.zeros(n_samples)
        # on the last sample, PI²'s cost-to-go S_t is the roll-out's cost at every step. On
        # the event's sample, S_t = 0 after t_c or t_h: a roll-out whose ball peaked early
        # (cost ~ +1, the worst) outranked every later-peaking one from there on, and from
        # scratch PI² kept none of the swing the person had pumped up
        i = n_samples - 1
        steps[i] = out.cost
        crossing = steps if out.term == "rim_crossing" else np.zeros(n_samples)
        height = steps if out.term != "rim_crossing" else np.zeros(n_samples)
        return CostBreakdown(steps, {"rim_crossing": crossing, "height": height}), out

    def cost_from_frames(
        self, frames: Iterable[TrackedFrame], t0: float, n_samples: int
    ) -> tuple[CostBreakdown, Outcome]:
        """The live cost: eq. 9-10 from a tracker's frames of a roll-out started at ``t0``.

        Frames before the start (the cup moving to its start pose) are left out;
        ``t0`` is the wall clock of the roll-out's first sample.
        """
        inside = [f for f in frames if f.captured_at >= t0 - 1e-3]
        return self.cost_of(ball_path_from_frames(inside, t0), n_samples)

    def evaluate(self, trajectory: Trajectory) -> CostBreakdown:
        if trajectory.x.ndim != 2:
            raise ParameterError("ball-in-a-cup evaluates one trajectory at a time")
        sim = self.simulate(trajectory)
        return self.cost_of(sim.path(), trajectory.t.shape[0])[0]
