"""``coachd record``: the recorder as a process."""

from __future__ import annotations

import json
import logging
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from coachd.bus.messages import Advice, Event, Observation, Progress, Rollout, State
from coachd.bus.session import BusConfig, open_bus
from coachd.launch.signals import interrupt_on_signals
from coachd.wiring import bus_config

if TYPE_CHECKING:
    from coachd.config.loader import LoadedProfile

log = logging.getLogger("coachd.record")


def run_recorder(
    profile: str | LoadedProfile,
    *,
    save: Path | None,
    viewer: bool = False,
    connect: str | None = None,
    bus: BusConfig | None = None,
    duration: float | None = None,
) -> dict[str, Any]:
    # the profile's robot and task (pinocchio, MuJoCo), and Rerun, only when it records
    from coachd.config.robot import robot_model
    from coachd.learner.setup import learning_setup
    from coachd.viz.recorder import (
        RerunLogger,
        close_recording,
        open_recording,
        workspace_of,
    )

    setup = learning_setup(profile)
    kin = robot_model(setup.source.profile, setup.source.path).kinematics()
    rec = open_recording(save=save, viewer=viewer, connect=connect, workspace=workspace_of(setup))
    counts = {"state": 0, "advice": 0, "rollout": 0, "progress": 0, "event": 0, "observation": 0}
    with open_bus(
        bus or bus_config(setup.source.profile), "recorder", setup.dims, announce=False
    ) as session:
        logger = RerunLogger(rec, setup, kin)
        box = session.mailbox(State, Advice, Rollout, Progress, Event, Observation)
        session.announce()  # only now: whoever waits for us may rely on the subscriptions
        handlers = {
            State: ("state", logger.on_state),
            Advice: ("advice", logger.on_advice),
            Rollout: ("rollout", logger.on_rollout),
            Progress: ("progress", logger.on_progress),
            Event: ("event", logger.on_event),
            Observation: ("observation", logger.on_observation),
        }
        end = None if duration is None else time.monotonic() + duration
        from coachd.daemon.notify import SystemdNotifier

        notifier = SystemdNotifier()  # Type=notify + WatchdogSec= in the unit
        notifier.ready("recording")
        try:
            while end is None or time.monotonic() < end:
                msg = box.get(0.1)
                notifier.alive()  # a recorder stuck in Rerun stops the watchdog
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
            close_recording(rec)
    return {"saved": None if save is None else str(save), "messages": counts}


def main(args: Any) -> int:
    from coachd.config.cli import profile_from_args

    profile = profile_from_args(args)
    tel = profile.profile.telemetry
    save = Path(args.save) if args.save else (Path(tel.save) if tel.save else None)
    viewer = args.viewer or tel.viewer
    connect = args.connect or tel.connect
    if save is None and not viewer and not connect:
        save = Path("runs") / f"recording-{time.strftime('%Y%m%d-%H%M%S')}.rrd"
    with interrupt_on_signals():
        try:
            result = run_recorder(
                profile,
                save=save,
                viewer=viewer,
                connect=connect,
                bus=bus_config(profile.profile, args.bus),
                duration=args.duration,
            )
        except ImportError as exc:  # no Rerun: say so; nothing else depends on us
            print(f"coachd record: Rerun is not available ({exc})", file=sys.stderr)
            return 4
    json.dump(result, sys.stdout)
    sys.stdout.write("\n")
    return 0
