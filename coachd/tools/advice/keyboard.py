"""``coachd advise keyboard``: corrections and commands from a full-screen terminal view.

Two keys per task axis, as in the paper's experiments (arrows or WASD for
x/y, z/c for a third axis); one key press is one advice. Commands:

    r arm   space start roll-out   p stop   g guidance on/off   e E-STOP
    R re-arm after a fault         u disarm   q quit

The view (curses; it fits 80x24 and uses what a bigger terminal offers)
shows the robot's state and fault in words, the learner's roll-out number
and its mode (PS or COACH), guidance, the cost of the last roll-outs as a
sparkline, what to do next, and the last presses in words with what became
of each: applied, noted, refused, too late, or no answer (see
:mod:`coachd.tools.advice.press_log`). It is redrawn ten times a second in place;
nothing scrolls.
"""

from __future__ import annotations

import contextlib
import curses
import locale
import math
import os
import sys
import time
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np

from coachd.bus.messages import AdviceResult, Event, Plan, Policy, Progress, State
from coachd.bus.schema import Dims
from coachd.bus.session import BusConfig, open_bus
from coachd.launch.signals import interrupt_on_signals
from coachd.tools.advice.client import AdviceClient
from coachd.tools.advice.press_log import DIRECTIONS, Press, PressLog

# key → (axis, sign); arrow keys arrive as escape sequences (or curses key codes)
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
CURSES_KEYS = {
    curses.KEY_LEFT: "\x1b[D",
    curses.KEY_RIGHT: "\x1b[C",
    curses.KEY_DOWN: "\x1b[B",
    curses.KEY_UP: "\x1b[A",
}
COMMAND_KEYS = {
    "r": "arm",
    " ": "start",
    "p": "stop",
    "e": "estop",
    "R": "rearm",
    "u": "disarm",
}
MIN_SIZE = (24, 80)  # rows, columns
SPARKS = "▁▂▃▄▅▆▇█"
SPARKS_ASCII = "_.-=*#"
# what to do next, by the daemon's phase ({arm} etc.: the control that does it)
HINTS = {
    "disarmed": "disarmed: press {arm} to arm",
    "armed": "armed: press {start} to start a roll-out",
    "moving_to_start": "moving to the start pose: {stop} stops",
    "settling": "the roll-out ended: settling",
    "fault": "FAULT: press {rearm} to re-arm (clears the fault; the robot stays still)",
}
COMMAND_LABELS = {
    "arm": "arm",
    "start": "start",
    "stop": "stop",
    "guidance": "guidance",
    "estop": "E-STOP",
    "rearm": "re-arm",
    "disarm": "disarm",
    "quit": "quit",
}


@dataclass(frozen=True)
class Controls:
    """What a client's user presses for each input: the words its view uses."""

    title: str
    axes: tuple[str, ...]  # per task axis, its two controls ("←/→ a/d")
    commands: dict[str, str]  # command → its control ("arm" → "r"), in the order shown

    def name(self, command: str) -> str:
        return self.commands.get(command, f"({command}: not mapped)")


KEYBOARD = Controls(
    title="coachd keyboard",
    axes=("←/→ a/d", "↓/↑ s/w", "z/c"),
    commands={
        "arm": "r",
        "start": "space",
        "stop": "p",
        "guidance": "g",
        "estop": "e",
        "rearm": "R",
        "disarm": "u",
        "quit": "q",
    },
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
    """Keys → advice and commands; everything the view shows."""

    def __init__(self, client: AdviceClient, controls: Controls = KEYBOARD):
        self.client = client
        self.controls = controls
        self.log = PressLog(client.source)
        self.guidance = False
        self.quit = False
        self.plans: dict[int, tuple[int, str]] = {}  # policy version → (roll-out, mode)
        # the learner's planned roll-out as it told this client on its start (first version,
        # roll-out, mode): a client started mid-roll-out missed that roll-out's policies
        self.planned: tuple[int, int, str] | None = None
        self.costs: dict[int, float] = {}  # learner's roll-out count → policy cost / initial
        # a cost that can be 0 or negative (ball-in-a-cup's −reward) is shown as it is, on a
        # linear scale: a ratio to the initial cost means nothing there
        self.relative = True
        self.fault_seen = False

    def on_key(self, key: str) -> Press | None:
        """Act on one key; returns the press it made, if any."""
        if key in AXIS_KEYS:
            axis, sign = AXIS_KEYS[key]
            if axis >= self.client.n_task:
                return None
            h = np.zeros(self.client.n_task, dtype=np.int8)
            h[axis] = sign
            pressed_at = time.time()
            sent = self.client.advise(h, pressed_at)
            return self.log.advice(h, pressed_at, sent)
        if key in COMMAND_KEYS:
            self.client.command(COMMAND_KEYS[key])
            return self.log.command(COMMAND_KEYS[key])
        if key == "g":
            self.guidance = not self.guidance
            name = "guidance_on" if self.guidance else "guidance_off"
            self.client.command(name)
            return self.log.command(name)
        if key == "q":
            self.quit = True
        return None

    def observe(self, msg: object) -> None:
        self.client.observe(msg)
        self.log.observe(msg)
        if isinstance(msg, Policy):
            self.plans[msg.version] = (msg.rollout, msg.mode)
            while len(self.plans) > 256:
                del self.plans[min(self.plans)]
        elif isinstance(msg, Plan):
            self.planned = (msg.version, msg.rollout, msg.mode)
        elif isinstance(msg, Progress):
            self.guidance = msg.guidance
            self.log.guidance = msg.guidance
            self.relative = msg.initial_cost > 0
            scale = msg.initial_cost if self.relative else 1.0
            self.costs[msg.rollout] = msg.policy_cost / scale
        elif isinstance(msg, Event) and msg.kind == "guidance":
            self.guidance = msg.detail == "on"
        elif isinstance(msg, State) and msg.phase == "fault":
            self.fault_seen = True

    def tick(self) -> None:
        c = self.client
        self.log.expire(time.time(), c.daemon_alive, c.learner_alive)

    # -- what the view shows ------------------------------------------------------

    def rollout(self) -> tuple[int, str] | None:
        """The learner's roll-out the daemon runs now (index, mode), when known."""
        st = self.client.state
        if st is None:
            return None
        # a roll-out's versions are consecutive: the version in force belongs to the roll-out
        # of the newest version known at or below it (a policy seen, or the plan it was told)
        known = {v: plan for v, plan in self.plans.items() if v <= st.version}
        if self.planned is not None and self.planned[0] <= st.version:
            known.setdefault(self.planned[0], self.planned[1:])
        return known[max(known)] if known else None

    def axes(self) -> str:
        """The task's axes, each with its controls and directions in words."""
        n = min(self.client.n_task, len(self.controls.axes), len(DIRECTIONS))
        pairs = zip(self.controls.axes[:n], DIRECTIONS[:n], strict=True)
        return "   ".join(f"{keys} {lo}/{hi}" for keys, (lo, hi) in pairs)

    def hint(self) -> str:
        st = self.client.state
        name = self.controls.name
        if not self.client.daemon_alive or st is None:
            return "waiting for the daemon (coachd daemon) on this bus"
        if st.phase == "executing":
            plan = self.rollout()
            if plan is not None and plan[1] == "ps":
                return "a PS roll-out: a press now corrects it, from the next roll-out on"
            return f"advise now: {self.axes()}"
        if st.phase == "armed" and self.fault_seen:
            return f"re-armed and armed: press {name('start')} to start the next roll-out"
        if st.phase == "disarmed" and self.fault_seen:
            return f"re-armed: press {name('arm')} to arm, then {name('start')} to start"
        names = {c: name(c) for c in ("arm", "start", "stop", "rearm")}
        return HINTS.get(st.phase, "").format(**names)


def sparkline(values: list[float], width: int, ascii_only: bool = False, log: bool = True) -> str:
    """The last ``width`` values as bars, on a log scale (0.09 and 0.07 look different)."""
    marks = SPARKS_ASCII if ascii_only else SPARKS
    last = values[-width:]
    vals = [math.log10(max(v, 1e-12)) for v in last] if log else list(last)
    if not vals:
        return ""
    lo, hi = min(vals), max(vals)
    span = hi - lo or 1.0
    return "".join(marks[round((v - lo) / span * (len(marks) - 1))] for v in vals)


STATUS_WORDS = {
    "sent": "sent …",
    "applied": "applied",
    "noted": "noted",
    "refused": "REFUSED",
    "too late": "TOO LATE",
    "no answer": "NO ANSWER",
}


def screen_lines(view: KeyboardClient, rows: int, cols: int, bus: str) -> list[tuple[str, str]]:
    """The whole screen as (style, text) rows; pure, so it is easy to test."""
    c = view.client
    st = c.state
    ascii_only = "utf" not in (locale.getpreferredencoding(False) or "").lower()
    up = {True: "up", False: "DOWN"}
    out: list[tuple[str, str]] = []

    def row(text: str, style: str = "") -> None:
        out.append((style, text[: cols - 1]))

    row(f"{view.controls.title} — bus {bus}", "title")
    row(f"daemon {up[c.daemon_alive]}   learner {up[c.learner_alive]}")
    row("")
    if st is None:
        row("Robot     no state yet")
        row("Fault     –")
    else:
        plan = view.rollout()
        where = "roll-out –" if plan is None else f"roll-out {plan[0]} · {plan[1].upper()}"
        clock = f"{st.rollout_time:5.2f} s" if st.executing else ""
        row(f"Robot     {st.phase.replace('_', ' ').upper():<16} {where:<22} {clock}")
        row(f"Fault     {st.fault or 'none'}", "fault" if st.fault else "")
    row(f"Guidance  {'on' if view.guidance else 'off'}")
    if view.costs:
        costs = [view.costs[k] for k in sorted(view.costs)]
        n = max(cols - 52, 8)
        shown = f"(last {min(n, len(costs))}{', log' if view.relative else ''})"
        row(
            f"Cost      {costs[-1]:.3g}{'× initial' if view.relative else ''}  "
            f"best {min(costs):.3g}  {sparkline(costs, n, ascii_only, view.relative)}  {shown}"
        )
    else:
        row("Cost      no roll-out evaluated yet")
    row("")
    row(f"▶ {view.hint()}" if not ascii_only else f"> {view.hint()}", "hint")
    row("")
    commands = view.controls.commands
    keys = [
        "Keys  " + view.axes(),
        "  " + "  ".join(f"{ctl} {COMMAND_LABELS.get(cmd, cmd)}" for cmd, ctl in commands.items()),
    ]
    room = rows - len(out) - len(keys) - 2
    row("Last presses", "bold")
    presses = list(view.log.presses)[-max(room, 0) :] if room > 0 else []
    for p in presses:
        stamp = time.strftime("%H:%M:%S", time.localtime(p.at))
        status = STATUS_WORDS.get(p.status, p.status)
        style = "bad" if p.status in ("refused", "too late", "no answer") else ""
        row(f"  {stamp}  {p.words:<14} {status:<10} {p.detail}", style)
    while len(out) < rows - len(keys) - 1:
        row("")
    for k in keys:
        row(k, "dim")
    return out[: rows - 1]


def keyboard_styles() -> dict[str, int]:
    styles = {"title": curses.A_BOLD, "bold": curses.A_BOLD, "dim": curses.A_DIM}
    styles["fault"] = styles["bad"] = curses.A_BOLD
    styles["hint"] = curses.A_BOLD
    if curses.has_colors():
        curses.start_color()
        curses.use_default_colors()
        curses.init_pair(1, curses.COLOR_RED, -1)
        curses.init_pair(2, curses.COLOR_CYAN, -1)
        styles["fault"] = styles["bad"] = curses.color_pair(1) | curses.A_BOLD
        styles["hint"] = curses.color_pair(2) | curses.A_BOLD
    return styles


def draw(scr: Any, view: KeyboardClient, bus: str, styles: dict[str, int]) -> None:
    rows, cols = scr.getmaxyx()
    scr.erase()
    if rows < MIN_SIZE[0] or cols < MIN_SIZE[1]:
        title = view.controls.title
        scr.addnstr(0, 0, f"{title} needs {MIN_SIZE[1]}x{MIN_SIZE[0]}", cols - 1)
        scr.addnstr(1, 0, f"(this terminal is {cols}x{rows}); q quits", cols - 1)
    else:
        for y, (style, text) in enumerate(screen_lines(view, rows, cols, bus)):
            scr.addnstr(y, 0, text, cols - 1, styles.get(style, 0))
    scr.refresh()


# what the full-screen view shows (and a press's answers), subscribed before announcing
VIEWED = (State, Progress, Event, Policy, Plan, AdviceResult)


def _loop(scr: Any, box: Any, view: KeyboardClient, bus: str) -> None:
    curses.curs_set(0)
    scr.keypad(True)
    scr.timeout(50)
    styles = keyboard_styles()
    decoder = KeyDecoder()
    next_draw = 0.0
    while not view.quit:
        try:
            ch: int | str | None = scr.get_wch()  # waits up to the timeout
        except curses.error:
            ch = None  # no key
        if isinstance(ch, int) and ch in CURSES_KEYS:
            view.on_key(CURSES_KEYS[ch])
        elif isinstance(ch, str):
            for key in decoder.feed(ch):
                view.on_key(key)
        while (msg := box.get(0.0)) is not None:
            view.observe(msg)
        now = time.monotonic()
        if now >= next_draw:
            next_draw = now + 0.1
            view.tick()
            draw(scr, view, bus, styles)


def run_keyboard(bus: BusConfig, dims: Dims) -> dict[str, Any]:
    """The full-screen view until q, Ctrl-C or SIGTERM; the terminal is restored on exit."""
    locale.setlocale(locale.LC_ALL, "")
    os.environ.setdefault("ESCDELAY", "25")  # an Esc-prefixed arrow key is not a lone Esc
    with open_bus(bus, "client", dims, announce=False) as session:
        client = AdviceClient(session, "keyboard")
        view = KeyboardClient(client)
        box = session.mailbox(*VIEWED)
        session.announce()  # only now: the learner answers a client's appearance with its plan
        with contextlib.suppress(KeyboardInterrupt):  # Ctrl-C / SIGTERM: curses restores it
            curses.wrapper(_loop, box, view, bus.resolved_endpoint)
        recent: deque[Press] = view.log.presses
        return {
            "sent": client.sent,
            "commands": client.commands,
            "limited": client.limited,
            "presses": [{"words": p.words, "status": p.status} for p in recent],
        }


def main(args: Any) -> int:
    with interrupt_on_signals():
        return _main(args)


def _main(args: Any) -> int:
    from coachd.config.cli import profile_from_args
    from coachd.wiring import bus_config, profile_dims

    if not (sys.stdin.isatty() and sys.stdout.isatty()):
        print("coachd advise keyboard: needs a terminal (stdin and stdout)", file=sys.stderr)
        return 2
    profile = profile_from_args(args)
    run_keyboard(bus_config(profile.profile, args.bus), profile_dims(profile))
    return 0
