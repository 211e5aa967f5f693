import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from coachd.errors import ParameterError
from coachd.learning.experiment import coach_letter
from coachd.learning.tasks.letters import (
    LetterTask,
    dtw_error,
    join_length,
    planar_drawing_arm,
    reference_symbol,
    resample_by_arc_length,
    synthetic_demonstration,
    ur5_drawing_arm,
)
from coachd.learning.teachers import TeacherConfig, TrajectoryTeacher


@pytest.mark.parametrize("char", list("aclmpsz2VU"))
def test_reference_symbols_are_normalised_single_paths(char):
    ref = reference_symbol(char, 300)
    assert ref.shape == (300, 2)
    extent = ref.max(axis=0) - ref.min(axis=0)
    assert extent.max() == pytest.approx(1.0)
    np.testing.assert_allclose((ref.max(axis=0) + ref.min(axis=0)) / 2, 0.0, atol=1e-12)
    steps = np.linalg.norm(np.diff(ref, axis=0), axis=1)
    # equal arc-length spacing (chords are shorter only where a sample straddles a corner)
    assert np.percentile(np.abs(steps / np.median(steps) - 1), 90) < 1e-6
    assert steps.max() <= np.median(steps) * (1 + 1e-6)


def test_multi_stroke_glyphs_are_joined_and_single_stroke_ones_are_not():
    assert join_length("a") == 0.0 and join_length("z") == 0.0
    assert join_length("p") > 0.5  # a real pen-up move joins its strokes
    with pytest.raises(ParameterError, match="one character"):
        reference_symbol("ab")


def test_dtw_error_is_zero_on_the_reference_whatever_the_sampling():
    ref = reference_symbol("m")
    assert dtw_error(ref, ref) == pytest.approx(0.0, abs=1e-12)
    assert dtw_error(resample_by_arc_length(ref, 57), ref) < 2e-3
    shifted = ref + np.array([0.05, 0.0])
    assert 0.02 < dtw_error(shifted, ref) <= 0.05 + 1e-9  # DTW pairs each point with a near one


def test_synthetic_demonstrations_are_seeded_noisy_and_camera_sampled():
    ref = reference_symbol("s")
    a = synthetic_demonstration(ref, np.random.default_rng(3), 3.0)
    b = synthetic_demonstration(ref, np.random.default_rng(3), 3.0)
    c = synthetic_demonstration(ref, np.random.default_rng(4), 3.0)
    np.testing.assert_array_equal(a.x, b.x)
    assert not np.array_equal(a.x, c.x)
    np.testing.assert_allclose(np.diff(a.t)[:-1], 1 / 30, rtol=1e-9)
    err = dtw_error(a.x, ref)
    assert 0.005 < err < 0.08


@pytest.mark.parametrize("arm_factory", [planar_drawing_arm, ur5_drawing_arm])
def test_drawing_arms_reach_the_whole_letter(arm_factory):
    arm = arm_factory()
    xy = reference_symbol("l", 100)
    path, worst = arm.execute(xy)
    assert worst < 1e-6
    np.testing.assert_allclose(path, xy, atol=1e-5)


def test_coach_corrections_reduce_the_letter_error():
    task = LetterTask("c")
    rng = np.random.default_rng(0)
    policy = task.fit_policy(
        [synthetic_demonstration(task.reference_path, rng, task.duration) for _ in range(5)]
    )
    teacher = TrajectoryTeacher(TeacherConfig(feedback_probability=0.8, seed=2))
    run = coach_letter(task, policy, teacher, planar_drawing_arm(), n_episodes=3)
    assert run.errors[-1] < 0.7 * run.errors[0]
    assert run.presses[0] > 0 and run.presses[0] >= run.presses[-1]
    assert len(run.paths) == 4 and run.worst_ik_residual < 1e-6


@pytest.mark.slow
def test_quick_letters_benchmark(tmp_path: Path):
    exe = Path(sys.executable).parent / "coachd"
    proc = subprocess.run(
        # one arm: the UR5 draws the same path (its IK is tested above)
        [str(exe), "bench", "letters", "--quick", "--arm", "planar_3dof", "--out", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    doc = json.loads((tmp_path / "results.json").read_text())
    assert doc["teacher"] == "person" and set(doc["windows_s"]) == {"P1", "P2"}
    s = doc["summary"]["planar_3dof"]
    assert set(s["letters"]) == {"a", "c"} and "z->2" in s["reuse"]
    assert all(len(v["error_per_episode"]) == 6 for v in s["letters"].values())
    assert len(s["reuse"]["z->2"]["error_per_episode"]) == 11
    for name in (
        "letters_error.png",
        "letters_reuse_error.png",
        "letters_corrections.png",
        "letters_drawings_planar_3dof.png",
    ):
        assert (tmp_path / name).read_bytes()[:4] == b"\x89PNG"
    assert "refinement (cf. Table 1)" in (tmp_path / "table.md").read_text()


@pytest.mark.slow
def test_letters_limits_sweep_varies_one_thing_and_measures_every_episode(monkeypatch):
    """bench/letters_limits.py: the same participant and letter, taps per pass varied."""
    monkeypatch.syspath_prepend(str(Path(__file__).resolve().parents[1] / "bench"))
    import letters_limits as ll

    who = ll.participants(1)[0]
    base, held = ll.VARIANTS[0], next(v for v in ll.VARIANTS if v.name.startswith("held key"))
    rows = [ll.run_job(v, "refine", "c", 0, who, 1) for v in (base, held)]
    for r in rows:
        assert len(r["errors"]) == 2 and r["errors"][-1] < r["errors"][0]
    assert rows[1]["presses"][0] > 2 * rows[0]["presses"][0]  # a held key repeats
    summary = ll.summarise(rows, (base, held))
    assert summary[held.name]["refine_decrease_pct"][0] == 0.0
    assert f"| {held.name} |" in ll.table(summary)


def test_the_paused_path_holds_the_pen_so_each_later_press_moves_it_at_once():
    """coachd.learning.paused: after the first press of a stop, corrections land at the pen."""
    from coachd.learning.coach import CartesianUpdate, Coach, CoachConfig
    from coachd.learning.paused import execute_paused
    from coachd.learning.people import SCREEN_POPULATION, PathPerson

    task = LetterTask("c")
    rng = np.random.default_rng(0)
    policy = task.fit_policy(
        [synthetic_demonstration(task.reference_path, rng, task.duration) for _ in range(5)]
    )
    person = SCREEN_POPULATION.draw(np.random.default_rng(5000), extent=1.0)
    config = CoachConfig(error_magnitude=0.05, delay_min=0.3, delay_max=0.5)
    w0 = policy.weights
    runs = []
    for _ in range(2):  # seeded: the same person, the same episode
        coach = Coach(2, policy.n_basis, 2, policy.dt, CartesianUpdate(policy.weight_scale), config)
        teacher = PathPerson(person, seed=7, see_each_press=True)
        runs.append(execute_paused(policy, task, w0, teacher=teacher, coach=coach))
    held = runs[0]
    np.testing.assert_array_equal(held.final_weights, runs[1].final_weights)
    assert held.stops >= 1 and held.paused_s > 0.0 and len(held.updates) > held.stops
    assert len(held.phases) == len(held.updates)
    base = policy.rollout(w0).x
    ahead_shares = []
    for u, pen in zip(held.updates, held.phases, strict=True):
        dx = np.linalg.norm(policy.rollout(w0 + u.delta_w).x - base, axis=1)
        ahead_shares.append(dx[policy.times > pen].sum() / dx.sum())
    # presses during a stop are credited to the held phase: about half their change is ahead
    assert np.median(ahead_shares) > 0.3
    assert task.error(policy.rollout(held.final_weights).x) < task.error(base)
