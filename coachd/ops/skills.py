"""``coachd skill list | show | replay | export | import``: the skills a lab has taught.

A skill file is written by the learner (``coachd learner --skill NAME``) into
the skills folder; these commands list and show them, replay one on the
daemon (preview, motion filter and gate as always, no learning, at a reduced
speed on hardware unless told otherwise) and move them between machines as
single self-contained files.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from coachd.errors import CoachdError
from coachd.learning.skill_file import (
    SUFFIX,
    Skill,
    SkillFileError,
    check_name,
    list_skills,
    load_skill,
    profile_digest,
    save_skill,
    skill_path,
    skills_folder,
)
from coachd.safety.limits import PreviewRejected

HARDWARE_FIRST_SPEED = 0.1  # the documented default of a replay on a real arm
EX_FAULT = 3  # as `coachd daemon`: the daemon faulted


def _when(t: float) -> str:
    return time.strftime("%Y-%m-%d %H:%M", time.localtime(t))


def _number(value: object) -> str:
    return f"{value:.3f}" if isinstance(value, int | float) else "—"


def _cost(skill: Skill) -> str:
    c = skill.relative_cost
    return "—" if c is None else f"{c:.3f}"


def list_command(args: argparse.Namespace) -> int:
    folder = skills_folder(args.skills)
    skills, bad = list_skills(folder)
    for line in bad:
        print(f"coachd skill list: skipped {line}", file=sys.stderr)
    if not skills:
        print(f"no skills in {folder} (the learner writes one with --skill NAME)")
        return 0
    rows = [("name", "robot", "task", "primitive", "roll-outs", "cost", "updated")]
    for s in skills:
        p = s.primitive
        rows.append(
            (
                s.name,
                s.robot,
                str(s.task.get("kind", "?")),
                f"{p.type} {p.space} {len(p.dims)}x{p.n_basis}",
                str(s.rollouts),
                _cost(s),
                _when(s.updated),
            )
        )
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    for r in rows:
        print("  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip())
    print(f"({folder}; cost: the policy's relative to its first)")
    return 0


def _load(ref: str, folder_arg: str | None) -> tuple[Path, Skill]:
    path = skill_path(ref, skills_folder(folder_arg))
    if not path.exists() and "/" not in ref and not ref.endswith(".json"):
        raise SkillFileError(f"no skill {ref!r} in {path.parent} (`coachd skill list`)")
    return path, load_skill(path)


def show_command(args: argparse.Namespace) -> int:
    path, s = _load(args.name, args.skills)
    p = s.primitive
    print(f"skill {s.name}  ({path})")
    print(f"  robot      {s.robot}")
    print(f"  task       {s.task}")
    print(
        f"  primitive  {p.type}, {p.space} space, dims {list(p.dims)}, {p.n_basis} basis "
        f"functions, {p.duration:g} s at dt {p.dt:g} s"
    )
    print(f"  profile    {s.profile_name} (sha256 {s.profile_sha256[:16]}…)")
    print(f"  learning   {s.method}: {s.rollouts} roll-outs, {s.corrections} corrections")
    if s.curve:
        at = sorted({0, len(s.curve) // 2, len(s.curve) - 1})
        cells = ", ".join(f"{i + 1}: {_number(s.curve[i].get('relative_cost'))}" for i in at)
        print(f"  cost       relative to the first policy after roll-out {cells}")
    _show_advice(s, args.all_advice)
    origin = s.provenance.get("refined_from")
    print(f"  created    {_when(s.created)} on {s.provenance.get('host', '?')}")
    print(f"  updated    {_when(s.updated)} (coachd {s.provenance.get('coachd', '?')})")
    if origin:
        print(f"  refined    from {origin.get('file')} ({origin.get('rollouts')} roll-outs)")
    return 0


SHOWN_PRESSES = 20  # the newest presses `skill show` lists (--all-advice: every one)


def _press_direction(h: tuple[int, ...], dims: tuple[str, ...]) -> str:
    if len(dims) != len(h):  # a joint-space skill: advice is along the task's axes
        dims = tuple("xyz"[: len(h)]) if len(h) <= 3 else tuple(f"d{i}" for i in range(len(h)))
    names = dims
    return " ".join(f"{n}{'+' if v > 0 else '-'}" for n, v in zip(names, h, strict=True) if v)


def _show_advice(s: Skill, every: bool) -> None:
    presses = s.advice
    if not presses:
        print("  advice     no press kept")
        return
    credited = sum(p.credited for p in presses)
    print(f"  advice     {len(presses)} presses kept, {credited} credited")
    shown = presses if every else presses[-SHOWN_PRESSES:]
    if len(shown) < len(presses):
        print(f"             ({len(presses) - len(shown)} earlier; --all-advice lists them)")
    dims = s.primitive.dims if s.primitive.space == "cartesian" else ()
    for p in shown:
        who = p.identity or "unauthenticated"
        print(
            f"    roll-out {p.rollout + 1:>3}  {p.t:6.2f} s  {_press_direction(p.h, dims):<12} "
            f"{p.outcome:<8} {p.source:<9} {who} ({p.sender})"
        )


def export_command(args: argparse.Namespace) -> int:
    _, s = _load(args.name, args.skills)
    out = Path(args.file)
    if out.exists() and not args.force:
        raise SkillFileError(f"{out} exists (--force replaces it)")
    save_skill(out, s)
    print(f"{out}: skill {s.name} ({s.robot}, {s.rollouts} roll-outs)")
    return 0


def import_command(args: argparse.Namespace) -> int:
    s = load_skill(Path(args.file))
    name = check_name(args.name) if args.name else s.name
    folder = skills_folder(args.skills)
    target = folder / f"{name}{SUFFIX}"
    if target.exists() and not args.force:
        raise SkillFileError(f"a skill {name!r} exists in {folder} (--name NEW, or --force)")
    from dataclasses import replace

    save_skill(target, replace(s, name=name))
    print(f"{target}: skill {name} ({s.robot}, {s.rollouts} roll-outs)")
    return 0


# -- replay ----------------------------------------------------------------------------


@dataclass
class ReplayRecorder:
    """Keeps each replayed roll-out's record (copies, outside the cycle's arrays)."""

    records: list[dict[str, np.ndarray]]

    def __call__(self, record: Any) -> None:
        self.records.append(record.trimmed())


def replay_speed(given: float | None, driver: str) -> float:
    """``--speed``, else 1 in simulation and :data:`HARDWARE_FIRST_SPEED` on a real arm."""
    if given is not None:
        return given
    return 1.0 if driver == "mujoco" else HARDWARE_FIRST_SPEED


def replay_command(args: argparse.Namespace) -> int:
    from coachd.config.cli import profile_from_args
    from coachd.daemon.main import HAND_STARTED_PRIORITY, run_daemon
    from coachd.daemon.setup import sim_setup
    from coachd.wiring import bus_config

    path, s = _load(args.name, args.skills)
    if not (args.profile or args.config):
        args.profile = s.profile_name
    loaded = profile_from_args(args)
    setup = sim_setup(loaded, pace=False)
    if setup.robot.name != s.robot:
        raise SkillFileError(
            f"{path}: learned on {s.robot}, the profile {loaded.name} drives {setup.robot.name}"
        )
    if setup.space != s.primitive.space:
        raise SkillFileError(
            f"{path}: a {s.primitive.space}-space skill, the profile's primitive.space is "
            f"{setup.space}"
        )
    if profile_digest(loaded.resolved()) != s.profile_sha256:
        print(
            f"note: the settings of {loaded.name} differ from those {s.name} was learned with "
            f"(on {s.profile_name}); the replay uses these (their limits and driver)",
            file=sys.stderr,
        )
    if args.times < 1:
        raise CoachdError(f"--times {args.times}: at least 1")
    speed = replay_speed(args.speed, setup.driver)
    if setup.driver != "mujoco" and args.fast:
        raise CoachdError("--fast (no pacing) is for simulation only")
    primitive = s.primitive.build(speed)
    print(
        f"replaying {s.name} on {loaded.name} at {100 * speed:g} % speed "
        f"({primitive.duration:g} s a roll-out, {args.times}x); Ctrl-C stops",
        file=sys.stderr,
    )
    recorder = ReplayRecorder([])
    try:
        result = run_daemon(
            loaded,
            rollouts=args.times,
            pace=not args.fast,
            bus=None if args.no_bus else bus_config(loaded.profile, args.bus),
            mode="repeat",
            realtime_priority=args.realtime_priority or None,
            # as `coachd daemon` started by hand: SCHED_FIFO unless told (0: none) or --fast
            fallback_priority=None if args.fast else HAND_STARTED_PRIORITY,
            primitive=primitive,
            on_rollout=recorder,
        )
    except PreviewRejected as exc:
        raise SkillFileError(f"{path}: the preview refuses it on {loaded.name}: {exc}") from None
    completed = int(result["completed"])  # type: ignore[call-overload]
    print(f"{s.name}: {completed} of {args.times} replays completed at {100 * speed:g} % speed")
    if args.out:
        out = _write_replay(Path(args.out), recorder.records, speed)
        print(f"recorded path: {out}")
    if result["fault"] is not None:
        print(f"coachd skill replay: the daemon faulted: {result['fault']}", file=sys.stderr)
        return EX_FAULT
    return 0 if completed == args.times else EX_FAULT


def _write_replay(path: Path, records: list[dict[str, np.ndarray]], speed: float) -> Path:
    arrays: dict[str, np.ndarray] = {"speed": np.array(speed)}
    for i, rec in enumerate(records):
        for key in ("t", "q", "q_target", "q_command", "x_task", "settling"):
            arrays[f"rollout{i}.{key}"] = rec[key]
    np.savez(path, **arrays)  # type: ignore[arg-type]
    return path


def add_parser(sub: argparse._SubParsersAction) -> None:
    from coachd.config.cli import add_profile_args

    skill = sub.add_parser(
        "skill", help="learned skills: list, show, replay on the daemon, export, import"
    )
    cmds = skill.add_subparsers(dest="skill_command", required=True)

    def folder(p: argparse.ArgumentParser) -> None:
        p.add_argument(
            "--skills",
            default=None,
            metavar="DIR",
            help="the skills folder (default: $COACHD_SKILLS, else "
            "$XDG_DATA_HOME/coachd/skills, else ~/.local/share/coachd/skills)",
        )

    ls = cmds.add_parser("list", help="the skills in the skills folder")
    folder(ls)
    ls.set_defaults(func=list_command)
    show = cmds.add_parser("show", help="a skill's robot, task, primitive, profile and curve")
    show.add_argument("name", help="a skill name, or a path to a skill file")
    show.add_argument(
        "--all-advice",
        action="store_true",
        help=f"list every press of the advice history (default: the newest {SHOWN_PRESSES})",
    )
    folder(show)
    show.set_defaults(func=show_command)
    replay = cmds.add_parser(
        "replay", help="execute a skill on the daemon: preview and gate as always, no learning"
    )
    replay.add_argument("name", help="a skill name, or a path to a skill file")
    folder(replay)
    add_profile_args(replay)
    replay.add_argument(
        "--speed",
        type=float,
        default=None,
        help=f"fraction of the learned speed, through the time law (default: 1 in simulation, "
        f"{HARDWARE_FIRST_SPEED:g} on a real arm)",
    )
    replay.add_argument("--times", type=int, default=1, help="how many roll-outs")
    replay.add_argument("--out", default=None, help="write the replayed path (.npz)")
    replay.add_argument("--fast", action="store_true", help="simulation: no pacing")
    replay.add_argument("--no-bus", action="store_true", help="no Zenoh (nobody can watch)")
    replay.add_argument("--realtime-priority", type=int, default=None, help="SCHED_FIFO (0: none)")
    replay.add_argument(
        "--bus", default=None, metavar="ENDPOINT", help="default: the profile's bus.endpoint"
    )
    replay.set_defaults(func=replay_command)
    export = cmds.add_parser("export", help="write a skill as one self-contained file")
    export.add_argument("name", help="a skill name, or a path to a skill file")
    export.add_argument("file", help="the file to write (e.g. reach.skill.json)")
    export.add_argument("--force", action="store_true", help="replace an existing file")
    folder(export)
    export.set_defaults(func=export_command)
    imp = cmds.add_parser("import", help="check a skill file and add it to the skills folder")
    imp.add_argument("file", help="a skill file (coachd skill export wrote it)")
    imp.add_argument("--name", default=None, help="store it under this name")
    imp.add_argument("--force", action="store_true", help="replace a skill of that name")
    folder(imp)
    imp.set_defaults(func=import_command)
