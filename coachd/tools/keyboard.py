"""``coachd advise keyboard``: corrections and commands from a terminal.

Two keys per task axis, as in the paper's experiments (arrows or WASD for
x/y, z/c for a third axis); one key press is one advice. Commands:

    r arm   space start roll-out   p stop   g guidance on/off   e E-STOP
    R re-arm after a fault         u disarm   q quit

The terminal is switched to cbreak mode (no echo, keys arrive one by one)
and restored on exit; a one-line status at the bottom shows whether the
daemon and the learner are alive, the phase, the cost and what was sent.
"""

from __future__ import annotations

import os
import select
import sys
import termios
import time
import tty
from typing import Any

import numpy as np

from coachd.bus.messages import Event, Progress, State
from coachd.bus.schema import Dims
from coachd.bus.session import BusConfig, open_bus
from coachd.launch.signals import interrupt_on_signals
from coachd.tools.advice_client import AdviceClient

# key → (axis, sign); arrow keys arrive as escape sequences
AXIS_KEYS: dict[str, tuple[int, int]] = {
    "\x1b[D": (0, -1),
    "\x1b[C": (0, +1),
    "\x1b[B": (1, -1),
    "\x1b[A": (1, +1),
    "a": (0, -1),
    "d": (0, +1),
    "s": (1, -1),
    "w": (1, +1),
    "z": (2, -1),
    "c": (2, +1),
}
COMMAND_KEYS = {
    "r": "arm",
    " ": "start",
    "p": "stop",
    "e": "estop",
    "R": "rearm",
    "u": "disarm",
}
HELP = (
    "coachd keyboard: ←/→ or a/d: x   ↓/↑ or s/w: y   z/c: z   r arm  space start  p stop  "
    "g guidance  e E-STOP  R re-arm  u disarm  q quit"
)


class KeyDecoder:
    """Bytes from the terminal → key names (handles split escape sequences)."""

    def __init__(self) -> None:
        self._buf = ""

    def feed(self, text: str) -> list[str]:
        self._buf += text
        keys = []
        while self._buf:
            if self._buf.startswith("\x1b"):
                if len(self._buf) < 3:
                    break  # wait for the rest of the sequence
                keys.append(self._buf[:3])
                self._buf = self._buf[3:]
            else:
                keys.append(self._buf[0])
                self._buf = self._buf[1:]
        return keys


class KeyboardClient:
    def __init__(self, client: AdviceClient):
        self.client = client
        self.guidance = False
        self.quit = False

    def on_key(self, key: str) -> str | None:
        """Act on one key; returns what it did (for the status line)."""
        if key in AXIS_KEYS:
            axis, sign = AXIS_KEYS[key]
            if axis >= self.client.n_task:
                return None
            h = np.zeros(self.client.n_task, dtype=np.int8)
            h[axis] = sign
            sent = self.client.advise(h)
            return f"advice {h.tolist()}" + ("" if sent else " (rate-limited)")
        if key in COMMAND_KEYS:
            self.client.command(COMMAND_KEYS[key])
            return COMMAND_KEYS[key]
        if key == "g":
            self.guidance = not self.guidance
            name = "guidance_on" if self.guidance else "guidance_off"
            self.client.command(name)
            return name
        if key == "q":
            self.quit = True
            return "quit"
        return None


def run_keyboard(bus: BusConfig, dims: Dims, *, fd: int | None = None) -> dict[str, Any]:
    fd = sys.stdin.fileno() if fd is None else fd
    out = sys.stdout
    saved = termios.tcgetattr(fd) if os.isatty(fd) else None
    with open_bus(bus, "client", dims) as session:
        client = AdviceClient(session, "keyboard")
        keys = KeyboardClient(client)
        box = session.mailbox(State, Progress, Event)
        decoder = KeyDecoder()
        last = ""
        next_status = 0.0
        try:
            if saved is not None:
                tty.setcbreak(fd)
            out.write(HELP + "\n")
            out.flush()
            while not keys.quit:
                ready, _, _ = select.select([fd], [], [], 0.05)
                if ready:
                    data = os.read(fd, 64)
                    if not data:
                        break  # end of input
                    for key in decoder.feed(data.decode(errors="replace")):
                        did = keys.on_key(key)
                        if did:
                            last = did
                while (msg := box.get(0.0)) is not None:
                    client.observe(msg)
                now = time.monotonic()
                if now >= next_status:
                    next_status = now + 0.1
                    line = client.status_line() + (f" | last: {last}" if last else "")
                    out.write("\r\x1b[K" + line[:200])
                    out.flush()
        except KeyboardInterrupt:
            pass
        finally:
            if saved is not None:
                termios.tcsetattr(fd, termios.TCSADRAIN, saved)
            out.write("\n")
            out.flush()
        return {"sent": client.sent, "commands": client.commands, "limited": client.limited}


def main(args: Any) -> int:
    with interrupt_on_signals():
        return _main(args)


def _main(args: Any) -> int:
    from coachd.config.build import bus_config, profile_dims
    from coachd.config.cli import profile_from_args

    profile = profile_from_args(args)
    run_keyboard(bus_config(profile.profile, args.bus), profile_dims(profile))
    return 0
