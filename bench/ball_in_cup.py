"""Ball-in-a-cup on the iiwa 14 in MuJoCo (paper §6.2.2, Figs. 22–25) with a simulated person.

    uv run python bench/ball_in_cup.py            # full: 10 seeds, 12 conditions
    uv run python bench/ball_in_cup.py --quick    # smoke test (CI): 1 seed, a few roll-outs
    uv run python bench/ball_in_cup.py --find-swing   # re-run the search for the nominal swing
    uv run python bench/ball_in_cup.py --scratch-causes   # PS noise, corrections: a still cup

PS (PI²) alone, COACH alone and the hybrid (Alg. 4), each from a synthetic
kinesthetic demonstration and from scratch (a policy that does not move),
with the big and the small cup. Every condition × seed is one run of
:func:`coachd.learning.ball_in_cup.run_ball_in_cup` — the HybridLearner,
PI² and COACH the learner process uses, around MuJoCo roll-outs. Jobs are
spread over worker processes that report JSON lines on stdout (no pickle).
Writes ``results.json``, ``table.md`` and plots to ``bench/results/ball_in_cup/``.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from _workers import (  # bench/'s own (a script's folder is on sys.path)
    add_worker_args,
    run_workers,
    serve_shard,
)

from coachd.daemon.dry_run import DaemonPreview
from coachd.learning.ball_in_cup import (
    ball_in_cup_settings,
    execute_ball_rollout,
    run_ball_in_cup,
    spectator_for,
    start_policy,
)
from coachd.learning.coach import CartesianUpdate, Coach
from coachd.learning.experiment import make_updater
from coachd.learning.hybrid import RolloutMode, RolloutPlan
from coachd.learning.policy_search import Sample
from coachd.learning.tasks.ball_in_cup import BallInCupTask

OUT = Path(__file__).resolve().parent / "results" / "ball_in_cup"

#: what the paper reports (§6.2.2, read off the text; the figures give no more digits)
PAPER = {
    "demo/big/ps": "first catch ~60, converged ~90; matches COACH's cost after 75–80",
    "demo/big/coach": "succeeds after ~10, then stops improving",
    "demo/big/hybrid": "succeeds after ~15, improves until ~70, best final cost",
    "scratch/big/ps": "succeeds after ~170",
    "scratch/big/coach": "as with a demonstration, ~5 roll-outs later",
    "scratch/big/hybrid": "as with a demonstration, ~5 roll-outs later; beats COACH after 30",
    "scratch/small/coach": "cost falls faster than with the big cup; corrections until ~30",
    "scratch/small/hybrid": "cost falls faster than with the big cup",
}


@dataclass(frozen=True)
class Condition:
    start: str  # demo | scratch
    cup: str  # big | small
    method: str  # ps | coach | hybrid
    n_rollouts: int

    @property
    def key(self) -> str:
        return f"{self.start}/{self.cup}/{self.method}"


#: roll-outs per run (start → method → n); see docs/benchmarks.md, "Size of the run".
#: PS with a demonstration as long as the paper's run (100: PS catches at ~60 and
#: converges at ~90), so that its row can show what the paper's does; from scratch 100
#: (the paper's PS needs ~170: 200 roll-outs × 10 seeds did not fit the time we had;
#: ``--rollouts scratch/ps=200`` runs it). The interactive methods as long as their
#: goals need and a margin (≤ 15 with a demonstration, ≤ 20 from scratch; COACH alone
#: stops improving once it catches, the paper: after ~10).
LENGTHS = {
    "demo": {"ps": 100, "hybrid": 60, "coach": 30},
    "scratch": {"ps": 100, "hybrid": 60, "coach": 40},
}


def conditions(
    quick: bool, lengths: dict[str, dict[str, int]] | None = None, ps_small_cup: bool = False
) -> list[Condition]:
    """The paper's set: PS, COACH and the hybrid with the big cup; the small cup for the
    interactive methods (PS sees only the cost, the same for both cups — the paper
    ran the small cup for the interactive methods only; ``ps_small_cup`` adds it)."""
    if quick:
        return [Condition("demo", "big", m, 4) for m in ("ps", "coach", "hybrid")]
    lengths = lengths or LENGTHS
    out = []
    for start in ("demo", "scratch"):
        for cup in ("big", "small"):
            for method in ("ps", "coach", "hybrid"):
                if method == "ps" and cup == "small" and not ps_small_cup:
                    continue
                out.append(Condition(start, cup, method, lengths[start][method]))
    return out


def run_job(c: Condition, seed: int) -> dict[str, object]:
    task = BallInCupTask(cup=c.cup)
    run = run_ball_in_cup(
        task,
        method=c.method,  # type: ignore[arg-type]
        start=c.start,  # type: ignore[arg-type]
        n_rollouts=c.n_rollouts,
        seed=seed,
        preview=DaemonPreview.ball_in_cup(c.cup),  # every number one the robot can reproduce
    )
    return {
        "key": c.key,
        "seed": seed,
        "cost": run.cost.tolist(),
        "caught": run.caught.astype(int).tolist(),
        "presses": run.presses.tolist(),
        "guided": run.guided.astype(int).tolist(),
        "peak": run.peak.tolist(),
        "velocity_use": run.velocity_use.tolist(),
        "tracking": run.tracking.tolist(),
        "first_catch": run.first_catch(),
        "reliable_from": run.reliable_from(),
        "policy_cost": run.policy_cost.tolist(),
        "policy_caught": run.policy_caught.astype(int).tolist(),
        "policy_first_catch": run.policy_first_catch(),
        "policy_reliable_from": run.policy_reliable_from(),
        # plans and corrections the daemon's preview refused (never executed)
        "refused_plans": run.refused_plans.astype(int).tolist(),
        "refused_corrections": run.refused_corrections.astype(int).tolist(),
        "initial_cost": run.initial_cost,
        "final_cost": run.final_cost,
        "final_caught": run.final_caught,
        "wall_time_s": run.wall_time,
    }


# -- workers: JSON lines over pipes -------------------------------------------


def job_runner(spec: dict) -> Callable[[list], dict]:
    """A worker's run of one ``(condition key, seed)`` job of the spec."""
    conds = {
        c["key"]: Condition(**{k: v for k, v in c.items() if k != "key"})
        for c in spec["conditions"]
    }
    return lambda job: run_job(conds[job[0]], job[1])


def run_all(conds: list[Condition], seeds: list[int], workers: int, out: Path) -> list[dict]:
    # seed-major order: stopped early, every condition has its first seeds
    jobs = [(c.key, s) for s in seeds for c in conds]
    out.mkdir(parents=True, exist_ok=True)
    spec = {"conditions": [asdict(c) | {"key": c.key} for c in conds], "jobs": jobs}
    return run_workers(
        __file__,
        spec,
        out / ".jobs.json",
        workers,
        "ball-in-a-cup runs",
        partial=out / "runs.jsonl",  # every finished run, as it comes (survives an interruption)
    )


# -- aggregation, table, plots -------------------------------------------------


def _median_or_none(values: list[float]) -> float | None:
    """Median where runs that never got there count as later than the budget."""
    a = np.array(values, dtype=float)
    m = float(np.median(np.where(np.isfinite(a), a, np.inf)))
    return m if np.isfinite(m) else None


def summarise(conds: list[Condition], results: list[dict]) -> dict:
    by_key: dict[str, list[dict]] = {}
    for r in results:
        by_key.setdefault(r["key"], []).append(r)
    summary = {}
    for c in conds:
        runs = sorted(by_key.get(c.key, []), key=lambda r: r["seed"])
        if not runs:
            continue
        cost = np.array([r["cost"] for r in runs])
        caught = np.array([r["caught"] for r in runs])
        presses = np.array([r["presses"] for r in runs])
        firsts = [r["first_catch"] for r in runs]
        reliable = [r["reliable_from"] for r in runs]
        policy_cost = np.array([r["policy_cost"] for r in runs])
        policy_reliable = [r["policy_reliable_from"] for r in runs]
        summary[c.key] = {
            "condition": asdict(c),
            "seeds": [r["seed"] for r in runs],
            "cost_mean": cost.mean(axis=0).tolist(),
            "cost_std": cost.std(axis=0).tolist(),
            "catch_rate": caught.mean(axis=0).tolist(),
            "corrections_mean": presses.mean(axis=0).tolist(),
            "first_catch": firsts,
            "first_catch_median": _median_or_none(firsts),
            "runs_caught": int(np.isfinite(np.array(firsts, dtype=float)).sum()),
            "reliable_from": reliable,
            "reliable_from_median": _median_or_none(reliable),
            "runs_reliable": int(np.isfinite(np.array(reliable, dtype=float)).sum()),
            "policy_cost_mean": policy_cost.mean(axis=0).tolist(),
            "policy_cost_std": policy_cost.std(axis=0).tolist(),
            "policy_reliable_from": policy_reliable,
            "policy_reliable_from_median": _median_or_none(policy_reliable),
            "policy_runs_reliable": int(np.isfinite(np.array(policy_reliable, float)).sum()),
            "initial_cost_mean": float(np.mean([r["initial_cost"] for r in runs])),
            "initial_caught": None,
            "final_cost_mean": float(np.mean([r["final_cost"] for r in runs])),
            "final_cost_std": float(np.std([r["final_cost"] for r in runs])),
            "final_policy_catches": int(sum(bool(r["final_caught"]) for r in runs)),
            "last10_catch_rate": float(caught[:, -10:].mean()),
            "corrections_first_10": float(presses[:, :10].mean()),
            "max_velocity_use": float(np.max([r["velocity_use"] for r in runs])),
            "max_tracking_rad": float(np.max([r["tracking"] for r in runs])),
            # runs from before the daemon's preview was applied have no refusals recorded
            "refused_plans_total": int(sum(sum(r.get("refused_plans", [])) for r in runs)),
            "refused_corrections_total": int(
                sum(sum(r.get("refused_corrections", [])) for r in runs)
            ),
            "daemon_limits": all("refused_plans" in r for r in runs),
            "wall_time_s_total": float(sum(r["wall_time_s"] for r in runs)),
        }
    return summary


def _fmt(v: float | None, n_ok: int, n: int) -> str:
    if v is None:
        return f"never ({n_ok}/{n})"
    return f"{v:.0f}" + ("" if n_ok == n else f" ({n_ok}/{n})")


def table(summary: dict) -> str:
    lines = [
        "| start | cup | method | roll-outs | initial cost | first catch (median) "
        "| ≥ 9/10 catch from (median) | policy catches ≥ 9/10 from (median) "
        "| final cost (mean ± std) | final policy catches "
        "| catches, last 10 | corrections/roll-out (first 10) | paper |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for key, s in summary.items():
        c = s["condition"]
        n = len(s["seeds"])
        lines.append(
            f"| {c['start']} | {c['cup']} | {c['method']} | {c['n_rollouts']} "
            f"| {s['initial_cost_mean']:.3f} "
            f"| {_fmt(s['first_catch_median'], s['runs_caught'], n)} "
            f"| {_fmt(s['reliable_from_median'], s['runs_reliable'], n)} "
            f"| {_fmt(s['policy_reliable_from_median'], s['policy_runs_reliable'], n)} "
            f"| {s['final_cost_mean']:.3f} ± {s['final_cost_std']:.3f} "
            f"| {s['final_policy_catches']}/{n} | {100 * s['last10_catch_rate']:.0f} % "
            f"| {s['corrections_first_10']:.2f} | {PAPER.get(key, '—')} |"
        )
    return "\n".join(lines)


COLOURS = {"ps": "tab:blue", "coach": "tab:green", "hybrid": "tab:red"}
LABELS = {"ps": "PS (PI²)", "coach": "COACH", "hybrid": "hybrid (Alg. 4)"}


def plots(summary: dict, out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    for start, cup, fig_name, title in (
        ("demo", "big", "ball_in_cup_demo_big.png", "from a demonstration, big cup (Fig. 22)"),
        ("scratch", "big", "ball_in_cup_scratch_big.png", "from scratch, big cup (Fig. 23)"),
        ("demo", "small", "ball_in_cup_demo_small.png", "from a demonstration, small cup"),
        ("scratch", "small", "ball_in_cup_scratch_small.png", "from scratch, small cup"),
    ):
        fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=110)
        drawn = False
        for method in ("ps", "coach", "hybrid"):
            s = summary.get(f"{start}/{cup}/{method}")
            if s is None:
                continue
            mean, std = np.array(s["cost_mean"]), np.array(s["cost_std"])
            x = np.arange(1, mean.size + 1)
            ax.plot(x, mean, color=COLOURS[method], label=LABELS[method])
            ax.fill_between(x, mean - std, mean + std, color=COLOURS[method], alpha=0.15)
            # the policy after each roll-out, without exploration: what a lab would keep
            ax.plot(x, s["policy_cost_mean"], ":", color=COLOURS[method], lw=1.2)
            drawn = True
        if not drawn:
            plt.close(fig)
            continue
        n = len(next(iter(summary.values()))["seeds"])
        ax.set_xlabel("roll-out")
        ax.set_ylabel("cost (−reward, eq. 9–10)")
        ax.set_ylim(-1.05, 1.05)
        ax.set_title(
            f"ball-in-a-cup {title}, mean ± 1 std of {n} runs\n"
            "solid: the roll-outs executed; dotted: the policy after each, without exploration",
            fontsize=8,
        )
        ax.grid(True, alpha=0.3)
        ax.legend()
        fig.tight_layout()
        path = out / fig_name
        fig.savefig(path)
        plt.close(fig)
        paths.append(path)
    # Fig. 24: corrections per roll-out
    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=110)
    for s in summary.values():
        c = s["condition"]
        if c["method"] == "ps":
            continue
        style = "-" if c["start"] == "demo" else "--"
        width = 1.6 if c["cup"] == "big" else 0.9
        ax.plot(
            np.arange(1, len(s["corrections_mean"]) + 1),
            s["corrections_mean"],
            style,
            lw=width,
            color=COLOURS[c["method"]],
            label=f"{LABELS[c['method']]}, {c['start']}, {c['cup']} cup",
        )
    ax.set_xlabel("roll-out")
    ax.set_ylabel("key presses per roll-out")
    ax.set_title("corrections advised by the simulated person (Fig. 24)", fontsize=9)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    path = out / "ball_in_cup_corrections.png"
    fig.savefig(path)
    plt.close(fig)
    paths.append(path)
    # Fig. 25: big vs small cup from scratch, interactive methods
    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=110)
    for method in ("coach", "hybrid"):
        for cup, style in (("big", "-"), ("small", "--")):
            s = summary.get(f"scratch/{cup}/{method}")
            if s is None:
                continue
            mean = np.array(s["cost_mean"])
            ax.plot(
                np.arange(1, mean.size + 1),
                mean,
                style,
                color=COLOURS[method],
                label=f"{LABELS[method]}, {cup} cup",
            )
    ax.set_xlabel("roll-out")
    ax.set_ylabel("cost (mean of runs)")
    ax.set_title("from scratch: big vs small cup (Fig. 25)", fontsize=9)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    path = out / "ball_in_cup_cups.png"
    fig.savefig(path)
    plt.close(fig)
    paths.append(path)
    return paths


# -- exploration against what eq. 9 resolves -------------------------------------


def exploration_spread(
    out: Path, seeds: tuple[int, ...] = (0, 1), stds: tuple[float, ...] = (0.01, 0.005, 0.0025)
) -> dict:
    """How far PS's exploration moves the ball's landing, per noise std (the σ choice).

    Around each seed's demonstration, 16 roll-outs with N(0, σ²) on every weight: the
    change of the miss (x_c − x_b, y_c − y_b at the rim crossing) against the noise-free
    demonstration's, the spread of t_c, and how many catch. Eq. 9's width is 1/√α.
    """
    task = BallInCupTask()
    rows = []
    for seed in seeds:
        primitive = start_policy(task, "demo", seed)
        w0 = primitive.weights

        def outcome(w: np.ndarray, primitive=primitive):
            plan = RolloutPlan(-1, RolloutMode.POLICY_SEARCH, w)
            return execute_ball_rollout(primitive, task, plan).outcome

        base = outcome(w0)
        rng = np.random.default_rng(seed)
        for std in stds:
            got = [outcome(w0 + std * rng.standard_normal(w0.shape)) for _ in range(16)]
            shift = np.array([o.miss - base.miss for o in got])
            rows.append(
                {
                    "seed": seed,
                    "std_m": std,
                    "demonstration_caught": bool(base.caught),
                    "landing_shift_rms_m": float(np.sqrt((shift**2).sum(axis=1).mean())),
                    "t_c_std_s": float(np.std([o.event_time for o in got])),
                    "caught_of_16": int(sum(o.caught for o in got)),
                    "mean_cost": float(np.mean([o.cost for o in got])),
                }
            )
            print(json.dumps(rows[-1]), flush=True)
    doc = {
        "eq9_width_m": 1.0 / np.sqrt(task.alpha),
        "cup_inner_radius_m": task.toy.cup.inner_radius,
        "load_average": os.getloadavg(),
        "rows": rows,
    }
    out.mkdir(parents=True, exist_ok=True)
    (out / "exploration_spread.json").write_text(json.dumps(doc, indent=1) + "\n")
    return doc


def scratch_causes(out: Path, seeds: tuple[int, ...] = (0, 1, 2), rollouts: int = 10) -> dict:
    """From a still cup: what PS's noise does to the ball, and what a correction gains.

    (1) 8 roll-outs per noise std from the still policy: how far the ball rises above
    where it hangs. (2) Per seed, ``rollouts`` PS roll-outs around the still policy with
    the person watching and COACH crediting their presses — the hybrid's first roll-outs:
    the model cost of the weights each roll-out ran against those weights with its
    corrections, as the hybrid judges them (gain over the better of its start and the
    mean w^[k]), beside what the PS roll-out itself gained over the mean.
    """
    task = BallInCupTask()
    settings = ball_in_cup_settings()
    still = start_policy(task, "scratch", 0)

    def outcome(w: np.ndarray):
        plan = RolloutPlan(-1, RolloutMode.POLICY_SEARCH, w)
        return execute_ball_rollout(still, task, plan).outcome

    hanging = outcome(still.weights).peak_height
    rng = np.random.default_rng(0)
    rises = []
    for std in (0.005, 0.01, 0.02, 0.05):
        got = [
            outcome(still.weights + std * rng.standard_normal(still.weights.shape))
            for _ in range(8)
        ]
        rise = np.array([o.peak_height - hanging for o in got])
        rises.append(
            {
                "std_m": std,
                "ball_rise_mm": np.round(1000 * rise, 2).tolist(),
                "cost": np.round([o.cost for o in got], 5).tolist(),
            }
        )
        print(json.dumps(rises[-1]), flush=True)
    gains = []
    for seed in seeds:
        primitive = start_policy(task, "scratch", seed)
        updater = make_updater(primitive, settings)
        update = CartesianUpdate(primitive.weight_scale)
        coach = Coach(3, primitive.n_basis, 3, primitive.dt, update, settings.coach)
        teacher = spectator_for(task, seed)
        mean = outcome(primitive.weights).cost
        rng = np.random.default_rng(seed)
        for m in range(rollouts):
            w = primitive.layout.unflatten(updater.exploration(rng))
            plan = RolloutPlan(m, RolloutMode.POLICY_SEARCH, w)
            r = execute_ball_rollout(primitive, task, plan, teacher=teacher, coach=coach, episode=m)
            start = r.outcome.cost
            end = outcome(r.final_weights).cost if r.updates else start
            best = min(start, mean)
            gains.append(
                {
                    "seed": seed,
                    "rollout": m + 1,
                    "presses": int(r.presses),
                    "corrections_applied": len(r.updates),
                    "ps_gain": mean - start,
                    "correction_gain": best - end,
                    "correction_gain_relative": (best - end) / abs(best),
                }
            )
            print(json.dumps(gains[-1]), flush=True)
    corrected = [g for g in gains if g["corrections_applied"]]
    ps_gain = float(np.median([g["ps_gain"] for g in gains]))
    doc = {
        "hanging_distance_m": task.toy.hanging_distance,
        "load_average": os.getloadavg(),
        "still_policy_noise": rises,
        "ps_rollout_corrections": gains,
        "summary": {
            "corrected_rollouts": len(corrected),
            "median_correction_gain": float(np.median([g["correction_gain"] for g in corrected])),
            "max_correction_gain": float(max(g["correction_gain"] for g in corrected)),
            "over_one_percent": int(sum(g["correction_gain_relative"] > 0.01 for g in corrected)),
            "median_ps_gain": ps_gain,
            "corrections_beating_median_ps_gain": int(
                sum(g["correction_gain"] > max(0.0, ps_gain) for g in corrected)
            ),
        },
    }
    out.mkdir(parents=True, exist_ok=True)
    (out / "scratch_causes.json").write_text(json.dumps(doc, indent=1) + "\n")
    return doc


def correction_uptake(out: Path, seeds: tuple[int, ...] = (0, 1, 2)) -> dict:
    """How much of a correction PI² keeps from the roll-out it was made in.

    The person watches COACH roll-outs of the starting policy until one gets a correction
    applied; that roll-out ([w]_t as executed) is then the best of two samples (cost −1
    against 0 for the uncorrected policy, so PI² gives it all the weight) and one PI²
    update is made around the uncorrected policy. Reported: the update's projection on
    the correction [w]_T − [w]_1 (1: all of it kept).
    """
    rows = []
    for start in ("demo", "scratch"):
        task = BallInCupTask()
        settings = ball_in_cup_settings()
        for seed in seeds:
            primitive = start_policy(task, start, seed)  # type: ignore[arg-type]
            layout, n = primitive.layout, primitive.n_samples
            coach = Coach(
                3,
                primitive.n_basis,
                3,
                primitive.dt,
                CartesianUpdate(primitive.weight_scale),
                settings.coach,
            )
            teacher = spectator_for(task, seed)
            w = primitive.weights
            for episode in range(4):  # from scratch the person only watches the first
                plan = RolloutPlan(episode, RolloutMode.COACH, w)
                r = execute_ball_rollout(
                    primitive, task, plan, teacher=teacher, coach=coach, episode=episode
                )
                if r.updates:
                    break
                w = r.final_weights
            if not r.updates:
                continue
            updater = make_updater(primitive, settings)
            updater.set_mean(layout.flatten(w))
            last = np.zeros(n)
            last[-1] = 1.0
            corrected = Sample(r.params, -last, guided=True)
            plain = Sample(np.tile(layout.flatten(w), (n, 1)), 0 * last)
            kept = updater.update([corrected, plain]) - layout.flatten(w)
            correction = layout.flatten(r.final_weights) - layout.flatten(w)
            rows.append(
                {
                    "start": start,
                    "seed": seed,
                    "corrections": len(r.updates),
                    "correction_norm": float(np.linalg.norm(correction)),
                    "kept": float(kept @ correction / (correction @ correction)),
                }
            )
            print(json.dumps(rows[-1]), flush=True)
    doc = {"load_average": os.getloadavg(), "rows": rows}
    out.mkdir(parents=True, exist_ok=True)
    (out / "correction_uptake.json").write_text(json.dumps(doc, indent=1) + "\n")
    return doc


# -- the nominal swing ----------------------------------------------------------


def find_swing(seed: int = 1, iterations: int = 60, population: int = 16) -> Path:
    """Cross-entropy search for a catching swing over the ProMP's weights (the demonstrator).

    Starts from a lateral resonant swing (0.2 m, the pendulum's 1.3 s period,
    amplitude ramping over two periods); objective: cost − 1 if caught, plus
    a penalty where the policy asks for more than 95 % of the joint speed or
    acceleration limits. Writes the best swing's rim path to the data file.
    """
    from coachd.learning.tasks.ball_in_cup_demo import SWING_FILE
    from coachd.learning.trajectory import Demonstration

    task = BallInCupTask()
    p = task.initial_primitive()
    t = p.times
    x = np.tile(task.start_rim, (t.size, 1))
    x[:, 1] += 0.2 * np.clip(t / 2.6, 0, 1) * np.sin(2 * np.pi * t / 1.3)
    p.fit(Demonstration(t, x))
    rng = np.random.default_rng(seed)

    def score(w: np.ndarray) -> float:
        sim = task.simulate(p.rollout(w))
        o = task.outcome(sim.path())
        lim = sim.limits
        penalty = 5 * max(0.0, lim.velocity - 0.95) + 5 * max(0.0, lim.acceleration - 0.95)
        return o.cost + penalty - (1.0 if o.caught else 0.0)

    mean, std = p.weights, np.full(p.weights.shape, 0.008)
    best_cost, best = np.inf, mean
    for it in range(iterations):
        pop = []
        for _ in range(population):
            eps = rng.standard_normal(mean.shape) * std
            c = score(mean + eps)
            pop.append((c, eps))
            if c < best_cost:
                best_cost, best = c, mean + eps
        pop.sort(key=lambda a: a[0])
        elite = [e for _, e in pop[:4]]
        mean = mean + np.mean(elite, axis=0)
        std = 0.85 * std + 0.15 * np.std(elite, axis=0) + 0.0003
        print(f"iteration {it}: best {best_cost:.3f}", flush=True)
    path = p.rollout(best).x - task.start_rim
    SWING_FILE.write_text(
        json.dumps(
            {
                "about": json.loads(SWING_FILE.read_text())["about"],
                "t": [round(float(v), 4) for v in t],
                "offset": [[round(float(a), 6) for a in row] for row in path],
            }
        )
        + "\n"
    )
    return SWING_FILE


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="1 seed, 4 roll-outs, demo + big cup")
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument(
        "--rollouts",
        metavar="START/METHOD=N",
        action="append",
        default=[],
        help="change one run length, e.g. scratch/ps=170 (defaults: "
        + ", ".join(f"{st}/{m}={n}" for st, d in LENGTHS.items() for m, n in d.items())
        + ")",
    )
    ap.add_argument("--ps-small-cup", action="store_true", help="also PS with the small cup")
    ap.add_argument(
        "--only",
        metavar="START/CUP/METHOD",
        action="append",
        default=[],
        help="run only these conditions, e.g. demo/big/hybrid (repeatable)",
    )
    add_worker_args(ap, default_workers=min(2, os.cpu_count() or 1))
    ap.add_argument("--out", type=Path, default=OUT)
    ap.add_argument("--find-swing", action="store_true", help="search the nominal swing again")
    ap.add_argument(
        "--correction-uptake",
        action="store_true",
        help="how much of a correction PI² keeps from the roll-out it was made in",
    )
    ap.add_argument(
        "--exploration-spread",
        action="store_true",
        help="how far PS's exploration moves the ball's landing, per noise std",
    )
    ap.add_argument(
        "--scratch-causes",
        action="store_true",
        help="from a still cup: how far PS's noise lifts the ball, what a correction gains",
    )
    ap.add_argument(
        "--from-runs",
        type=Path,
        help="summarise the runs of a runs.jsonl (an interrupted benchmark) instead of running",
    )
    args = ap.parse_args(argv)
    if serve_shard(args, job_runner):
        return 0
    if args.find_swing:
        print(f"wrote {find_swing()}")
        return 0
    if args.correction_uptake:
        correction_uptake(args.out)
        return 0
    if args.exploration_spread:
        exploration_spread(args.out)
        return 0
    if args.scratch_causes:
        scratch_causes(args.out)
        return 0
    lengths = {start: dict(d) for start, d in LENGTHS.items()}
    for item in args.rollouts:
        key, _, n = item.partition("=")
        start, _, method = key.partition("/")
        if start not in lengths or method not in lengths[start] or not n.isdigit():
            ap.error(f"--rollouts {item!r}: expected START/METHOD=N, e.g. scratch/ps=170")
        lengths[start][method] = int(n)
    conds = conditions(args.quick, lengths, args.ps_small_cup)
    if args.only:
        unknown = set(args.only) - {c.key for c in conds}
        if unknown:
            ap.error(f"--only: no condition {sorted(unknown)}; e.g. demo/big/hybrid")
        conds = [c for c in conds if c.key in args.only]
    seeds = list(range(1 if args.quick else args.seeds))
    load = os.getloadavg()
    t0 = time.perf_counter()
    if args.from_runs:
        results = [json.loads(line) for line in args.from_runs.read_text().splitlines() if line]
        keys = {c.key for c in conds}
        # only seeds every condition finished, so that conditions compare on the same seeds
        seeds = sorted(
            s
            for s in {r["seed"] for r in results}
            if keys <= {r["key"] for r in results if r["seed"] == s}
        )
        results = [r for r in results if r["seed"] in seeds and r["key"] in keys]
    else:
        results = run_all(conds, seeds, 1 if args.quick else args.workers, args.out)
    wall = time.perf_counter() - t0
    summary = summarise(conds, results)
    settings = ball_in_cup_settings()
    task = BallInCupTask()
    anneal = {c.key: ball_in_cup_settings(c.n_rollouts).anneal_updates for c in conds}
    doc = {
        "benchmark": "ball_in_cup",
        "quick": args.quick,
        "seeds": seeds,
        "wall_time_s": wall if not args.from_runs else None,
        "interrupted_run_summarised": bool(args.from_runs),
        "load_average_at_start": load,
        "load_average_at_end": os.getloadavg(),
        "task": {
            "duration_s": task.duration,
            "policy_dt_s": task.dt,
            "n_basis": task.n_basis,
            "alpha": task.alpha,
            "settle_s": task.settle,
            "mocap_rate_hz": task.mocap_rate,
            "physics_timestep_s": task.toy.timestep,
        },
        "settings": {
            "exploration_std_m": settings.exploration_std,
            "exploration": settings.exploration,
            "gain_reference": settings.hybrid.gain_reference,
            "rollouts_per_update": settings.hybrid.rollouts_per_update,
            "reuse": settings.hybrid.reuse,
            "eliteness": settings.eliteness,
            "anneal_updates": anneal,
            "coach_error_magnitude_m": settings.coach.error_magnitude,
        },
        "paper": PAPER,
        "conditions": summary,
        "runs": sorted(results, key=lambda r: (r["key"], r["seed"])),
    }
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "results.json").write_text(json.dumps(doc, indent=1) + "\n")
    text = table(summary)
    (args.out / "table.md").write_text(text + "\n")
    plots(summary, args.out)
    print(text)
    print(f"\n{len(results)} runs in {wall:.0f} s; load average {load[0]:.1f} at the start")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
