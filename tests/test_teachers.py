import numpy as np
import pytest

from coachd.errors import ParameterError
from coachd.learning.teachers import (
    TeacherConfig,
    TrajectoryTeacher,
    ViaPointReference,
    ViaPointTeacher,
    path_reference,
)

REF = ViaPointReference(np.array([0.5, 0.5]), 0.3)


def watch(teacher, position, t_end=1.0, dt=0.01, episode=0):
    teacher.begin_episode(episode)
    got = []
    for t in np.arange(0.0, t_end, dt):
        a = teacher.observe(float(t), position, REF)
        if a is not None:
            got.append(a)
    return got


def test_via_point_teacher_corrects_toward_the_via_point_after_its_delay():
    teacher = ViaPointTeacher(TeacherConfig(feedback_probability=1.0, seed=0))
    got = watch(teacher, np.array([0.8, 0.2]))
    assert got, "a perfect teacher must advise"
    for a in got:
        np.testing.assert_array_equal(a.h, [-1, 1])
        assert abs(a.t_observed - 0.3) <= 0.05 + 1e-9
        assert 0.15 - 1e-9 <= a.t - a.t_observed <= 0.25 + 0.01
    assert teacher.presses == 2 * len(got)


def test_dead_band_and_probability():
    teacher = ViaPointTeacher(TeacherConfig(feedback_probability=1.0, dead_band=0.05, seed=0))
    got = watch(teacher, np.array([0.52, 0.1]))
    assert got and all(a.h[0] == 0 and a.h[1] == 1 for a in got)
    silent = ViaPointTeacher(TeacherConfig(feedback_probability=0.0, seed=0))
    assert watch(silent, np.array([0.9, 0.1])) == []


def test_feedback_probability_decays_over_episodes():
    cfg = TeacherConfig(feedback_probability=0.6, probability_decay=0.05, seed=3)
    teacher = ViaPointTeacher(cfg)
    early = sum(len(watch(teacher, np.array([0.9, 0.1]), episode=e)) for e in range(0, 10))
    late = sum(len(watch(teacher, np.array([0.9, 0.1]), episode=e)) for e in range(60, 70))
    assert late < 0.3 * early


def test_wrong_sign_rate_is_respected():
    teacher = ViaPointTeacher(
        TeacherConfig(feedback_probability=1.0, wrong_sign_probability=0.3, seed=7)
    )
    signs = np.concatenate(
        [[a.h for a in watch(teacher, np.array([0.9, 0.1]), episode=0)] for _ in range(400)]
    )
    wrong = np.mean(signs[:, 0] > 0)  # correct is −1 on x
    assert wrong == pytest.approx(0.3, abs=0.05)


def test_same_seed_same_advice():
    a = watch(ViaPointTeacher(TeacherConfig(seed=11)), np.array([0.9, 0.1]))
    b = watch(ViaPointTeacher(TeacherConfig(seed=11)), np.array([0.9, 0.1]))
    assert [(x.t, tuple(x.h)) for x in a] == [(x.t, tuple(x.h)) for x in b]


def test_trajectory_teacher_corrects_toward_the_path():
    times = np.linspace(0, 1, 101)
    ref = path_reference(times, np.stack([times, np.zeros_like(times)], axis=1))
    teacher = TrajectoryTeacher(TeacherConfig(feedback_probability=1.0, seed=0))
    teacher.begin_episode(0)
    hs = []
    for t in times:
        a = teacher.observe(float(t), np.array([t, 0.2]), ref)  # pen 0.2 above the line
        if a is not None:
            hs.append(a.h)
    assert len(hs) > 5
    assert all(h[1] == -1 and h[0] == 0 for h in hs)


def test_bad_teacher_configs_are_rejected():
    with pytest.raises(ParameterError, match="feedback_probability"):
        TeacherConfig(feedback_probability=1.5)
    with pytest.raises(ParameterError, match="delay_max"):
        TeacherConfig(delay_min=0.5, delay_max=0.2)
    with pytest.raises(ParameterError, match="ViaPointReference"):
        ViaPointTeacher().error(0.3, np.zeros(2), object())
