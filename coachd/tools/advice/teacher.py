"""``coachd advise teacher``: the simulated teacher as a bus client, advising like a person.

It watches the daemon's state stream (the task-space target, at the state
rate), judges it against the task's reference with the learning library's
:class:`~coachd.learning.teachers.SimulatedTeacher` of the task (via-point or
path), and presses after its
reaction delay: the press is stamped with the wall-clock instant the
simulated person presses, and is sent when the state stream reaches it.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import sys
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from coachd.bus.messages import Event, Observation, Progress, State
from coachd.bus.session import BusConfig, open_bus
from coachd.config.cli import profile_from_args
from coachd.config.loader import LoadedProfile
from coachd.config.reload import ProfileReloader
from coachd.launch.signals import interrupt_on_signals
from coachd.learner.setup import learning_setup, teacher_config
from coachd.learning.tasks.ball_in_cup import BallInCupTask
from coachd.learning.teachers import SimulatedTeacher, TeacherConfig
from coachd.tools.advice.client import AdviceClient, RateLimit
from coachd.tools.advice.spectator import BusSpectator
from coachd.wiring import bus_config

log = logging.getLogger("coachd.teacher")


class BusTeacher:
    """Turns the state stream into presses; one episode per executed roll-out."""

    def __init__(
        self,
        client: AdviceClient,
        teacher: SimulatedTeacher,
        reference: object,
        to_task: Callable[[np.ndarray], np.ndarray] = lambda x: x,
    ):
        self.client = client
        self.to_task = to_task
        self.teacher = teacher
        self.reference = reference
        self.episodes = 0
        self.presses = 0
        self._executing = False
        self.pending_config: TeacherConfig | None = None  # a SIGHUP reload, for the next episode

    def on_state(self, st: State) -> None:
        if self.episodes == 0 and not self.client.learner_alive:
            return  # no route to a learner yet (peers connect through gossip): wait for one
        if st.phase == "executing" and not self._executing:
            if self.pending_config is not None:  # the random stream goes on, as before
                self.teacher.config, self.pending_config = self.pending_config, None
            self.teacher.begin_episode(self.episodes)
            self.episodes += 1
        self._executing = st.phase == "executing"
        if self.episodes == 0:
            return
        advice = self.teacher.observe(st.rollout_time, self.to_task(st.x_task), self.reference)
        if advice is not None:
            pressed_at = st.stamp + (advice.t - st.rollout_time)
            if self.client.advise(advice.h.astype(int), pressed_at):
                self.presses += 1


def run_teacher(
    profile: str | LoadedProfile,
    *,
    seed: int = 0,
    config: TeacherConfig | None = None,
    bus: BusConfig | None = None,
    duration: float | None = None,
    episodes: int | None = None,
) -> dict[str, Any]:
    setup = learning_setup(profile)
    cfg = dataclasses.replace(config or setup.settings.teacher, seed=seed + 10_000)
    judge = setup.make_teacher(cfg)
    with open_bus(bus or bus_config(setup.source.profile), "client", setup.dims) as session:
        client = AdviceClient(session, "teacher", RateLimit(rate=50.0, burst=10))
        teacher: BusTeacher | BusSpectator
        kinds: tuple[type, ...] = (State, Progress, Event)
        if isinstance(setup.task, BallInCupTask):  # a person watching the ball (tracker frames)
            teacher = BusSpectator(client, judge, setup.task.toy)  # type: ignore[arg-type]
            kinds += (Observation,)
        else:
            teacher = BusTeacher(client, judge, setup.task.reference, setup.to_task)  # type: ignore[arg-type]
        reloader = ProfileReloader(setup.source, ("teacher",), "teacher").install()
        box = session.mailbox(*kinds)
        end = None if duration is None else time.monotonic() + duration
        show = sys.stderr.isatty()  # a status line for a person; none in the demo's logs
        last_status = 0.0
        try:
            while end is None or time.monotonic() < end:
                msg = box.get(0.1)
                if show and time.monotonic() - last_status > 0.5:
                    last_status = time.monotonic()
                    sys.stderr.write("\r\x1b[K" + client.status_line())
                    sys.stderr.flush()
                if isinstance(msg, State):
                    teacher.on_state(msg)
                elif isinstance(msg, Observation):
                    teacher.on_observation(msg)  # type: ignore[union-attr]
                elif msg is not None:
                    client.observe(msg)
                if episodes is not None and teacher.episodes > episodes:
                    break
                reload = reloader.take()
                if reload is not None and reload.applied:
                    fresh = teacher_config(reload.profile.profile)
                    teacher.pending_config = dataclasses.replace(fresh, seed=cfg.seed)
        except KeyboardInterrupt:
            pass
        finally:
            reloader.uninstall()
        return {"episodes": teacher.episodes, "presses": teacher.presses, "sent": client.sent}


def main(args: Any) -> int:
    with interrupt_on_signals():
        return _main(args)


def _main(args: Any) -> int:
    profile = profile_from_args(args)
    result = run_teacher(
        profile,
        seed=args.seed,
        bus=bus_config(profile.profile, args.bus),
        duration=args.duration,
    )
    json.dump(result, sys.stdout)
    sys.stdout.write("\n")
    return 0
