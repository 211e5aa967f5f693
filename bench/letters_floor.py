"""How far can a person's eye take a letter? The error a perceptual threshold leaves.

    uv run python bench/letters_floor.py      # ~10 s

A person who stops pressing once the miss is below their threshold (the
``PathPerson`` model, docs/learning.md) leaves every miss smaller than it.
For each participant and letter of ``bench/letters.py`` this takes the
demonstrated policy's path, aligns it to the reference by DTW (the error's
own alignment), and cuts every aligned miss to the threshold per axis (the
person judges each axis): the error a corrector leaves who removes, exactly
and for free, every part of a miss the person can see and nothing else.
Its decrease is an estimate of the most such a person's corrections can
give, not a bound: perception noise (σ = threshold / 2) makes a person press
at some smaller misses too, and at some larger ones not.

Rows: each participant's own threshold (``SCREEN_POPULATION``, 0.3–1 % of
the glyph), and every participant at fixed thresholds. Reuse is not limited
this way (initial errors of 10–27 % of the glyph against thresholds of
0.3–1 %), so only refinement is measured.
Writes ``bench/results/letters/floor/{results.json, table.md}``.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np
from letters import PAPER_TABLE1, REFINE, _letter_seed, demos_for, participants

from coachd.learning.tasks.letters import DTW_POINTS, LetterTask, resample_by_arc_length

OUT = Path(__file__).resolve().parent / "results" / "letters" / "floor"
FIXED = (0.001, 0.002, 0.003, 0.005, 0.01)  # fractions of the glyph


def aligned_misses(path: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Per-axis misses along the DTW alignment the error uses (``dtw_error``)."""
    from dtw import dtw

    p = resample_by_arc_length(path, DTW_POINTS)
    r = resample_by_arc_length(reference, DTW_POINTS)
    al = dtw(p, r, dist_method="euclidean")
    return p[al.index1] - r[al.index2]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args(argv)
    load_before = list(os.getloadavg())
    t0 = time.perf_counter()
    people = participants(5)
    misses: dict[str, list[np.ndarray]] = {c: [] for c in REFINE}
    for i, who in enumerate(people):
        for char in REFINE:
            task = LetterTask(char)
            policy = task.fit_policy(demos_for(task, who, 5, _letter_seed(char, i)))
            misses[char].append(aligned_misses(policy.rollout().x, task.reference_path))

    def decrease(thresholds: list[float]) -> dict[str, float]:
        out = {}
        for char, rows in misses.items():
            before = np.mean([np.linalg.norm(v, axis=1).mean() for v in rows])
            after = np.mean(
                [
                    np.linalg.norm(np.clip(v, -th, th), axis=1).mean()
                    for v, th in zip(rows, thresholds, strict=True)
                ]
            )
            out[char] = float(100 * (1 - after / before))
        out["mean"] = float(np.mean([out[c] for c in REFINE]))
        return out

    rows = {
        "own threshold (0.35–0.86 %)": decrease([p.person.threshold for p in people]),
        "own threshold ÷ 2 (the glyph shown 2× larger)": decrease(
            [p.person.threshold / 2 for p in people]
        ),
    }
    for th in FIXED:
        rows[f"every participant at {100 * th:.1f} %"] = decrease([th] * len(people))
    initial = {
        c: float(np.mean([np.linalg.norm(v, axis=1).mean() for v in misses[c]])) for c in REFINE
    }
    lines = [
        "| threshold | " + " | ".join(REFINE) + " | mean |",
        "| --- | " + " | ".join("---" for _ in REFINE) + " | --- |",
    ]
    for name, d in rows.items():
        lines.append(
            f"| {name} | " + " | ".join(f"{d[c]:.1f} %" for c in REFINE) + f" | {d['mean']:.1f} % |"
        )
    lines.append(
        "| paper, COACH after 5 episodes | "
        + " | ".join(f"{PAPER_TABLE1[c][2]:.1f} %" for c in REFINE)
        + " | 79.8 % |"
    )
    md = (
        "Refinement: the largest decrease a corrector who removes every per-axis miss above "
        "the threshold leaves (5 participants, demonstrated policies of bench/letters.py; "
        "initial errors ×10⁻²: "
        + ", ".join(f"{c} {100 * initial[c]:.3f}" for c in REFINE)
        + ").\n\n"
        + "\n".join(lines)
    )
    args.out.mkdir(parents=True, exist_ok=True)
    doc = {
        "benchmark": "letters_floor",
        "wall_time_s": time.perf_counter() - t0,
        "machine": {
            "cpus": os.cpu_count(),
            "load_average_before": load_before,
            "load_average": list(os.getloadavg()),
        },
        "thresholds": {p.name: p.person.threshold for p in people},
        "initial_error": initial,
        "decrease_pct": rows,
    }
    (args.out / "results.json").write_text(json.dumps(doc, indent=1))
    (args.out / "table.md").write_text(md + "\n")
    print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
