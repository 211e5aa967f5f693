"""Pacing to absolute deadlines and per-cycle timing statistics.

Sleep to ``spin`` before the deadline, then spin on the clock: plain sleep
is ~100 µs late on this kind of machine, sleep-then-spin ~0.1 µs at p50.
With the compiled extension the sleep releases the GIL in C++ and reads the
clock the moment the kernel wakes the thread, so a late cycle tells why it
was late: the kernel (or the hypervisor) woke the thread late, the thread
then waited for the GIL (another thread of the daemon held it), or the work
before the sleep — the last cycle, or planning in its slack — ran past the
deadline. Statistics live in preallocated arrays; percentiles are computed
on demand, outside the loop.

On a virtual machine the hypervisor can take a virtual CPU away for
milliseconds: the guest's timer then fires late and the loop wakes late
through no fault of the guest. :class:`StealMonitor` samples each CPU's
steal time (``/proc/stat``) from a compiled thread of normal priority, and a
miss whose window holds at least its lateness in steal on the loop's CPU is
classed ``hypervisor`` (the kernel counts steal in 10 ms ticks, so this is
evidence at that resolution, told per miss with the chance of as much steal
in any window of the same length).
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

try:
    from coachd_native import sleep_until
except ImportError:  # not built: Python's sleep (a late wake-up and a GIL wait look alike)
    sleep_until = None
try:
    from coachd_native import StealSampler, current_cpu
except ImportError:  # not built (or an older build): no steal evidence, no CPU numbers
    StealSampler = None
    current_cpu = None

STEAL_PERIOD = 4e-3  # s between two samples of /proc/stat
# steal is counted at the stolen CPU's next scheduler tick, and sampled every STEAL_PERIOD:
# a miss's window reaches this far past the cycle's start
STEAL_LAG_NS = 20_000_000
MISS_EVIDENCE = 200  # misses told one by one in the summary (the first ones)
CAUSES = (
    "hypervisor",
    "woken_late",
    "gil_wait",
    "stall",
    "overrun",
    "between_cycles",
    "slack_work",
    "other",
)


@dataclass(frozen=True)
class TimingSummary:
    cycles: int
    late_cycles: int
    missed_deadlines: int
    max_consecutive_misses: int
    lateness_p50_us: float
    lateness_p99_us: float
    lateness_p999_us: float
    lateness_max_us: float
    work_p50_us: float
    work_p99_us: float
    work_max_us: float
    stage_p50_us: dict[str, float] = field(default_factory=dict)
    stage_p99_us: dict[str, float] = field(default_factory=dict)
    # cycles in which a new plan was swapped in, cycles after planning ran in the slack
    # before them, and all the others, side by side (the goal: no difference)
    by_kind: dict[str, dict[str, float]] = field(default_factory=dict)
    # the cycle's own work without the driver's write (for the MuJoCo driver: the physics
    # step, which a real robot does not cost the loop), per cycle
    work_excl_write_p50_us: float = float("nan")
    work_excl_write_p99_us: float = float("nan")
    # why each missed deadline was missed (see CycleStats.causes), and the worst wake-up
    # lateness and GIL wait after the pacing sleep
    miss_causes: dict[str, int] = field(default_factory=dict)
    wake_late_p99_us: float = float("nan")
    wake_late_max_us: float = float("nan")
    gil_wait_p99_us: float = float("nan")
    gil_wait_max_us: float = float("nan")
    # each missed deadline with its evidence (the first MISS_EVIDENCE): lateness, how late
    # the sleep ended, the GIL wait, the loop's CPU, the steal in its window per CPU, cause
    misses: list[dict[str, object]] = field(default_factory=list)
    # how the hypervisor's steal was sampled (or why it was not), and the chance that a
    # window as long as a miss's holds as much steal on one CPU at any time of the run
    steal_sampling: str = ""
    steal_chance: float = float("nan")
    # if every miss classed hypervisor or woken_late were a hypervisor pause as long as its
    # lateness, how many of them the steal counter's ticks would be expected to show (a pause
    # of p ms moves a 10 ms counter with chance p / 10): against the hypervisor count
    steal_expected_shown: float = float("nan")


STAGES = ("read", "executor", "filter", "gate", "write")
SWAPPED, PLANNED = 1, 2  # CycleStats.flags bits


class CycleStats:
    """Lateness, work time and per-stage cost of the last ``capacity`` cycles, plus counters.

    Stages: ``read`` (driver state), ``executor`` (primitive + IK), ``filter``
    (Ruckig), ``gate`` (safety), ``write`` (driver command; for the MuJoCo
    driver this includes the physics step).
    """

    def __init__(self, period: float, capacity: int = 1 << 17, late_threshold: float = 100e-6):
        self.period_ns = round(period * 1e9)
        self.late_ns = round(late_threshold * 1e9)
        self.lateness_ns: NDArray[np.int64] = np.zeros(capacity, dtype=np.int64)
        self.work_ns: NDArray[np.int64] = np.zeros(capacity, dtype=np.int64)
        self.stage_ns: NDArray[np.int64] = np.zeros((capacity, len(STAGES)), dtype=np.int64)
        self.flags: NDArray[np.uint8] = np.zeros(capacity, dtype=np.uint8)
        self.wake_ns: NDArray[np.int64] = np.zeros(capacity, dtype=np.int64)  # woke late by
        self.gil_ns: NDArray[np.int64] = np.zeros(capacity, dtype=np.int64)  # then waited
        # from the cycle before's end to this one's slack: what runs between cycles (the bus
        # link's publishing)
        self.between_ns: NDArray[np.int64] = np.zeros(capacity, dtype=np.int64)
        self.start_ns: NDArray[np.int64] = np.zeros(capacity, dtype=np.int64)  # cycle began
        self.cpu: NDArray[np.int8] = np.full(capacity, -1, dtype=np.int8)  # woke on, if late
        self.cycles = 0
        self.late_cycles = 0
        self.missed = 0
        self.consecutive_misses = 0
        self.max_consecutive = 0

    def reset(self) -> None:
        self.cycles = self.late_cycles = self.missed = 0
        self.consecutive_misses = self.max_consecutive = 0

    def record(
        self,
        lateness_ns: int,
        work_ns: int,
        start_ns: int = 0,
        stamps: NDArray[np.int64] | None = None,
        flags: int = 0,
        wake_ns: int = 0,
        gil_ns: int = 0,
        between_ns: int = 0,
        cpu: int = -1,
    ) -> None:
        i = self.cycles % self.lateness_ns.size
        self.lateness_ns[i] = lateness_ns
        self.start_ns[i] = start_ns
        self.cpu[i] = cpu
        self.work_ns[i] = work_ns
        self.flags[i] = flags
        self.wake_ns[i] = wake_ns
        self.gil_ns[i] = gil_ns
        self.between_ns[i] = between_ns
        if stamps is not None:
            # plain ints (numpy scalars cost ~10× more per operation); one row write
            a, b, c, d, e = stamps.tolist()
            p = start_ns  # a stage that did not run (stamp 0) costs 0
            ra, p = (a - p, a) if a else (0, p)
            rb, p = (b - p, b) if b else (0, p)
            rc, p = (c - p, c) if c else (0, p)
            rd, p = (d - p, d) if d else (0, p)
            self.stage_ns[i] = (ra, rb, rc, rd, e - p if e else 0)
        self.cycles += 1
        if lateness_ns > self.late_ns:
            self.late_cycles += 1
        if lateness_ns >= self.period_ns:  # the cycle started a whole period late
            self.missed += 1
            self.consecutive_misses += 1
            if self.consecutive_misses > self.max_consecutive:
                self.max_consecutive = self.consecutive_misses
        else:
            self.consecutive_misses = 0

    def causes(self, steal: StealMonitor | None = None) -> dict[str, int]:
        """Why each missed deadline (in the window kept) was missed, counted."""
        return self.miss_report(steal)[0]

    def miss_report(
        self, steal: StealMonitor | None = None
    ) -> tuple[dict[str, int], list[dict[str, object]], float, float]:
        """Why each missed deadline (in the window kept) was missed: the counts, the first
        MISS_EVIDENCE misses one by one, the chance of the steal that made a miss
        ``hypervisor`` in any window as long, and how many hypervisor misses the steal
        counter's resolution lets one expect if all the late wake-ups were pauses (NaN
        without steal samples).

        Looked at in this order, for a cycle that started a period or more late:

        * ``hypervisor``: the steal time the hypervisor took from the loop's CPU (the one it
          woke on; without that number, any CPU) in the miss's window — from a period
          before the deadline to ``STEAL_LAG_NS`` after the cycle began — is at least the
          cycle's lateness (needs a :class:`StealMonitor`; its resolution is 10 ms);

        * ``woken_late``: the pacing sleep ended half a period or more after it was due —
          the kernel did not run the thread (under SCHED_FIFO: another real-time thread on
          the CPU, or the hypervisor had taken the virtual CPU away);
        * ``gil_wait``: woken in time, the thread then waited half a period or more for the
          GIL (another thread of the daemon held it);
        * ``stall``: the cycle before ran long with every stage of it at least 5× its
          median — the CPU was taken away mid-cycle (a hypervisor pause or steal: all of the
          work slows at once, not one part of it);
        * ``overrun``: the cycle before ran long in one part (our work);
        * ``between_cycles``: what runs between two cycles (the bus link's publishing) took
          half a period or more;
        * ``slack_work``: planning in the slack before this cycle went past the deadline;
        * ``other``: none of these alone (e.g. several of them adding up, or Python's sleep
          without the compiled extension).
        """
        n = min(self.cycles, self.lateness_ns.size)
        counts = dict.fromkeys(CAUSES, 0)
        evidence: list[dict[str, object]] = []
        if n == 0:
            return counts, evidence, float("nan"), float("nan")
        half = self.period_ns // 2
        stages = self.stage_ns[:n]
        median = np.maximum(np.median(stages, axis=0), 1)
        ran = median > 1  # stages that run at all
        widths: list[int] = []
        shown = 0.0  # expected hypervisor misses if every late wake-up were a pause
        steal_ticks: list[int] = []
        # in the order the cycles ran (the arrays are a ring once full)
        order = np.argsort(self.start_ns[:n], kind="stable")
        missed = order[self.lateness_ns[:n][order] >= self.period_ns]
        for i in missed:
            prev = i - 1 if i > 0 else (n - 1 if self.cycles > n else None)
            late = int(self.lateness_ns[i])
            cpu = int(self.cpu[i])
            stolen = None
            if steal is not None:
                begin = int(self.start_ns[i]) - late - self.period_ns
                end = int(self.start_ns[i]) + STEAL_LAG_NS
                stolen = steal.stolen_ns(begin, end)
            if stolen is not None and stolen.size:
                on_cpu = int(stolen[cpu]) if 0 <= cpu < stolen.size else int(stolen.max())
            else:
                on_cpu = -1
            if on_cpu >= late:
                cause = "hypervisor"
                widths.append(late + self.period_ns + STEAL_LAG_NS)
                steal_ticks.append(on_cpu)
            elif self.wake_ns[i] >= half:
                cause = "woken_late"
            elif self.gil_ns[i] >= half:
                cause = "gil_wait"
            elif prev is not None and self.work_ns[prev] >= half:
                slow = stages[prev][ran] >= 5 * median[ran]
                cause = "stall" if slow.all() else "overrun"
            elif self.between_ns[i] >= half:
                cause = "between_cycles"
            elif self.flags[i] & PLANNED:
                cause = "slack_work"
            else:
                cause = "other"
            counts[cause] += 1
            if steal is not None and cause in ("hypervisor", "woken_late"):
                shown += min(1.0, late / steal.tick_ns)
            if len(evidence) < MISS_EVIDENCE:
                evidence.append(
                    {
                        "start_ns": int(self.start_ns[i]),
                        "lateness_us": late / 1e3,
                        "woken_late_us": int(self.wake_ns[i]) / 1e3,
                        "gil_wait_us": int(self.gil_ns[i]) / 1e3,
                        "cpu": cpu,
                        "steal_in_window_ms": None
                        if stolen is None
                        else [float(v) / 1e6 for v in stolen],
                        "cause": cause,
                    }
                )
        chance = float("nan")
        if steal is not None and widths:
            chance = steal.chance(int(np.median(widths)), int(min(steal_ticks)))
        expected = shown if steal is not None and steal.sampling_done else float("nan")
        return counts, evidence, chance, expected

    def summary(self, steal: StealMonitor | None = None) -> TimingSummary:
        n = min(self.cycles, self.lateness_ns.size)
        if n == 0:
            return TimingSummary(0, 0, 0, 0, *([float("nan")] * 7))
        lat = self.lateness_ns[:n] / 1e3
        work = self.work_ns[:n] / 1e3
        p = np.percentile(lat, [50, 99, 99.9])
        w = np.percentile(work, [50, 99])
        stages = self.stage_ns[:n] / 1e3
        own = np.percentile(work - stages[:, STAGES.index("write")], [50, 99])
        s50 = np.percentile(stages, 50, axis=0)
        s99 = np.percentile(stages, 99, axis=0)
        counts, evidence, chance, expected = self.miss_report(steal)
        flags = self.flags[:n]
        kinds = {
            "swapped": (flags & SWAPPED) != 0,
            "after_planning": (flags & PLANNED) != 0,
            "other": flags == 0,
        }
        by_kind = {}
        for name, sel in kinds.items():
            if not sel.any():
                by_kind[name] = {"cycles": 0}
                continue
            lp = np.percentile(lat[sel], [50, 99])
            wp = np.percentile(work[sel], [50, 99])
            by_kind[name] = {
                "cycles": int(sel.sum()),
                "lateness_p50_us": float(lp[0]),
                "lateness_p99_us": float(lp[1]),
                "lateness_max_us": float(lat[sel].max()),
                "work_p50_us": float(wp[0]),
                "work_p99_us": float(wp[1]),
                "work_max_us": float(work[sel].max()),
                "missed": int((self.lateness_ns[:n][sel] >= self.period_ns).sum()),
            }
        return TimingSummary(
            self.cycles,
            self.late_cycles,
            self.missed,
            self.max_consecutive,
            float(p[0]),
            float(p[1]),
            float(p[2]),
            float(lat.max()),
            float(w[0]),
            float(w[1]),
            float(work.max()),
            {k: float(v) for k, v in zip(STAGES, s50, strict=True)},
            {k: float(v) for k, v in zip(STAGES, s99, strict=True)},
            by_kind,
            float(own[0]),
            float(own[1]),
            counts,
            float(np.percentile(self.wake_ns[:n], 99) / 1e3),
            float(self.wake_ns[:n].max() / 1e3),
            float(np.percentile(self.gil_ns[:n], 99) / 1e3),
            float(self.gil_ns[:n].max() / 1e3),
            evidence,
            steal.description if steal is not None else "not sampled",
            chance,
            expected,
        )


class Pacer:
    """Absolute-deadline pacing; ``wait()`` returns how late this cycle starts (ns)."""

    def __init__(self, period: float, spin: float = 200e-6, enabled: bool = True):
        self.period_ns = round(period * 1e9)
        self.spin_ns = round(spin * 1e9)
        self.enabled = enabled
        self.deadline = 0
        self.woke_late_ns = 0  # the last wait: how late the kernel woke the thread
        self.gil_wait_ns = 0  # and how long it then waited for the GIL
        self.wake_cpu = -1  # the CPU of a cycle (or wake-up) half a period late or more
        self._half = self.period_ns // 2

    def start(self) -> None:
        self.deadline = time.perf_counter_ns() + self.period_ns

    def wait(self) -> int:
        if not self.enabled:
            return 0
        clock = time.perf_counter_ns
        wake_at = self.deadline - self.spin_ns
        self.woke_late_ns = self.gil_wait_ns = 0
        self.wake_cpu = -1
        if wake_at > clock():
            if sleep_until is not None:
                woke = sleep_until(wake_at)
                self.gil_wait_ns = clock() - woke
                self.woke_late_ns = woke - wake_at
                if self.woke_late_ns >= self._half and current_cpu is not None:
                    self.wake_cpu = current_cpu()  # rare: whose steal to look at
            else:
                time.sleep((wake_at - clock()) * 1e-9)
        while clock() < self.deadline:
            pass
        now = clock()
        lateness = now - self.deadline
        if lateness >= self._half and self.wake_cpu < 0 and current_cpu is not None:
            self.wake_cpu = current_cpu()  # late after waking in time: taken away while spinning
        self.deadline += self.period_ns
        if lateness >= self.period_ns:
            # overran: skip the deadlines already passed rather than bursting to catch up
            skipped = lateness // self.period_ns
            self.deadline += skipped * self.period_ns
        return lateness


class StealMonitor:
    """Each CPU's steal time, sampled from ``/proc/stat`` every ``STEAL_PERIOD`` s by a
    compiled thread of normal priority (it never takes the GIL), into a ring of arrays.

    ``/proc/stat`` counts in clock ticks (10 ms with the usual USER_HZ of 100): what a
    window shows is a whole number of ticks, counted when the stolen CPU's next tick
    accounts for the pause.
    """

    def __init__(self, capacity: int = 1 << 16) -> None:
        self.description = "not sampled"
        self._sampler = None
        self._recorded = 0  # samples given to from_samples
        self._tick_ns = round(1e9 / os.sysconf("SC_CLK_TCK"))
        cpus = os.cpu_count() or 1
        self.t = np.zeros(capacity, dtype=np.int64)
        self.steal = np.full((capacity, cpus), -1, dtype=np.int64)
        if StealSampler is None:
            self.description = "not sampled: the compiled extension is not built"
            return
        try:
            self._sampler = StealSampler(self.t, self.steal, round(STEAL_PERIOD * 1e9))
        except (RuntimeError, OSError) as exc:
            self.description = f"not sampled: {exc}"
            return
        self.description = (
            f"/proc/stat per CPU every {STEAL_PERIOD * 1e3:g} ms, "
            f"in ticks of {self._tick_ns / 1e6:g} ms"
        )

    @classmethod
    def from_samples(
        cls, t: NDArray[np.int64], steal: NDArray[np.int64], tick_ns: int, description: str
    ) -> StealMonitor:
        """Samples taken elsewhere (oldest first): clock ns, and per CPU the steal in ticks."""
        self = cls.__new__(cls)
        self.description = description
        self._sampler = None
        self._tick_ns = int(tick_ns)
        self.t = np.ascontiguousarray(t, dtype=np.int64)
        self.steal = np.ascontiguousarray(steal, dtype=np.int64).reshape(self.t.size, -1)
        self._recorded = self.t.size
        return self

    @property
    def sampling(self) -> bool:
        return self._sampler is not None

    @property
    def sampling_done(self) -> bool:
        """Samples to judge by: taken by its thread, or given."""
        return self._sampler is not None or self._recorded > 0

    @property
    def tick_ns(self) -> int:
        return self._tick_ns

    def stop(self) -> None:
        if self._sampler is not None:
            self._sampler.stop()

    def _rows(self) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        """The samples in the ring, oldest first (the oldest row, maybe being rewritten,
        left out)."""
        count = self._recorded if self._sampler is None else int(self._sampler.count())
        cap = self.t.size
        if count <= cap:
            return self.t[:count], self.steal[:count]
        head = count % cap
        idx = np.r_[head + 1 : cap, 0:head]
        return self.t[idx], self.steal[idx]

    def stolen_ns(self, begin_ns: int, end_ns: int) -> NDArray[np.int64] | None:
        """Steal per CPU between the last sample at or before ``begin_ns`` and the first at
        or after ``end_ns`` (ns); None if the samples do not reach that far."""
        t, steal = self._rows()
        if t.size < 2 or begin_ns < t[0] or end_ns > t[-1]:
            return None
        a = int(np.searchsorted(t, begin_ns, side="right")) - 1
        b = int(np.searchsorted(t, end_ns, side="left"))
        return (steal[b] - steal[a]) * self._tick_ns

    def chance(self, width_ns: int, at_least_ns: int) -> float:
        """The fraction of windows of ``width_ns``, one starting every ms of the run, in
        which a CPU lost at least ``at_least_ns`` to the hypervisor (averaged over CPUs)."""
        t, steal = self._rows()
        if t.size < 2 or t[-1] - t[0] <= width_ns:
            return float("nan")
        starts = np.arange(t[0], t[-1] - width_ns, 1_000_000)
        a = np.searchsorted(t, starts, side="right") - 1
        b = np.searchsorted(t, starts + width_ns, side="left")
        counted = steal[-1] >= 0  # CPUs /proc/stat lists
        stolen = (steal[b][:, counted] - steal[a][:, counted]) * self._tick_ns
        return float((stolen >= at_least_ns).mean())
