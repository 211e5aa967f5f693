"""The kernel's own record of who ran on a CPU, and what it says about one late cycle.

A missed deadline's own stamps say *that* the pacing sleep ended late; only the
kernel knows *what* ran on the loop's CPU meanwhile. :class:`KernelTrace` records
scheduler switches and wake-ups, hard and soft interrupts, timer expiries and
work-queue items on every CPU (tracefs, in an instance of its own so it never
disturbs another user of the global buffer) for the length of a run; the
benchmarks start it around the daemon (it needs root) and hand each miss to
:func:`attribute`.

:func:`parse_trace` and :func:`attribute` are pure: the text of a trace in,
events and an attribution out. A miss is told in two phases:

* **due → woken**: the timer that ends the pacing sleep should fire at the due
  time; its wake-up is recorded on the CPU the loop slept on.
* **woken → running**: with the kernel's preemption model ``none``, a woken
  real-time thread waits until whatever runs on its CPU in the kernel reaches a
  preemption point.

In both, the time on the CPU is split by what held it (a kernel thread, an
interrupt or softirq, another thread of ours, another process). Silences — no
event at all on the CPU — that no guest code explains are the hypervisor's (the
virtual CPU was not running): past the due timer before its interrupt came (only
interrupts off hold a due timer back, and a mainline kernel keeps them off for
microseconds), on an idle CPU with the thread woken, inside a local
timer or IPI handler long after its few microseconds of work (its exit to the
hypervisor to program the next deadline did not come back), or longer than a
scheduler tick (HZ 250: a busy CPU is interrupted every 4 ms). A miss is
``hypervisor`` when such time covers half its lateness or more.
"""

from __future__ import annotations

import bisect
import contextlib
import re
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

TRACEFS = Path("/sys/kernel/tracing")
# cheap, and enough to say who had the CPU: a few thousand events a second on 2 CPUs
EVENTS = (
    "sched/sched_switch",
    "sched/sched_wakeup",
    "sched/sched_wakeup_new",
    "sched/sched_migrate_task",
    "irq/irq_handler_entry",
    "irq/irq_handler_exit",
    "irq/softirq_entry",
    "irq/softirq_exit",
    "irq_vectors/local_timer_entry",
    "irq_vectors/local_timer_exit",
    "irq_vectors/reschedule_entry",
    "irq_vectors/reschedule_exit",
    "irq_vectors/call_function_entry",
    "irq_vectors/call_function_exit",
    "irq_vectors/call_function_single_entry",
    "irq_vectors/call_function_single_exit",
    "timer/hrtimer_expire_entry",
    "workqueue/workqueue_execute_start",
    "workqueue/workqueue_execute_end",
)
# comm prefixes of kernel threads (when /proc no longer tells: the thread has ended)
KTHREAD_PREFIXES = (
    "kworker/",
    "ksoftirqd/",
    "kdamond",
    "rcu_",
    "migration/",
    "kcompactd",
    "khugepaged",
    "kswapd",
    "irq/",
    "watchdog",
    "cpuhp/",
    "kthreadd",
    "oom_reaper",
    "jbd2/",
    "kauditd",
    "khungtaskd",
    "ksmd",
    "kblockd",
    "writeback",
    "idle_inject",
    "pool_workqueue",
)
TICK_NS = 4_000_000  # HZ 250: a busy CPU takes the scheduler tick at least this often
IDLE_SILENCE_NS = 100_000  # a CPU past a due timer, or idle with a thread woken
# the local timer's handler takes 18 µs p50, 37 µs p99, 114 µs at most on this VM when
# nothing runs (10 s of trace, 5,434 interrupts): a longer silence inside one is not its work
VECTOR_SILENCE_NS = 200_000
# the loop back on its CPU spins to its deadline (loop.spin, 200 µs) after taking the GIL:
# silent longer than this, it was not running
SPIN_SILENCE_NS = 500_000

_LINE = re.compile(
    r"^\s*(?P<comm>.*?)-(?P<pid>\d+)\s+(?:\(\s*[-\d]+\)\s+)?\[(?P<cpu>\d+)\]\s+"
    r"(?:(?P<flags>\S{4,5})\s+)?(?P<sec>\d+)\.(?P<frac>\d+):\s+(?P<event>\w+):\s?(?P<body>.*)$"
)
_SWITCH = re.compile(
    r"prev_comm=(?P<pc>.*) prev_pid=(?P<pp>\d+) prev_prio=(?P<ppr>-?\d+) "
    r"prev_state=(?P<ps>\S+) ==> next_comm=(?P<nc>.*) next_pid=(?P<np>\d+) "
    r"next_prio=(?P<npr>-?\d+)"
)
_WAKEUP = re.compile(r"comm=(?P<c>.*) pid=(?P<p>\d+) prio=(?P<pr>-?\d+) target_cpu=(?P<t>\d+)")
_MIGRATE = re.compile(r"comm=(?P<c>.*) pid=(?P<p>\d+) prio=-?\d+ orig_cpu=\d+ dest_cpu=(?P<d>\d+)")
_IRQ = re.compile(r"irq=(?P<irq>\d+) name=(?P<name>\S+)")
_SOFTIRQ = re.compile(r"vec=\d+ \[action=(?P<name>\w+)\]")
_HRTIMER = re.compile(r"function=(?P<fn>\S+?)(?:/0x\w+)?(?: |$)")
_WORK = re.compile(r"function (?P<fn>\S+)")

# events that open and close a nested context on a CPU: what ran inside them was not the task
_NEST_OPEN = {
    "irq_handler_entry": "irq",
    "softirq_entry": "softirq",
    "local_timer_entry": "irq",
    "reschedule_entry": "irq",
    "call_function_entry": "irq",
    "call_function_single_entry": "irq",
}
_NEST_CLOSE = {
    "irq_handler_exit",
    "softirq_exit",
    "local_timer_exit",
    "reschedule_exit",
    "call_function_exit",
    "call_function_single_exit",
}
_VECTOR_NAMES = {
    "local_timer_entry": "local timer",
    "reschedule_entry": "reschedule IPI",
    "call_function_entry": "function-call IPI",
    "call_function_single_entry": "function-call IPI",
}
_VECTOR_LABELS = frozenset(f"irq:{v}" for v in _VECTOR_NAMES.values())


@dataclass(frozen=True)
class Event:
    ts_ns: int  # trace clock (``mono``: CLOCK_MONOTONIC, as the daemon's stamps), µs resolution
    cpu: int
    pid: int  # the task current on the CPU when the event was recorded
    comm: str
    name: str
    fields: dict[str, str] = field(default_factory=dict)


def parse_trace(text: str | Iterable[str]) -> list[Event]:
    """The events of a tracefs ``trace`` text (comment lines and unknown lines skipped), in
    time order. Fields kept: sched_switch ``prev_pid/prev_comm/prev_state/next_pid/
    next_comm/next_prio``, wake-ups ``pid/comm/prio/target_cpu``, ``irq``/``name`` of an
    interrupt, ``name`` of a softirq's action, an hrtimer's ``function``, a work item's
    ``function``."""
    lines = text.splitlines() if isinstance(text, str) else text
    events: list[Event] = []
    for line in lines:
        if not line or line.lstrip().startswith("#"):
            continue
        m = _LINE.match(line)
        if m is None:
            continue
        frac = m["frac"]
        ts = int(m["sec"]) * 1_000_000_000 + int(frac.ljust(9, "0")[:9])
        name, body = m["event"], m["body"]
        fields: dict[str, str] = {}
        if name == "sched_switch":
            s = _SWITCH.search(body)
            if s is None:
                continue
            fields = {
                "prev_comm": s["pc"],
                "prev_pid": s["pp"],
                "prev_state": s["ps"],
                "next_comm": s["nc"],
                "next_pid": s["np"],
                "next_prio": s["npr"],
            }
        elif name in ("sched_wakeup", "sched_wakeup_new"):
            s = _WAKEUP.search(body)
            if s is None:
                continue
            fields = {"comm": s["c"], "pid": s["p"], "prio": s["pr"], "target_cpu": s["t"]}
        elif name == "sched_migrate_task":
            s = _MIGRATE.search(body)
            if s is not None:
                fields = {"comm": s["c"], "pid": s["p"], "dest_cpu": s["d"]}
        elif name == "irq_handler_entry":
            s = _IRQ.search(body)
            if s is not None:
                fields = {"irq": s["irq"], "name": s["name"]}
        elif name == "softirq_entry":
            s = _SOFTIRQ.search(body)
            if s is not None:
                fields = {"name": s["name"]}
        elif name == "hrtimer_expire_entry":
            s = _HRTIMER.search(body)
            if s is not None:
                fields = {"function": s["fn"]}
        elif name == "workqueue_execute_start":
            s = _WORK.search(body)
            if s is not None:
                fields = {"function": s["fn"]}
        events.append(Event(ts, int(m["cpu"]), int(m["pid"]), m["comm"], name, fields))
    events.sort(key=lambda e: e.ts_ns)  # the text is merged from per-CPU buffers
    return events


def task_label(
    pid: int,
    comm: str,
    loop_tid: int,
    ours: Mapping[int, str],
    kernel_threads: frozenset[int] | set[int] = frozenset(),
) -> str:
    """What a task is, in the attribution's words: ``idle``, ``loop``, ``ours:<name>``,
    ``kernel_thread:<comm>``, or ``process:<comm>``."""
    if pid == 0:
        return "idle"
    if pid == loop_tid:
        return "loop"
    if pid in ours:
        return f"ours:{ours[pid]}"
    if pid in kernel_threads or comm.startswith(KTHREAD_PREFIXES):
        return f"kernel_thread:{comm}"
    return f"process:{comm}"


def _first_at(events: list[Event], t_ns: int) -> int:
    """The index of the first event at or after ``t_ns`` (events in time order)."""
    return bisect.bisect_left(events, t_ns, key=lambda e: e.ts_ns)


def _nested(e: Event) -> str:
    """The label of the interrupt context an event opens."""
    if e.name == "irq_handler_entry":
        return f"irq:{e.fields.get('name', '?')}"
    if e.name == "softirq_entry":
        return f"softirq:{e.fields.get('name', '?')}"
    return f"irq:{_VECTOR_NAMES[e.name]}"


def _state_at(events: list[Event], cpu: int, t_ns: int) -> tuple[int, str, list[str]]:
    """The task current on ``cpu`` at ``t_ns`` and the interrupts it was inside: replayed
    from the CPU's last switch before (else the task of its last event before, else of its
    first event after)."""
    i = _first_at(events, t_ns)
    start = -1
    for j in range(i - 1, -1, -1):
        if events[j].cpu == cpu and events[j].name == "sched_switch":
            start = j
            break
    if start < 0:
        for j in range(i - 1, -1, -1):
            if events[j].cpu == cpu:
                return events[j].pid, events[j].comm, []
        for j in range(i, len(events)):
            if events[j].cpu == cpu:
                return events[j].pid, events[j].comm, []
        return -1, "?", []
    sw = events[start]
    nest: list[str] = []
    for j in range(start + 1, i):
        e = events[j]
        if e.cpu != cpu:
            continue
        if e.name in _NEST_OPEN:
            nest.append(_nested(e))
        elif e.name in _NEST_CLOSE and nest:
            nest.pop()
    return int(sw.fields["next_pid"]), sw.fields["next_comm"], nest


@dataclass
class _Span:
    """Time on one CPU in a window: per label, the part no guest code can explain, the
    longest silence, and how many of the CPU's events fell in it."""

    spent: dict[str, int] = field(default_factory=dict)
    paused_ns: int = 0
    longest_ns: int = 0
    longest_label: str = ""
    events: int = 0


def _paused(gap_ns: int, who: str, timer_due: bool) -> bool:
    """Whether a silence this long, with ``who`` current, is the virtual CPU not running.

    ``timer_due``: the loop's timer was due throughout (before its wake-up). Only the
    virtual CPU not running, or kernel code with interrupts off that long (which a
    mainline kernel keeps to microseconds), holds a due timer's interrupt back; kernel
    code that merely cannot be preempted does not (it delays the switch after the
    wake-up instead, and is named for it)."""
    if gap_ns >= TICK_NS:  # not even the scheduler tick came
        return True
    if timer_due and not (who.startswith("irq:") and who not in _VECTOR_LABELS):
        # (a device's interrupt handler runs with interrupts off: it can hold a timer back)
        return gap_ns >= IDLE_SILENCE_NS
    if who == "idle":  # an idle CPU with a timer due (or a thread woken) does not wait
        return gap_ns >= IDLE_SILENCE_NS
    # the local timer's and the IPIs' handlers run microseconds; what is left of a long
    # one is its exit to the hypervisor (programming the next timer deadline) not returning
    return who in _VECTOR_LABELS and gap_ns >= VECTOR_SILENCE_NS


def _timeline(
    events: list[Event],
    cpu: int,
    begin_ns: int,
    end_ns: int,
    label: Callable[[int, str], str],
    timer_due: bool = False,
    loop_quiet_ns: int | None = None,
) -> _Span:
    """What ran on ``cpu`` in [begin, end): per label (a task, or the interrupt it was
    inside), with the silences :func:`_paused` judges the hypervisor's taken out."""
    pid, comm, nest = _state_at(events, cpu, begin_ns)
    current = label(pid, comm)
    span = _Span(longest_label=current)
    t = begin_ns

    def add(until: int) -> None:
        nonlocal t
        if until <= t:
            return
        who = nest[-1] if nest else current
        gap = until - t
        if (who == "loop" and loop_quiet_ns is not None and gap >= loop_quiet_ns) or _paused(
            gap, who, timer_due
        ):
            span.paused_ns += gap
        else:
            span.spent[who] = span.spent.get(who, 0) + gap
        if gap > span.longest_ns:
            span.longest_ns, span.longest_label = gap, who
        t = until

    for e in events[_first_at(events, begin_ns) :]:
        if e.cpu != cpu:
            continue
        if e.ts_ns >= end_ns:
            break
        span.events += 1
        add(e.ts_ns)
        if e.name == "sched_switch":
            current = label(int(e.fields["next_pid"]), e.fields["next_comm"])
            nest.clear()
        elif e.name in _NEST_OPEN:
            nest.append(_nested(e))
        elif e.name in _NEST_CLOSE and nest:
            nest.pop()
        elif e.name == "workqueue_execute_start" and current.startswith("kernel_thread:kworker"):
            current = f"{current} ({e.fields.get('function', '?')})"
    add(end_ns)
    return span


def _verdict(late_ns: int, spans: list[_Span], exclude: tuple[str, ...] = ("idle",)) -> str:
    """``hypervisor`` if the paused time covers half the lateness or more, else the label
    that held the CPU longest (``exclude`` left out)."""
    paused = sum(s.paused_ns for s in spans)
    if paused >= late_ns // 2:
        return "hypervisor"
    merged: dict[str, int] = {}
    for s in spans:
        for k, v in s.spent.items():
            if k not in exclude:
                merged[k] = merged.get(k, 0) + v
    return max(merged, key=merged.__getitem__) if merged else "idle"


def attribute(
    events: list[Event],
    due_ns: int,
    ran_ns: int,
    loop_tid: int,
    ours: Mapping[int, str] | None = None,
    kernel_threads: frozenset[int] | set[int] = frozenset(),
    tolerance_ns: int = 20_000,
    timer: bool = True,
    asleep: bool = False,
) -> dict[str, object]:
    """Who had the loop's CPU between ``due_ns`` (the pacing sleep should have ended) and
    ``ran_ns`` (the loop thread ran again), from a parsed trace.

    Returns the wake-up's and the switch-in's lateness, the time per task or interrupt
    in each phase, the time judged the hypervisor's (``paused_us``: silences no guest
    code explains — on an idle CPU past a due timer, inside a local-timer or IPI handler
    long after its work, or longer than a scheduler tick), and a ``verdict``:
    ``hypervisor`` when that covers half the lateness or more; else the label that held
    the CPU longest (``kernel_thread:…``, ``irq:…``, ``softirq:…``, ``ours:…``,
    ``process:…``; ``loop`` when the loop thread itself ran through the window: it never
    slept); ``not_in_trace`` when the trace does not cover the window.

    ``timer``: the loop is woken by its own timer, due at ``due_ns`` (a silence before
    the wake-up is then the hypervisor's); False for a thread woken by another (a
    robot-clocked driver, by the robot's datagram). ``asleep``: the loop was inside its
    sleep call throughout (its own stamps say it woke late): if it is never switched out,
    a silence while it is current is not its own work either.
    """
    ours = ours or {}

    def label(pid: int, comm: str) -> str:
        return task_label(pid, comm, loop_tid, ours, kernel_threads)

    late_ns = ran_ns - due_ns
    out: dict[str, object] = {"late_us": late_ns / 1e3}
    if not events or events[0].ts_ns > due_ns or events[-1].ts_ns < ran_ns:
        out["verdict"] = "not_in_trace"
        return out
    woken: Event | None = None
    switched: Event | None = None
    tid = str(loop_tid)
    for e in events[_first_at(events, due_ns - tolerance_ns) :]:
        if e.ts_ns > ran_ns + tolerance_ns:
            break
        if woken is None and e.name == "sched_wakeup" and e.fields.get("pid") == tid:
            woken = e
        elif (
            e.name == "sched_switch"
            and e.fields["next_pid"] == tid
            and (woken is not None or e.ts_ns >= due_ns)
        ):
            switched = e
            break
    if switched is None and woken is None:
        # the loop was never switched out (it ran or spun): what took its CPU meanwhile
        i = _first_at(events, due_ns)
        cpu = next(
            (
                events[j].cpu
                for j in range(i - 1, -1, -1)
                if events[j].pid == loop_tid
                or (events[j].name == "sched_switch" and events[j].fields["next_pid"] == tid)
            ),
            -1,
        )
        if cpu < 0:
            out["verdict"] = "not_in_trace"
            return out
        # inside its sleep call throughout (the daemon saw it wake late), a silence while
        # the loop is current is not its work: nanosleep's path takes microseconds
        quiet = IDLE_SILENCE_NS if asleep else None
        span = _timeline(events, cpu, due_ns, ran_ns, label, loop_quiet_ns=quiet)
        out.update(
            cpu=cpu,
            ran=_us(span.spent),
            paused_us=span.paused_ns / 1e3,
            silence_us=span.longest_ns / 1e3,
            silence_during=span.longest_label,
            verdict=_verdict(late_ns, [span], exclude=()),
        )
        return out
    if switched is None:  # woken, but its switch-in is not in the trace: it ran by ran_ns
        assert woken is not None
        run_cpu = int(woken.fields.get("target_cpu", woken.cpu))
        switch_ns = ran_ns
        switched_from = "not recorded"
    else:
        run_cpu = switched.cpu
        switch_ns = switched.ts_ns
        switched_from = label(int(switched.fields["prev_pid"]), switched.fields["prev_comm"])
    wake_ns = woken.ts_ns if woken is not None else switch_ns
    # the timer fires on the CPU the loop slept on; the wake-up is recorded there
    timer_cpu = woken.cpu if woken is not None else run_cpu
    before = _timeline(events, timer_cpu, due_ns, max(due_ns, wake_ns), label, timer_due=timer)
    # woken, not yet switched in: if the loop is current meanwhile (woken before its switch
    # out had finished), it is in its sleep call, whose path takes microseconds
    after = _timeline(events, run_cpu, wake_ns, switch_ns, label, loop_quiet_ns=IDLE_SILENCE_NS)
    # running again: the sleep call returns, the GIL is taken, the spin ends at the deadline
    # (``loop.spin`` after the due time): a longer silence of the loop is not its work
    running = _timeline(events, run_cpu, switch_ns, ran_ns, label, loop_quiet_ns=SPIN_SILENCE_NS)
    longest = max((before, after, running), key=lambda sp: sp.longest_ns)
    out.update(
        timer_cpu=timer_cpu,
        run_cpu=run_cpu,
        woken_late_us=(wake_ns - due_ns) / 1e3,
        switched_in_late_us=(switch_ns - due_ns) / 1e3,
        before_wakeup=_us(before.spent),
        before_wakeup_events=before.events,
        after_wakeup=_us(after.spent),
        after_switch_in=_us(running.spent),
        switched_from=switched_from,
        paused_us=(before.paused_ns + after.paused_ns + running.paused_ns) / 1e3,
        silence_us=longest.longest_ns / 1e3,
        silence_during=longest.longest_label,
        verdict=_verdict(late_ns, [before, after, running]),
    )
    return out


def _us(spent: Mapping[str, int]) -> dict[str, float]:
    return {k: round(v / 1e3, 1) for k, v in sorted(spent.items(), key=lambda kv: -kv[1])}


def verdict_class(verdict: str) -> str:
    """The class of a verdict, for counting: ``kernel_thread:kdamond.0`` → ``kernel_thread``."""
    return verdict.split(":", 1)[0]


def kernel_thread_pids() -> set[int]:
    """The pids of the kernel threads alive now (children of kthreadd, pid 2)."""
    pids: set[int] = set()
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        with contextlib.suppress(OSError, IndexError, ValueError):
            stat = (entry / "stat").read_text()
            ppid = int(stat.rsplit(")", 1)[1].split()[1])
            if ppid == 2 or entry.name == "2":
                pids.add(int(entry.name))
    return pids


class KernelTrace:
    """A tracefs instance recording :data:`EVENTS` on every CPU while open (root only).

    ``buffer_kb`` is per CPU; the ring overwrites its oldest events when full, so a long
    run keeps its last part (:meth:`stop` says which span it covers).
    """

    def __init__(self, name: str, buffer_kb: int = 65536, root: Path = TRACEFS) -> None:
        self.dir = root / "instances" / name
        self.buffer_kb = buffer_kb
        self.started = False

    def start(self) -> str:
        """Create the instance and start recording; returns a note (why not, if it failed)."""
        try:
            self.dir.mkdir()
            (self.dir / "buffer_size_kb").write_text(str(self.buffer_kb))
            (self.dir / "trace_clock").write_text("mono")
            for event in EVENTS:
                path = self.dir / "events" / event / "enable"
                if path.exists():
                    path.write_text("1")
            (self.dir / "tracing_on").write_text("1")
        except OSError as exc:
            self.close()
            return f"kernel trace not recorded ({exc.strerror or exc}: {self.dir})"
        self.started = True
        return f"kernel trace recorded in {self.dir} ({self.buffer_kb} KiB per CPU, clock mono)"

    def stop(self, to: Path | None = None) -> str:
        """Stop recording. With ``to``, stream the trace into that gzip file and return its
        path (a long run's trace is hundreds of MB of text); else return the text."""
        if not self.started:
            return ""
        (self.dir / "tracing_on").write_text("0")
        if to is None:
            return (self.dir / "trace").read_text(errors="replace")
        import gzip
        import shutil

        to.parent.mkdir(parents=True, exist_ok=True)
        with (
            open(self.dir / "trace", errors="replace") as src,
            gzip.open(to, "wt", compresslevel=1) as dst,
        ):
            shutil.copyfileobj(src, dst, 1 << 20)
        return str(to)

    def close(self) -> None:
        with contextlib.suppress(OSError):
            if (self.dir / "tracing_on").exists():
                (self.dir / "tracing_on").write_text("0")
            self.dir.rmdir()  # tracefs removes the whole instance
        self.started = False


def our_threads() -> dict[int, str]:
    """This process's threads now, by tid: the kernel's name (``comm``), or the Python
    thread's name where it has one (Python 3.11 does not name its threads for the kernel)."""
    import threading

    threads: dict[int, str] = {}
    for tid in Path("/proc/self/task").iterdir():
        with contextlib.suppress(OSError):
            threads[int(tid.name)] = (tid / "comm").read_text().strip()
    for t in threading.enumerate():
        if t.native_id is not None and t.native_id in threads:
            threads[t.native_id] = f"{threads[t.native_id]} ({t.name})"
    return threads


_STAMP = re.compile(r"\]\s+(?:\S{4,5}\s+)?(\d+)\.(\d+):")


def _stamp_ns(line: str) -> int | None:
    m = _STAMP.search(line)
    return None if m is None else int(m[1]) * 1_000_000_000 + int(m[2].ljust(9, "0")[:9])


def lines_near(
    lines: Iterable[str], windows: list[tuple[int, int]], margin_ns: int = 50_000_000
) -> tuple[list[str], tuple[int, int] | None]:
    """The lines within ``margin_ns`` of any window (enough before it to know who was on
    each CPU), and the span of the whole trace (first and last stamp; None if empty): a
    long trace is parsed only where it is looked at."""
    spans = sorted((b - margin_ns, e + margin_ns) for b, e in windows)
    kept: list[str] = []
    first = last = None
    k = 0
    for line in lines:
        ts = _stamp_ns(line)
        if ts is None:
            continue
        if first is None:
            first = ts
        last = ts
        while k < len(spans) and spans[k][1] < ts:
            k += 1
        if k < len(spans) and spans[k][0] <= ts:
            kept.append(line.rstrip("\n"))
    return kept, None if first is None else (first, last)


def excerpts(
    text: str | Iterable[str], windows: list[tuple[int, int]], limit: int = 120
) -> list[list[str]]:
    """The trace's lines in each ``[begin_ns, end_ns]`` window (at most ``limit`` each), for
    a reader to check an attribution against (the whole trace is tens of MB)."""
    out: list[list[str]] = [[] for _ in windows]
    if not windows:
        return out
    lo = min(b for b, _ in windows)
    hi = max(e for _, e in windows)
    for line in text.splitlines() if isinstance(text, str) else text:
        ts = _stamp_ns(line)
        if ts is None or ts < lo or ts > hi:
            continue
        for k, (b, e) in enumerate(windows):
            if b <= ts <= e and len(out[k]) < limit:
                out[k].append(line.strip())
    return out


def attribute_file(
    path: Path | str,
    windows: list[tuple[int, int]],
    loop_tid: int,
    ours: Mapping[int, str] | None = None,
    timer: bool = True,
    asleep: list[bool] | None = None,
) -> tuple[list[dict[str, object]], tuple[int, int] | None]:
    """:func:`attribute` for each ``(due_ns, ran_ns)`` window of a trace kept by
    :meth:`KernelTrace.stop` (gzip), each with its trace lines (from a millisecond
    before it); and the span the trace covers."""
    import gzip

    with gzip.open(path, "rt", errors="replace") as f:
        kept, span = lines_near(f, windows)
    events = parse_trace(kept)
    kthreads = kernel_thread_pids()
    slept = asleep or [False] * len(windows)
    out = [
        attribute(events, d, r, loop_tid, ours, kthreads, timer=timer, asleep=a)
        for (d, r), a in zip(windows, slept, strict=True)
    ]
    shown = excerpts(kept, [(d - 1_000_000, r + 500_000) for d, r in windows])
    for got, lines in zip(out, shown, strict=True):
        got["lines"] = lines
    return out, span


def run_gaps(
    events: list[Event], pid: int, longer_than_ns: int, steady: int = 0
) -> list[tuple[int, int]]:
    """The spans between two consecutive switch-ins of task ``pid`` longer than
    ``longer_than_ns``, as (first switch-in, next switch-in): when a periodic thread (the
    robot emulator) did not run again in time. ``steady``: only where at least ``steady``
    of the ``2 × steady`` intervals before, and the two after, are within
    ``longer_than_ns`` (the thread was in its periodic loop, stalls cluster, and it went
    on with it: not starting or ending)."""
    tid = str(pid)
    ins = [e.ts_ns for e in events if e.name == "sched_switch" and e.fields["next_pid"] == tid]
    gaps: list[tuple[int, int]] = []
    for k in range(1, len(ins)):
        if ins[k] - ins[k - 1] <= longer_than_ns:
            continue
        if steady:
            before = [ins[j] - ins[j - 1] for j in range(max(1, k - 2 * steady), k)]
            after = [ins[j] - ins[j - 1] for j in (k + 1, k + 2) if j < len(ins)]
            regular = sum(1 for v in before if v <= longer_than_ns)
            if regular < steady or len(after) < 2 or max(after) > longer_than_ns:
                continue
        gaps.append((ins[k - 1], ins[k]))
    return gaps
