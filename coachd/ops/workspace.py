"""``coachd workspace record``: the workspace box from where a person moves the arm.

The daemon runs (``--mode serve``: it publishes the measured joints and
commands nothing) while the person jogs or hand-guides the arm through the
corners of the space the task may use. This listens to the daemon's state
messages, takes the tool's position (forward kinematics of the *measured*
joints, with the profile's TCP) at every one, and writes a profile that
extends the one recorded with ``limits.workspace`` = the bounding box of
those positions grown by ``margin`` on every side. Axes the arm's task space
does not have (z of a planar arm) keep the profile's values. The file is
checked like any profile before it is kept.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import NDArray

from coachd.bus.messages import State
from coachd.bus.session import Bus
from coachd.config.loader import LoadedProfile
from coachd.errors import CoachdError
from coachd.robots.kinematics import Kinematics

FloatArray = NDArray[np.float64]
MIN_STATES = 10  # fewer: the daemon is not there, or the recording was cut at once


class WorkspaceError(CoachdError):
    """Nothing (or too little) was recorded, or the box would not make a valid profile."""


@dataclass(frozen=True)
class RecordedBox:
    lower: FloatArray  # (3,) m, base frame, margin included
    upper: FloatArray
    states: int  # state messages the box was made from


def tool_positions(
    bus: Bus, kin: Kinematics, until: Callable[[], bool], *, first_timeout: float = 15.0
) -> FloatArray:
    """Tool positions ``(n, n_task)`` from the measured joints of every state until ``until()``."""
    box = bus.mailbox(State)
    seen: list[FloatArray] = []
    start = time.monotonic()
    while not until():
        msg = box.get(0.1)
        if isinstance(msg, State):
            seen.append(kin.fk(msg.q).copy())
        elif not seen and time.monotonic() - start > first_timeout:
            break
    if len(seen) < MIN_STATES:
        raise WorkspaceError(
            f"{len(seen)} state messages from the daemon: is it running on this bus "
            "(coachd daemon --mode serve)?"
        )
    return np.asarray(seen)


def box_around(
    points: FloatArray, axes: tuple[int, ...], margin: float, base: tuple[FloatArray, FloatArray]
) -> RecordedBox:
    """The points' bounding box grown by ``margin``; other axes keep ``base``'s values."""
    if margin < 0:
        raise WorkspaceError(f"margin {margin:g} m: must be ≥ 0")
    lower, upper = base[0].astype(float).copy(), base[1].astype(float).copy()
    idx = list(axes)
    lower[idx] = points.min(axis=0) - margin
    upper[idx] = points.max(axis=0) + margin
    return RecordedBox(lower, upper, int(points.shape[0]))


def _extends(loaded: LoadedProfile) -> str:
    """How the new file names the recorded profile: by name if that finds it, else its path."""
    from coachd.config.loader import load_profile

    try:
        if load_profile(loaded.name).path.resolve() == loaded.path.resolve():
            return loaded.name
    except CoachdError:
        pass
    return str(loaded.path.resolve())


def _nested(overrides: tuple[str, ...]) -> dict[str, Any]:
    """``--set a.b=VALUE`` overrides as the mapping a profile file would hold."""
    out: dict[str, Any] = {}
    for item in overrides:
        key, _, value = item.partition("=")
        *parents, leaf = key.split(".")
        node = out
        for part in parents:
            node = node.setdefault(part, {})
        node[leaf] = yaml.safe_load(value)
    return out


def profile_text(loaded: LoadedProfile, box: RecordedBox, margin: float) -> str:
    """A profile extending ``loaded`` (and its ``--set`` overrides) with the box."""
    stamp = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    data: dict[str, Any] = {"extends": _extends(loaded), **_nested(tuple(loaded.overrides))}
    limits = data.setdefault("limits", {})
    limits["workspace"] = {
        "min": [round(float(x), 4) for x in box.lower],
        "max": [round(float(x), 4) for x in box.upper],
    }
    return (
        f"# written by `coachd workspace record` at {stamp}: the tool's positions in\n"
        f"# {box.states} state messages of the daemon, grown by {margin:g} m on every side\n"
        + yaml.safe_dump(data, sort_keys=False, default_flow_style=None)
    )


def record_workspace(
    loaded: LoadedProfile,
    out: Path,
    *,
    endpoint: str | None = None,
    margin: float = 0.05,
    duration: float | None = None,
    stop: Callable[[], bool] | None = None,
) -> RecordedBox:
    """Listen to the daemon, write ``out`` (a new file) and check it loads as a profile."""
    from coachd.bus.session import open_bus
    from coachd.config.loader import load_profile
    from coachd.config.robot import robot_model
    from coachd.wiring import bus_config, profile_dims

    if out.exists():
        raise WorkspaceError(f"{out} exists: choose a new file (it extends the profile)")
    prof = loaded.profile
    robot = robot_model(prof, loaded.path)
    kin = robot.kinematics()
    end = None if duration is None else time.monotonic() + duration
    done = stop or (lambda: False)

    def until() -> bool:
        return done() or (end is not None and time.monotonic() >= end)

    with open_bus(bus_config(prof, endpoint), "client", profile_dims(loaded)) as bus:
        points = tool_positions(bus, kin, until)
    w = prof.limits.workspace
    box = box_around(points, robot.task_axes, margin, (np.array(w.min), np.array(w.max)))
    out.write_text(profile_text(loaded, box, margin))
    try:
        load_profile(out)
    except CoachdError as exc:
        bad = out.with_suffix(out.suffix + ".rejected")
        out.rename(bad)
        raise WorkspaceError(
            f"the recorded box does not make a valid profile ({bad}): {exc}"
        ) from exc
    return box
