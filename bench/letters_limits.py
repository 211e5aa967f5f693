"""What the letters would take to reach the paper's sizes: a measured sweep (paper §6.1).

    uv run python bench/letters_limits.py            # planar arm, 3 people, ~20-40 min
    uv run python bench/letters_limits.py --quick    # 1 letter, 2 people, 3 episodes

``bench/letters.py`` measures refinement and reuse with the people model as
it is (a 3 s letter, a person tapping every 0.2-0.3 s). Its decreases are
about half the paper's. This sweep varies one thing at a time, with the same
participants, letters and seeds, and records the error after every episode:

* taps per pass: the person's interval between presses (0.25 s as drawn, 0.1 s,
  0.05 s — the last is a held key auto-repeating at 20 Hz);
* the letter's duration (3 s, 6 s: twice the taps per pass, and each press's
  credit window covers half as much of the letter);
* the step size e (×2; ×½ and ×2 were measured before: −42 % both);
* an ideal person: a constant reaction delay known exactly to the learner
  (window ±20 ms), a 0.1 % threshold, no wrong presses, lapses or fatigue,
  always engaged — alone and with a held key.
* the credit reaching up to the pen (ages 0 … the person's slowest
  reaction), so that a part of each correction lands on the path still to
  be drawn and the person can see it within the episode
  (``bench/letters_reach.py``: 0 % of a correction does as benchmarked) —
  alone and with taps every 0.1 s;
* the window plus the basis functions active at the press (c₀ = 1 and 0.5,
  ``CoachConfig.credit_at_press``): the paper's g_t smoothing a correction
  ahead of the pen;
* the paused path (``coachd.learning.paused``): a press holds the pen until
  the person has seen its correction, and the person looks again only after
  each press took effect;
* the glyph shown twice as large (a full screen's height instead of ~500
  px): the same pixel thresholds are half the share of the glyph —
  continuous and paused (``bench/letters_floor.py``: with the participants'
  own thresholds no corrector that stops at them gets past ~67 %); and
  paused with e halved too (e's rule: one full press moves the pen by about
  the miss it answers, and the misses judged are half as large).

Nothing here is tuned: every variant is a fixed point chosen before the run.
Writes ``bench/results/letters/limits/{results.json, table.md, limits.png}``.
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
from letters import (
    REFINE,
    REFINE_E,
    REUSE,
    REUSE_E,
    Participant,
    _letter_seed,
    coach_for,
    demos_for,
    participants,
)

from coachd.learning.coach import CoachConfig
from coachd.learning.experiment import coach_letter
from coachd.learning.paused import PauseConfig
from coachd.learning.people import PathPerson, Person
from coachd.learning.tasks.letters import LetterTask, planar_drawing_arm

OUT = Path(__file__).resolve().parent / "results" / "letters" / "limits"
EPISODES = 10


@dataclass(frozen=True)
class Variant:
    name: str
    press_interval: float | None = None  # None: the participant's own (0.2-0.3 s)
    duration: float = 3.0
    e_factor: float = 1.0
    ideal: bool = False
    # credit from the person's slowest reaction up to the pen (ages 0 … delay_max), not only
    # the stretch the person looked at: the stretch drawn since then is corrected too, and a
    # part of the correction lands on the path still to be drawn (bench/letters_reach.py)
    credit_to_pen: bool = False
    # c₀: the basis functions active at the press credited too (CoachConfig.credit_at_press)
    credit_at_press: float = 0.0
    # the paused path (coachd.learning.paused): a press holds the pen until the person, who
    # now looks again only after each press took effect, has seen the correction
    paused: bool = False
    # the glyph shown this many times larger: the same pixels, so every threshold ÷ this
    display_scale: float = 1.0


VARIANTS = (
    Variant("as benchmarked (3 s, taps 0.2-0.3 s)"),
    Variant("taps every 0.1 s", press_interval=0.1),
    Variant("held key, 20 presses/s", press_interval=0.05),
    Variant("letter drawn in 6 s", duration=6.0),
    Variant("e x 2", e_factor=2.0),
    Variant("ideal person", ideal=True),
    Variant("ideal person, held key", press_interval=0.05, ideal=True),
    Variant("credit up to the pen", credit_to_pen=True),
    Variant("credit up to the pen, taps every 0.1 s", press_interval=0.1, credit_to_pen=True),
    Variant("window + basis at the press, c0 = 1", credit_at_press=1.0),
    Variant("window + basis at the press, c0 = 0.5", credit_at_press=0.5),
    Variant("paused path", paused=True),
    Variant("glyph shown 2x larger", display_scale=2.0),
    Variant("glyph shown 2x larger, paused path", display_scale=2.0, paused=True),
    # e by its rule (one full press ≈ the miss it answers): misses judged half as fine, e ÷ 2
    Variant(
        "glyph shown 2x larger, paused path, e / 2", display_scale=2.0, paused=True, e_factor=0.5
    ),
)
PEOPLE = 3  # of bench/letters.py's 5 participants (the sweep is 7 variants × 8 tasks each)


def person_for(who: Participant, v: Variant) -> Person:
    p = who.person
    if v.ideal:
        p = replace(
            p,
            reaction_log_sd=0.0,
            threshold=0.001,
            wrong_press=0.0,
            engagement=1.0,
            fatigue=0.0,
            lapse=0.0,
        )
    if v.press_interval is not None:
        p = replace(p, press_interval=v.press_interval)
    if v.display_scale != 1.0:
        p = replace(p, threshold=p.threshold / v.display_scale)
    return p


def coach_config(who: Participant, v: Variant, person: Person, e: float) -> CoachConfig:
    if v.ideal:  # the learner knows the constant delay exactly
        d = person.reaction_median
        config = CoachConfig(error_magnitude=e, delay_min=d - 0.02, delay_max=d + 0.02)
    else:
        config = coach_for(who, "person", e)
    config = replace(config, credit_at_press=v.credit_at_press)
    return replace(config, delay_min=0.0) if v.credit_to_pen else config


def run_job(v: Variant, kind: str, what: str, i: int, who: Participant, episodes: int) -> dict:
    arm = planar_drawing_arm()
    person = person_for(who, v)
    if kind == "refine":
        task = LetterTask(what, duration=v.duration)
        policy = task.fit_policy(demos_for(task, who, 5, _letter_seed(what, i)))
        target, char, e = task, what, REFINE_E
    else:
        src, dst = what.split("->")
        source = LetterTask(src, duration=v.duration)
        policy = source.fit_policy(demos_for(source, who, 5, _letter_seed(src, i)))
        target, char, e = LetterTask(dst, duration=v.duration), dst, REUSE_E
    e *= v.e_factor
    run = coach_letter(
        target,
        policy,
        PathPerson(person, seed=who.seed * 1000 + ord(char), see_each_press=v.paused),
        arm,
        n_episodes=episodes,
        config=coach_config(who, v, person, e),
        pause=PauseConfig() if v.paused else None,
    )
    return {
        "variant": v.name,
        "kind": kind,
        "what": what,
        "participant": who.name,
        "errors": run.errors.tolist(),
        "presses": run.presses.tolist(),
    }


def job_runner(spec: dict) -> Callable[[list], dict]:
    """A worker's run of one ``(variant, kind, what, person)`` job of the spec."""
    variants = {v["name"]: Variant(**v) for v in spec["variants"]}
    people = participants(spec["people"])

    def run(job: list) -> dict:
        name, kind, what, i = job
        return run_job(variants[name], kind, what, i, people[i], spec["episodes"])

    return run


def summarise(results: list[dict], variants: tuple[Variant, ...]) -> dict:
    out: dict = {}
    for v in variants:
        rows = [r for r in results if r["variant"] == v.name]
        refine = [r for r in rows if r["kind"] == "refine"]
        entry: dict = {"variant": asdict(v)}
        if refine:
            # per letter: mean error over participants, decrease per episode; then the mean
            letters = sorted({r["what"] for r in refine})
            dec = []
            for c in letters:
                e = np.mean([r["errors"] for r in refine if r["what"] == c], axis=0)
                dec.append(100 * (1 - e / e[0]))
            entry["refine_decrease_pct"] = np.mean(dec, axis=0).tolist()
            entry["refine_presses_per_episode"] = np.mean(
                [r["presses"] for r in refine], axis=0
            ).tolist()
        for pair in sorted({r["what"] for r in rows if r["kind"] == "reuse"}):
            e = np.mean([r["errors"] for r in rows if r["what"] == pair], axis=0)
            entry[f"reuse {pair}_decrease_pct"] = (100 * (1 - e / e[0])).tolist()
        out[v.name] = entry
    return out


def table(summary: dict) -> str:
    pairs = [f"{a}->{b}" for a, b in REUSE]
    lines = [
        "| variant | refinement: decrease after 1 / 5 / 10 episodes | presses per pass "
        "(episode 1) | " + " | ".join(f"reuse {p}: after 1 / 4 / 10" for p in pairs) + " |",
        "| --- | --- | --- | " + " | ".join("---" for _ in pairs) + " |",
    ]

    def at(d: list[float], *eps: int) -> str:
        return " / ".join(f"{d[k]:.1f}" if k < len(d) else "—" for k in eps) + " %"

    for name, s in summary.items():
        r = s.get("refine_decrease_pct")
        presses = s.get("refine_presses_per_episode", [float("nan")])[0]
        reuse = [s.get(f"reuse {p}_decrease_pct") for p in pairs]
        lines.append(
            f"| {name} | {at(r, 1, 5, 10) if r else '—'} | {presses:.1f} | "
            + " | ".join(at(d, 1, 4, 10) if d else "—" for d in reuse)
            + " |"
        )
    return "\n".join(lines)


def plot(summary: dict, out: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = ["refine_decrease_pct"] + [f"reuse {a}->{b}_decrease_pct" for a, b in REUSE]
    titles = ["refinement (a c l m p s)"] + [f"reuse {a}→{b}" for a, b in REUSE]
    fig, axes = plt.subplots(1, len(panels), figsize=(5.0 * len(panels), 4.2), dpi=110)
    for ax, key, title in zip(np.atleast_1d(axes), panels, titles, strict=True):
        for name, s in summary.items():
            if key in s:
                ax.plot(s[key], "o-", ms=3, label=name)
        target = 80.0 if key.startswith("refine") else 90.0
        ax.axhline(target, color="k", ls="--", lw=0.8)
        ax.set_xlabel("episode")
        ax.set_ylabel("error decrease %")
        ax.set_title(f"{title}: target {target:.0f} %")
        ax.grid(alpha=0.3)
    np.atleast_1d(axes)[0].legend(fontsize=7)
    fig.tight_layout()
    path = out / "limits.png"
    fig.savefig(path)
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--quick", action="store_true")
    add_worker_args(ap)
    ap.add_argument("--out", type=Path, default=OUT)
    ap.add_argument(
        "--only",
        action="append",
        metavar="VARIANT",
        help="run only this variant (repeatable); the other variants' runs are kept from "
        "OUT/results.json",
    )
    args = ap.parse_args(argv)
    if serve_shard(args, job_runner):
        return 0
    n_people = 2 if args.quick else PEOPLE
    letters = REFINE[:1] if args.quick else REFINE
    pairs = [] if args.quick else [f"{a}->{b}" for a, b in REUSE]
    variants = VARIANTS[:2] if args.quick else VARIANTS
    kept: list[dict] = []
    if args.only:
        unknown = set(args.only) - {v.name for v in VARIANTS}
        if unknown:
            ap.error(f"unknown variant(s): {', '.join(sorted(unknown))}")
        previous = args.out / "results.json"
        if previous.exists():
            kept = [r for r in json.loads(previous.read_text())["results"]]
            kept = [r for r in kept if r["variant"] not in args.only]
        run_now = tuple(v for v in variants if v.name in args.only)
    else:
        run_now = variants
    episodes = 3 if args.quick else EPISODES
    jobs = [
        (v.name, kind, what, i)
        for v in run_now
        for kind, items in (("refine", letters), ("reuse", pairs))
        for what in items
        for i in range(n_people)
    ]
    jobs.sort(key=lambda j: -next(v.duration for v in variants if v.name == j[0]))
    spec = {
        "variants": [asdict(v) for v in run_now],
        "people": n_people,
        "jobs": jobs,
        "episodes": episodes,
    }
    args.out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    results = run_workers(__file__, spec, args.out / ".jobs.json", args.workers, "letter limits")
    wall = time.perf_counter() - t0
    results = kept + results
    present = {r["variant"] for r in results}
    summary = summarise(results, tuple(v for v in variants if v.name in present))
    md = table(summary)
    header = (
        f"Letters, what it would take: planar arm, {n_people} people, {len(letters)} letters"
        f"{' + ' + ', '.join(pairs) if pairs else ''}, {episodes} episodes, "
        f"{len(results) - len(kept)} runs in {wall:.0f} s on {args.workers} workers (load average "
        f"{', '.join(f'{x:.1f}' for x in os.getloadavg())})"
        + (f"; {len(kept)} runs of the other variants kept from before" if kept else "")
        + ".\n\n"
    )
    doc = {
        "benchmark": "letters_limits",
        "episodes": episodes,
        "people": n_people,
        "wall_time_s": wall,
        "runs_kept_from_before": len(kept),
        "machine": {"cpus": os.cpu_count(), "load_average": list(os.getloadavg())},
        "summary": summary,
        "results": results,
    }
    (args.out / "results.json").write_text(json.dumps(doc, indent=1))
    (args.out / "table.md").write_text(header + md + "\n")
    figure = plot(summary, args.out)
    print(header + md)
    print("\nwrote", args.out / "results.json", figure, sep="\n  ")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
