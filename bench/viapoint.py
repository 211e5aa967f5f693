"""Reproduce the paper's via-point experiments (§6.2.1, Figs. 16–21) with simulated teachers.

    uv run python bench/viapoint.py            # full: 20 runs × 500 roll-outs, ~minutes
    uv run python bench/viapoint.py --quick    # smoke test (CI)
    coachd bench viapoint [--quick]            # the same

Every condition × seed is one job of ``coachd.learning.experiment.run_viapoint``
— the learning library the learner process uses. Jobs are spread over worker
processes (one per core); workers report JSON lines on stdout (no pickling).
Writes ``bench/results/viapoint/{results.json, table.md, *.png}``.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
from _workers import (  # bench/'s own (a script's folder is on sys.path)
    add_worker_args,
    run_workers,
    serve_shard,
)

from coachd.learning.experiment import LearnerSettings, run_viapoint
from coachd.learning.people import Population, ViaPointPerson, slow_person
from coachd.learning.reaction import ReactionProfile
from coachd.learning.tasks.viapoint import ViaPointTask
from coachd.learning.teachers import Teacher, ViaPointTeacher

OUT = Path(__file__).resolve().parent / "results" / "viapoint"

# What the paper reports (§6.2.1); None where it gives no number.
PAPER = {
    1: {"note": "hybrid ~83 % faster than PS (an order of magnitude)"},
    2: {"hybrid_95": 50, "ps_95": 210, "hybrid_final": 0.979, "ps_final": 0.992, "ratio": 4.0},
    10: {"hybrid_95": 30, "ps_95": 330, "ratio": 11.0, "note": "PS reaches the hybrid by 500"},
    50: {"hybrid_95": 25, "ps_95": None, "ps_final": 0.869, "note": "hybrid converged by 60"},
}


@dataclass(frozen=True)
class Condition:
    name: str
    dofs: int
    method: str  # "ps" | "hybrid"
    space: str = "joint"
    updater: str = "pi2"
    wrong_sign: float = 0.0
    delay: tuple[float, float] = (0.15, 0.25)
    group: str = "main"
    # the teacher: "old" (TeacherConfig: fixed-rate presses around the via time) or
    # "person" (coachd.learning.people: a participant drawn per seed, closed loop)
    teacher: str = "old"
    feedback_probability: float = 0.6
    dead_band: float = 0.01
    person_delay: tuple[float, float] | None = None  # a person with U(lo, hi) reactions
    window: str = "online"  # credit window: "online" estimate, "fixed" default, "calibrated"
    error_magnitude: float = 0.2  # COACH's e (m)

    @property
    def key(self) -> str:
        return f"{self.dofs}dof/{self.name}"


# The teacher sweep (2 and 10 DoF): whatever the teacher does, the hybrid must not be
# worse than PS alone beyond run-to-run noise. Old teacher model unless named "person".
SWEEP: tuple[tuple[str, dict[str, object]], ...] = (
    ("absent teacher", {"feedback_probability": 0.0}),
    ("slow 0.5-1.0 s, fixed window", {"delay": (0.5, 1.0), "window": "fixed"}),
    ("slow 0.5-1.0 s, online window", {"delay": (0.5, 1.0)}),
    ("very slow 0.8-1.2 s, fixed window", {"delay": (0.8, 1.2), "window": "fixed"}),
    ("50% wrong (random)", {"wrong_sign": 0.5}),
    ("always wrong", {"wrong_sign": 1.0, "feedback_probability": 1.0}),
    ("sparse (p = 0.1)", {"feedback_probability": 0.1}),
    ("pressing all the time", {"feedback_probability": 1.0, "dead_band": 0.0}),
    (
        "slow + 30% wrong + sparse",
        {"delay": (0.5, 1.0), "wrong_sign": 0.3, "feedback_probability": 0.2},
    ),
    ("person, fixed default window", {"teacher": "person", "window": "fixed"}),
    ("person, online window", {"teacher": "person"}),
    ("person, calibrated", {"teacher": "person", "window": "calibrated"}),
    (
        "slow person 0.5-1.0 s, fixed window",
        {"teacher": "person", "person_delay": (0.5, 1.0), "window": "fixed"},
    ),
    ("slow person 0.5-1.0 s, online window", {"teacher": "person", "person_delay": (0.5, 1.0)}),
    (
        "slow person 0.5-1.0 s, calibrated",
        {"teacher": "person", "person_delay": (0.5, 1.0), "window": "calibrated"},
    ),
    (
        "slow person 0.5-1.0 s, calibrated, e = 0.4",
        {
            "teacher": "person",
            "person_delay": (0.5, 1.0),
            "window": "calibrated",
            "error_magnitude": 0.4,
        },
    ),
)


# the 50-DoF arm is slow to run: its sweep keeps the teachers that were worst before
SWEEP_50 = (
    "absent teacher",
    "slow 0.5-1.0 s, fixed window",
    "always wrong",
    "pressing all the time",
    "person, fixed default window",
    "slow person 0.5-1.0 s, calibrated",
)


def conditions(quick: bool, dofs_only: tuple[int, ...] = ()) -> list[Condition]:
    dofs = (1, 2, 10, 50)
    out: list[Condition] = []
    for d in dofs:
        out.append(Condition("PS", d, "ps"))
        out.append(Condition("hybrid", d, "hybrid"))
        out.append(Condition("hybrid, person", d, "hybrid", teacher="person"))
        if d >= 10:
            out.append(Condition("PS cartesian", d, "ps", space="cartesian"))
            out.append(Condition("hybrid cartesian", d, "hybrid", space="cartesian"))
        if d in (2, 10):
            out.append(Condition("PI-BB", d, "ps", updater="pibb"))
    for d in dofs:
        for wrong in (0.1, 0.2, 0.3):
            out.append(
                Condition(
                    f"hybrid, {wrong:.0%} wrong", d, "hybrid", wrong_sign=wrong, group="teacher"
                )
            )
        out.append(
            Condition(
                "hybrid, slow teacher",
                d,
                "hybrid",
                delay=(0.5, 1.0),
                group="teacher",
                window="fixed",
            )
        )
    for d in (2, 10, 50):
        for name, fields in SWEEP:
            if d == 50 and name not in SWEEP_50:
                continue
            out.append(Condition(f"sweep: {name}", d, "hybrid", group="sweep", **fields))  # type: ignore[arg-type]
    if quick:  # CI's smoke test: every kind of condition once, small
        quick_sweep = ("absent teacher", "always wrong", "slow person 0.5-1.0 s, calibrated")
        out = [
            c
            for c in out
            if c.dofs in (1, 2, 10)
            and c.space == "joint"
            and (
                c.group != "sweep"
                or (c.dofs == 2 and c.name.removeprefix("sweep: ") in quick_sweep)
            )
        ] + [c for c in out if c.dofs == 10 and c.space == "cartesian"]
    if dofs_only:
        out = [c for c in out if c.dofs in dofs_only]
    return out


def settings_for(c: Condition, seed: int) -> LearnerSettings:
    base = LearnerSettings(updater=c.updater)  # type: ignore[arg-type]
    teacher = replace(
        base.teacher,
        wrong_sign_probability=c.wrong_sign,
        delay_min=c.delay[0],
        delay_max=c.delay[1],
        feedback_probability=c.feedback_probability,
        dead_band=c.dead_band,
    )
    coach = replace(base.coach, error_magnitude=c.error_magnitude)
    if c.window == "calibrated":  # a calibration session of this seed's teacher
        delays, wrong = make_teacher(c, seed).react_to_cue(
            np.random.default_rng(seed + 30_000), CALIBRATION_TRIALS
        )
        coach = ReactionProfile("simulated", tuple(delays), wrong_keys=wrong).coach_config(coach)
    window = "online" if c.window == "online" else "fixed"
    return replace(base, teacher=teacher, coach=coach, delay_window=window)  # type: ignore[arg-type]


CALIBRATION_TRIALS = 20


def make_teacher(c: Condition, seed: int) -> Teacher | None:
    """This seed's teacher: the old model, or a participant drawn from the population."""
    if c.method == "ps":
        return None
    if c.teacher == "person":
        person = Population().draw(np.random.default_rng(seed + 20_000), extent=1.0)
        if c.person_delay is not None:
            person = slow_person(person, c.person_delay)
        return ViaPointPerson(person, seed=seed + 10_000)
    cfg = replace(
        LearnerSettings().teacher,
        wrong_sign_probability=c.wrong_sign,
        delay_min=c.delay[0],
        delay_max=c.delay[1],
        feedback_probability=c.feedback_probability,
        dead_band=c.dead_band,
        seed=seed + 10_000,
    )
    return ViaPointTeacher(cfg)


def run_job(c: Condition, seed: int, n_rollouts: int) -> dict[str, object]:
    task = ViaPointTask(n_dofs=c.dofs, policy_space=c.space)  # type: ignore[arg-type]
    curve = run_viapoint(
        task,
        method=c.method,  # type: ignore[arg-type]
        n_rollouts=n_rollouts,
        seed=seed,
        settings=settings_for(c, seed),
        teacher=make_teacher(c, seed),
    )
    grid = [curve.at_rollout(n) for n in range(n_rollouts + 1)]
    last = {k: float(v[-1]) for k, v in curve.components.items()}
    return {
        "key": c.key,
        "seed": seed,
        "relative": grid,
        "presses": curve.presses.tolist(),
        "guided_fraction": float(curve.guided.mean()),
        # guided roll-outs that applied no correction / that re-ran the unchanged mean
        "idle_guided": int(np.sum(curve.guided & ~curve.corrected)),
        "reran_mean": int(np.sum(curve.reran_mean)),
        "guided": int(np.sum(curve.guided)),
        "rollouts_to_95": curve.rollouts_to(0.95),
        "initial_cost": float(curve.cost[0]),
        "final_components": last,
        "windows": [list(w) for w in curve.windows],
        "wall_time_s": curve.wall_time,
    }


# -- workers: JSON lines over pipes -------------------------------------------


def job_runner(spec: dict) -> Callable[[list], dict]:
    """A worker's run of one ``(condition key, seed)`` job of the spec."""
    conds = {}
    for c in spec["conditions"]:
        fields = {k: v for k, v in c.items() if k != "key"}
        pd = fields.get("person_delay")
        conds[c["key"]] = Condition(
            **{
                **fields,
                "delay": tuple(fields["delay"]),
                "person_delay": tuple(pd) if pd is not None else None,
            }
        )
    return lambda job: run_job(conds[job[0]], job[1], spec["n_rollouts"])


def run_all(
    conds: list[Condition], n_runs: int, n_rollouts: int, workers: int, out: Path
) -> list[dict]:
    jobs = [(c.key, seed) for c in conds for seed in range(n_runs)]
    # slow (Cartesian) jobs first, so the shards finish together
    jobs.sort(key=lambda j: (0 if "cartesian" in j[0] else 1, j))
    out.mkdir(parents=True, exist_ok=True)
    spec = {
        "conditions": [asdict(c) | {"key": c.key} for c in conds],
        "jobs": jobs,
        "n_rollouts": n_rollouts,
    }
    return run_workers(__file__, spec, out / ".jobs.json", workers, "via-point runs")


# -- aggregation, table, plots -------------------------------------------------


def summarise(conds: list[Condition], results: list[dict], n_rollouts: int) -> dict:
    by_key: dict[str, list[dict]] = {}
    for r in results:
        by_key.setdefault(r["key"], []).append(r)
    summary = {}
    for c in conds:
        runs = sorted(by_key[c.key], key=lambda r: r["seed"])
        rel = np.array([r["relative"] for r in runs])
        presses = np.array([r["presses"] for r in runs])
        hits = np.array([r["rollouts_to_95"] for r in runs], dtype=float)
        reached = hits[np.isfinite(hits)]
        summary[c.key] = {
            "condition": asdict(c),
            "seeds": [r["seed"] for r in runs],
            "relative_cost_mean": rel.mean(axis=0).tolist(),
            "relative_cost_std": rel.std(axis=0).tolist(),
            "relative_cost_min": rel.min(axis=0).tolist(),
            "rollouts_to_95": hits.tolist(),
            # runs that never got there count as "later than the budget", so the
            # median stays honest when some runs fail
            "rollouts_to_95_median": _median_hit(hits),
            "reached_95": int(reached.size),
            "final_reduction_mean": float(1 - rel[:, -1].mean()),
            "final_reduction_std": float(rel[:, -1].std()),
            "final_relative": rel[:, -1].tolist(),
            "final_windows": [r.get("windows", [])[-1:] for r in runs],
            "corrections_per_episode": presses.mean(axis=0).tolist(),
            "corrections_first_10": float(presses[:, :10].mean()),
            "guided_fraction": float(np.mean([r["guided_fraction"] for r in runs])),
            # of all guided roll-outs (pooled over runs): no correction applied / the mean re-run
            "idle_guided_fraction": _share(runs, "idle_guided"),
            "reran_mean_fraction": _share(runs, "reran_mean"),
            "initial_cost": float(np.mean([r["initial_cost"] for r in runs])),
            "final_components_mean": {
                k: float(np.mean([r["final_components"][k] for r in runs]))
                for k in runs[0]["final_components"]
            },
            "wall_time_s_total": float(sum(r["wall_time_s"] for r in runs)),
        }
    return summary


def _share(runs: list[dict], key: str) -> float:
    guided = sum(r.get("guided", 0) for r in runs)
    return float(sum(r.get(key, 0) for r in runs) / guided) if guided else 0.0


def _median_hit(hits: np.ndarray) -> float | None:
    m = float(np.median(np.where(np.isfinite(hits), hits, np.inf)))
    return m if np.isfinite(m) else None


def _fmt_hit(s: dict) -> str:
    m = s["rollouts_to_95_median"]
    n = len(s["seeds"])
    return (
        "never"
        if m is None
        else f"{m:.0f}" + ("" if s["reached_95"] == n else f" ({s['reached_95']}/{n})")
    )


def table(summary: dict, n_rollouts: int, n_runs: int) -> str:
    lines = [
        f"| DoF | method | roll-outs to 95 % (median) | paper | reduction at {n_rollouts} "
        f"| paper | corrections/episode (first 10) |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for s in summary.values():
        c = s["condition"]
        if c["group"] == "sweep":
            continue
        paper = PAPER.get(c["dofs"], {})
        tag = "hybrid" if c["method"] == "hybrid" else "ps"
        joint_main = c["space"] == "joint" and c["group"] == "main" and c["updater"] == "pi2"
        p95 = paper.get(f"{tag}_95") if joint_main else None
        pfin = paper.get(f"{tag}_final") if joint_main else None
        red = f"{100 * s['final_reduction_mean']:.2f} % ± {100 * s['final_reduction_std']:.2f}"
        lines.append(
            f"| {c['dofs']} | {c['name']} | {_fmt_hit(s)} | {p95 if p95 else '—'} | {red} | "
            f"{f'{100 * pfin:.1f} %' if pfin else '—'} | {s['corrections_first_10']:.2f} |"
        )
    lines.append("")
    lines.append("Speed-up to 95 % (PS median / hybrid median, same run):")
    lines.append("")
    lines.append("| DoF | space | ours | paper |")
    lines.append("| --- | --- | --- | --- |")
    for d in sorted({s["condition"]["dofs"] for s in summary.values()}):
        for space, suffix in (("joint", ""), ("cartesian", " cartesian")):
            ps, hy = summary.get(f"{d}dof/PS{suffix}"), summary.get(f"{d}dof/hybrid{suffix}")
            if not ps or not hy:
                continue
            a, b = ps["rollouts_to_95_median"], hy["rollouts_to_95_median"]
            ours = f"{a / b:.1f}×" if a and b else ("PS never reached 95 %" if b else "—")
            paper = PAPER.get(d, {}).get("ratio") if space == "joint" else None
            note = PAPER.get(d, {}).get("note", "") if space == "joint" else ""
            lines.append(
                f"| {d} | {space} | {ours} | {f'{paper:.0f}×' if paper else note or '—'} |"
            )
    return "\n".join(lines)


def _iqr(hits: list[float]) -> tuple[float, float]:
    h = np.where(np.isfinite(hits), hits, np.inf)
    q1, q3 = np.quantile(h, [0.25, 0.75])
    return float(q1), float(q3)


PERMUTATIONS = 20_000
SIGNIFICANCE = 0.05


def _budget_hits(hits: list[float], budget: int) -> np.ndarray:
    """Roll-outs to 95 %; a run that never got there counts as one past the budget."""
    h = np.asarray(hits, dtype=float)
    return np.where(np.isfinite(h), h, budget + 1)


def permutation_p(a: np.ndarray, b: np.ndarray, stat: str, seed: int = 0) -> float:
    """One-sided p that ``a``'s median (or mean) exceeds ``b``'s by chance alone.

    The share of random relabellings of the pooled runs whose difference
    (a − b, median or mean) is at least the observed one; seeded, so a table
    reproduces.
    """
    f = np.median if stat == "median" else np.mean
    observed = f(a) - f(b)
    pooled = np.concatenate([a, b])
    rng = np.random.default_rng(seed)
    perms = rng.permuted(np.tile(pooled, (PERMUTATIONS, 1)), axis=1)
    diffs = f(perms[:, : a.size], axis=1) - f(perms[:, a.size :], axis=1)
    return float((np.sum(diffs >= observed - 1e-12) + 1) / (PERMUTATIONS + 1))


def noise_test(s: dict, ps: dict) -> dict:
    """The hybrid against PS alone, in run-to-run noise (the statistic the verdict uses).

    Roll-outs to 95 %: difference of the medians, one-sided permutation test.
    Final cost: difference of the mean relative costs, one-sided permutation test.
    Worse beyond noise = p < 0.05 (independent runs, not paired: after the first
    guided roll-out the two methods draw different noise).
    """
    budget = len(ps["relative_cost_mean"]) - 1
    a, b = _budget_hits(s["rollouts_to_95"], budget), _budget_hits(ps["rollouts_to_95"], budget)
    fa, fb = np.array(s["final_relative"]), np.array(ps["final_relative"])
    return {
        "rollouts_median_diff": float(np.median(a) - np.median(b)),
        "rollouts_p": permutation_p(a, b, "median"),
        "final_mean_diff": float(fa.mean() - fb.mean()),
        "final_p": permutation_p(fa, fb, "mean"),
    }


def sweep_verdict(s: dict, ps: dict) -> str:
    """Worse than PS beyond run-to-run noise? In roll-outs to 95 % and in final cost."""
    t = noise_test(s, ps)
    slower = t["rollouts_median_diff"] > 0 and t["rollouts_p"] < SIGNIFICANCE
    costlier = t["final_mean_diff"] > 0 and t["final_p"] < SIGNIFICANCE
    if slower and costlier:
        return "WORSE (slower, higher final cost)"
    if slower:
        return "WORSE (slower to 95 %)"
    if costlier:
        return "worse final cost"
    return "not worse"


def sweep_table(summary: dict, n_rollouts: int) -> str:
    lines = [
        "| DoF | teacher | roll-outs to 95 % (median, IQR) | PS | Δ median (p) "
        "| final cost ×10⁻² (mean ± std) | PS | Δ mean (p) | guided | of them: idle / mean "
        "| presses/ep. (first 10) | window (last, median) | vs PS |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for s in summary.values():
        c = s["condition"]
        if c["group"] != "sweep":
            continue
        ps = summary.get(f"{c['dofs']}dof/PS")
        if ps is None:
            continue
        q1, q3 = _iqr(s["rollouts_to_95"])
        pq1, pq3 = _iqr(ps["rollouts_to_95"])

        def rng(a: float, b: float) -> str:
            return f"{a:.0f}-{b:.0f}" if np.isfinite(b) else f"{a:.0f}-never"

        fin, pfin = np.array(s["final_relative"]), np.array(ps["final_relative"])
        wins = [w[0][1:] for w in s["final_windows"] if w]
        window = (
            f"{1000 * np.median([w[0] for w in wins]):.0f}-"
            f"{1000 * np.median([w[1] for w in wins]):.0f} ms"
            if wins
            else "—"
        )
        t = noise_test(s, ps)
        lines.append(
            f"| {c['dofs']} | {c['name'].removeprefix('sweep: ')} | {_fmt_hit(s)} "
            f"({rng(q1, q3)}) | {_fmt_hit(ps)} ({rng(pq1, pq3)}) | "
            f"{t['rollouts_median_diff']:+.0f} ({t['rollouts_p']:.2f}) | "
            f"{100 * fin.mean():.2f} ± {100 * fin.std():.2f} | "
            f"{100 * pfin.mean():.2f} ± {100 * pfin.std():.2f} | "
            f"{100 * t['final_mean_diff']:+.2f} ({t['final_p']:.2f}) | "
            f"{100 * s['guided_fraction']:.0f} % | {100 * s['idle_guided_fraction']:.0f} / "
            f"{100 * s['reran_mean_fraction']:.0f} % | "
            f"{s['corrections_first_10']:.2f} | {window} | {sweep_verdict(s, ps)} |"
        )
    return "\n".join(lines)


def plots(summary: dict, out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    colours = {
        "PS": "tab:blue",
        "hybrid": "tab:red",
        "PS cartesian": "tab:cyan",
        "hybrid cartesian": "tab:orange",
        "PI-BB": "tab:green",
    }
    dofs = sorted({s["condition"]["dofs"] for s in summary.values()})
    for d in dofs:
        fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=110)
        for s in summary.values():
            c = s["condition"]
            if c["dofs"] != d or c["group"] != "main":
                continue
            mean = np.maximum(np.array(s["relative_cost_mean"]), 1e-6)
            std = np.array(s["relative_cost_std"])
            x = np.arange(mean.size)
            ax.plot(x, mean, color=colours.get(c["name"]), label=c["name"])
            # on a log axis mean − std can be ≤ 0: stop the band at the best run
            low = np.maximum(mean - std, np.maximum(s["relative_cost_min"], 1e-6))
            ax.fill_between(
                x,
                low,
                mean + std,
                color=colours.get(c["name"]),
                alpha=0.15,
            )
        ax.set_yscale("log")
        ax.set_xlabel("roll-outs")
        ax.set_ylabel("cost / initial cost")
        ax.set_title(f"{d}-DoF via-point: mean ± 1 std of {len(s['seeds'])} runs")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend()
        fig.tight_layout()
        path = out / f"viapoint_{d}dof.png"
        fig.savefig(path)
        plt.close(fig)
        paths.append(path)

    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=110)  # Fig. 21
    for d in dofs:
        s = summary[f"{d}dof/hybrid"]
        ax.plot(np.array(s["corrections_per_episode"])[:100], label=f"{d} DoF")
    ax.set_xlabel("episode")
    ax.set_ylabel("key presses per episode (hybrid)")
    ax.set_title("Corrections advised by the simulated teacher")
    ax.grid(True, alpha=0.3)
    ax.legend()
    fig.tight_layout()
    path = out / "viapoint_corrections.png"
    fig.savefig(path)
    plt.close(fig)
    paths.append(path)

    fig, axes = plt.subplots(1, len(dofs), figsize=(3.2 * len(dofs), 3.4), dpi=110, sharey=True)
    for ax, d in zip(np.atleast_1d(axes), dofs, strict=True):
        for key, s in summary.items():
            c = s["condition"]
            if c["dofs"] != d or not (
                c["group"] == "teacher" or key.endswith("dof/hybrid") or key.endswith("dof/PS")
            ):
                continue
            ax.plot(np.maximum(s["relative_cost_mean"], 1e-6), label=c["name"])
        ax.set_yscale("log")
        ax.set_title(f"{d} DoF")
        ax.set_xlabel("roll-outs")
        ax.grid(True, which="both", alpha=0.3)
    np.atleast_1d(axes)[0].set_ylabel("cost / initial cost")
    np.atleast_1d(axes)[-1].legend(fontsize=7)
    fig.suptitle("Teacher quality: wrong-sign rate and a slow (0.5–1.0 s) teacher")
    fig.tight_layout()
    path = out / "viapoint_teachers.png"
    fig.savefig(path)
    plt.close(fig)
    paths.append(path)

    sweep_dofs = sorted(
        {s["condition"]["dofs"] for s in summary.values() if s["condition"]["group"] == "sweep"}
    )
    if sweep_dofs:
        fig, axes = plt.subplots(
            1, len(sweep_dofs), figsize=(6.0 * len(sweep_dofs), 6.0), dpi=110, squeeze=False
        )
        for ax, d in zip(axes[0], sweep_dofs, strict=True):
            rows = [
                s
                for s in summary.values()
                if s["condition"]["dofs"] == d and s["condition"]["group"] == "sweep"
            ]
            ps = summary[f"{d}dof/PS"]
            names = ["PS alone"] + [r["condition"]["name"].removeprefix("sweep: ") for r in rows]
            budget = len(ps["relative_cost_mean"]) - 1
            hits = [
                np.where(np.isfinite(r["rollouts_to_95"]), r["rollouts_to_95"], budget)
                for r in [ps, *rows]
            ]
            ax.boxplot(hits, orientation="horizontal", tick_labels=names)
            ax.axvline(float(np.median(hits[0])), color="tab:blue", ls="--", lw=1)
            ax.set_xlabel(f"roll-outs to 95 % (never: plotted at {budget})")
            ax.set_title(f"{d}-DoF via-point: teacher sweep")
            ax.tick_params(axis="y", labelsize=7)
            ax.grid(True, axis="x", alpha=0.3)
        fig.tight_layout()
        path = out / "viapoint_sweep.png"
        fig.savefig(path)
        plt.close(fig)
        paths.append(path)
    return paths


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument(
        "--quick", action="store_true", help="2 runs × 40 roll-outs, D ≤ 10, sweep on 2 DoF"
    )
    ap.add_argument("--runs", type=int, default=None)
    ap.add_argument(
        "--dofs", type=int, nargs="+", default=(), help="only these arm sizes (1, 2, 10, 50)"
    )
    ap.add_argument("--rollouts", type=int, default=None)
    ap.add_argument(
        "--joint-pi2-only",
        action="store_true",
        help="skip the Cartesian and PI-BB rows (they take most of the time)",
    )
    ap.add_argument(
        "--cartesian-pibb-only",
        action="store_true",
        help="only the Cartesian and PI-BB rows (the complement of --joint-pi2-only; write "
        "them to their own --out)",
    )
    add_worker_args(ap)
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args(argv)
    if serve_shard(args, job_runner):
        return 0
    n_runs = args.runs or (2 if args.quick else 20)
    n_rollouts = args.rollouts or (40 if args.quick else 500)
    conds = conditions(args.quick, tuple(args.dofs))
    if args.joint_pi2_only:
        conds = [c for c in conds if c.space == "joint" and c.updater == "pi2"]
    if args.cartesian_pibb_only:
        conds = [c for c in conds if c.space == "cartesian" or c.updater == "pibb"]
    t0 = time.perf_counter()
    results = run_all(conds, n_runs, n_rollouts, max(1, args.workers), args.out)
    wall = time.perf_counter() - t0
    summary = summarise(conds, results, n_rollouts)
    md = table(summary, n_rollouts, n_runs)
    sweep = sweep_table(summary, n_rollouts)
    if sweep.count("\n") > 1:
        md += (
            "\n\nTeacher sweep (hybrid vs PS alone, same seeds). Run-to-run noise: "
            "Δ median of roll-outs to 95 % and Δ mean final cost against PS, each with the "
            "one-sided p of a permutation test (20,000 relabellings of the runs); 'vs PS' "
            "flags p < 0.05 for the hybrid being slower or costlier. 'idle / mean': of the "
            "guided roll-outs, the share that applied no correction / that re-ran the "
            "unchanged mean:\n\n" + sweep
        )
    args.out.mkdir(parents=True, exist_ok=True)
    # the subset has no joint-space hybrid rows to plot (the main run's figures stay)
    figures = [] if args.cartesian_pibb_only else plots(summary, args.out)
    defaults = LearnerSettings()
    doc = {
        "benchmark": "viapoint",
        "paper_section": "6.2.1",
        "quick": args.quick,
        "runs": n_runs,
        "rollouts": n_rollouts,
        "workers": args.workers,
        "wall_time_s": wall,
        "machine": {"cpus": os.cpu_count(), "load_average": list(os.getloadavg())},
        "defaults": {"learner": asdict(defaults)},
        "paper": PAPER,
        "conditions": summary,
    }
    (args.out / "results.json").write_text(json.dumps(doc, indent=1, default=str))
    header = (
        f"Via-point benchmark: {n_runs} runs × {n_rollouts} roll-outs per condition, "
        f"{len(results)} runs in {wall:.0f} s on {args.workers} workers.\n\n"
    )
    (args.out / "table.md").write_text(header + md + "\n")
    print(header + md)
    print("\nwrote", args.out / "results.json", *[str(f) for f in figures], sep="\n  ")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
