"""The main job until the daemon exists: learn the 2-DoF via-point task in this process.

Runs the hybrid scheme (PI² + COACH with a simulated teacher) and PI² alone
over a few seeds, prints the learning curves as a table and writes a plot
and a JSON of every curve into the output folder.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from coachd.learning.experiment import LearningCurve, run_viapoint
from coachd.learning.tasks.viapoint import ViaPointTask

TABLE_AT = (0, 10, 20, 30, 50, 75, 100, 150, 200, 300, 500)


@dataclass(frozen=True)
class DemoResult:
    curves: dict[str, list[LearningCurve]]
    table: str
    plot: Path
    data: Path


def _grid(curves: list[LearningCurve], n_rollouts: int) -> np.ndarray:
    xs = np.arange(n_rollouts + 1)
    return np.array([[c.at_rollout(int(x)) for x in xs] for c in curves])


def run_demo(
    out_dir: Path, *, n_dofs: int = 2, n_rollouts: int = 150, n_runs: int = 5, seed: int = 0
) -> DemoResult:
    task = ViaPointTask(n_dofs=n_dofs)
    curves = {
        method: [
            run_viapoint(task, method=method, n_rollouts=n_rollouts, seed=seed + r)
            for r in range(n_runs)
        ]
        for method in ("hybrid", "ps")
    }
    out_dir.mkdir(parents=True, exist_ok=True)
    grids = {m: _grid(c, n_rollouts) for m, c in curves.items()}
    table = _table(curves, grids, n_rollouts, n_dofs, n_runs)
    plot = _plot(grids, out_dir / "learning_curve.png", n_dofs, n_runs)
    data = out_dir / "learning_curve.json"
    data.write_text(json.dumps(_json(task, curves, grids, seed), indent=1))
    return DemoResult(curves, table, plot, data)


def _table(
    curves: dict[str, list[LearningCurve]],
    grids: dict[str, np.ndarray],
    n_rollouts: int,
    n_dofs: int,
    n_runs: int,
) -> str:
    rows = [
        f"{n_dofs}-DoF via-point, cost of the noise-free policy relative to the initial one "
        f"(mean ± std of {n_runs} runs)",
        f"{'roll-outs':>9} | {'hybrid PI²+COACH':>18} | {'PI² alone':>18}",
        "-" * 53,
    ]
    for n in (n for n in TABLE_AT if n <= n_rollouts):
        cells = [
            f"{grids[m][:, n].mean():9.4f} ± {grids[m][:, n].std():6.4f}" for m in ("hybrid", "ps")
        ]
        rows.append(f"{n:>9} | {cells[0]:>18} | {cells[1]:>18}")
    rows.append("-" * 53)
    for m, label in (("hybrid", "hybrid"), ("ps", "PI² alone")):
        hits = [c.rollouts_to(0.95) for c in curves[m]]
        reached = [h for h in hits if np.isfinite(h)]
        mean_hit = f"{np.mean(reached):.0f}" if reached else "—"
        presses = np.mean([c.presses[:20].mean() for c in curves[m]])
        rows.append(
            f"{label}: 95 % reduction after {mean_hit} roll-outs "
            f"({len(reached)}/{len(hits)} runs), key presses per roll-out (first 20): {presses:.2f}"
        )
    return "\n".join(rows)


def _plot(grids: dict[str, np.ndarray], path: Path, n_dofs: int, n_runs: int) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=120)
    for m, label, colour in (
        ("hybrid", "hybrid PI² + COACH", "tab:red"),
        ("ps", "PI²", "tab:blue"),
    ):
        g = np.maximum(grids[m], 1e-6)
        mean, std = g.mean(axis=0), g.std(axis=0)
        x = np.arange(g.shape[1])
        ax.plot(x, mean, color=colour, label=label)
        ax.fill_between(x, np.maximum(mean - std, 1e-6), mean + std, color=colour, alpha=0.2)
    ax.set_yscale("log")
    ax.set_xlabel("roll-outs")
    ax.set_ylabel("cost / initial cost")
    ax.set_title(f"{n_dofs}-DoF via-point task, mean ± 1 std of {n_runs} runs")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def _json(
    task: ViaPointTask,
    curves: dict[str, list[LearningCurve]],
    grids: dict[str, np.ndarray],
    seed: int,
) -> dict[str, object]:
    return {
        "task": {
            "name": "viapoint",
            "n_dofs": task.n_dofs,
            "duration": task.duration,
            "dt": task.dt,
        },
        "seed": seed,
        "methods": {
            m: {
                "relative_cost_mean": grids[m].mean(axis=0).tolist(),
                "relative_cost_std": grids[m].std(axis=0).tolist(),
                "runs": [
                    {
                        "seed": seed + r,
                        "update_rollouts": c.rollouts.tolist(),
                        "cost": c.cost.tolist(),
                        "components": {k: v.tolist() for k, v in c.components.items()},
                        "presses": c.presses.tolist(),
                        "rollouts_to_95": c.rollouts_to(0.95),
                        "wall_time_s": c.wall_time,
                    }
                    for r, c in enumerate(curves[m])
                ],
            }
            for m in curves
        },
    }
