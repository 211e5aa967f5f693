"""How long a client takes to start, before it opens the bus: imports, settings, sizes.

Each measurement is a fresh interpreter (nothing cached in the process) that times, with
``time.perf_counter``:

* ``import``: importing the entry module of ``coachd record`` (``coachd.viz.main``) and of
  ``coachd advise keyboard`` (``coachd.tools.advice.keyboard``);
* ``ready``: that, plus what the keyboard does before it opens the bus (load the profile,
  its bus settings and message sizes), or for the recorder its learning set-up;

and which of MuJoCo, pinocchio, Ruckig and the daemon's set-up were loaded by then.
``--before DIR`` also measures another checkout of the package (an older commit, unpacked
with ``git archive``; it goes first on ``sys.path``), interleaved with this one.

    git archive 59259c5 coachd | tar -x -C /tmp/before
    python bench/client_startup.py --repeats 15 --before /tmp/before
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

OUT = Path(__file__).resolve().parent / "results" / "startup"
WATCHED = ("mujoco", "pinocchio", "ruckig", "coachd.daemon.setup", "coachd.daemon.core")

# each: (entry module, what it does before it opens the bus, with ``loaded`` the profile)
CLIENTS = {
    "keyboard": (
        "coachd.tools.advice.keyboard",
        "from coachd.config.cli import profile_from_args\n"
        "try:\n"
        "    from coachd.wiring import bus_config, profile_dims\n"
        "except ImportError:  # before: in the daemon's set-up\n"
        "    from coachd.daemon.setup import bus_config, profile_dims\n"
        "from coachd.config.loader import load_profile\n"
        "loaded = load_profile(PROFILE)\n"
        "bus_config(loaded.profile), profile_dims(loaded)\n",
    ),
    "recorder": (
        "coachd.viz.main",
        "from coachd.config.loader import load_profile\n"
        "from coachd.learner.setup import learning_setup\n"
        "learning_setup(load_profile(PROFILE))\n",
    ),
}

PROBE = """\
import json, sys, time
PROFILE = {profile!r}
t0 = time.perf_counter()
import {module}
t1 = time.perf_counter()
at_import = sorted(m for m in {watched!r} if m in sys.modules)
{ready}t2 = time.perf_counter()
at_ready = sorted(m for m in {watched!r} if m in sys.modules)
print(json.dumps({{"import": t1 - t0, "ready": t2 - t0, "at_import": at_import,
                  "at_ready": at_ready}}))
"""


def measure(client: str, profile: str, source: Path | None) -> dict:
    module, ready = CLIENTS[client]
    code = PROBE.format(profile=profile, module=module, ready=ready, watched=WATCHED)
    env = dict(os.environ)
    if source is not None:
        env["PYTHONPATH"] = os.pathsep.join([str(source), env.get("PYTHONPATH", "")])
    out = subprocess.run(  # run from / : a -c interpreter puts its folder first on the path
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True, cwd="/"
    )
    return json.loads(out.stdout.splitlines()[-1])


def summary(runs: list[dict]) -> dict:
    row = {"loaded_at_import": runs[0]["at_import"], "loaded_when_ready": runs[0]["at_ready"]}
    for key in ("import", "ready"):
        values = sorted(r[key] for r in runs)
        row[f"{key}_median_s"] = round(statistics.median(values), 4)
        row[f"{key}_min_s"] = round(values[0], 4)
        row[f"{key}_max_s"] = round(values[-1], 4)
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--profile", default="sim")
    ap.add_argument(
        "--before", type=Path, default=None, help="another checkout, measured interleaved"
    )
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args()
    trees: dict[str, Path | None] = {"this checkout": None}
    if args.before is not None:
        trees["before"] = args.before
    load = {"before": Path("/proc/loadavg").read_text().split()[:3]}
    result: dict = {"profile": args.profile, "repeats": args.repeats, "trees": {}}
    for client in CLIENTS:
        runs: dict[str, list[dict]] = {tree: [] for tree in trees}
        for _ in range(args.repeats):  # interleaved: a change in the load hits both alike
            for tree, source in trees.items():
                runs[tree].append(measure(client, args.profile, source))
        for tree in trees:
            row = summary(runs[tree])
            result["trees"].setdefault(tree, {})[client] = row
            print(
                f"{tree:13} {client:9} import {row['import_median_s']:.3f} s  ready "
                f"{row['ready_median_s']:.3f} s (median of {args.repeats})  "
                f"at import: {row['loaded_at_import']}  when ready: {row['loaded_when_ready']}"
            )
    load["after"] = Path("/proc/loadavg").read_text().split()[:3]
    result["loadavg"] = load
    result["before"] = str(args.before) if args.before else None
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "client_startup.json").write_text(json.dumps(result, indent=2) + "\n")
    print(f"load average {load['before']} → {load['after']}; wrote {args.out}")


if __name__ == "__main__":
    main()
