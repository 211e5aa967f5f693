"""The ``coachd`` command. Each subcommand lives next to the code it runs."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from coachd import __version__
from coachd.errors import CoachdError


def _demo(args: argparse.Namespace) -> int:
    from coachd.learning.demo import run_demo

    result = run_demo(
        Path(args.out), n_dofs=args.dofs, n_rollouts=args.rollouts, n_runs=args.runs, seed=args.seed
    )
    print(result.table)
    print(f"plot: {result.plot}\ndata: {result.data}")
    return 0


def _daemon(args: argparse.Namespace) -> int:
    import logging

    from coachd.daemon.main import main as daemon_main

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    return daemon_main(args)


def _bench(args: argparse.Namespace) -> int:
    """Run a script of the repository's bench/ folder with the remaining arguments."""
    import runpy

    script = Path(__file__).resolve().parents[1] / "bench" / f"{args.name}.py"
    if not script.is_file():
        print(f"coachd bench: no benchmark {args.name!r} (looked for {script})", file=sys.stderr)
        return 2
    sys.argv = [str(script), *args.bench_args]
    try:
        runpy.run_path(str(script), run_name="__main__")
    except SystemExit as exc:
        return int(exc.code or 0)
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="coachd", description=__doc__)
    parser.add_argument("--version", action="version", version=f"coachd {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)

    demo = sub.add_parser(
        "demo",
        help="learn the via-point task with the hybrid scheme and a simulated teacher",
    )
    demo.add_argument("--dofs", type=int, default=2, help="planar arm DoF (1 = moving point)")
    demo.add_argument("--rollouts", type=int, default=150)
    demo.add_argument("--runs", type=int, default=5, help="independent seeded runs per method")
    demo.add_argument("--seed", type=int, default=0)
    demo.add_argument("--out", default="runs/demo", help="folder for the plot and JSON")
    demo.set_defaults(func=_demo)

    daemon = sub.add_parser("daemon", help="run the control daemon (MuJoCo sim profiles)")
    daemon.add_argument("--profile", default="sim", help="sim, sim-iiwa, sim-ur5, iiwa-fri")
    daemon.add_argument("--rollouts", type=int, default=None, help="stop after N roll-outs")
    daemon.add_argument("--duration", type=float, default=None, help="stop after S seconds")
    daemon.add_argument("--rate", type=float, default=None, help="loop rate in Hz")
    daemon.add_argument("--fast", action="store_true", help="no pacing: faster than real time")
    daemon.add_argument(
        "--realtime-priority", type=int, default=None, help="SCHED_FIFO priority (when permitted)"
    )
    daemon.add_argument("--lock-memory", action="store_true", help="mlockall (when permitted)")
    daemon.add_argument(
        "--driver-param",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a driver parameter of the profile, e.g. host=10.0.0.5",
    )
    daemon.set_defaults(func=_daemon)

    emulate = sub.add_parser("emulate", help="robot-side protocol emulators")
    emulators = emulate.add_subparsers(dest="emulator", required=True)
    from coachd.tools import fri_emulator

    fri_emulator.add_parser(emulators)
    from coachd.tools import ur_emulator

    ur_emulator.add_parser(emulators)

    bench = sub.add_parser("bench", help="run a benchmark of bench/ (e.g. viapoint --quick)")
    bench.add_argument("name", help="benchmark name: viapoint, letters, loop_timing")
    bench.add_argument("bench_args", nargs=argparse.REMAINDER, help="passed to the benchmark")
    bench.set_defaults(func=_bench)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args))
    except CoachdError as exc:
        print(f"coachd {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
