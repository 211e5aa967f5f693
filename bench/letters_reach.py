"""Are corrections visible within the episode? Where each press moves the executed path.

    uv run python bench/letters_reach.py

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
correction too), and the via-point task (2 and 10 DoF, the default person,
a COACH roll-out of the initial policy): the person judges the tip at the
via time (0.3 s) and reacts 0.35-0.5 s later, when the 0.5 s movement is
over, so its corrections can only be seen in the next roll-out.
Writes ``bench/results/letters/reach/{results.json, table.md}``.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from letters import REFINE, REFINE_E, _letter_seed, coach_for, demos_for, participants

from coachd.learning.coach import CartesianUpdate, Coach
from coachd.learning.experiment import LearnerSettings, viapoint_coach
from coachd.learning.hybrid import RolloutMode, RolloutPlan
from coachd.learning.people import PathPerson, Population, ViaPointPerson
from coachd.learning.primitive import LinearPrimitive
from coachd.learning.rollout import RolloutResult, execute_rollout
from coachd.learning.tasks.letters import LetterTask
from coachd.learning.tasks.viapoint import ViaPointTask

OUT = Path(__file__).resolve().parent / "results" / "letters" / "reach"
PEOPLE = 3


def reach(primitive: LinearPrimitive, result: RolloutResult) -> list[tuple[float, float]]:
    """(share of ∫|Δx| after the press, peak after / peak overall) for each applied press."""
    w = result.plan.weights
    base = primitive.rollout(w).x
    times = primitive.times
    out = []
    for u in result.updates:
        dx = np.linalg.norm(primitive.rollout(w + u.delta_w).x - base, axis=1)
        total, peak = float(dx.sum()), float(dx.max())
        if total <= 0.0:
            continue
        later = times > u.t + 1e-9
        ahead = float(dx[later].sum()) / total
        peak_ahead = float(dx[later].max()) / peak if later.any() else 0.0
        out.append((ahead, peak_ahead))
    return out


def letters_case(reach_to_pen: bool) -> list[tuple[float, float]]:
    rows: list[tuple[float, float]] = []
    for i, who in enumerate(participants(PEOPLE)):
        for char in REFINE:
            task = LetterTask(char)
            policy = task.fit_policy(demos_for(task, who, 5, _letter_seed(char, i)))
            config = coach_for(who, "person", REFINE_E)
            if reach_to_pen:
                config = replace(config, delay_min=0.0)
            coach = Coach(
                2, policy.n_basis, 2, policy.dt, CartesianUpdate(policy.weight_scale), config
            )
            person = PathPerson(who.person, seed=who.seed * 1000 + ord(char))
            plan = RolloutPlan(0, RolloutMode.COACH, policy.weights)
            result = execute_rollout(policy, task, plan, teacher=person, coach=coach)
            rows += reach(policy, result)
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
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    cases = {
        "letters, refinement (calibrated window)": letters_case(False),
        "letters, refinement, credit up to the pen": letters_case(True),
        "via-point 2 DoF (DMP)": viapoint_case(2),
        "via-point 10 DoF (DMP)": viapoint_case(10),
    }
    rows = {name: summary(r) for name, r in cases.items()}
    lines = [
        "| case | presses applied | path change on the remaining horizon (median share of "
        "∫\\|Δx\\|) | mean | peak ahead / peak overall (median) |",
        "| --- | --- | --- | --- | --- |",
    ]
    for name, s in rows.items():
        lines.append(
            f"| {name} | {s['presses']} | {100 * s['ahead_share_median']:.1f} % "
            f"| {100 * s['ahead_share_mean']:.1f} % | {100 * s['peak_ahead_median']:.1f} % |"
        )
    md = "\n".join(lines)
    args.out.mkdir(parents=True, exist_ok=True)
    doc = {
        "benchmark": "letters_reach",
        "wall_time_s": time.perf_counter() - t0,
        "machine": {"cpus": os.cpu_count(), "load_average": list(os.getloadavg())},
        "cases": rows,
    }
    (args.out / "results.json").write_text(json.dumps(doc, indent=1))
    (args.out / "table.md").write_text(md + "\n")
    print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
