"""SIGINT and SIGTERM as KeyboardInterrupt, whatever the parent left them as.

A process started in the background by a non-interactive shell inherits
SIGINT ignored; under systemd a stop is SIGTERM. Clients and the demo
install this so that both end them the same clean way.
"""

from __future__ import annotations

import contextlib
import signal
from collections.abc import Iterator
from types import FrameType


def _raise(signum: int, frame: FrameType | None) -> None:
    raise KeyboardInterrupt(signal.Signals(signum).name)


@contextlib.contextmanager
def interrupt_on_signals() -> Iterator[None]:
    old = {s: signal.signal(s, _raise) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, handler in old.items():
            signal.signal(s, handler)
