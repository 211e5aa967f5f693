"""Reproduce the paper's letter-writing experiments (§6.1) with simulated teachers.

    uv run python bench/letters.py           # full: 6 letters + 2 reuse pairs, 5 teachers, 2 arms
    uv run python bench/letters.py --quick   # smoke test (CI): 2 letters, 1 reuse pair, 2 teachers
    coachd bench letters [--quick]

Refinement (Table 1, Figs. 8, 9, 12): per letter and simulated participant,
(i) a ProMP from 5 synthetic demonstrations, (ii) 5 episodes of COACH on it,
(iii) 5 more demonstrations from the same participant and a refit on all 10.
Reuse (Figs. 13–15): COACH for 10 episodes on the 5-demonstration policy of
another letter (z → 2, V → U). Each set-up draws with the 3-DoF planar arm
and with the UR5 on a plane. Writes ``bench/results/letters/``.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from coachd.learning.coach import CoachConfig
from coachd.learning.experiment import CoachRun, coach_letter
from coachd.learning.paused import PauseConfig
from coachd.learning.people import SCREEN_POPULATION, PathPerson, Person
from coachd.learning.reaction import ReactionProfile
from coachd.learning.tasks.letters import (
    FONT,
    DemoNoise,
    LetterTask,
    join_length,
    planar_drawing_arm,
    synthetic_demonstration,
    ur5_drawing_arm,
)
from coachd.learning.teachers import TeacherConfig, TrajectoryTeacher

OUT = Path(__file__).resolve().parent / "results" / "letters"
REFINE = ("a", "c", "l", "m", "p", "s")
REUSE = (("z", "2"), ("V", "U"))
# COACH's step size e, chosen before learning (docs/learning.md): refinement corrects misses of
# a few % of the glyph, reuse misses of 10-30 %; one full-strength press should move the pen by
# about the miss it answers.
REFINE_E = 0.05
REUSE_E = 0.2
CALIBRATION_TRIALS = 20  # cues of `coachd advise calibrate` (simulated)

# Paper, Table 1 (simulated arm): error ×10⁻², decrease %
PAPER_TABLE1 = {
    "a": (1.322, 0.115, 91.27, 0.638, 51.75),
    "c": (0.709, 0.085, 88.05, 0.338, 52.29),
    "l": (0.125, 0.033, 73.50, 0.041, 66.93),
    "m": (0.878, 0.088, 89.93, 0.458, 47.85),
    "p": (0.182, 0.089, 51.05, 0.187, -2.41),
    "s": (0.432, 0.064, 85.17, 0.300, 30.48),
}
PAPER_SUMMARY = {
    "coach_mean_decrease": 79.83,
    "more_demos_decrease": 40.0,
    "first_episode_decrease": 73.0,
    "reuse_first_episode_decrease": 90.0,
    "reuse_fourth_episode_decrease": 99.0,
}


@dataclass(frozen=True)
class Participant:
    """A simulated participant: how they demonstrate and how they correct."""

    name: str
    teacher: TeacherConfig  # the old fixed-rate teacher ("--teacher old")
    demo_noise: DemoNoise
    person: Person  # the person model (coachd.learning.people), drawn per participant
    seed: int


def participants(n: int) -> list[Participant]:
    """Five people who differ in attentiveness, reaction time, tolerance and care."""
    table = [  # p, delay min, delay max, dead-band, wrong-sign, demo displacement
        (0.8, 0.15, 0.25, 0.010, 0.02, 0.025),
        (0.6, 0.20, 0.35, 0.015, 0.05, 0.030),
        (0.5, 0.15, 0.30, 0.020, 0.05, 0.035),
        (0.7, 0.25, 0.40, 0.010, 0.03, 0.030),
        (0.4, 0.10, 0.20, 0.025, 0.08, 0.040),
    ]
    out = []
    for i, (p, dmin, dmax, dead, wrong, disp) in enumerate(table[:n]):
        out.append(
            Participant(
                f"P{i + 1}",
                TeacherConfig(
                    feedback_probability=p,
                    delay_min=dmin,
                    delay_max=dmax,
                    dead_band=dead,
                    wrong_sign_probability=wrong,
                    seed=1000 + i,
                ),
                DemoNoise(displacement=disp),
                SCREEN_POPULATION.draw(np.random.default_rng(5000 + i), extent=1.0),
                1000 + i,
            )
        )
    return out


def make_teacher(who: Participant, kind: str, char: str, paused: bool = False):  # type: ignore[no-untyped-def]
    if kind == "old":
        return TrajectoryTeacher(who.teacher)
    # one stream per participant and letter: a lapse in one letter's episode says nothing of
    # the same episode of another letter
    return PathPerson(who.person, seed=who.seed * 1000 + ord(char), see_each_press=paused)


def coach_for(who: Participant, kind: str, e: float) -> CoachConfig:
    """The learner's COACH: the person's calibrated window, or (old teacher) the default one."""
    base = CoachConfig(error_magnitude=e)
    if kind == "old":
        return base
    delays, wrong = who.person.react_to_cue(
        np.random.default_rng(who.seed + 30_000), CALIBRATION_TRIALS
    )
    return ReactionProfile(who.name, tuple(delays), wrong_keys=wrong).coach_config(base)


def demos_for(task: LetterTask, who: Participant, k: int, seed: int) -> list:
    rng = np.random.default_rng(seed)
    ref = task.reference_path
    return [synthetic_demonstration(ref, rng, task.duration, who.demo_noise) for _ in range(k)]


def _letter_seed(char: str, i: int) -> int:
    return 7919 * (ord(char) + 1) + 31 * i


def _window(who: Participant, kind: str) -> list[float]:
    c = coach_for(who, kind, 1.0)
    return [c.delay_min, c.delay_max]


def refine(  # type: ignore[no-untyped-def]
    char: str, who: Participant, i: int, arm_factory, kind: str, e: float, paused: bool = False
) -> dict:
    task = LetterTask(char)
    arm = arm_factory()
    demos = demos_for(task, who, 10, _letter_seed(char, i))
    policy = task.fit_policy(demos[:5])
    run = coach_letter(
        task,
        policy,
        make_teacher(who, kind, char, paused),
        arm,
        n_episodes=5,
        config=coach_for(who, kind, e),
        pause=PauseConfig() if paused else None,
    )
    more = task.fit_policy(demos)
    more_path, _ = arm.execute(more.rollout().x)
    return {"run": run, "more_demos_error": task.error(more_path), "more_path": more_path}


def reuse(  # type: ignore[no-untyped-def]
    src: str,
    dst: str,
    who: Participant,
    i: int,
    arm_factory,
    kind: str,
    e: float,
    paused: bool = False,
) -> dict:
    source, target = LetterTask(src), LetterTask(dst)
    arm = arm_factory()
    policy = source.fit_policy(demos_for(source, who, 5, _letter_seed(src, i)))
    coach = coach_for(who, kind, e)
    teacher = make_teacher(who, kind, dst, paused)
    pause = PauseConfig() if paused else None
    run = coach_letter(target, policy, teacher, arm, n_episodes=10, config=coach, pause=pause)
    own = target.fit_policy(demos_for(target, who, 5, _letter_seed(dst, i)))
    own_path, _ = arm.execute(own.rollout().x)
    return {"run": run, "own_demos_error": target.error(own_path)}


def _run_json(run: CoachRun) -> dict:
    return {
        "errors": run.errors.tolist(),
        "presses": run.presses.tolist(),
        "worst_ik_residual": run.worst_ik_residual,
    }


def main(argv: list[str] | None = None) -> int:
    from tqdm import tqdm

    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", type=Path, default=OUT)
    ap.add_argument(
        "--teacher",
        choices=("person", "old"),
        default="person",
        help="person: coachd.learning.people.PathPerson with a calibrated window (default); "
        "old: the fixed-rate TrajectoryTeacher and the default window",
    )
    ap.add_argument(
        "--paused",
        action="store_true",
        help="the paused-path protocol (coachd.learning.paused): a press holds the pen until "
        "the person has seen its correction (person teachers only)",
    )
    ap.add_argument("--refine-e", type=float, default=REFINE_E, help="COACH e for refinement")
    ap.add_argument("--reuse-e", type=float, default=REUSE_E, help="COACH e for reuse")
    ap.add_argument(
        "--arm", choices=("planar_3dof", "ur5"), action="append", help="only this arm (repeatable)"
    )
    args = ap.parse_args(argv)
    if args.paused and args.teacher != "person":
        ap.error("--paused needs --teacher person")
    letters = REFINE[:2] if args.quick else REFINE
    pairs = REUSE[:1] if args.quick else REUSE
    people = participants(2 if args.quick else 5)
    arms = {"planar_3dof": planar_drawing_arm, "ur5": ur5_drawing_arm}
    arms = {k: v for k, v in arms.items() if not args.arm or k in args.arm}
    load_before = list(os.getloadavg())
    t0 = time.perf_counter()
    jobs = [("refine", c, a) for a in arms for c in letters] + [
        ("reuse", p, a) for a in arms for p in pairs
    ]
    results: dict = {a: {"refine": {}, "reuse": {}} for a in arms}
    keep: dict = {}
    for kind, what, arm in tqdm(jobs, desc="letters", unit="set"):
        rows = []
        for i, who in enumerate(people):
            if kind == "refine":
                r = refine(what, who, i, arms[arm], args.teacher, args.refine_e, args.paused)
                rows.append(
                    {
                        "participant": who.name,
                        **_run_json(r["run"]),
                        "more_demos_error": r["more_demos_error"],
                    }
                )
                if i == 0:
                    keep[(arm, what)] = r
            else:
                r = reuse(
                    what[0], what[1], who, i, arms[arm], args.teacher, args.reuse_e, args.paused
                )
                rows.append(
                    {
                        "participant": who.name,
                        **_run_json(r["run"]),
                        "own_demos_error": r["own_demos_error"],
                    }
                )
                if i == 0:
                    keep[(arm, what)] = r
        key = what if kind == "refine" else f"{what[0]}->{what[1]}"
        results[arm][kind][key] = rows
    wall = time.perf_counter() - t0
    args.out.mkdir(parents=True, exist_ok=True)
    summary = summarise(results)
    doc = {
        "benchmark": "letters",
        "paper_section": "6.1",
        "quick": args.quick,
        "font": FONT,
        "joins": {c: join_length(c) for c in (*REFINE, *"z2VU")},
        "participants": [asdict(p) for p in people],
        "teacher": args.teacher,
        "protocol": "paused path" if args.paused else "continuous (the paper's)",
        "load_average_before": load_before,
        "load_average_after": list(os.getloadavg()),
        "coach_e": {"refine": args.refine_e, "reuse": args.reuse_e},
        "windows_s": {p.name: _window(p, args.teacher) for p in people},
        "wall_time_s": wall,
        "paper": {"table1": PAPER_TABLE1, "summary": PAPER_SUMMARY},
        "summary": summary,
        "results": results,
    }
    (args.out / "results.json").write_text(json.dumps(doc, indent=1, default=str))
    md = table(summary, results)
    who = "people (PathPerson, calibrated window)" if args.teacher == "person" else "old teachers"
    if args.paused:
        who += ", paused path"
    header = (
        f"Letter writing: {len(people)} simulated {who}, COACH e = {args.refine_e} "
        f"(refinement) / {args.reuse_e} (reuse), {wall:.0f} s. Errors ×10⁻² (DTW, unit-less: "
        "glyph size 1).\n\n"
    )
    (args.out / "table.md").write_text(header + md + "\n")
    figures = plots(results, keep, args.out)
    print(header + md)
    print("\nwrote", args.out / "results.json", *map(str, figures), sep="\n  ")
    return 0


def summarise(results: dict) -> dict:
    out: dict = {}
    for arm, kinds in results.items():
        letters = {}
        for char, rows in kinds["refine"].items():
            e = np.array([r["errors"] for r in rows])  # (participants, 6)
            more = np.array([r["more_demos_error"] for r in rows])
            letters[char] = {
                "demos_error": float(e[:, 0].mean()),
                "coach_error": float(e[:, -1].mean()),
                "coach_decrease_pct": float(100 * (1 - e[:, -1].mean() / e[:, 0].mean())),
                "first_episode_decrease_pct": float(100 * (1 - e[:, 1].mean() / e[:, 0].mean())),
                "more_demos_error": float(more.mean()),
                "more_demos_decrease_pct": float(100 * (1 - more.mean() / e[:, 0].mean())),
                "error_per_episode": e.mean(axis=0).tolist(),
                "presses_per_episode": np.array([r["presses"] for r in rows]).mean(0).tolist(),
            }
        pairs = {}
        for pair, rows in kinds["reuse"].items():
            e = np.array([r["errors"] for r in rows])
            own = float(np.mean([r["own_demos_error"] for r in rows]))
            pairs[pair] = {
                "initial_error": float(e[:, 0].mean()),
                "error_per_episode": e.mean(axis=0).tolist(),
                "decrease_pct_per_episode": (100 * (1 - e.mean(axis=0) / e[:, 0].mean())).tolist(),
                "own_demos_error": own,
                "first_episode_below_own_demos": next(
                    (k for k, v in enumerate(e.mean(axis=0)) if v < own), None
                ),
                "presses_per_episode": np.array([r["presses"] for r in rows]).mean(0).tolist(),
            }
        vals = list(letters.values())
        out[arm] = {
            "letters": letters,
            "reuse": pairs,
            "mean_coach_decrease_pct": float(np.mean([v["coach_decrease_pct"] for v in vals])),
            "mean_first_episode_decrease_pct": float(
                np.mean([v["first_episode_decrease_pct"] for v in vals])
            ),
            "mean_more_demos_decrease_pct": float(
                np.mean([v["more_demos_decrease_pct"] for v in vals])
            ),
            "share_of_presses_in_first_two_episodes": float(
                np.sum([np.sum(v["presses_per_episode"][:2]) for v in vals])
                / max(np.sum([np.sum(v["presses_per_episode"]) for v in vals]), 1e-12)
            ),
        }
    return out


def table(summary: dict, results: dict) -> str:
    lines = []
    for arm, s in summary.items():
        lines += [
            f"### {arm}: refinement (cf. Table 1)",
            "",
            "| letter | demos | COACH (5 ep.) | decrease | more demos | decrease "
            "| paper: demos | COACH | decrease | more demos | decrease |",
            "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
        ]
        for char, v in s["letters"].items():
            p = PAPER_TABLE1[char]
            lines.append(
                f"| {char} | {100 * v['demos_error']:.3f} | {100 * v['coach_error']:.3f} | "
                f"{v['coach_decrease_pct']:.1f} % | {100 * v['more_demos_error']:.3f} | "
                f"{v['more_demos_decrease_pct']:.1f} % | {p[0]:.3f} | {p[1]:.3f} | {p[2]:.1f} % "
                f"| {p[3]:.3f} | {p[4]:.1f} % |"
            )
        lines += [
            "",
            f"Mean decrease: COACH {s['mean_coach_decrease_pct']:.1f} % (paper 79.8 %), after the "
            f"first episode {s['mean_first_episode_decrease_pct']:.1f} % (paper 73 %); five more "
            f"demonstrations {s['mean_more_demos_decrease_pct']:.1f} % (paper ≈ 40 %). Share of "
            f"key presses in episodes 1–2: {100 * s['share_of_presses_in_first_two_episodes']:.0f}"
            " % (paper 70 %).",
            "",
            f"### {arm}: reuse (cf. Figs. 13–15)",
            "",
            "| pair | initial error | after 1 | after 4 | after 10 | decrease 1 / 4 / 10 "
            "| own 5-demo policy | first episode below it | paper |",
            "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
        ]
        for pair, v in s["reuse"].items():
            e, d = v["error_per_episode"], v["decrease_pct_per_episode"]
            first = v["first_episode_below_own_demos"]
            lines.append(
                f"| {pair} | {100 * e[0]:.3f} | {100 * e[1]:.3f} | {100 * e[4]:.3f} | "
                f"{100 * e[-1]:.3f} | {d[1]:.1f} / {d[4]:.1f} / {d[-1]:.1f} % | "
                f"{100 * v['own_demos_error']:.3f} | {first if first is not None else 'never'} "
                f"| 90 % after 1, 99 % by 4; below the demo policy by 3 |"
            )
        lines.append("")
    return "\n".join(lines)


def plots(results: dict, keep: dict, out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    summary = summarise(results)
    fig, axes = plt.subplots(
        1, len(summary), figsize=(5.2 * len(summary), 3.6), dpi=110, squeeze=False
    )
    for ax, (arm, s) in zip(axes[0], summary.items(), strict=True):  # Fig. 8
        e = np.mean([v["error_per_episode"] for v in s["letters"].values()], axis=0)
        more = np.mean([v["more_demos_error"] for v in s["letters"].values()])
        ax.plot(range(len(e)), 100 * e, "o-", color="tab:red", label="corrections (COACH)")
        ax.axhline(100 * e[0], color="tab:blue", ls="--", label="5 demonstrations")
        ax.axhline(100 * more, color="tab:green", ls="--", label="10 demonstrations")
        ax.set_xlabel("episode")
        ax.set_ylabel("error ×10⁻²")
        ax.set_title(f"refinement, {arm}")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    paths.append(out / "letters_error.png")
    fig.savefig(paths[-1])
    plt.close(fig)

    fig, axes = plt.subplots(
        1, len(summary), figsize=(5.2 * len(summary), 3.6), dpi=110, squeeze=False
    )
    for ax, (arm, s) in zip(axes[0], summary.items(), strict=True):  # Fig. 14
        for pair, v in s["reuse"].items():
            ax.plot(100 * np.array(v["error_per_episode"]), "o-", label=pair)
            ax.axhline(100 * v["own_demos_error"], ls="--", lw=0.8, color="grey")
        ax.set_xlabel("episode")
        ax.set_ylabel("error ×10⁻²")
        ax.set_yscale("log")
        ax.set_title(f"reuse, {arm} (dashed: the target letter's 5-demo policy)")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=8)
    fig.tight_layout()
    paths.append(out / "letters_reuse_error.png")
    fig.savefig(paths[-1])
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(5.2, 3.6), dpi=110)  # Fig. 12
    for arm, s in summary.items():
        c = np.mean([v["presses_per_episode"] for v in s["letters"].values()], axis=0)
        ax.plot(range(1, len(c) + 1), c, "o-", label=arm)
    ax.set_xlabel("episode")
    ax.set_ylabel("key presses per episode")
    ax.set_title("corrections advised (refinement, mean of letters and participants)")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    paths.append(out / "letters_corrections.png")
    fig.savefig(paths[-1])
    plt.close(fig)

    for arm in summary:  # Figs. 9 and 15: drawings, participant P1
        refine_keys = [k for k in keep if k[0] == arm and isinstance(k[1], str)]
        reuse_keys = [k for k in keep if k[0] == arm and isinstance(k[1], tuple)]
        rows = len(refine_keys) + len(reuse_keys)
        fig, axes = plt.subplots(rows, 4, figsize=(8, 2.0 * rows), dpi=100, squeeze=False)
        for r, key in enumerate(refine_keys + reuse_keys):
            run: CoachRun = keep[key]["run"]
            target = key[1] if isinstance(key[1], str) else key[1][1]
            ref = LetterTask(target).reference_path
            episodes = (0, 1, 5, 5) if isinstance(key[1], str) else (0, 1, 5, 10)
            for c, ep in enumerate(episodes):
                ax = axes[r, c]
                if isinstance(key[1], str) and c == 3:
                    ax.plot(*keep[key]["more_path"].T, color="tab:green", lw=1.2)
                    title = "10 demos"
                else:
                    ax.plot(*run.paths[ep].T, color="tab:red", lw=1.2)
                    title = f"episode {ep}"
                ax.plot(*ref.T, color="tab:blue", lw=0.8)
                ax.set_aspect("equal")
                ax.set_xticks([])
                ax.set_yticks([])
                label = target if isinstance(key[1], str) else f"{key[1][0]}→{key[1][1]}"
                ax.set_title(f"{label}: {title}", fontsize=8)
        fig.tight_layout()
        paths.append(out / f"letters_drawings_{arm}.png")
        fig.savefig(paths[-1])
        plt.close(fig)
    return paths


if __name__ == "__main__":
    raise SystemExit(main())
