"""``coachd record``: the recorder as a process."""

from __future__ import annotations

import json
import logging
import sys
import time
from pathlib import Path
from typing import Any

from coachd.bus.messages import Advice, Event, Progress, Rollout, State
from coachd.bus.session import BusConfig, open_bus
from coachd.launch.signals import interrupt_on_signals
from coachd.learner.setup import learning_setup

log = logging.getLogger("coachd.record")


def run_recorder(
    profile: str,
    *,
    save: Path | None,
    viewer: bool = False,
    connect: str | None = None,
    bus: BusConfig | None = None,
    duration: float | None = None,
) -> dict[str, Any]:
    from coachd.viz.recorder import RerunLogger, open_recording  # Rerun only in this process

    setup = learning_setup(profile)
    kin = _kinematics(profile)
    rec = open_recording(save=save, viewer=viewer, connect=connect)
    counts = {"state": 0, "advice": 0, "rollout": 0, "progress": 0, "event": 0}
    with open_bus(bus or BusConfig(), "recorder", setup.dims, announce=False) as session:
        logger = RerunLogger(rec, setup, kin)
        box = session.mailbox(State, Advice, Rollout, Progress, Event)
        session.announce()  # only now: whoever waits for us may rely on the subscriptions
        handlers = {
            State: ("state", logger.on_state),
            Advice: ("advice", logger.on_advice),
            Rollout: ("rollout", logger.on_rollout),
            Progress: ("progress", logger.on_progress),
            Event: ("event", logger.on_event),
        }
        end = None if duration is None else time.monotonic() + duration
        try:
            while end is None or time.monotonic() < end:
                msg = box.get(0.1)
                if msg is None:
                    continue
                name, handle = handlers[type(msg)]
                try:
                    handle(msg)
                    counts[name] += 1
                except Exception:  # a logging failure must never stop the recording
                    log.exception("could not log a %s message", name)
        except KeyboardInterrupt:
            pass
        finally:
            rec.flush()
            rec.disconnect()
    return {"saved": None if save is None else str(save), "messages": counts}


def _kinematics(profile: str) -> Any:
    from coachd.daemon.profiles import sim_profile

    return sim_profile(profile).robot.kinematics()


def main(args: Any) -> int:
    save = Path(args.save) if args.save else None
    if save is None and not args.viewer and not args.connect:
        save = Path("runs") / f"recording-{time.strftime('%Y%m%d-%H%M%S')}.rrd"
    with interrupt_on_signals():
        try:
            result = run_recorder(
                args.profile,
                save=save,
                viewer=args.viewer,
                connect=args.connect,
                bus=BusConfig(endpoint=args.bus or ""),
                duration=args.duration,
            )
        except ImportError as exc:  # no Rerun: say so; nothing else depends on us
            print(f"coachd record: Rerun is not available ({exc})", file=sys.stderr)
            return 4
    json.dump(result, sys.stdout)
    sys.stdout.write("\n")
    return 0
