"""Command-line options that choose a profile, shared by every ``coachd`` process."""

from __future__ import annotations

import argparse
from pathlib import Path

from coachd.config.loader import DEFAULT_PROFILE, LoadedProfile, known_profiles, load_profile


def add_profile_args(p: argparse.ArgumentParser) -> None:
    group = p.add_mutually_exclusive_group()
    group.add_argument(
        "--profile",
        default=None,
        metavar="NAME",
        help=f"a profile by name (default {DEFAULT_PROFILE}): {', '.join(known_profiles())}",
    )
    group.add_argument("--config", default=None, metavar="PATH", help="a profile file")
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a profile key, e.g. loop.rate=250 or task.letter=c (repeatable)",
    )


def profile_from_args(args: argparse.Namespace, extra: list[str] | None = None) -> LoadedProfile:
    ref: str | Path = Path(args.config) if args.config else (args.profile or DEFAULT_PROFILE)
    return load_profile(ref, [*args.overrides, *(extra or [])])


def profile_argv(profile: LoadedProfile) -> list[str]:
    """The options that make a child process load the same profile."""
    ref = ["--profile", profile.name] if profile.name == profile.path.stem else []
    argv = ref or ["--config", str(profile.path)]
    for o in profile.overrides:
        argv += ["--set", o]
    return argv


def add_config_parser(sub: argparse._SubParsersAction) -> None:
    config = sub.add_parser("config", help="check a profile, or show one resolved")
    commands = config.add_subparsers(dest="config_command", required=True)
    check = commands.add_parser("check", help="validate profile files (or shipped names)")
    check.add_argument("profiles", nargs="+", metavar="PATH")
    check.set_defaults(func=_check)
    show = commands.add_parser("show", help="a profile with every default filled in, as YAML")
    show.add_argument("profile", nargs="?", default=DEFAULT_PROFILE, metavar="NAME|PATH")
    show.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    show.set_defaults(func=_show)


def _check(args: argparse.Namespace) -> int:
    import sys

    from coachd.config.errors import ProfileError

    bad = 0
    for text in args.profiles:
        try:
            loaded = load_profile(text)
        except ProfileError as exc:
            bad += 1
            print(f"{text}: {len(exc.problems)} problem(s)", file=sys.stderr)
            for problem in exc.problems:
                print(f"  {problem}", file=sys.stderr)
        else:
            print(f"{text}: ok ({loaded.profile.description or loaded.name})")
    return 1 if bad else 0


def _show(args: argparse.Namespace) -> int:
    print(load_profile(args.profile, args.overrides).to_yaml(), end="")
    return 0
