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


def restore_normal_scheduling() -> None:
    with contextlib.suppress(PermissionError, OSError):
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
