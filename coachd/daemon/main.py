"""``coachd daemon``: the control daemon as a process.

Runs the roll-out state machine on the chosen set-up: arms, executes the
current policy roll-out after roll-out (the learner and the bus attach in
their own issues), and on SIGINT/SIGTERM stops to standstill, disarms and
prints the timing summary as JSON.
"""

from __future__ import annotations

import json
import logging
import signal
import sys
from dataclasses import asdict, replace
from types import FrameType

from coachd.daemon.core import DaemonCore, Phase
from coachd.daemon.profiles import sim_profile, with_loop
from coachd.daemon.setup import build_core
from coachd.errors import ParameterError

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
) -> dict[str, object]:
    setup = sim_profile(profile, rate=rate, pace=pace)
    if driver_params:
        setup = replace(setup, driver_params={**setup.driver_params, **driver_params})
    setup = with_loop(setup, realtime_priority=realtime_priority, lock_memory=lock_memory)
    completed: list[bool] = []
    core = build_core(setup, on_rollout=lambda r: completed.append(r.completed))
    stop = {"requested": False}

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop["requested"] = True

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    notes = core.start()
    try:
        core.arm()
        cycles_left = None if duration is None else round(duration / setup.loop.period)
        while not stop["requested"]:
            if rollouts is not None and core.rollouts >= rollouts:
                break
            if cycles_left is not None:
                if cycles_left <= 0:
                    break
                cycles_left -= 1
            if core.phase is Phase.ARMED and core.settled:
                core.start_rollout()
            elif core.phase is Phase.DISARMED and core.settled and core.stats.cycles % 100 == 0:
                core.arm()  # a robot-side session may only now allow commanding
            if core.phase is Phase.FAULT:
                break
            core.cycle()
        _stop_to_standstill(core)
    finally:
        for s, handler in old.items():
            signal.signal(s, handler)
        core.close()
    timing = core.timing()
    return {
        "profile": profile,
        "rate_hz": 1.0 / setup.loop.period,
        "rollouts": core.rollouts,
        "completed": sum(completed),
        "phase": core.phase.value,
        "fault": None if core.gate.latched is None else core.gate.latched.detail,
        "realtime": notes,
        "timing": asdict(timing),
    }


def _stop_to_standstill(core: DaemonCore) -> None:
    """A controlled stop: ramp down with Ruckig, then stop commanding."""
    if core.phase in (Phase.MOVING_TO_START, Phase.EXECUTING, Phase.SETTLING):
        core.stop()
    core.run(
        round(5.0 / core.config.period),
        until=lambda: core.phase in (Phase.ARMED, Phase.FAULT, Phase.DISARMED) and core.settled,
    )
    if core.phase is Phase.ARMED:
        core.disarm()
        core.run(2)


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
    )
    json.dump(result, sys.stdout, indent=1)
    sys.stdout.write("\n")
    return 0 if result["fault"] is None else 3
