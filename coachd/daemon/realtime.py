"""Optional real-time scheduling, memory locking and CPU wake-up latency: configured,
logged, never required.

While the loop runs, ``/dev/cpu_dma_latency`` is held at 0 µs (as cyclictest
does): the kernel keeps the CPUs out of deep idle states, whose exit latency
(tens to hundreds of µs) otherwise lands on the cycle after every sleep —
which is why an idle machine paced worse than a loaded one. Writing it needs
root or CAP_SYS_ADMIN (or a udev rule for the device); where not permitted a
note says so. Closing the file gives the setting back.

The kernel's preemption model is told too (:func:`kernel_preemption`): with
``none`` or ``voluntary`` (a ``PREEMPT_DYNAMIC`` kernel booted without
``preempt=full``), a SCHED_FIFO thread woken by its timer still waits until
whatever kernel code runs on its CPU (another process's system call, page
fault or exit) reaches a preemption point — milliseconds on a busy machine,
told by the timing as ``woken_late`` with no steal behind it.

Logging from the loop's thread goes through a queue to a writer thread
(:func:`queue_logging`): a record costs the cycle a queue put, never a
write to stderr under SCHED_FIFO.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import logging
import logging.handlers
import os
import queue
import struct
import threading

log = logging.getLogger("coachd.daemon")

_MCL_CURRENT, _MCL_FUTURE = 1, 2
# systemd's CPUSchedulingResetOnFork= sets it, and only CAP_SYS_NICE may clear it: the loop
# keeps it (its children never inherit real time), and so does every thread it drops
_RESET_ON_FORK = getattr(os, "SCHED_RESET_ON_FORK", 0x40000000)


def enable_realtime(priority: int | None, lock_memory: bool) -> list[str]:
    """Try SCHED_FIFO at ``priority`` and ``mlockall``; returns what happened, one line each."""
    notes: list[str] = []
    if priority is not None:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO | _RESET_ON_FORK, os.sched_param(priority))
            notes.append(f"SCHED_FIFO priority {priority}")
        except (PermissionError, OSError) as exc:
            notes.append(f"SCHED_FIFO not permitted ({exc}); running SCHED_OTHER")
    if lock_memory:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        if libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) == 0:
            notes.append("memory locked (mlockall)")
        else:
            notes.append(f"mlockall failed (errno {ctypes.get_errno()}); memory not locked")
    for note in notes:
        log.info(note)
    return notes


class CpuLatencyHold:
    """Hold ``/dev/cpu_dma_latency`` at ``microseconds`` while open (PM QoS)."""

    PATH = "/dev/cpu_dma_latency"

    def __init__(self) -> None:
        self._fd: int | None = None

    def hold(self, microseconds: int = 0) -> str:
        try:
            fd = os.open(self.PATH, os.O_WRONLY)
        except OSError as exc:
            return f"{self.PATH} not held ({exc.strerror}): deep CPU idle states stay enabled"
        try:
            os.write(fd, struct.pack("i", microseconds))
        except OSError as exc:
            os.close(fd)
            return f"{self.PATH} not held ({exc.strerror}): deep CPU idle states stay enabled"
        self._fd = fd
        return f"{self.PATH} held at {microseconds} us (no deep CPU idle while the loop runs)"

    def release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


def queue_logging() -> logging.handlers.QueueListener:
    """Route every record through a queue to the handlers configured so far (a writer
    thread); returns the listener (``stop()`` flushes it). Call before real-time starts."""
    root = logging.getLogger()
    handlers = list(root.handlers)
    records: queue.SimpleQueue[logging.LogRecord] = queue.SimpleQueue()
    for h in handlers:
        root.removeHandler(h)
    root.addHandler(logging.handlers.QueueHandler(records))
    listener = logging.handlers.QueueListener(records, *handlers, respect_handler_level=True)
    listener.start()
    return listener


def restore_logging(listener: logging.handlers.QueueListener) -> None:
    listener.stop()
    root = logging.getLogger()
    for h in list(root.handlers):
        if isinstance(h, logging.handlers.QueueHandler):
            root.removeHandler(h)
    for h in listener.handlers:
        root.addHandler(h)


def take_inherited_realtime() -> int | None:
    """If the process was started real-time (systemd's CPUSchedulingPolicy=fifo), drop every
    thread to SCHED_OTHER and return the priority, for the loop thread to take back later:
    no other thread (numpy's BLAS workers, later Zenoh's) may run real-time."""
    if (os.sched_getscheduler(0) & ~_RESET_ON_FORK) not in (os.SCHED_FIFO, os.SCHED_RR):
        return None
    priority = os.sched_getparam(0).sched_priority
    for tid in os.listdir("/proc/self/task"):  # threads started at import inherited it
        with contextlib.suppress(ProcessLookupError):
            normal = os.SCHED_OTHER | _RESET_ON_FORK  # without the flag: EPERM, unprivileged
            os.sched_setscheduler(int(tid), normal, os.sched_param(0))
    log.info("started with real-time priority %d: kept for the control loop only", priority)
    return priority


def current_realtime_priority() -> int | None:
    """The calling thread's SCHED_FIFO/SCHED_RR priority, or None if it runs normally."""
    if (os.sched_getscheduler(0) & ~_RESET_ON_FORK) not in (os.SCHED_FIFO, os.SCHED_RR):
        return None
    return os.sched_getparam(0).sched_priority


def restore_normal_scheduling() -> None:
    with contextlib.suppress(PermissionError, OSError):
        os.sched_setscheduler(0, os.SCHED_OTHER | _RESET_ON_FORK, os.sched_param(0))


PREEMPTION_MODELS = ("none", "voluntary", "full", "lazy", "rt")


def preemption_from(
    sched_preempt: str | None, cmdline: str | None, config: str | None
) -> tuple[str, str] | None:
    """The preemption model, and where it was read, from the texts of
    ``/sys/kernel/debug/sched/preempt`` (the active mode in brackets), ``/proc/cmdline``
    (``preempt=``) and the kernel's build configuration, in that order; None if none tells."""
    if sched_preempt:
        for word in sched_preempt.split():
            if word.startswith("(") and word.endswith(")") and word[1:-1] in PREEMPTION_MODELS:
                return word[1:-1], "sched/preempt"
    config = config or ""
    if "CONFIG_PREEMPT_RT=y" in config:
        return "rt", "kernel config"
    if cmdline:
        for arg in cmdline.split():
            if arg.startswith("preempt=") and arg[8:] in PREEMPTION_MODELS:
                return arg[8:], "kernel command line"
    for option, model in (
        ("CONFIG_PREEMPT_NONE=y", "none"),
        ("CONFIG_PREEMPT_VOLUNTARY=y", "voluntary"),
        ("CONFIG_PREEMPT_LAZY=y", "lazy"),
        ("CONFIG_PREEMPT=y", "full"),
    ):
        if option in config:
            return model, "kernel config"
    return None


def kernel_preemption() -> str:
    """One line on the running kernel's preemption model, for the loop's notes."""

    def read(path: str) -> str | None:
        try:
            if path.endswith(".gz"):
                import gzip

                with gzip.open(path, "rt") as f:
                    return f.read()
            with open(path) as f:
                return f.read()
        except OSError:
            return None

    config = read("/proc/config.gz") or read(f"/boot/config-{os.uname().release}")
    found = preemption_from(read("/sys/kernel/debug/sched/preempt"), read("/proc/cmdline"), config)
    if found is None:
        return "kernel preemption model unknown (no sched/preempt, command line or config)"
    model, source = found
    if model in ("none", "voluntary"):
        return (
            f"kernel preemption: {model} ({source}): a real-time thread waits for the kernel "
            "work on its CPU to yield (boot with preempt=full, or a PREEMPT_RT kernel)"
        )
    return f"kernel preemption: {model} ({source})"


class CpuIsolation:
    """Give the loop thread one CPU to itself, as far as this process may (opt-in,
    ``loop.isolate_cpu``); :meth:`restore` puts back every system setting it changed.

    * the loop thread is pinned to ``cpu``; every other thread of the daemon (the
      planner, the steal sampler, the log writer, the bus's) to the other CPUs;
    * every interrupt the kernel lets move (``/proc/irq/N/smp_affinity_list``) and
      the unbound work queues (``/sys/devices/virtual/workqueue/cpumask``) go to the
      other CPUs, and every kernel thread that accepts an affinity (the unbound ones,
      such as ``kdamond``; per-CPU ones refuse) is moved there too (root only).

    Other processes are left where they are: they are not the daemon's to move (on a
    dedicated controller, ``isolcpus=`` or a cpuset does that for the whole system).
    """

    IRQ_ROOT = "/proc/irq"
    WORKQUEUE_MASK = "/sys/devices/virtual/workqueue/cpumask"

    def __init__(self) -> None:
        self._irqs: dict[str, str] = {}  # path -> the affinity list it had
        self._workqueue: str | None = None
        self._kthreads: dict[int, set[int]] = {}
        self._cpu: int | None = None
        self._loop_affinity: set[int] | None = None  # the loop thread's, before

    def isolate(self, cpu: int, system: bool = True) -> list[str]:
        """Pin and move (call from the loop thread); returns what happened, one line each.
        ``system=False``: only this process's threads (the interrupts, work queues and
        kernel threads stay where they are)."""
        cpus = set(range(os.cpu_count() or 1))
        if cpu not in cpus or len(cpus) < 2:
            return [f"loop.isolate_cpu {cpu}: needs one of CPUs {sorted(cpus)} and another"]
        others = cpus - {cpu}
        others_list = ",".join(str(c) for c in sorted(others))
        notes: list[str] = []
        me = threading.get_native_id()
        moved = 0
        for tid in os.listdir("/proc/self/task"):
            if int(tid) != me:
                with contextlib.suppress(OSError):
                    os.sched_setaffinity(int(tid), others)
                    moved += 1
        self._loop_affinity = os.sched_getaffinity(0)
        os.sched_setaffinity(0, {cpu})
        self._cpu = cpu
        notes.append(f"loop thread pinned to CPU {cpu}; {moved} other threads to CPU {others_list}")
        if system:
            notes.append(self._move_system(others, others_list))
        for note in notes:
            log.info(note)
        return notes

    def _move_system(self, others: set[int], others_list: str) -> str:
        irqs, refused = 0, 0
        with contextlib.suppress(OSError):
            for name in os.listdir(self.IRQ_ROOT):
                path = os.path.join(self.IRQ_ROOT, name, "smp_affinity_list")
                if not name.isdigit() or not os.path.exists(path):
                    continue
                try:
                    with open(path) as f:
                        before = f.read().strip()
                    with open(path, "w") as f:
                        f.write(others_list)
                except OSError:
                    refused += 1
                    continue
                self._irqs[path] = before
                irqs += 1
        try:
            with open(self.WORKQUEUE_MASK) as f:
                before = f.read().strip()
            with open(self.WORKQUEUE_MASK, "w") as f:
                f.write(format(sum(1 << c for c in others), "x"))
            self._workqueue = before
            wq = "unbound work queues moved"
        except OSError as exc:
            wq = f"unbound work queues not moved ({exc.strerror})"
        kthreads = 0
        for pid in _kernel_threads():
            try:
                before_set = os.sched_getaffinity(pid)
                if before_set == others:
                    continue
                os.sched_setaffinity(pid, others)
            except OSError:
                continue  # a per-CPU kernel thread: it stays
            self._kthreads[pid] = before_set
            kthreads += 1
        return (
            f"{irqs} interrupts moved to CPU {others_list} ({refused} not movable), {wq}, "
            f"{kthreads} kernel threads moved (restored at exit)"
        )

    def restore(self) -> None:
        for path, before in self._irqs.items():
            with contextlib.suppress(OSError), open(path, "w") as f:
                f.write(before)
        self._irqs.clear()
        if self._workqueue is not None:
            with contextlib.suppress(OSError), open(self.WORKQUEUE_MASK, "w") as f:
                f.write(self._workqueue)
            self._workqueue = None
        for pid, before in self._kthreads.items():
            with contextlib.suppress(OSError):
                os.sched_setaffinity(pid, before)
        self._kthreads.clear()
        if self._cpu is not None and self._loop_affinity is not None:
            with contextlib.suppress(OSError):
                os.sched_setaffinity(0, self._loop_affinity)
            self._cpu = None


def _kernel_threads() -> list[int]:
    """The pids of the kernel threads (children of kthreadd, pid 2)."""
    pids = []
    for name in os.listdir("/proc"):
        if not name.isdigit():
            continue
        with contextlib.suppress(OSError, IndexError, ValueError):
            with open(f"/proc/{name}/stat") as f:
                stat = f.read()
            if int(stat.rsplit(")", 1)[1].split()[1]) == 2:
                pids.append(int(name))
    return pids
