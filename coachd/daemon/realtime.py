"""Optional real-time scheduling and memory locking: configured, logged, never required."""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import logging
import os

log = logging.getLogger("coachd.daemon")

_MCL_CURRENT, _MCL_FUTURE = 1, 2


def enable_realtime(priority: int | None, lock_memory: bool) -> list[str]:
    """Try SCHED_FIFO at ``priority`` and ``mlockall``; returns what happened, one line each."""
    notes: list[str] = []
    if priority is not None:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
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


def take_inherited_realtime() -> int | None:
    """If the process was started real-time (systemd's CPUSchedulingPolicy=fifo), drop every
    thread to SCHED_OTHER and return the priority, for the loop thread to take back later:
    no other thread (numpy's BLAS workers, later Zenoh's) may run real-time."""
    if os.sched_getscheduler(0) not in (os.SCHED_FIFO, os.SCHED_RR):
        return None
    priority = os.sched_getparam(0).sched_priority
    for tid in os.listdir("/proc/self/task"):  # threads started at import inherited it
        with contextlib.suppress(ProcessLookupError):
            os.sched_setscheduler(int(tid), os.SCHED_OTHER, os.sched_param(0))
    log.info("started with real-time priority %d: kept for the control loop only", priority)
    return priority


def restore_normal_scheduling() -> None:
    with contextlib.suppress(PermissionError, OSError):
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
