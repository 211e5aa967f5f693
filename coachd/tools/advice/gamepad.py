"""``coachd advise gamepad``: corrections from any evdev gamepad (d-pad, sticks, buttons).

A d-pad direction or a stick pushed past ``threshold`` of its half-range is
one advice on that task axis (edge-triggered, repeated every
``repeat_interval`` s while held, like a key's auto-repeat); buttons send
commands. The mapping is plain data (:class:`GamepadMapping`), loadable
from YAML with ``--mapping FILE`` — evdev names (``ABS_HAT0X``,
``BTN_SOUTH``) for any pad; the defaults fit the common Xbox/PlayStation
layout under Linux.

In a terminal it shows the keyboard client's full-screen view (robot state,
roll-out and mode, guidance, cost sparkline, each press with what became of
it), with the pad's controls in place of the keys; elsewhere (a pipe, a
unit's journal) one line whenever something changed.
"""

from __future__ import annotations

import contextlib
import curses
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from evdev import ecodes

from coachd.bus.session import BusConfig, open_bus
from coachd.errors import ParameterError, UnavailableError
from coachd.launch.signals import interrupt_on_signals
from coachd.tools.advice.client import AdviceClient
from coachd.tools.advice.keyboard import VIEWED, Controls, KeyboardClient, draw, keyboard_styles
from coachd.validation import check_range, from_mapping

Action = tuple[str, Any]  # ("advice", h) or ("command", name)


@dataclass(frozen=True)
class GamepadMapping:
    # evdev axis → [task axis, sign]; HAT0Y is −1 up, so "up" (+y) needs sign −1
    hats: dict[str, tuple[int, int]] = field(
        default_factory=lambda: {"ABS_HAT0X": (0, 1), "ABS_HAT0Y": (1, -1)}
    )
    sticks: dict[str, tuple[int, int]] = field(
        default_factory=lambda: {"ABS_X": (0, 1), "ABS_Y": (1, -1), "ABS_RY": (2, -1)}
    )
    buttons: dict[str, str] = field(
        default_factory=lambda: {
            "BTN_SOUTH": "start",
            "BTN_EAST": "stop",
            "BTN_WEST": "arm",
            "BTN_NORTH": "guidance",
            "BTN_SELECT": "rearm",
            "BTN_MODE": "estop",
        }
    )
    threshold: float = 0.5  # fraction of the stick's half-range
    repeat_interval: float = 0.25  # s between repeats while held; 0 = no repeat
    stick_range: tuple[int, int] = (-32768, 32767)  # used when the device does not say

    def __post_init__(self) -> None:
        check_range("threshold", self.threshold, 0.05, 0.95)
        check_range("repeat_interval", self.repeat_interval, 0.0, 10.0)
        for name in [*self.hats, *self.sticks]:
            if name not in ecodes.ecodes or not name.startswith("ABS_"):
                raise ParameterError(f"gamepad mapping: {name!r} is not an evdev ABS_ axis")
        for name, cmd in self.buttons.items():
            if name not in ecodes.ecodes or not name.startswith("BTN_"):
                raise ParameterError(f"gamepad mapping: {name!r} is not an evdev BTN_ code")
            if cmd not in ("start", "stop", "arm", "disarm", "rearm", "estop", "guidance"):
                raise ParameterError(f"gamepad mapping: {name} → unknown command {cmd!r}")
        for name, (axis, sign) in [*self.hats.items(), *self.sticks.items()]:
            if axis < 0 or sign not in (-1, 1):
                raise ParameterError(f"gamepad mapping: {name} needs [axis >= 0, sign ±1]")

    @classmethod
    def from_yaml(cls, path: Path) -> GamepadMapping:
        import yaml

        data = yaml.safe_load(Path(path).read_text()) or {}
        if not isinstance(data, dict):
            raise ParameterError(f"{path}: expected a mapping at the top level")
        for key in ("hats", "sticks"):
            if key in data:
                data[key] = {k: tuple(v) for k, v in data[key].items()}
        if "stick_range" in data:
            data["stick_range"] = tuple(data["stick_range"])
        return from_mapping(cls, data, where=str(path))


class GamepadMapper:
    """evdev events → actions. Pure logic: tests feed synthetic InputEvents."""

    def __init__(
        self,
        mapping: GamepadMapping,
        n_task: int,
        ranges: dict[int, tuple[int, int]] | None = None,
    ):
        self.mapping = mapping
        self.n_task = n_task
        self._hats = {ecodes.ecodes[k]: v for k, v in mapping.hats.items() if v[0] < n_task}
        self._sticks = {ecodes.ecodes[k]: v for k, v in mapping.sticks.items() if v[0] < n_task}
        self._buttons = {ecodes.ecodes[k]: v for k, v in mapping.buttons.items()}
        self._ranges = ranges or {}
        self._held: dict[int, tuple[int, int, float]] = {}  # code → (axis, direction, next repeat)
        self.guidance = False

    def _direction(self, code: int, value: int) -> int:
        if code in self._hats:
            return int(np.sign(value))
        lo, hi = self._ranges.get(code, self.mapping.stick_range)
        centre, half = (lo + hi) / 2.0, (hi - lo) / 2.0
        x = (value - centre) / half
        return 0 if abs(x) < self.mapping.threshold else int(np.sign(x))

    def _advice(self, axis: int, direction: int) -> Action:
        h = np.zeros(self.n_task, dtype=np.int8)
        h[axis] = direction
        return ("advice", h)

    def handle(self, event: Any, now: float | None = None) -> list[Action]:
        now = time.monotonic() if now is None else now
        if event.type == ecodes.EV_KEY and event.code in self._buttons and event.value == 1:
            cmd = self._buttons[event.code]
            if cmd == "guidance":
                self.guidance = not self.guidance
                cmd = "guidance_on" if self.guidance else "guidance_off"
            return [("command", cmd)]
        if event.type != ecodes.EV_ABS:
            return []
        spec = self._hats.get(event.code) or self._sticks.get(event.code)
        if spec is None:
            return []
        axis, sign = spec
        direction = self._direction(event.code, event.value) * sign
        held = self._held.get(event.code)
        if direction == 0:
            self._held.pop(event.code, None)
            return []
        if held is not None and held[1] == direction:
            return []  # still held the same way: repeats come from tick()
        self._held[event.code] = (axis, direction, now + self.mapping.repeat_interval)
        return [self._advice(axis, direction)]

    def tick(self, now: float | None = None) -> list[Action]:
        """Auto-repeat for directions still held."""
        if self.mapping.repeat_interval <= 0:
            return []
        now = time.monotonic() if now is None else now
        out = []
        for code, (axis, direction, due) in list(self._held.items()):
            if now >= due:
                self._held[code] = (axis, direction, now + self.mapping.repeat_interval)
                out.append(self._advice(axis, direction))
        return out


def apply(client: AdviceClient, actions: list[Action]) -> None:
    for kind, value in actions:
        if kind == "advice":
            client.advise(value)
        else:
            client.command(value)


def press(view: KeyboardClient, actions: list[Action]) -> None:
    """Send the actions and log each press for the view (what became of it)."""
    for kind, value in actions:
        if kind == "advice":
            pressed_at = time.time()
            view.log.advice(value, pressed_at, view.client.advise(value, pressed_at))
        else:
            view.client.command(value)
            view.log.command(value)
            if value in ("guidance_on", "guidance_off"):
                view.guidance = value == "guidance_on"


AXIS_NAMES = {"ABS_X": "left stick", "ABS_Y": "left stick", "ABS_RX": "right stick"}
AXIS_NAMES["ABS_RY"] = "right stick"


def _control_name(code: str) -> str:
    """BTN_SOUTH → "south" (the bottom face button: A on an Xbox pad, ✕ on a PlayStation)."""
    if code.startswith("ABS_HAT"):
        return "d-pad"
    return AXIS_NAMES.get(code) or code.removeprefix("BTN_").removeprefix("ABS_").lower()


def controls(mapping: GamepadMapping, n_task: int) -> Controls:
    """The view's words for this mapping: which stick or button does what."""
    axes = []
    for axis in range(n_task):
        names = [
            _control_name(code)
            for code, (a, _) in [*mapping.hats.items(), *mapping.sticks.items()]
            if a == axis
        ]
        axes.append("/".join(dict.fromkeys(names)) or "(not mapped)")
    commands = {cmd: _control_name(code) for code, cmd in mapping.buttons.items()}
    commands["quit"] = "q (keyboard)"
    return Controls(title="coachd gamepad", axes=tuple(axes), commands=commands)


def find_gamepad(path: str | None) -> Any:
    import evdev

    if path:
        try:
            return evdev.InputDevice(path)
        except OSError as exc:  # missing, or no read permission (the `input` group)
            raise UnavailableError(
                f"cannot open the gamepad {path}: {exc.strerror or exc} (is it plugged in? "
                "is your user in the `input` group?)"
            ) from None
    for p in evdev.list_devices():
        dev = evdev.InputDevice(p)
        caps = dev.capabilities()
        if ecodes.EV_ABS in caps and ecodes.BTN_SOUTH in caps.get(ecodes.EV_KEY, []):
            return dev
    raise UnavailableError(
        "no gamepad found under /dev/input (plugged in? readable by your user: the `input` "
        "group?); name one with --device /dev/input/eventN"
    )


def run_gamepad(
    bus: BusConfig, dims: Any, mapping: GamepadMapping, device: str | None
) -> dict[str, Any]:
    import select

    dev = find_gamepad(device)
    ranges = {}
    for code, info in dict(dev.capabilities(absinfo=True).get(ecodes.EV_ABS, [])).items():
        ranges[code] = (info.min, info.max)
    mapper = GamepadMapper(mapping, dims.n_task, ranges)
    with open_bus(bus, "client", dims, announce=False) as session:
        client = AdviceClient(session, "gamepad")
        view = KeyboardClient(client, controls(mapping, dims.n_task))
        box = session.mailbox(*VIEWED)
        session.announce()  # subscribed first: the learner's answer to it (its plan) arrives

        def step(timeout: float) -> None:
            """The pad's events and the bus's messages of up to ``timeout`` s."""
            ready, _, _ = select.select([dev.fd], [], [], timeout)
            if ready:
                try:
                    events = list(dev.read())
                except OSError as exc:  # unplugged (ENODEV) or gone
                    raise UnavailableError(
                        f"lost the gamepad {dev.path}: {exc.strerror or exc} (unplugged?)"
                    ) from None
                for event in events:
                    mapper.guidance = view.guidance  # the learner's word, if it changed it
                    press(view, mapper.handle(event))
            press(view, mapper.tick())
            while (msg := box.get(0.0)) is not None:
                view.observe(msg)

        with contextlib.suppress(KeyboardInterrupt):  # Ctrl-C / SIGTERM
            if sys.stdout.isatty() and sys.stdin.isatty():
                curses.wrapper(_screen, view, step, bus.resolved_endpoint)
            else:  # a log, not a screen (a unit, a pipe): one line when something changed
                print(f"coachd gamepad: {dev.name} ({dev.path})", flush=True)
                _log_lines(view, step)
        return {
            "sent": client.sent,
            "commands": client.commands,
            "presses": [{"words": p.words, "status": p.status} for p in view.log.presses],
        }


def _screen(scr: Any, view: KeyboardClient, step: Any, bus: str) -> None:
    """The keyboard client's full-screen view, fed by the pad; q on the keyboard quits."""
    curses.curs_set(0)
    scr.timeout(0)
    styles = keyboard_styles()
    next_draw = 0.0
    while True:
        step(0.02)
        with contextlib.suppress(curses.error):
            if scr.get_wch() == "q":
                return
        now = time.monotonic()
        if now >= next_draw:
            next_draw = now + 0.1
            view.tick()
            draw(scr, view, bus, styles)


def _log_lines(view: KeyboardClient, step: Any) -> None:
    said = ""
    next_look = 0.0
    while True:
        step(0.05)
        now = time.monotonic()
        if now < next_look:
            continue
        next_look = now + 0.5
        view.tick()
        last = view.log.presses[-1] if view.log.presses else None
        line = view.client.status_line()
        if last is not None:
            line += f" | last: {last.words} {last.status} {last.detail}".rstrip()
        if line != said:
            said = line
            print(line, flush=True)


def main(args: Any) -> int:
    with interrupt_on_signals():
        return _main(args)


def _main(args: Any) -> int:
    from coachd.config.cli import profile_from_args
    from coachd.wiring import bus_config, profile_dims

    profile = profile_from_args(args)
    mapping = GamepadMapping.from_yaml(Path(args.mapping)) if args.mapping else GamepadMapping()
    run_gamepad(bus_config(profile.profile, args.bus), profile_dims(profile), mapping, args.device)
    return 0
