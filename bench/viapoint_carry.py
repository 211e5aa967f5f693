"""Where a PS roll-out's corrections are carried from, and the hybrid's final cost (10 DoF).

    uv run python bench/viapoint_carry.py                 # 40 seeds × 150 roll-outs
    uv run python bench/viapoint_carry.py --runs 4 --rollouts 40   # smoke test

A press during a PS roll-out is credited by COACH and gives corrections Δw;
the next, guided roll-out starts from them (``coachd.learning.hybrid``). This
compares the three rules of ``HybridConfig.carry_from`` on the 10-DoF
via-point task, where the hybrid under a wrong teacher ended with a higher
final cost than PS alone when it carried w^[k] + ε_m + Δw:

* ``rollout``: w^[k] + ε_m + Δw — the weights the roll-out ran, corrected (before);
* ``mean``: w^[k] + Δw — the correction without the roll-out's PS noise;
* ``better``: whichever of the two the task model rates lower (the default).

Each against PS alone on the same seeds: Δ mean final cost and Δ median
roll-outs to 95 % with the one-sided permutation p of ``bench/viapoint.py``,
the final via-point and acceleration terms, and the guided roll-outs.
Nothing is tuned here: the conditions are ``bench/viapoint.py``'s.
Writes ``bench/results/viapoint/carry/{results.json, table.md}``.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from collections.abc import Callable
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np
from _workers import (  # bench/'s own (a script's folder is on sys.path)
    add_worker_args,
    run_workers,
    serve_shard,
)
from viapoint import (
    SWEEP,
    Condition,
    _budget_hits,
    make_teacher,
    permutation_p,
    settings_for,
)

from coachd.learning.experiment import run_viapoint
from coachd.learning.tasks.viapoint import ViaPointTask

OUT = Path(__file__).resolve().parent / "results" / "viapoint" / "carry"
RULES = ("rollout", "mean", "better")
DOFS = 10
TEACHERS = (
    "50% wrong (random)",
    "always wrong",
    "slow person 0.5-1.0 s, calibrated",
    "person, online window",
)


def conditions() -> list[Condition]:
    sweep = dict(SWEEP)
    out = [Condition("PS", DOFS, "ps"), Condition("hybrid", DOFS, "hybrid")]
    out += [
        Condition(f"sweep: {name}", DOFS, "hybrid", group="sweep", **sweep[name])  # type: ignore[arg-type]
        for name in TEACHERS
    ]
    return out


def run_job(c: Condition, rule: str, seed: int, n_rollouts: int) -> dict[str, object]:
    settings = settings_for(c, seed)
    if c.method != "ps":
        settings = replace(settings, hybrid=replace(settings.hybrid, carry_from=rule))
    curve = run_viapoint(
        ViaPointTask(n_dofs=c.dofs),
        method=c.method,  # type: ignore[arg-type]
        n_rollouts=n_rollouts,
        seed=seed,
        settings=settings,
        teacher=make_teacher(c, seed),
    )
    return {
        "key": c.key,
        "rule": rule,
        "seed": seed,
        "final": float(curve.relative[-1]),
        "rollouts_to_95": curve.rollouts_to(0.95),
        "guided": int(curve.guided.sum()),
        "final_components": {k: float(v[-1]) for k, v in curve.components.items()},
    }


def job_runner(spec: dict) -> Callable[[list], dict]:
    """A worker's run of one ``(condition key, carry rule, seed)`` job of the spec."""
    conds = {c.key: c for c in conditions()}
    return lambda job: run_job(conds[job[0]], job[1], job[2], spec["n_rollouts"])


def summarise(results: list[dict], n_rollouts: int) -> dict:
    groups: dict[tuple[str, str], list[dict]] = {}
    for r in results:
        groups.setdefault((r["key"], r["rule"]), []).append(r)
    ps = sorted(groups[(f"{DOFS}dof/PS", "-")], key=lambda r: r["seed"])
    ps_final = np.array([r["final"] for r in ps])
    ps_hits = _budget_hits([r["rollouts_to_95"] for r in ps], n_rollouts)
    rows = {}
    for (key, rule), runs in sorted(groups.items()):
        runs = sorted(runs, key=lambda r: r["seed"])
        final = np.array([r["final"] for r in runs])
        hits = _budget_hits([r["rollouts_to_95"] for r in runs], n_rollouts)
        row = {
            "condition": key,
            "rule": rule,
            "runs": len(runs),
            "final_mean": float(final.mean()),
            "final_std": float(final.std()),
            "rollouts_to_95_median": float(np.median(hits)),
            "guided_mean": float(np.mean([r["guided"] for r in runs])),
            "final_components_mean": {
                k: float(np.mean([r["final_components"][k] for r in runs]))
                for k in runs[0]["final_components"]
            },
        }
        if rule != "-":
            row |= {
                "final_diff_vs_ps": float(final.mean() - ps_final.mean()),
                "final_p": permutation_p(final, ps_final, "mean"),
                "rollouts_median_diff_vs_ps": float(np.median(hits) - np.median(ps_hits)),
                "rollouts_p": permutation_p(hits, ps_hits, "median"),
            }
        rows[f"{key} / {rule}"] = row
    return rows


def table(rows: dict) -> str:
    lines = [
        "| teacher (10 DoF) | carried from | final cost ×10⁻² | Δ vs PS (p) | roll-outs to 95 % "
        "(median) | Δ vs PS (p) | guided roll-outs | final via / acceleration term |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows.values():
        comp = r["final_components_mean"]
        name = r["condition"].split("/", 1)[1].removeprefix("sweep: ")
        diff = f"{100 * r['final_diff_vs_ps']:+.3f} ({r['final_p']:.2f})" if "final_p" in r else "—"
        hdiff = (
            f"{r['rollouts_median_diff_vs_ps']:+.1f} ({r['rollouts_p']:.2f})"
            if "rollouts_p" in r
            else "—"
        )
        lines.append(
            f"| {name} | {r['rule']} | {100 * r['final_mean']:.3f} ± {100 * r['final_std']:.3f} "
            f"| {diff} | {r['rollouts_to_95_median']:.1f} | {hdiff} | {r['guided_mean']:.1f} "
            f"| {comp.get('via_point', 0):.3g} / {comp.get('acceleration', 0):.3g} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--runs", type=int, default=40)
    ap.add_argument("--rollouts", type=int, default=150)
    add_worker_args(ap)
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args(argv)
    if serve_shard(args, job_runner):
        return 0
    jobs = [
        (c.key, rule, seed)
        for c in conditions()
        for rule in (("-",) if c.method == "ps" else RULES)
        for seed in range(args.runs)
    ]
    args.out.mkdir(parents=True, exist_ok=True)
    load_before = list(os.getloadavg())
    t0 = time.perf_counter()
    spec = {"jobs": jobs, "n_rollouts": args.rollouts}
    results = run_workers(__file__, spec, args.out / ".jobs.json", args.workers, "carry runs")
    wall = time.perf_counter() - t0
    rows = summarise(results, args.rollouts)
    doc = {
        "benchmark": "viapoint_carry",
        "runs": args.runs,
        "rollouts": args.rollouts,
        "workers": args.workers,
        "wall_time_s": wall,
        "machine": {
            "cpus": os.cpu_count(),
            "load_average_start": load_before,
            "load_average_end": list(os.getloadavg()),
        },
        "conditions": [asdict(c) for c in conditions()],
        "rows": rows,
    }
    (args.out / "results.json").write_text(json.dumps(doc, indent=1))
    header = (
        f"Carry rule, 10-DoF via-point: {args.runs} runs × {args.rollouts} roll-outs per row, "
        f"{len(results)} runs in {wall:.0f} s on {args.workers} workers; Δ against PS alone on "
        "the same seeds, one-sided permutation p (20,000 relabellings).\n\n"
    )
    (args.out / "table.md").write_text(header + table(rows) + "\n")
    print(header + table(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
