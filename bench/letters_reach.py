"""Are corrections visible within the episode? Where each press moves the executed path.

    uv run python bench/letters_reach.py             # in process (~30 s)
    uv run python bench/letters_reach.py --daemon    # and on the daemon: coachd demo --task letters

The paper relies on a correction being "appreciated immediately". For each
press COACH applied in a guided episode, this replays the primitive with and
without that press's Δw and measures the path change Δx(t) = x_{w+Δw}(t) −
x_w(t):

* ``ahead``: the share of ∫|Δx| that lies after the moment the press was
  applied — the remaining horizon, the only part the person can still see
  move in this episode (the rest was drawn already);
* ``peak ahead``: the largest |Δx| after that moment, in % of the largest
  |Δx| anywhere.

Cases: the letters' refinement (6 letters × 3 participants of
``bench/letters.py``, first episode, the person's calibrated window), the
same with the credit window reaching up to the pen (ages 0 … the person's
slowest reaction: the stretch drawn since the person looked gets the
correction too), the same with the window plus the basis functions active
at the press (``credit_at_press`` = 1, the sim-letters default: the paper's
g_t smoothing the correction ahead), and the via-point task (2 and 10 DoF, the default person,
a COACH roll-out of the initial policy): the person judges the tip at the
via time (0.3 s) and reacts 0.35-0.5 s later, when the 0.5 s movement is
over, so its corrections can only be seen in the next roll-out.

``--daemon`` runs ``coachd demo --task letters`` (daemon, learner and the
profile's simulated teacher over the bus) with ``credit_at_press`` = 0 and
= 1, listens to the policies and roll-out
records, and measures the same share for every policy the daemon swapped in
mid-roll-out: of the change from the version it replaced, the share on the
cycles it then executed. It checks that those cycles drew exactly the new
version's path.
Writes ``bench/results/letters/reach/{results.json, table.md}``.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from collections.abc import Callable, Iterator
from dataclasses import replace
from pathlib import Path

import numpy as np
from letters import (
    REFINE,
    REFINE_E,
    Participant,
    _letter_seed,
    coach_for,
    demos_for,
    participants,
)

from coachd.learning.coach import AdviceOutcome, CartesianUpdate, Coach, CoachConfig
from coachd.learning.experiment import LearnerSettings, viapoint_coach
from coachd.learning.hybrid import RolloutMode, RolloutPlan
from coachd.learning.paused import execute_paused
from coachd.learning.people import PathPerson, Population, ViaPointPerson
from coachd.learning.primitive import LinearPrimitive
from coachd.learning.rollout import RolloutResult, execute_rollout
from coachd.learning.tasks.letters import LetterTask
from coachd.learning.tasks.viapoint import ViaPointTask

OUT = Path(__file__).resolve().parent / "results" / "letters" / "reach"
PEOPLE = 3


def reach(primitive: LinearPrimitive, result: RolloutResult) -> list[tuple[float, float]]:
    """(share of ∫|Δx| after the press, peak after / peak overall) for each applied press."""
    return reach_of(primitive, result.plan.weights, result.updates, [u.t for u in result.updates])


def reach_of(
    primitive: LinearPrimitive,
    w: np.ndarray,
    updates: list[AdviceOutcome],
    pen_at: list[float],
) -> list[tuple[float, float]]:
    """The same, with the pen's phase time at each press given (the paused path holds it)."""
    base = primitive.rollout(w).x
    times = primitive.times
    out = []
    for u, pen in zip(updates, pen_at, strict=True):
        dx = np.linalg.norm(primitive.rollout(w + u.delta_w).x - base, axis=1)
        total, peak = float(dx.sum()), float(dx.max())
        if total <= 0.0:
            continue
        later = times > pen + 1e-9
        ahead = float(dx[later].sum()) / total
        peak_ahead = float(dx[later].max()) / peak if later.any() else 0.0
        out.append((ahead, peak_ahead))
    return out


def refinement_episodes(
    config_of: Callable[[CoachConfig], CoachConfig] = lambda c: c,
) -> Iterator[tuple[Participant, str, LetterTask, LinearPrimitive, Coach]]:
    """Each participant's first refinement episode of each letter, as bench/letters.py starts it:
    the letter's policy fitted to that person's demonstrations and a fresh COACH."""
    for i, who in enumerate(participants(PEOPLE)):
        for char in REFINE:
            task = LetterTask(char)
            policy = task.fit_policy(demos_for(task, who, 5, _letter_seed(char, i)))
            config = config_of(coach_for(who, "person", REFINE_E))
            coach = Coach(
                2, policy.n_basis, 2, policy.dt, CartesianUpdate(policy.weight_scale), config
            )
            yield who, char, task, policy, coach


def letters_case(reach_to_pen: bool, at_press: float = 0.0) -> list[tuple[float, float]]:
    def configured(config: CoachConfig) -> CoachConfig:
        if reach_to_pen:
            config = replace(config, delay_min=0.0)
        return replace(config, credit_at_press=at_press)

    rows: list[tuple[float, float]] = []
    for who, char, task, policy, coach in refinement_episodes(configured):
        person = PathPerson(who.person, seed=who.seed * 1000 + ord(char))
        plan = RolloutPlan(0, RolloutMode.COACH, policy.weights)
        result = execute_rollout(policy, task, plan, teacher=person, coach=coach)
        rows += reach(policy, result)
    return rows


def letters_paused_case() -> list[tuple[float, float]]:
    """The paused path: every press of the first episode, against the weights it started from."""
    rows: list[tuple[float, float]] = []
    for who, char, task, policy, coach in refinement_episodes():
        person = PathPerson(who.person, seed=who.seed * 1000 + ord(char), see_each_press=True)
        w = policy.weights
        held = execute_paused(policy, task, w, teacher=person, coach=coach)
        rows += reach_of(policy, w, held.updates, held.phases)
    return rows


def viapoint_case(dofs: int, seeds: int = 5) -> list[tuple[float, float]]:
    rows: list[tuple[float, float]] = []
    for seed in range(seeds):
        task = ViaPointTask(n_dofs=dofs)
        prim = task.initial_primitive()
        coach = viapoint_coach(task, prim, LearnerSettings().coach)
        person = Population().draw(np.random.default_rng(seed + 20_000), extent=1.0)
        teacher = ViaPointPerson(person, seed=seed + 10_000)
        plan = RolloutPlan(0, RolloutMode.COACH, prim.weights)
        result = execute_rollout(prim, task, plan, teacher=teacher, coach=coach)
        rows += reach(prim, result)
    return rows


def daemon_case(at_press: float, rollouts: int) -> tuple[list[tuple[float, float]], dict]:
    """``coachd demo --task letters`` on a bus of its own: the share for each mid-roll-out swap,
    and what the demo reported (the letter's error per roll-out, the credit window it used)."""
    import subprocess
    import tempfile

    from coachd.bus.messages import Policy, Rollout
    from coachd.bus.session import BusConfig, open_bus
    from coachd.launch.processes import coachd_command, free_port
    from coachd.learner.setup import learning_setup

    setup = learning_setup("sim-letters")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    policies: dict[int, np.ndarray] = {}
    records: list[Rollout] = []
    with tempfile.TemporaryDirectory(prefix="letters_reach_") as tmp:
        folder = Path(tmp) / "run"
        cmd = coachd_command(
            "demo", "--task", "letters", "--rollouts", str(rollouts), "--out", str(folder),
            "--no-record", "--bus", endpoint,
            "--set", f"learner.coach.credit_at_press={at_press}",
        )  # fmt: skip
        bus = open_bus(BusConfig(endpoint=endpoint), "client", setup.dims)
        box = bus.mailbox(Policy, Rollout)
        demo = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        try:
            end = time.monotonic() + 120 + 30 * rollouts
            while time.monotonic() < end:
                msg = box.get(0.2)
                if isinstance(msg, Policy):
                    policies[msg.version] = np.asarray(msg.weights)
                elif isinstance(msg, Rollout):
                    records.append(msg)
                if msg is None and demo.poll() is not None:
                    break
        finally:
            if demo.poll() is None:
                demo.terminate()
            _, err = demo.communicate(timeout=60)
            bus.close()
        if demo.returncode != 0:
            raise SystemExit(f"coachd demo failed ({demo.returncode}): {err[-1500:]}")
        report = json.loads((folder / "summary.json").read_text())
    demo_said = {
        "relative_error_per_rollout": report["relative_cost"],
        "corrections_per_rollout": report["corrections"],
        "credit_window_s": report["learner"]["credit_window_s"],
        "credit_window_source": report["learner"]["credit_window_source"],
    }
    policy = setup.primitive
    rows: list[tuple[float, float]] = []
    for rec in records:
        if not rec.completed:
            continue
        run = ~np.asarray(rec.settling)
        x, used = np.asarray(rec.x_task)[run], np.asarray(rec.version)[run]
        for k in np.nonzero(np.diff(used))[0] + 1:  # the first cycle of a swapped-in version
            old, new = int(used[k - 1]), int(used[k])
            if old not in policies or new not in policies:
                continue  # published before this session heard it
            path = policy.rollout(policies[new]).x
            cycles = np.nonzero(used == new)[0]
            if not np.allclose(x[cycles], path[cycles], atol=1e-9):
                raise SystemExit(f"roll-out {rec.index}: version {new} did not draw its own path")
            dx = np.linalg.norm(path - policy.rollout(policies[old]).x, axis=1)
            total, peak = float(dx.sum()), float(dx.max())
            if total <= 0.0:
                continue
            rows.append((float(dx[k:].sum()) / total, float(dx[k:].max()) / peak))
    return rows, demo_said


def summary(rows: list[tuple[float, float]]) -> dict:
    a = np.array(rows) if rows else np.zeros((0, 2))
    return {
        "presses": len(rows),
        "ahead_share_median": float(np.median(a[:, 0])) if rows else None,
        "ahead_share_mean": float(a[:, 0].mean()) if rows else None,
        "peak_ahead_median": float(np.median(a[:, 1])) if rows else None,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--out", type=Path, default=OUT)
    ap.add_argument("--daemon", action="store_true", help="also on the daemon (coachd demo)")
    ap.add_argument("--rollouts", type=int, default=3, help="--daemon: roll-outs per run")
    args = ap.parse_args(argv)
    load_before = list(os.getloadavg())
    t0 = time.perf_counter()
    cases = {
        "letters, refinement (calibrated window)": letters_case(False),
        "letters, refinement, credit up to the pen": letters_case(True),
        "letters, refinement, window + basis at the press (c₀ = 1)": letters_case(False, 1.0),
        "letters, refinement, window + basis at the press (c₀ = 0.5)": letters_case(False, 0.5),
        "letters, refinement, paused path": letters_paused_case(),
        "via-point 2 DoF (DMP)": viapoint_case(2),
        "via-point 10 DoF (DMP)": viapoint_case(10),
    }
    daemon_runs = {}
    if args.daemon:
        for c0 in (0.0, 1.0):
            name = f"daemon, sim-letters, credit_at_press = {c0:g}"
            cases[name], daemon_runs[name] = daemon_case(c0, args.rollouts)
    rows = {name: summary(r) for name, r in cases.items()}
    lines = [
        "| case | presses applied (daemon: policies swapped in mid-roll-out) | path change on "
        "the remaining horizon (median share of ∫\\|Δx\\|) | mean | peak ahead / peak overall "
        "(median) |",
        "| --- | --- | --- | --- | --- |",
    ]
    for name, s in rows.items():
        if not s["presses"]:
            lines.append(f"| {name} | 0 | — | — | — |")
            continue
        lines.append(
            f"| {name} | {s['presses']} | {100 * s['ahead_share_median']:.1f} % "
            f"| {100 * s['ahead_share_mean']:.1f} % | {100 * s['peak_ahead_median']:.1f} % |"
        )
    for name, said in daemon_runs.items():
        errors = ", ".join(f"{v:.2f}" for v in said["relative_error_per_rollout"])
        window = "–".join(f"{v:.2f}" for v in said["credit_window_s"])
        lines.append(
            f"\n{name}: the letter's error after each roll-out, relative to the start: {errors}; "
            f"credit window {window} s ({said['credit_window_source']})."
        )
    md = "\n".join(lines)
    args.out.mkdir(parents=True, exist_ok=True)
    doc = {
        "benchmark": "letters_reach",
        "wall_time_s": time.perf_counter() - t0,
        "machine": {
            "cpus": os.cpu_count(),
            "load_average_before": load_before,
            "load_average": list(os.getloadavg()),
        },
        "cases": rows,
        "daemon_runs": daemon_runs,
    }
    (args.out / "results.json").write_text(json.dumps(doc, indent=1))
    (args.out / "table.md").write_text(md + "\n")
    print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
