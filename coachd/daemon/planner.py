"""Planning: a parameter set → a previewed joint plan, outside the control cycle.

A job rolls the primitive out at its own sampling (vectorised), solves IK
along the path for Cartesian primitives (each sample seeded by extrapolating
the two before it), previews
the whole horizon against the limits and the workspace, and fits the
playback polynomials. It is a generator that yields after every small unit
of work (one rollout, one IK round of one sample, a chunk of FK), so the
loop runs it in its slack — after a cycle's work and before it sleeps to the
next deadline — and stops before the deadline: a policy that arrives never
makes a cycle late. (A thread would fight the loop for the GIL: with
CPython's switch interval, the loop thread loses the interpreter mid-cycle.)

A correction keeps the samples already close to execution: the new plan
copies the running plan up to ``keep`` (the current sample plus how many
samples planning is expected to take) and replans from there, so the
executed path never rewinds or jumps (a DMP's state is continuous because
the stitched plan is the step-wise roll-out of both weight sets).

Three plans are allocated once and rotate: the one executing, one ready to
be swapped in, one being built. Outcomes (accepted, or refused with the
preview's reason) are queued for the bus link to acknowledge.

With the compiled kernel (``loop.kernel: compiled``) everything after the
roll-out — IK along the path, spline, preview, playback coefficients — is
one job of ``coachd_native.PathPlanner`` (the same numbers in C++; this
module's Python stays the reference). ``loop.planner`` says where that job
runs: ``thread``, the planner's own C++ thread, which never takes the GIL
(the loop only hands the job over and polls an atomic flag in its slack;
with SCHED_FIFO it runs one priority below the loop, so it never preempts
the loop but runs ahead of best-effort work on the other core), or
``slack``, in this thread, in the slack before each deadline as the Python
planner does.
"""

from __future__ import annotations

import logging
import math
import time
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from coachd.daemon.plan import Plan
from coachd.errors import ParameterError
from coachd.learning.primitive import LinearPrimitive
from coachd.robots.kinematics import Kinematics
from coachd.safety.gate import SafetyGate
from coachd.safety.limits import PreviewRejected, SafetyEvent
from coachd.safety.preview import preview_steps, rejection
from coachd.validation import as_finite_array

try:
    from coachd_native import PLAN_REPORT_SIZE, PathPlanner
except ImportError:  # not built: only the Python planner (loop.kernel: reference)
    PathPlanner = None
    PLAN_REPORT_SIZE = 18

log = logging.getLogger("coachd.daemon.planner")

IK_ROUND = 2  # DLS iterations per unit of work
IK_ROUNDS = 10  # at most this many units per sample
IK_TOL = 1e-6  # m
IK_DAMPING = 1e-2
IK_MAX_STEP = 0.2  # rad per DLS step (Kinematics.ik_step_into's)
IK_SEED_ITERATIONS = 100  # the first sample of a roll-out, from the start pose

# coachd_native.PathPlanner: job states, and the slots of its report
_RUNNING, _DONE, _REFUSED, _CANCELLED = 1, 2, 3, 4
_R_STAGE_NS = slice(13, 16)  # ns in: the samples' IK (or FK), the spline, the preview + fit
_R_THREAD_START, _R_THREAD_END = 16, 17  # the clock (ns) when its thread took / ended the job
# the stages of a job, for the benchmarks: ``Planner.stage_ns`` holds the last job's, wall
# clock in ns (with work in the slack, waiting for the next slack included)
STAGES = ("rollout", "kinematics", "spline", "preview", "fit")
# a job in the planner's thread, from its submit to the loop taking the plan (the benchmarks)
THREAD_STAGES = ("submit_to_launch", "launch_to_thread", "thread_work", "done_to_taken")
_WAIT = object()  # yielded by a job that waits for the planner's thread: stop for this cycle


@dataclass(frozen=True)
class PlanOutcome:
    version: int
    accepted: bool
    reason: str = ""
    events: tuple[SafetyEvent, ...] = ()
    seconds: float = 0.0  # submit → ready (or refused), wall clock


class Planner:
    def __init__(
        self,
        primitive: LinearPrimitive,
        kinematics: Kinematics,
        space: str,
        gate: SafetyGate | None,
        seed: np.ndarray,
    ):
        self.primitive = primitive
        self.kin = kinematics
        self.space = space
        self.gate = gate
        nj, nt = kinematics.n_joints, kinematics.n_task
        shape = primitive.layout.shape
        self._pool = [Plan(primitive.n_samples, primitive.dt, nj, nt, shape) for _ in range(3)]
        self._seed = seed.copy()
        self.ready: Plan | None = None
        self._job: Iterator[object] | None = None
        self._building: Plan | None = None
        self._job_version = 0
        self._job_started = 0
        self.outcomes: deque[PlanOutcome] = deque(maxlen=64)
        self.last_seconds = 0.0  # how long the last job took, wall clock
        self.stage_ns = np.zeros(len(STAGES), dtype=np.int64)  # the last job's stages
        self.job_ns = np.zeros(4096, dtype=np.int64)  # submit → ready or refused, per job
        self.jobs = 0
        # per job in the planner's thread, ns in each of THREAD_STAGES
        self.thread_ns = np.zeros((4096, len(THREAD_STAGES)), dtype=np.int64)
        self.thread_jobs = 0
        self._launched = 0  # the clock when this job was handed to the thread (0: it was not)
        n = primitive.n_samples
        self._rhs = np.zeros((n, nj + nt))
        # the Thomas algorithm's c' for diagonal 4 and off-diagonals 1 (the same for any
        # right-hand side): c'[0] = 1/4, c'[k] = 1 / (4 − c'[k−1])
        self._cprime = np.zeros(max(n, 1))
        c = 0.25
        for k in range(n):
            self._cprime[k] = c
            c = 1.0 / (4.0 - c)
        self.units = 0  # units of work done (for the benchmarks)
        self._native: PathPlanner | None = None  # the compiled planner (use_compiled)
        self._threaded = False
        self._report = np.zeros(PLAN_REPORT_SIZE)
        self._until: int | None = None  # the deadline of the work() call in progress
        self._in_thread = False  # the job waits for the planner's thread to finish

    def compiled_unsupported(self) -> str | None:
        """Why the compiled planner cannot plan for this robot (None: it can).

        It does :class:`Kinematics`' own FK and damped-least-squares IK; a robot whose
        kinematics define their own (ball-in-a-cup's upright cup) keeps the Python planner.
        """
        if PathPlanner is None:
            return "the compiled planner is not built (coachd_native)"
        cls = type(self.kin)
        own = ["fk"] + (["ik", "ik_step_into", "_residual"] if self.space == "cartesian" else [])
        changed = [name for name in own if getattr(cls, name) is not getattr(Kinematics, name)]
        if changed:
            return f"{cls.__name__} has its own {', '.join(changed)}"
        return None

    def use_compiled(self, threaded: bool) -> None:
        """Plan with the compiled planner from now on, in its thread or in the slack."""
        why = self.compiled_unsupported()
        if why is not None:
            raise ParameterError(why)
        from coachd.daemon.numeric import fk_arrays  # the one place the chain is flattened

        kin, gate = self.kin, self.gate
        lim = gate.limits if gate is not None else None
        nj = kin.n_joints
        big = np.full(nj, np.inf)
        self._native = PathPlanner(
            **fk_arrays(kin),
            task_axes=np.asarray(kin.task_axes, dtype=np.int64),
            lower=np.ascontiguousarray(kin.lower, dtype=float),
            upper=np.ascontiguousarray(kin.upper, dtype=float),
            orientation=(np.zeros((0, 3)) if kin.orientation is None else kin.orientation),
            orientation_weight=kin.orientation_weight,
            damping=IK_DAMPING,
            tol=IK_TOL,
            seed_iterations=IK_SEED_ITERATIONS,
            sample_steps=IK_ROUND * IK_ROUNDS,
            max_step=IK_MAX_STEP,
            times=np.ascontiguousarray(self.primitive.times, dtype=float),
            q_min=-big if lim is None else np.ascontiguousarray(lim.q_min, dtype=float),
            q_max=big if lim is None else np.ascontiguousarray(lim.q_max, dtype=float),
            v_max=big if lim is None else np.ascontiguousarray(lim.v_max, dtype=float),
            workspace_min=np.full(3, -np.inf) if lim is None else lim.workspace_min,
            workspace_max=np.full(3, np.inf) if lim is None else lim.workspace_max,
            report=self._report,
        )
        self._threaded = bool(threaded)

    def use_reference(self) -> None:
        """Plan with the Python reference again (tests compare two cycles over equal plans)."""
        self._native = None

    def summary(self) -> dict:
        """Jobs so far and their submit → ready (or refused) times in ms: the exit record's."""
        n = min(self.jobs, self.job_ns.size)
        if n == 0:
            return {"jobs": 0}
        ms = self.job_ns[:n] / 1e6
        p50, p99 = np.percentile(ms, [50, 99])
        out: dict = {
            "jobs": self.jobs,
            "p50": float(p50),
            "p99": float(p99),
            "max": float(ms.max()),
        }
        k = min(self.thread_jobs, self.thread_ns.shape[0])
        if k:  # where a job in the planner's thread spent its time
            stages = self.thread_ns[:k] / 1e6
            out["thread_stages_ms"] = {
                name: {
                    "p50": float(np.percentile(stages[:, c], 50)),
                    "p99": float(np.percentile(stages[:, c], 99)),
                    "max": float(stages[:, c].max()),
                }
                for c, name in enumerate(THREAD_STAGES)
            }
        return out

    @property
    def compiled(self) -> bool:
        return self._native is not None

    def set_thread_priority(self, priority: int) -> None:
        """The planner thread's SCHED_FIFO priority (0: normal scheduling), from its next job."""
        if self._native is not None:
            self._native.set_priority(int(priority))

    # -- jobs ---------------------------------------------------------------------

    @property
    def busy(self) -> bool:
        return self._job is not None

    def first_plan(self, weights: ArrayLike) -> Plan:
        """Plan the initial weights synchronously (construction, before the loop runs).

        Not previewed, as before plans existed: the profile's own checks cover
        the first policy, and the gate guards every cycle.
        """
        plan = self._pool[0]
        for _ in self._build(plan, self._weights(weights), 0, None, keep=-1, preview=False):
            pass
        return plan

    def submit(self, weights: ArrayLike, version: int, base: Plan | None, keep: int) -> None:
        """Start planning ``weights``; ``base``/``keep``: a correction keeps base[: keep + 1].

        A job still in progress is dropped (its version is answered as superseded).
        """
        w = self._weights(weights)
        if self._job is not None:
            self.outcomes.append(PlanOutcome(self._job_version, False, f"superseded by {version}"))
            if self._native is not None:
                self._native.cancel()  # its thread stops at the next sample; the new job waits
        self._in_thread = False  # what the thread finishes from now on is this job's
        self._launched = 0
        plan = self._free(base)
        self._building = plan
        self._job_version = int(version)
        self._job_started = time.perf_counter_ns()
        self._job = self._build(plan, w, int(version), base, keep)

    def work(self, until_ns: int | None, at_least: int = 0) -> None:
        """Run the job until it is done or the clock reaches ``until_ns`` (None: to the end);
        ``at_least`` units even if there is no time (progress on an overloaded loop)."""
        job = self._job
        if job is None:
            return
        clock = time.perf_counter_ns
        done = 0
        self._until = until_ns
        try:
            while until_ns is None or done < at_least or clock() < until_ns:
                if next(job) is _WAIT:
                    break  # the planner's thread has the job: look again next cycle
                self.units += 1
                done += 1
        except StopIteration:
            self._done(None)
        except PreviewRejected as exc:
            self._done(exc)
        except Exception as exc:  # a planning bug refuses the plan; it never ends the loop
            log.exception("planning version %d failed", self._job_version)
            self._done(PreviewRejected(f"planning failed: {exc}", []))

    def collect(self) -> None:
        """Take a plan the planner's thread has just finished (at a cycle's start).

        A flag read, and on the cycle a plan is done a few µs to take it: the plan is
        swapped in and acknowledged in this cycle rather than after the next one. A
        refusal waits for the slack (its message is formatted there).
        """
        if self._in_thread and self._native is not None and self._native.poll() == _DONE:
            self.work(None)

    def _done(self, refused: PreviewRejected | None) -> None:
        now = time.perf_counter_ns()
        took = now - self._job_started
        if self._launched and self._report.size > _R_THREAD_END:  # (an older build: 16 slots)
            r = self._report
            start, end = int(r[_R_THREAD_START]), int(r[_R_THREAD_END])
            row = self.thread_ns[self.thread_jobs % self.thread_ns.shape[0]]
            row[0] = self._launched - self._job_started
            row[1] = start - self._launched
            row[2] = end - start
            row[3] = now - end
            self.thread_jobs += 1
            self._launched = 0
        seconds = took * 1e-9
        self.last_seconds = seconds
        self.job_ns[self.jobs % self.job_ns.size] = took
        self.jobs += 1
        plan, version = self._building, self._job_version
        self._job = None
        self._building = None
        self._in_thread = False
        if refused is not None:
            self.outcomes.append(
                PlanOutcome(version, False, str(refused), tuple(refused.events), seconds)
            )
            return
        self.ready = plan
        self.outcomes.append(PlanOutcome(version, True, seconds=seconds))

    def _weights(self, weights: ArrayLike) -> np.ndarray:
        return as_finite_array("weights", weights, self.primitive.layout.shape)

    def _free(self, *in_use: Plan | None) -> Plan:
        busy = {id(p) for p in (*in_use, self.ready, self.active) if p is not None}
        for p in self._pool:
            if id(p) not in busy:
                return p
        raise ParameterError("no free plan buffer")  # cannot happen with three

    active: Plan | None = None  # set by the executor: the plan it plays

    def keep_for(self, current_sample: int) -> int:
        """Last sample a correction keeps: the current one plus planning's expected lead."""
        lead = math.ceil(1.5 * self.last_seconds / self.primitive.dt) + 1
        return current_sample + lead

    # -- the work ---------------------------------------------------------------------

    def _build(
        self,
        plan: Plan,
        w: np.ndarray,
        version: int,
        base: Plan | None,
        keep: int,
        preview: bool = True,
    ) -> Iterator[object]:
        prim, kin, n = self.primitive, self.kin, self.primitive.n_samples
        nj = kin.n_joints
        native = self._native
        while native is not None and native.busy():
            yield _WAIT  # a superseded job's thread is still stopping (it may own this plan)
        clock = time.perf_counter_ns
        stages = self.stage_ns
        stages[:] = 0
        mark = clock()
        stitched = base is not None and 0 <= keep < n - 1
        first = keep + 1 if stitched else 0
        if stitched:
            assert base is not None
            plan.copy_from(base, first)
            plan.steps[first:] = w
            traj = prim.rollout_stepwise(plan.steps)
        else:
            plan.steps[:] = w
            traj = prim.rollout(w)
        plan.version[first:] = version
        plan.weights[:] = w
        plan.latest_version = version
        stages[0] = clock() - mark
        if not (native is not None and self._threaded and self._until is not None):
            yield
        # else the hand-over to the planner's thread follows in the same unit: it costs a few
        # µs, and a roll-out that used up this slack would otherwise wait for the next one
        mark = clock()
        pos, vel, acc = plan.pos, plan.vel, plan.acc
        if native is not None:
            if self.space == "joint":
                pos[first:, :nj] = traj.x[first:]
            else:
                pos[first:, nj:] = traj.x[first:]
            start = self.active.q[0] if self.active is not None else self._seed
            yield from self._compiled(plan, start, first, preview and self.gate is not None)
            return
        if self.space == "joint":
            pos[first:, :nj] = traj.x[first:]
            for i in range(first, n):
                pos[i, nj:] = kin.fk(pos[i, :nj])
                if i % 16 == 15:
                    yield
        else:
            pos[first:, nj:] = traj.x[first:]
            seed = self._seed
            if first == 0:
                start = self.active.q[0] if self.active is not None else seed
                seed[:] = kin.ik(traj.x[0], start, max_iter=IK_SEED_ITERATIONS, tol=IK_TOL).q
                pos[0, :nj] = seed
                yield
                begin = 1
            else:
                seed[:] = pos[first - 1, :nj]
                begin = first
            for i in range(begin, n):
                target = pos[i, nj:]
                if i >= 2:  # seeded on the line through the two samples before (one DLS step
                    # then usually reaches the tolerance; from the last sample alone, two)
                    np.multiply(pos[i - 1, :nj], 2.0, out=seed)
                    seed -= pos[i - 2, :nj]
                    np.minimum(seed, kin.upper, out=seed)
                    np.maximum(seed, kin.lower, out=seed)
                for _ in range(IK_ROUNDS):
                    err = kin.ik_step_into(target, seed, IK_ROUND, tol=IK_TOL)
                    yield
                    if err < IK_TOL:
                        break
                pos[i, :nj] = seed
        stages[1], mark = clock() - mark, clock()
        # velocities and accelerations of the samples themselves: the clamped cubic
        # spline through them (the smoothest C2 curve; a primitive's own derivatives
        # belong to its integrator and, like finite differences, make the played-back
        # acceleration wiggle between samples at a coarse dt — a jerk Ruckig then chases)
        if first == 0:
            vel[0] = 0.0  # the spline's start slope: at rest
        yield from self._spline(plan, max(first - 1, 0))
        if first == 0:
            vel[0] = 0.0  # a roll-out starts at rest on its first sample
            acc[0] = 0.0
        vel[-1] = 0.0  # and comes to rest on its last
        acc[-1] = 0.0
        stages[2] = clock() - mark
        yield
        mark = clock()
        if preview and self.gate is not None:
            yield from preview_steps(plan.q, prim.times, self.gate.limits, self.gate.kin)
        stages[3], mark = clock() - mark, clock()
        plan.fit()
        stages[4] = clock() - mark

    def _compiled(
        self, plan: Plan, start: np.ndarray, first: int, preview: bool
    ) -> Iterator[object]:
        """The job after the roll-out, by the compiled planner (in its thread, or here)."""
        native = self._native
        assert native is not None
        native.begin(
            plan.pos,
            plan.vel,
            plan.acc,
            plan.coef,
            self._seed,
            np.ascontiguousarray(start, dtype=float),
            first,
            self.space == "cartesian",
            preview,
        )
        if self._threaded and self._until is not None:
            self._launched = time.perf_counter_ns()
            native.launch()
            self._in_thread = True
            while (state := native.poll()) == _RUNNING:
                yield _WAIT
            self._in_thread = False
        else:
            while (state := native.run(self._until or 0)) == _RUNNING:
                yield
        self.stage_ns[1:4] = self._report[_R_STAGE_NS]  # the fit is in the preview's share
        if state == _REFUSED:
            raise self._refusal()
        if state == _CANCELLED:  # cannot happen: a superseded job's generator is dropped
            raise PreviewRejected("planning cancelled", [])

    def _refusal(self) -> PreviewRejected:
        """The preview's refusal from the compiled planner's report (coachd_native's slots)."""
        r = self._report
        t = self.primitive.times
        limits = self.gate.limits if self.gate is not None else None
        assert limits is not None
        window = (int(r[1]), int(r[2]), float(r[3])) if r[1] >= 0 else None
        speed = (int(r[4]), int(r[5]), float(r[6])) if r[4] >= 0 else None
        tool = (int(r[7]), r[8:11].copy()) if r[7] >= 0 else None
        refused = rejection(t, limits, not_finite=bool(r[0]), window=window, speed=speed, tool=tool)
        return refused or PreviewRejected("policy preview refused", [])

    def _spline(self, plan: Plan, first: int) -> Iterator[None]:
        """Knot velocities and accelerations of the cubic spline through samples
        ``first … n-1``, clamped to ``plan.vel[first]`` at the start and to rest at the end.

        Uniform knots: m[i-1] + 4 m[i] + m[i+1] = 3 (p[i+1] − p[i-1]) / h, solved by
        the Thomas algorithm (one vector operation per sample over all columns).
        """
        p, m, a, h = plan.pos, plan.vel, plan.acc, plan.dt
        n = plan.n
        if n - first < 2:
            return
        m[-1] = 0.0
        rhs, cp = self._rhs, self._cprime
        last = n - 2  # unknowns: m[first + 1 … n − 2]
        for r, i in enumerate(range(first + 1, last + 1)):
            d = rhs[i]
            np.subtract(p[i + 1], p[i - 1], out=d)
            d *= 3.0 / h
            if r == 0:
                d -= m[first]  # the known start slope
            else:
                d -= rhs[i - 1]
            if i == last:
                d -= m[-1]  # the known end slope
            d *= cp[r]  # d'[r] = (R[r] − d'[r−1]) · c'[r]
            if r % 32 == 31:
                yield
        if last > first:
            m[last] = rhs[last]
            rows = zip(range(last - first - 2, -1, -1), range(last - 1, first, -1), strict=True)
            for r, i in rows:
                np.multiply(m[i + 1], cp[r], out=m[i])
                np.subtract(rhs[i], m[i], out=m[i])  # m[i] = d'[r] − c'[r] m[i+1]
                if r % 32 == 0:
                    yield
        # accelerations at the knots, from each segment's cubic
        d = (p[first + 1 :] - p[first:-1]) / (h * h)
        a[first:-1] = 6.0 * d - (4.0 * m[first:-1] + 2.0 * m[first + 1 :]) / h
        a[-1] = -6.0 * d[-1] + (2.0 * m[-2] + 4.0 * m[-1]) / h
