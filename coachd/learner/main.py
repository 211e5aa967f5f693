"""``coachd learner``: the learner as a process (restartable from its checkpoint)."""

from __future__ import annotations

import gc
import json
import logging
import signal
import sys
import time
from dataclasses import replace
from pathlib import Path
from types import FrameType
from typing import Any

from coachd.bus.session import Bus, BusConfig, open_bus
from coachd.config.cli import profile_from_args
from coachd.config.loader import LoadedProfile, resolve
from coachd.config.reload import ProfileReloader
from coachd.daemon.notify import SystemdNotifier
from coachd.daemon.realtime import enable_realtime
from coachd.learner.service import LearnerService
from coachd.learner.setup import learner_settings, learning_setup
from coachd.learner.skill_saver import SkillSaver
from coachd.learning.reaction import ReactionStore
from coachd.wiring import bus_config

log = logging.getLogger("coachd.learner")


class DaemonWait:
    """Says (on stderr, through logging) that the learner waits for a daemon, and when it came."""

    def __init__(self, session: Bus, first: float = 2.0, every: float = 30.0):
        self.presence = session.presence("daemon")
        self.where = f"robot {session.config.robot!r} on {session.config.resolved_endpoint}"
        self.every = every
        self.next_note = time.monotonic() + first
        self.waited = False

    def check(self) -> None:
        self.presence.poll()
        if self.presence.alive:
            if self.waited:
                log.info("the daemon of %s is there: going on", self.where)
                self.waited = False
            self.next_note = time.monotonic() + self.every
        elif time.monotonic() >= self.next_note:
            self.next_note = time.monotonic() + self.every
            self.waited = True
            log.warning("waiting for the daemon of %s (start `coachd daemon`)", self.where)


def run_learner(
    profile: str | LoadedProfile,
    *,
    method: str | None = None,
    seed: int = 0,
    checkpoint: Path | None = None,
    rollouts: int | None = None,
    bus: BusConfig | None = None,
    realtime_priority: int | None = None,
    person: str | None = None,
    skill: Path | None = None,
) -> dict[str, Any]:
    settings = None
    if person is not None:  # a calibrated person: their credit window, fixed
        base = learner_settings(resolve(profile).profile)
        reaction = ReactionStore().load(person)
        settings = replace(base, coach=reaction.coach_config(base.coach), delay_window="fixed")
        log.info("credit window from the calibration of %s", reaction.describe())
    setup = learning_setup(profile, settings)
    method = method or setup.default_method
    saver = SkillSaver(setup, skill, method, seed) if skill is not None else None
    stop = {"requested": False}

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop["requested"] = True

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    # SIGHUP: the COACH constants change between roll-outs; the rest needs a restart
    reloader = ProfileReloader(setup.source, ("learner.coach",), "learner").install()
    try:
        config = bus or bus_config(setup.source.profile)
        with open_bus(config, "learner", setup.dims, announce=False) as session:
            service = LearnerService(
                setup, session, method=method, seed=seed, checkpoint=checkpoint
            )
            service.start()
            # only now, subscribed and with a roll-out planned: a client that sees the learner
            # up may press, and its press is answered (before, it went to no one)
            session.announce()
            notifier = SystemdNotifier()  # Type=notify + WatchdogSec= in the unit
            notifier.ready(f"roll-out {service.rollouts}, version {service.version}")
            # after the session opened: only this thread runs SCHED_FIFO, not Zenoh's
            notes = enable_realtime(realtime_priority, False) if realtime_priority else []
            # the libraries' start-up objects are never scanned again: collections stay short
            gc.collect()
            gc.freeze()
            waiting = DaemonWait(session)
            while not stop["requested"]:
                if rollouts is not None and service.rollouts >= rollouts:
                    break
                service.step(0.02)
                if saver is not None:
                    saver.update(service)
                # a stalled learner (a jammed bus, a stuck evaluation) stops the watchdog
                notifier.alive(f"{service.rollouts} roll-outs, version {service.version}")
                waiting.check()
                reload = reloader.take()
                if reload is not None and reload.applied:
                    service.request_coach(learner_settings(reload.profile.profile).coach)
            if saver is not None:
                saver.update(service, force=True)
            summary = {
                "skill": None if saver is None else str(saver.path),
                "profile": setup.profile,
                "method": method,
                "seed": seed,
                **service.summary(),
            }
            notifier.stopping("learner stopping")
            notifier.close()
            return {**summary, "realtime": notes}
    finally:
        reloader.uninstall()
        for s, handler in old.items():
            signal.signal(s, handler)


def _skill_target(args: Any) -> Path | None:
    ref = getattr(args, "skill", None)
    if not ref:
        return None
    from coachd.learning.skill_file import skill_path, skills_folder

    return skill_path(ref, skills_folder(getattr(args, "skills", None)))


def main(args: Any) -> int:
    profile = profile_from_args(args)
    result = run_learner(
        profile,
        method=args.method,
        seed=args.seed,
        checkpoint=Path(args.checkpoint) if args.checkpoint else None,
        rollouts=args.rollouts,
        bus=bus_config(profile.profile, args.bus),
        realtime_priority=args.realtime_priority,
        person=getattr(args, "person", None),
        skill=_skill_target(args),
    )
    json.dump(result, sys.stdout, indent=1)
    sys.stdout.write("\n")
    return 0
