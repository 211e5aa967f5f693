"""The ``coachd`` command. Each subcommand lives next to the code it runs."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from coachd import __version__
from coachd.config.cli import add_config_parser, add_profile_args
from coachd.config.errors import ProfileError
from coachd.errors import (
    EX_CONFIG,
    EX_UNAVAILABLE,
    EX_USAGE,
    CoachdError,
    NotRetriedError,
    UnavailableError,
)

EX_DEMO_FAULT = 3  # coachd demo: the daemon faulted
EX_DEMO_PROCESS = 4  # coachd demo: a process failed (named on stderr, with why)

DESCRIPTION = """\
Teach a robot arm a motor skill while it moves: the control daemon runs the
arm (MuJoCo simulation, KUKA LBR over FRI, UR over RTDE, CAN motor arms),
the learner turns your corrections and the task's cost into better movements
(COACH + Policy Search), and you correct it from a keyboard, gamepad or voice.

Start with `coachd demo` (the whole system on a simulated arm, about a
minute). By hand, each in its own terminal: `coachd daemon --mode auto`,
`coachd learner`, `coachd advise keyboard`, `coachd record`.
"""
EPILOG = """\
exit codes: 0 done; 1 `config check` found problems; 2 bad command line or
input; 3 the daemon faulted; 4 a process of `coachd demo` failed (or, for
`coachd record`, Rerun is not installed); 69 something needed is
not there (a port in use, another daemon for the robot, no viewer, no
microphone, the robot does not answer); 78 a profile error; 130 interrupted.
docs/operations.md explains each.
"""


def _demo(args: argparse.Namespace) -> int:
    if args.in_process:
        from coachd.launch.run_folder import new_run_folder
        from coachd.learning.demo import run_demo

        result = run_demo(
            Path(args.out) if args.out else new_run_folder(Path("runs"), "in-process"),
            n_dofs=args.dofs,
            n_rollouts=args.rollouts or 150,
            n_runs=args.runs,
            seed=args.seed,
        )
        print(result.table)
        print(f"plot: {result.plot}\ndata: {result.data}")
        return 0
    from coachd.launch.demo import format_summary

    letters = args.task == "letters"
    try:
        summary = _system_demo(args, letters)
    except KeyboardInterrupt:  # before anything was started
        print("coachd demo: interrupted", file=sys.stderr)
        return 130
    print(format_summary(summary))
    print(f"run folder: {summary['out']}")
    if summary["fault"]:
        print(f"coachd demo: the daemon faulted: {summary['fault']}", file=sys.stderr)
        return EX_DEMO_FAULT
    if summary["interrupted"]:
        return 130
    for name, why in summary["failures"].items():
        print(f"coachd demo: {name} failed: {why}", file=sys.stderr)
    return EX_DEMO_PROCESS if summary["failures"] else 0


def _system_demo(args: argparse.Namespace, letters: bool) -> dict:
    from coachd.launch.demo import DemoOptions, run_system_demo
    from coachd.launch.run_folder import RunFolderError, new_run_folder

    ball = args.task == "ball-in-a-cup"
    if args.profile or args.config:
        profile = args.config or args.profile
        overrides = tuple(args.overrides)
    elif ball:  # the big cup from the demonstration; --set task.cup=small, task.start=scratch
        profile, overrides = "sim-ball-in-cup", tuple(args.overrides)
    else:
        profile = "sim-letters" if letters else "sim"
        overrides = (f"task.letter={args.letter}", *args.overrides) if letters else ()
    if args.resume and args.out is None:
        raise RunFolderError("--resume needs --out: the run folder whose checkpoint to continue")
    name = Path(str(profile)).stem if args.profile or args.config else args.task
    out = Path(args.out) if args.out else new_run_folder(Path("runs"), name)
    return run_system_demo(
        DemoOptions(
            out,
            resume=args.resume,
            record=not args.no_record,
            profile=profile,
            overrides=tuple(overrides),
            rollouts=args.rollouts or (8 if letters else 30 if ball else 40),
            seed=args.seed,
            method=args.method,
            endpoint=args.bus or "",
        )
    )


def _workspace_record(args: argparse.Namespace) -> int:
    import signal

    from coachd.config.cli import profile_from_args
    from coachd.ops.workspace import record_workspace

    loaded = profile_from_args(args)
    stop = {"now": False}
    signal.signal(signal.SIGINT, lambda *_: stop.__setitem__("now", True))
    how = f"for {args.duration:g} s" if args.duration else "until Ctrl-C"
    print(f"recording the tool's positions {how}: move the arm through the workspace's corners")
    box = record_workspace(
        loaded,
        Path(args.out),
        endpoint=args.bus,
        margin=args.margin,
        duration=args.duration,
        stop=lambda: stop["now"],
    )
    lo, hi = (", ".join(f"{x:.3f}" for x in v) for v in (box.lower, box.upper))
    print(f"{args.out}: limits.workspace min [{lo}] max [{hi}] m ({box.states} states)")
    return 0


def _fit(args: argparse.Namespace) -> int:
    from coachd.config.cli import profile_from_args
    from coachd.learning.demo_file import (
        fit_primitive,
        fit_residual,
        load_demonstration,
        plot_fit,
    )

    prof = profile_from_args(args).profile
    p = prof.primitive
    recorded = [load_demonstration(Path(f)) for f in args.demonstrations]
    spaces = {(r.meta.space, r.meta.dims) for r in recorded}
    if len(spaces) != 1:
        raise CoachdError("the demonstrations are of different spaces or dims: fit them apart")
    demos = [r.demo for r in recorded]
    dims = recorded[0].meta.dims
    fitted = fit_primitive(p.type, demos, dims, p.duration, 1.0 / prof.loop.rate, p.n_basis)
    residual = fit_residual(fitted, demos)
    unit = recorded[0].meta.units
    print(f"{p.type} with {p.n_basis} basis functions over {p.duration:g} s, fitted to the mean:")
    for r, e in zip(recorded, residual, strict=True):
        print(f"  {r.path}: RMS residual {e:.4g} {unit}")
    plot = Path(args.plot) if args.plot else recorded[0].path.with_suffix(".fit.png")
    print(f"plot: {plot_fit(plot, fitted, recorded)}")
    files = ", ".join(str(Path(f).resolve()) for f in args.demonstrations)
    print(f"in a profile: primitive: {{initial: demonstration, demonstrations: [{files}]}}")
    return 0


KEYBOARD_JOG_SECONDS = 300.0  # record-demo --keyboard: at most this, unless --duration


def _record_demo(args: argparse.Namespace) -> int:
    import signal

    from coachd.config.cli import profile_from_args
    from coachd.ops.record_demo import parse_jog, record_demonstration

    loaded = profile_from_args(args)
    jog = parse_jog(args.jog)
    stop = {"now": False}
    signal.signal(signal.SIGINT, lambda *_: stop.__setitem__("now", True))
    if args.keyboard:
        how = "jog the arm from the keyboard; q or Enter ends it"
    elif jog:
        how = "the scripted jog moves it"
    else:
        how = "move the arm by hand; Ctrl-C ends it early"
    duration = args.duration or (KEYBOARD_JOG_SECONDS if args.keyboard else 10.0)
    print(f"recording at most {duration:g} s at {loaded.profile.loop.rate:g} Hz: {how}", flush=True)
    rec = record_demonstration(
        loaded,
        Path(args.out),
        duration=duration,
        space=args.space or loaded.profile.primitive.space,
        jog=jog,
        keyboard=args.keyboard,
        stop=lambda: stop["now"],
    )
    moved = ", ".join(f"{v:.3f}" for v in rec.extent)
    print(
        f"{rec.path}: {rec.samples} samples over {rec.seconds:.2f} s (still samples cut: "
        f"{rec.trimmed[0]} before, {rec.trimmed[1]} after); joint ranges [{moved}] rad"
    )
    print(f"fit it: coachd fit {rec.path} {' '.join(_profile_options(args))}".rstrip())
    return 0


def _profile_options(args: argparse.Namespace) -> list[str]:
    ref = ["--config", args.config] if args.config else ["--profile", args.profile or "sim"]
    return ref + [x for o in args.overrides for x in ("--set", o)]


def _daemon(args: argparse.Namespace) -> int:
    import logging

    from coachd.daemon.main import main as daemon_main

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    return daemon_main(args)


def _logging(level: int = 20) -> None:
    import logging

    logging.basicConfig(level=level, format="%(asctime)s %(name)s %(levelname)s %(message)s")


def _learner(args: argparse.Namespace) -> int:
    from coachd.learner.main import main as learner_main

    _logging()
    return learner_main(args)


def _advise(args: argparse.Namespace) -> int:
    import importlib

    _logging(30)
    module = importlib.import_module(f"coachd.tools.advice.{args.module}")
    return int(module.main(args))


def _record(args: argparse.Namespace) -> int:
    from coachd.viz.main import main as record_main

    _logging(30)
    return record_main(args)


def _systemd_install(args: argparse.Namespace) -> int:
    from coachd.ops.systemd_install import main as install_main

    return install_main(args)


def _security_init(args: argparse.Namespace) -> int:
    from coachd.bus.credentials import init_credentials, profile_keys

    folder = Path(args.out)
    robots = args.robot or ["sim"]
    init_credentials(folder, robots, args.host)
    print(f"wrote a CA, certificates, keys and passwords (0600) to {folder}", file=sys.stderr)
    print("add to the profile (and run `coachd router` with it, or let the daemon listen):")
    print(profile_keys(folder, robots), end="")
    return 0


def _router(args: argparse.Namespace) -> int:
    from coachd.bus.router import run_router
    from coachd.config.cli import profile_from_args
    from coachd.wiring import bus_config

    _logging(30)
    profile = profile_from_args(args)
    config = bus_config(profile.profile, args.bus)
    if args.listen:
        from dataclasses import replace

        config = replace(config, listen=args.listen)
    return run_router(config)


def _bus_args(p: argparse.ArgumentParser, default: str | None = None) -> None:
    p.add_argument(
        "--bus",
        default=None,
        metavar="ENDPOINT",
        help="the daemon's Zenoh endpoint (default: "
        + (default or "the profile's bus.endpoint, else $COACHD_BUS, else tcp/127.0.0.1:17447")
        + ")",
    )


def _bench(args: argparse.Namespace) -> int:
    """Run a script of the repository's bench/ folder with the remaining arguments."""
    import runpy

    script = Path(__file__).resolve().parents[1] / "bench" / f"{args.name}.py"
    if not script.is_file():
        print(f"coachd bench: no benchmark {args.name!r} (looked for {script})", file=sys.stderr)
        return 2
    sys.argv = [str(script), *args.bench_args]
    sys.path.insert(0, str(script.parent))  # as ``python bench/NAME.py`` has it: its helpers
    try:
        runpy.run_path(str(script), run_name="__main__")
    except SystemExit as exc:
        return int(exc.code or 0)
    return 0


def _benchmarks() -> list[str]:
    folder = Path(__file__).resolve().parents[1] / "bench"
    return sorted(p.stem for p in folder.glob("*.py") if not p.stem.startswith("_"))


class _DefaultsShown(argparse.HelpFormatter):
    """Adds "(default: X)" where a default exists and the help does not say it already."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        default = action.default
        if (
            "default" in text
            or default is None
            or default is False  # a flag (0 == False: test identity, not equality)
            or default == []
            or default == argparse.SUPPRESS
            or action.option_strings == []
        ):
            return text
        return f"{text} (default: %(default)s)"


def _show_defaults(sub: argparse._SubParsersAction) -> None:
    """Every subcommand's parser (and theirs) shows its defaults."""
    original = sub.add_parser

    def add_parser(name: str, **kw: object) -> argparse.ArgumentParser:
        kw.setdefault("formatter_class", _DefaultsShown)
        parser = original(name, **kw)  # type: ignore[arg-type]
        real = parser.add_subparsers

        def add_subparsers(**skw: object) -> argparse._SubParsersAction:
            nested = real(**skw)  # type: ignore[arg-type]
            _show_defaults(nested)
            return nested

        parser.add_subparsers = add_subparsers  # type: ignore[method-assign]
        return parser

    sub.add_parser = add_parser  # type: ignore[method-assign]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="coachd",
        description=DESCRIPTION,
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"coachd {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    _show_defaults(sub)

    demo = sub.add_parser(
        "demo",
        help="the whole system: daemon, learner and simulated teacher learn the via-point task",
    )
    demo.add_argument(
        "--rollouts",
        type=int,
        default=None,
        help="default 40, letters 8, ball-in-a-cup 30 (in-process 150)",
    )
    demo.add_argument("--seed", type=int, default=0, help="random seed of the run")
    demo.add_argument(
        "--task",
        choices=("viapoint", "letters", "ball-in-a-cup"),
        default="viapoint",
        help="what to learn (ball-in-a-cup: the iiwa tosses a ball into a cup, the paper's §6.2.2)",
    )
    demo.add_argument("--letter", default="a", help="with --task letters: the letter to draw")
    demo.add_argument(
        "--method", choices=("hybrid", "ps", "coach"), default=None, help="default: the task's"
    )
    demo.add_argument(
        "--out",
        default=None,
        help="run folder (default: a new runs/<task>-<UTC time>); one holding a run is refused",
    )
    demo.add_argument(
        "--resume", action="store_true", help="continue the checkpoint in --out for --rollouts more"
    )
    demo.add_argument("--no-record", action="store_true", help="no Rerun recording")
    add_profile_args(demo)
    _bus_args(demo, "a free loopback port of its own")
    demo.add_argument(
        "--in-process", action="store_true", help="the one-process learning curves instead"
    )
    demo.add_argument("--dofs", type=int, default=2, help="in-process: planar arm DoF")
    demo.add_argument("--runs", type=int, default=5, help="in-process: seeded runs per method")
    demo.set_defaults(func=_demo)

    daemon = sub.add_parser(
        "daemon", help="run the control daemon: simulation or a real robot, by profile"
    )
    add_profile_args(daemon)
    daemon.add_argument("--rollouts", type=int, default=None, help="stop after N roll-outs")
    daemon.add_argument("--duration", type=float, default=None, help="stop after S seconds")
    daemon.add_argument(
        "--rate", type=float, default=None, help="loop rate in Hz (default: the profile's)"
    )
    daemon.add_argument("--fast", action="store_true", help="no pacing: faster than real time")
    daemon.add_argument(
        "--realtime-priority",
        type=int,
        default=None,
        help="SCHED_FIFO priority of the loop (default: the profile's, else 50, as the demo "
        "and the systemd units; 0: none)",
    )
    daemon.add_argument("--lock-memory", action="store_true", help="mlockall (when permitted)")
    daemon.add_argument(
        "--driver-param",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="short for --set driver.KEY=VALUE (the documented way), e.g. host=10.0.0.5",
    )
    daemon.add_argument(
        "--mode",
        choices=("serve", "auto", "repeat"),
        default="serve",
        help="serve: operator commands; auto: run the learner's plans; repeat: no learner",
    )
    _bus_args(daemon)
    daemon.add_argument("--no-bus", action="store_true", help="run without Zenoh (benchmarks)")
    daemon.set_defaults(func=_daemon)

    learner = sub.add_parser("learner", help="run the learner process (COACH / PS / hybrid)")
    add_profile_args(learner)
    learner.add_argument(
        "--method",
        choices=("hybrid", "ps", "coach"),
        default=None,
        help="default: hybrid (via-point), coach (letters, as in the paper)",
    )
    learner.add_argument("--seed", type=int, default=0, help="random seed of the exploration")
    learner.add_argument("--checkpoint", default=None, help="checkpoint file (resumed if present)")
    learner.add_argument("--rollouts", type=int, default=None, help="stop after N roll-outs")
    learner.add_argument(
        "--realtime-priority",
        type=int,
        default=None,
        help="SCHED_FIFO for the learner's main thread (below the daemon's)",
    )
    learner.add_argument(
        "--person",
        default=None,
        help="credit corrections over this person's calibrated reaction window "
        "(coachd advise calibrate); default: estimated online",
    )
    learner.add_argument(
        "--skill",
        default=None,
        metavar="NAME|FILE",
        help="keep the learned skill in this skill file, updated after every roll-out "
        "(a name: in the skills folder; see `coachd skill`)",
    )
    learner.add_argument(
        "--skills", default=None, metavar="DIR", help="the skills folder (see coachd skill list)"
    )
    _bus_args(learner)
    learner.set_defaults(func=_learner)

    advise = sub.add_parser(
        "advise", help="advice clients: teacher, keyboard, gamepad, voice; calibrate"
    )
    clients = advise.add_subparsers(dest="client", required=True)
    teacher = clients.add_parser("teacher", help="the simulated teacher over the bus")
    add_profile_args(teacher)
    teacher.add_argument("--seed", type=int, default=0, help="random seed of the teacher")
    teacher.add_argument("--duration", type=float, default=None, help="stop after S seconds")
    _bus_args(teacher)
    teacher.set_defaults(func=_advise, module="teacher")
    keyboard = clients.add_parser("keyboard", help="two keys per axis, command keys, live status")
    add_profile_args(keyboard)
    _bus_args(keyboard)
    keyboard.set_defaults(func=_advise, module="keyboard")
    gamepad = clients.add_parser("gamepad", help="any evdev gamepad: d-pad/sticks, buttons")
    add_profile_args(gamepad)
    gamepad.add_argument(
        "--device", default=None, help="/dev/input/eventN (default: the first pad)"
    )
    gamepad.add_argument("--mapping", default=None, help="YAML file with a GamepadMapping")
    _bus_args(gamepad)
    gamepad.set_defaults(func=_advise, module="gamepad")
    voice = clients.add_parser("voice", help="spoken commands, offline (pocketsphinx)")
    add_profile_args(voice)
    voice.add_argument("--file", default=None, help="a WAV file instead of the microphone")
    voice.add_argument(
        "--no-wake-word", action="store_true", help="no 'robot …' prefix (push-to-talk mics)"
    )
    voice.add_argument(
        "--device",
        default=None,
        metavar="NAME|INDEX",
        help="the microphone: an input device's index or part of its name "
        "(default: the system's default input; `python -m sounddevice` lists them)",
    )
    _bus_args(voice)
    voice.set_defaults(func=_advise, module="voice")
    calibrate = clients.add_parser(
        "calibrate", help="measure a person's reaction delay for the learner's credit window"
    )
    calibrate.add_argument("--person", required=True, help="who (letters, digits, - and _)")
    calibrate.add_argument("--trials", type=int, default=20, help="cues to react to (>= 5)")
    calibrate.set_defaults(func=_advise, module="calibrate")

    record = sub.add_parser("record", help="log everything on the bus to Rerun")
    add_profile_args(record)
    record.add_argument(
        "--save",
        default=None,
        metavar="FILE",
        help="write an .rrd file (default without --viewer or --connect: "
        "runs/recording-DATE-TIME.rrd)",
    )
    record.add_argument(
        "--viewer", action="store_true", help="spawn the native Rerun viewer (needs a display)"
    )
    record.add_argument(
        "--connect",
        default=None,
        metavar="URL",
        help="stream to a running viewer, e.g. rerun+http://127.0.0.1:9876/proxy",
    )
    record.add_argument("--duration", type=float, default=None, help="stop after S seconds")
    _bus_args(record)
    record.set_defaults(func=_record)

    add_config_parser(sub)

    fit = sub.add_parser(
        "fit", help="fit the profile's primitive to recorded demonstrations (residual, plot)"
    )
    fit.add_argument("demonstrations", nargs="+", help=".csv (with its .json side-car) or .npz")
    add_profile_args(fit)
    fit.add_argument("--plot", default=None, help="the plot's file (default: next to the first)")
    fit.set_defaults(func=_fit)

    from coachd.ops import skills

    skills.add_parser(sub)

    rec = sub.add_parser(
        "record-demo",
        help="record a demonstration by hand: UR teach mode, KUKA hand guiding (FRI monitors), "
        "CAN motors in zero torque; a scripted jog in simulation",
    )
    add_profile_args(rec)
    rec.add_argument("--out", required=True, help="the file: NAME.csv (+ NAME.json) or NAME.npz")
    rec.add_argument(
        "--duration",
        type=float,
        default=None,
        help="s at most (default 10; with --keyboard 300); Ctrl-C ends it",
    )
    rec.add_argument(
        "--space",
        choices=("joint", "cartesian"),
        default=None,
        help="joint angles, or the tool position through the forward kinematics "
        "(default: the profile's primitive.space)",
    )
    rec.add_argument(
        "--jog",
        action="append",
        default=[],
        metavar="JOINT=RAD",
        help="simulation: move JOINT by RAD over the recording (repeatable)",
    )
    rec.add_argument(
        "--keyboard",
        action="store_true",
        help="simulation: jog the arm from the keyboard while it records (1-9 joint, "
        "←/→ move, +/- speed, q ends)",
    )
    rec.set_defaults(func=_record_demo)

    workspace = sub.add_parser("workspace", help="the workspace box of a profile")
    ws_sub = workspace.add_subparsers(dest="workspace_command", required=True)
    ws_record = ws_sub.add_parser(
        "record",
        help="write a profile whose workspace box is where the arm was moved (daemon running)",
    )
    add_profile_args(ws_record)
    _bus_args(ws_record)
    ws_record.add_argument("--out", required=True, help="the new profile file to write")
    ws_record.add_argument("--margin", type=float, default=0.05, help="m added on every side")
    ws_record.add_argument("--duration", type=float, default=None, help="s (default: Ctrl-C)")
    ws_record.set_defaults(func=_workspace_record)

    sysd = sub.add_parser("systemd", help="install the systemd units (docs/operations.md)")
    sysd_sub = sysd.add_subparsers(dest="systemd_command", required=True)
    install = sysd_sub.add_parser("install", help="copy the units, pointing at this environment")
    install.add_argument("--dest", default="/etc/systemd/system")
    install.add_argument("--bin-dir", default=None, help="where coachd lives (default: this venv)")
    install.set_defaults(func=_systemd_install)

    security = sub.add_parser("security", help="bus identities: CA, certificates, passwords")
    security_sub = security.add_subparsers(dest="security_command", required=True)
    init = security_sub.add_parser(
        "init", help="create a CA and per-role certificates and passwords (all 0600)"
    )
    init.add_argument("--out", required=True, help="an empty or new folder")
    init.add_argument(
        "--robot", action="append", default=[], help="robot name (key prefix); repeatable"
    )
    init.add_argument(
        "--host", action="append", default=[], help="a hub's host name or IP; repeatable"
    )
    init.set_defaults(func=_security_init)

    router = sub.add_parser("router", help="a Zenoh router for several PCs, with bus security")
    add_profile_args(router)
    _bus_args(router)
    router.add_argument("--listen", default=None, metavar="ENDPOINT", help="default: bus.listen")
    router.set_defaults(func=_router)

    emulate = sub.add_parser("emulate", help="robot-side protocol emulators")
    emulators = emulate.add_subparsers(dest="emulator", required=True)
    from coachd.tools.emulators import fri as fri_emulator

    fri_emulator.add_parser(emulators)
    from coachd.tools.emulators import ur as ur_emulator

    ur_emulator.add_parser(emulators)
    from coachd.tools.emulators import can as can_emulator

    can_emulator.add_parser(emulators)
    from coachd.tools.emulators import tracker as tracker_emulator

    tracker_emulator.add_parser(emulators)

    names = ", ".join(_benchmarks()) or "none found"
    bench = sub.add_parser("bench", help="run a benchmark of bench/ (e.g. viapoint --quick)")
    bench.add_argument(
        "name", help=f"benchmark name: {names} (each takes --help; see docs/benchmarks.md)"
    )
    bench.add_argument("bench_args", nargs=argparse.REMAINDER, help="passed to the benchmark")
    bench.set_defaults(func=_bench)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    name = " ".join(x for x in ("coachd", args.command, getattr(args, "client", None)) if x)
    try:
        return int(args.func(args))
    except (
        ProfileError,
        NotRetriedError,
    ) as exc:  # systemd's units do not restart on this (EX_CONFIG)
        print(f"{name}: error: {exc}", file=sys.stderr)
        return EX_CONFIG
    except UnavailableError as exc:  # a port, a viewer, a microphone, a robot
        print(f"{name}: error: {exc}", file=sys.stderr)
        return EX_UNAVAILABLE
    except CoachdError as exc:
        from coachd.drivers.base import DriverError  # e.g. the robot does not answer

        print(f"{name}: error: {exc}", file=sys.stderr)
        return EX_UNAVAILABLE if isinstance(exc, DriverError) else EX_USAGE


if __name__ == "__main__":
    raise SystemExit(main())
