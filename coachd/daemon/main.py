"""``coachd daemon``: the control daemon as a process.

Serves the bus (state, events, roll-out records; commands and policy
versions in) from the control loop itself, and runs the roll-out state
machine in one of three modes:

* ``serve`` (default) — the operator arms and starts roll-outs by command;
* ``auto`` — arm when the robot allows it and start a roll-out whenever the
  learner queued a new plan (the demo and unattended experiments);
* ``repeat`` — no learner: run the current policy roll-out after roll-out.

On SIGINT/SIGTERM it stops to standstill, disarms and prints the timing
summary as JSON. The Zenoh session is opened before the switch to
real-time scheduling (its threads must not inherit SCHED_FIFO).
"""

from __future__ import annotations

import json
import logging
import signal
import sys
from dataclasses import asdict, replace
from types import FrameType

from coachd.bus.session import BusConfig, open_bus
from coachd.daemon.bus_link import BusLink
from coachd.daemon.core import DaemonCore, Phase
from coachd.daemon.notify import SystemdNotifier, describe
from coachd.daemon.profiles import sim_profile, with_loop
from coachd.daemon.setup import build_core, bus_dims
from coachd.errors import ParameterError

MODES = ("serve", "auto", "repeat")

log = logging.getLogger("coachd.daemon")


def run_daemon(
    profile: str,
    *,
    rollouts: int | None = None,
    duration: float | None = None,
    rate: float | None = None,
    pace: bool = True,
    realtime_priority: int | None = None,
    lock_memory: bool = False,
    driver_params: dict[str, object] | None = None,
    bus: BusConfig | None = None,
    mode: str = "repeat",
) -> dict[str, object]:
    if mode not in MODES:
        raise ParameterError(f"mode {mode!r}: use one of {MODES}")
    setup = sim_profile(profile, rate=rate, pace=pace)
    if driver_params:
        setup = replace(setup, driver_params={**setup.driver_params, **driver_params})
    setup = with_loop(setup, realtime_priority=realtime_priority, lock_memory=lock_memory)
    completed: list[bool] = []
    core = build_core(setup)
    link = None
    session = None
    if bus is not None:
        session = open_bus(bus, "daemon", bus_dims(setup))  # before real-time scheduling
        link = BusLink(session, core, auto=mode == "auto")
        core.on_cycle_start = link.poll
        forward = core.on_rollout
        core.on_rollout = lambda r: (completed.append(r.completed), forward(r))  # type: ignore[misc]
    else:
        core.on_rollout = lambda r: completed.append(r.completed)
    stop = {"requested": False}

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop["requested"] = True

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    notify = SystemdNotifier()
    notes = core.start()  # the driver is connected when this returns
    notify.ready(describe(core))
    max_misses = core.config.max_consecutive_misses
    try:
        if mode != "serve":
            core.arm()
        cycles_left = None if duration is None else round(duration / setup.loop.period)
        while not stop["requested"]:
            if rollouts is not None and core.rollouts >= rollouts:
                break
            if cycles_left is not None:
                if cycles_left <= 0:
                    break
                cycles_left -= 1
            if mode == "repeat":
                if core.phase is Phase.ARMED and core.settled:
                    core.start_rollout()
                elif core.phase is Phase.DISARMED and core.settled and core.stats.cycles % 100 == 0:
                    core.arm()  # a robot-side session may only now allow commanding
                if core.phase is Phase.FAULT:
                    break
            core.cycle()
            if link is not None:
                link.publish()
            notify.after_cycle(core, healthy=core.stats.consecutive_misses < max_misses)
        notify.stopping()
        _stop_to_standstill(core, link)
    finally:
        for s, handler in old.items():
            signal.signal(s, handler)
        core.close()
        notify.close()
        if session is not None:
            session.close()
    timing = core.timing()
    return {
        "profile": profile,
        "mode": mode,
        "rate_hz": 1.0 / setup.loop.period,
        "rollouts": core.rollouts,
        "completed": sum(completed),
        "phase": core.phase.value,
        "fault": None if core.gate.latched is None else core.gate.latched.detail,
        "realtime": notes,
        "timing": asdict(timing),
        "bus_io": None if link is None else link.io_summary(),
    }


def _stop_to_standstill(core: DaemonCore, link: BusLink | None = None) -> None:
    """A controlled stop: ramp down with Ruckig, then stop commanding."""
    core.on_cycle_start = None  # take nothing new from the bus while stopping
    if core.phase in (Phase.MOVING_TO_START, Phase.EXECUTING, Phase.SETTLING):
        core.stop()

    def cycle() -> None:
        core.cycle()
        if link is not None:
            link.publish()

    for _ in range(round(5.0 / core.config.period)):
        if core.phase in (Phase.ARMED, Phase.FAULT, Phase.DISARMED) and core.settled:
            break
        cycle()
    if core.phase is Phase.ARMED:
        core.disarm()
        cycle()
        cycle()


def _param(text: str) -> tuple[str, object]:
    key, sep, value = text.partition("=")
    if not sep or not key:
        raise ParameterError(f"--driver-param {text!r}: use KEY=VALUE")
    for cast in (int, float):
        try:
            return key, cast(value)
        except ValueError:
            pass
    return key, value


def main(args: object) -> int:
    result = run_daemon(
        args.profile,  # type: ignore[attr-defined]
        rollouts=args.rollouts,  # type: ignore[attr-defined]
        duration=args.duration,  # type: ignore[attr-defined]
        rate=args.rate,  # type: ignore[attr-defined]
        pace=not args.fast,  # type: ignore[attr-defined]
        realtime_priority=args.realtime_priority,  # type: ignore[attr-defined]
        lock_memory=args.lock_memory,  # type: ignore[attr-defined]
        driver_params=dict(_param(p) for p in args.driver_param),  # type: ignore[attr-defined]
        bus=None if args.no_bus else BusConfig(endpoint=args.bus or ""),  # type: ignore[attr-defined]
        mode=args.mode,  # type: ignore[attr-defined]
    )
    json.dump(result, sys.stdout, indent=1)
    sys.stdout.write("\n")
    return 0 if result["fault"] is None else 3
