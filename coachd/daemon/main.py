"""``coachd daemon``: the control daemon as a process.

Serves the bus (state, events, roll-out records; commands and policy
versions in) from the control loop itself, and runs the roll-out state
machine in one of three modes:

* ``serve`` (default) — the operator arms and starts roll-outs by command;
* ``auto`` — arm when the robot allows it and start a roll-out whenever the
  learner queued a new plan (the demo and unattended experiments);
* ``repeat`` — no learner: run the current policy roll-out after roll-out.

On SIGINT/SIGTERM it stops to standstill, disarms and prints the timing
summary and how the stop went as JSON; SIGHUP is logged and changes nothing
(the daemon's parts of a profile apply on a restart). The Zenoh session is
opened before the switch to real-time scheduling (its threads must not inherit
SCHED_FIFO).
"""

from __future__ import annotations

import json
import logging
import signal
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, replace
from types import FrameType
from typing import Any

import numpy as np

from coachd.bus.session import Bus, BusConfig, open_bus, others_serving
from coachd.config.cli import profile_from_args
from coachd.config.errors import ProfileError
from coachd.config.loader import OVERRIDE, LoadedProfile, resolve
from coachd.daemon.bus_link import BusLink
from coachd.daemon.core import DaemonCore, Phase
from coachd.daemon.kernel_trace import our_threads
from coachd.daemon.notify import SystemdNotifier, describe
from coachd.daemon.realtime import queue_logging, restore_logging, take_inherited_realtime
from coachd.daemon.record import RolloutRecord
from coachd.daemon.setup import build_core, bus_dims, sim_setup, with_loop
from coachd.errors import BusError, ParameterError
from coachd.learning.primitive import LinearPrimitive
from coachd.safety.preview import preview_steps
from coachd.wiring import bus_config

MODES = ("serve", "auto", "repeat")
REST_SPEED = 0.01  # rad/s: every joint slower than this counts as at rest
HAND_STARTED_PRIORITY = 50  # SCHED_FIFO when neither the profile nor --realtime-priority says
JOIN_WAIT = 1.5  # s for the liveliness of the bus's other daemons to reach a joining one
REST_WAIT = 1.0  # s of holding after the ramp for the measured arm to come to rest
REST_HOLD = 0.05  # s that every joint must stay below REST_SPEED to count as at rest
STOP_LIMIT = 5.0  # s: a stop ramp that has not settled by then is given up on (and said so)

log = logging.getLogger("coachd.daemon")


def _refuse_a_served_robot(session: Bus) -> None:
    """One daemon per robot on a bus: a second one would fight the first for the arm."""
    cfg = session.config
    joins = bool(cfg.connect) or cfg.mode == "client"  # a listener alone has no peers yet
    who = others_serving(session, wait=JOIN_WAIT if joins else 0.0)
    if who:
        session.close()
        raise BusError(
            f"robot {cfg.robot!r} is already served on this bus by the daemon {', '.join(who)}; "
            "stop that one, or give this system its own robot name (--set bus.robot=NAME) "
            "and port (--bus tcp/127.0.0.1:PORT)"
        )


def run_daemon(
    profile: str | LoadedProfile,
    *,
    rollouts: int | None = None,
    duration: float | None = None,
    pace: bool = True,
    realtime_priority: int | None = None,
    lock_memory: bool | None = None,
    bus: BusConfig | None = None,
    mode: str = "repeat",
    fallback_priority: int | None = None,
    primitive: LinearPrimitive | None = None,
    on_rollout: Callable[[RolloutRecord], None] | None = None,
) -> dict[str, object]:
    """``fallback_priority``: SCHED_FIFO when neither the call, systemd nor the profile say.

    ``primitive``: run this one instead of the profile's (``coachd skill replay``); its
    first plan is previewed against the limits and the workspace before the robot is
    connected, as every plan from a learner is. ``on_rollout`` gets each roll-out's record.
    """
    if mode not in MODES:
        raise ParameterError(f"mode {mode!r}: use one of {MODES}")
    inherited = take_inherited_realtime()  # before any thread exists
    fallback = fallback_priority
    loaded = resolve(profile)
    setup = sim_setup(loaded, pace=pace)
    if primitive is not None:
        setup = replace(setup, primitive=primitive)
    loop = setup.loop
    setup = with_loop(
        setup,
        realtime_priority=realtime_priority or inherited or loop.realtime_priority or fallback,
        lock_memory=loop.lock_memory if lock_memory is None else lock_memory,
    )
    completed: list[bool] = []
    core = build_core(setup)
    if primitive is not None:
        gate = core.gate
        for _ in preview_steps(core.executor.plan.q, primitive.times, gate.limits, gate.kin):
            pass
    link = None
    session = None
    if bus is not None:
        session = open_bus(bus, "daemon", bus_dims(setup))  # before real-time scheduling
        _refuse_a_served_robot(session)
        state_rate = loaded.profile.telemetry.state_rate
        link = BusLink(session, core, state_rate=state_rate, auto=mode == "auto")
        core.on_cycle_start = link.poll
        forward = core.on_rollout
        core.on_rollout = lambda r: (completed.append(r.completed), forward(r))  # type: ignore[misc]
    else:
        forward = core.on_rollout

        def count(r: RolloutRecord) -> None:
            completed.append(r.completed)
            if forward is not None:
                forward(r)

        core.on_rollout = count
    if on_rollout is not None:
        inner = core.on_rollout

        def also(r: RolloutRecord) -> None:
            if inner is not None:
                inner(r)
            on_rollout(r)

        core.on_rollout = also
    stop = {"requested": False, "hangup": False}

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop["hangup" if signum == signal.SIGHUP else "requested"] = True

    handled = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
    old = {s: signal.signal(s, on_signal) for s in handled}
    stopping: dict[str, object] = {}
    notify = SystemdNotifier()
    log_writer = queue_logging()  # the loop's records go to a writer thread, not to stderr
    loop_tid = threading.get_native_id()  # for a kernel trace: whose switches are the loop's
    threads: dict[int, str] = {}
    try:  # from here on everything is closed however it ends (a robot that never answers too)
        notes = core.start()  # the driver is connected when this returns
        if any("not permitted" in n for n in notes):
            log.warning(
                "no real-time priority: the loop may miss deadlines (and fault) while other "
                "processes start; allow it (an rtprio limit in /etc/security/limits.d/, "
                "CAP_SYS_NICE, or the systemd units), or run with --realtime-priority 0 knowingly"
            )
        notify.ready(describe(core))
        threads.update(our_threads())
        max_misses = core.config.max_consecutive_misses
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
            if stop["hangup"]:  # SIGHUP's default would kill the daemon mid-motion
                stop["hangup"] = False
                log.warning(
                    "SIGHUP: the daemon takes no profile changes while running (driver, loop, "
                    "limits, primitive); restart it to apply them. The learner and the "
                    "teacher reload on their own SIGHUP."
                )
        notify.stopping()
        threads.update(our_threads())  # the bus's threads, started meanwhile
        stopping = _stop_to_standstill(core, link)
    finally:
        for s, handler in old.items():
            signal.signal(s, handler)
        core.close()
        notify.close()
        restore_logging(log_writer)
        outbox = link.close() if link is not None else None  # flushed before the session goes
        if session is not None:
            session.close()
    timing = core.timing()
    return {
        "profile": loaded.name,
        "overrides": list(loaded.overrides),
        "mode": mode,
        "rate_hz": 1.0 / setup.loop.period,
        "rollouts": core.rollouts,
        "completed": sum(completed),
        "phase": core.phase.value,
        "fault": None if core.gate.latched is None else core.gate.latched.detail,
        "realtime": notes,
        "loop_tid": loop_tid,
        "spin_s": setup.loop.spin,
        "threads": {str(k): v for k, v in threads.items()},
        "stop": stopping,
        "timing": asdict(timing),
        "planning": core.executor.planner.summary(),
        "bus_io": None if link is None else link.io_summary(),
        "outbox": outbox,
    }


def _stop_to_standstill(core: DaemonCore, link: BusLink | None = None) -> dict[str, object]:
    """A controlled stop: ramp down with Ruckig, then stop commanding. Returns what it took."""
    core.on_cycle_start = None  # take nothing new from the bus while stopping
    core.on_slack = None
    stopped_from = core.phase.value
    if core.phase in (Phase.MOVING_TO_START, Phase.EXECUTING, Phase.SETTLING):
        core.stop()
    v_max = core.gate.limits.v_max
    peak = 0.0
    cycles = 0

    def cycle() -> None:
        nonlocal peak, cycles
        core.cycle()
        cycles += 1
        peak = max(peak, float(np.max(np.abs(core.state.qd) / v_max)))
        if link is not None:
            link.publish()

    started = time.monotonic()
    ended_by = f"not at rest after {STOP_LIMIT:g} s of stopping"
    for _ in range(round(STOP_LIMIT / core.config.period)):
        if core.phase in (Phase.ARMED, Phase.FAULT, Phase.DISARMED) and core.settled:
            ended_by = _why_settled(core)
            break
        cycle()
    # the command is at rest; hold it until the arm is too (servo lag), at most REST_WAIT
    still, need = 0, max(1, round(REST_HOLD / core.config.period))
    for _ in range(round(REST_WAIT / core.config.period)):
        if core.phase is not Phase.ARMED:
            break
        # at rest only once slow for REST_HOLD: a ringing joint passes zero speed at each swing
        still = still + 1 if np.max(np.abs(core.state.qd)) < REST_SPEED else 0
        if still >= need:
            break
        cycle()
    if core.phase is Phase.ARMED:
        core.disarm()
        cycle()
        cycle()
    if core.phase is Phase.FAULT:
        log.warning("stop: %s", ended_by)
    return {
        "from": stopped_from,
        "ended_by": ended_by,
        "seconds": cycles * core.config.period,
        "wall_seconds": time.monotonic() - started,
        "peak_speed_of_limit": peak,  # max over joints of |measured qd| / v_max while stopping
        # rad/s at exit; None when the driver lost the robot (its last state is not "now")
        "final_speed": float(np.max(np.abs(core.state.qd))) if core.driver.state_live else None,
    }


def _named_after_options(
    exc: ProfileError, options: dict[str, str], overrides: list[str]
) -> ProfileError:
    typed = {o.partition("=")[0].strip() for o in overrides}
    problems = [
        replace(p, file=options[p.path], path="")
        if p.file == OVERRIDE and p.path in options and p.path not in typed
        else p
        for p in exc.problems
    ]
    return ProfileError(problems)


def _why_settled(core: DaemonCore) -> str:
    if core.phase is not Phase.FAULT:
        return f"at standstill, {core.phase.value}"
    latched = core.gate.latched
    cause = latched.detail if latched is not None else "driver fault"
    return f"in FAULT, no longer commanding ({cause})"


def main(args: Any) -> int:
    # --driver-param host=… is --set driver.host=…; --rate R is --set loop.rate=R
    options = {f"driver.{p.partition('=')[0]}": f"--driver-param {p}" for p in args.driver_param}
    extra = [f"driver.{p}" for p in args.driver_param]
    if args.rate is not None:
        extra.append(f"loop.rate={args.rate!r}")
        options["loop.rate"] = f"--rate {args.rate:g}"
    try:
        profile = profile_from_args(args, extra)
    except ProfileError as exc:  # name the option the user typed, not the --set it became
        raise _named_after_options(exc, options, args.overrides) from None
    priority = args.realtime_priority
    # as the demo and the units do: a daemon started by hand is as dependable (0: none)
    fallback = HAND_STARTED_PRIORITY if priority is None and not args.fast else None
    result = run_daemon(
        profile,
        rollouts=args.rollouts,
        duration=args.duration,
        pace=not args.fast,
        realtime_priority=priority or None,
        fallback_priority=fallback,
        lock_memory=True if args.lock_memory else None,
        bus=None if args.no_bus else bus_config(profile.profile, args.bus),
        mode=args.mode,
    )
    json.dump(result, sys.stdout, indent=1)
    sys.stdout.write("\n")
    return 0 if result["fault"] is None else 3
