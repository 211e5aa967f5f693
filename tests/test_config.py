"""Profiles: every shipped one loads and builds; every class of mistake is named.

Each bad profile is a small file extending a shipped one (or standing
alone) with one mistake; the test asserts the key path, the reason and the
line the loader reports, and that nothing else was reported.
"""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import yaml

from coachd.config import ProfileError, load_profile, shipped_profiles
from coachd.daemon.setup import build_core, bus_dims, sim_setup
from coachd.learner.setup import learner_settings
from coachd.wiring import bus_config

SHIPPED = ("sim", "sim-iiwa", "sim-ur5", "iiwa-fri", "ur5-rtde", "can-arm", "sim-letters")


def test_the_issue_s_profiles_are_shipped() -> None:
    assert set(SHIPPED) <= set(shipped_profiles())


@pytest.mark.parametrize("name", shipped_profiles())
def test_each_shipped_profile_loads_and_builds(name: str) -> None:
    loaded = load_profile(name)
    setup = sim_setup(loaded)
    n = setup.robot.kinematics().n_joints
    assert setup.primitive.n_dims in (n, setup.robot.kinematics().n_task)
    assert setup.loop.period == pytest.approx(1.0 / loaded.profile.loop.rate)
    assert bus_dims(setup).n_joints == n
    assert bus_config(loaded.profile).robot == loaded.profile.bus.robot
    learner_settings(loaded.profile)  # the learning constants build too
    if setup.driver == "mujoco":
        core = build_core(setup)  # a real MuJoCo model of the description
        core.close()


@pytest.mark.parametrize("name", shipped_profiles())
def test_show_prints_a_profile_that_loads_to_the_same_settings(name: str, tmp_path: Path) -> None:
    loaded = load_profile(name)
    shown = tmp_path / "shown.yaml"
    shown.write_text(loaded.to_yaml())
    again = load_profile(shown)
    assert again.resolved() == loaded.resolved()


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "lab.yaml"
    path.write_text(textwrap.dedent(text).lstrip())
    return path


def _line_of(text: str, needle: str) -> int:
    lines = textwrap.dedent(text).lstrip().splitlines()
    return next(i for i, line in enumerate(lines, 1) if needle in line)


# (id, profile text, overrides, expected key path, reason substring, text whose line is reported)
CASES = [
    ("unknown-key", "extends: sim\nspeed: 3\n", (), "speed", "unknown key", "speed"),
    (
        "typo-did-you-mean",
        "extends: sim\nloop:\n  rtae: 250\n",
        (),
        "loop.rtae",
        "did you mean 'rate'",
        "rtae",
    ),
    (
        "wrong-type",
        "extends: sim\nloop:\n  rate: fast\n",
        (),
        "loop.rate",
        "valid number",
        "rate",
    ),
    (
        "bool-is-not-an-int",
        "extends: sim\nloop:\n  max_consecutive_misses: yes\n",
        (),
        "loop.max_consecutive_misses",
        "valid integer",
        "max_consecutive",
    ),
    (
        "out-of-range",
        "extends: sim\nlearner:\n  coach:\n    beta: 1.5\n",
        (),
        "learner.coach.beta",
        "less than or equal to 1",
        "beta",
    ),
    (
        "negative-list-item",
        "extends: sim\nlimits:\n  velocity: [1.0, -2.0]\n",
        (),
        "limits.velocity[1]",
        "greater than 0",
        "velocity",
    ),
    (
        "not-finite",
        "extends: sim\nlimits:\n  jerk: .nan\n",
        (),
        "limits.jerk",
        "finite",
        "jerk",
    ),
    (
        "unknown-driver",
        "extends: sim\ndriver:\n  type: ethercat\n",
        (),
        "driver.type",
        "does not match any of the expected tags",
        "type",
    ),
    (
        "key-of-another-driver",
        "extends: iiwa-fri\ndriver:\n  host: 10.0.0.5\n",
        (),
        "driver.host",
        "unknown key",
        "host",
    ),
    (
        "velocity-above-the-description",
        "extends: sim-iiwa\nlimits:\n  velocity: 2.0\n",
        (),
        "limits.velocity",
        "exceeds iiwa14's (0: 1.48353, 1: 1.48353, 2: 1.74533, 3: 1.309)",
        "velocity",
    ),
    (
        "per-joint-count",
        "extends: sim\nlimits:\n  acceleration: [100.0, 100.0, 100.0]\n",
        (),
        "limits.acceleration",
        "has 3 values, the robot 2 joints",
        "acceleration",
    ),
    (
        "narrower-position-limits-wider",
        "extends: sim\nlimits:\n  position: {lower: [-4.0, -1.0], upper: [1.0, 1.0]}\n",
        (),
        "limits.position.lower[0]",
        "wider than planar_2dof's joint 0",
        "position",
    ),
    (
        "ball-in-a-cup-in-joint-space",
        "extends: sim-ball-in-cup\nprimitive:\n  space: joint\n",
        (),
        "primitive.type",
        "ball-in-a-cup is a Cartesian ProMP",
        None,
    ),
    (
        "state-rate-beyond-the-credit-window",
        "extends: sim-ball-in-cup\ntelemetry:\n  state_rate: 100\n",
        (),
        "telemetry.state_rate",
        "less than learner.coach.delay_max (0.5 s); at most 52 Hz",
        "state_rate",
    ),
    (
        "fri-rate",
        "extends: iiwa-fri\nloop:\n  rate: 300\n",
        (),
        "loop.rate",
        "whole ms",
        "rate",
    ),
    (
        "rtde-rate",
        "extends: ur5-rtde\ndriver:\n  type: ur_rtde\n  controller: cb3\n",
        (),
        "loop.rate",
        "cb3 controller runs RTDE ≤ 125",
        None,
    ),
    (
        "driver-for-another-arm",
        "extends: sim\ndriver:\n  type: ur_rtde\n",
        (),
        "driver.type",
        "6-joint arm, the robot has 2",
        "type",
    ),
    (
        "home-outside-the-joint-limits",
        "extends: sim-ur5\nrobot:\n  home: [-6.5, -1.2, 1.5, -1.8, -1.57, 0.0]\n",
        (),
        "robot.home[0]",
        "-6.5 is outside",
        "home",
    ),
    (
        "home-length",
        "extends: sim-ur5\nrobot:\n  home: [0.0, 0.0]\n",
        (),
        "robot.home",
        "has 2 values, the robot 6 joints",
        "home",
    ),
    (
        "reach-beyond-a-joint-limit",
        "extends: sim-ur5\ntask: {kind: none}\nprimitive:\n  type: dmp\n  space: joint\n"
        "  n_basis: 10\n  duration: 1.5\n  initial: reach\n"
        "  goal_offset: [0.4, -0.3, 0.3, 0.2, 0.3, 9.0]\n",
        (),
        "primitive.goal_offset[5]",
        "outside",
        "goal_offset",
    ),
    (
        "reach-out-of-the-workspace",
        "extends: sim-iiwa\nprimitive:\n  goal_offset: [0.0, 0.0, 2.0]\n",
        (),
        "primitive.goal_offset",
        "outside the workspace",
        "goal_offset",
    ),
    (
        "empty-workspace",
        "extends: sim\nlimits:\n  workspace: {min: [-1.0, 1.0, -1.0], max: [1.0, 1.0, 1.0]}\n",
        (),
        "limits.workspace.min[1]",
        "min must be below max",
        "workspace",
    ),
    (
        "task-the-arm-cannot-do",
        "extends: sim-letters\nrobot:\n  description: planar_2dof\n",
        (),
        "task.kind",
        "planar_3dof",
        None,
    ),
    (
        "via-point-out-of-reach",
        "extends: sim-iiwa\ntask:\n  kind: via_points\n  points:\n"
        "    - {time: 0.5, position: [0.0, 0.0, 1.39]}\n",
        (),
        "task.points[0].position",
        "out of iiwa14's reach",
        None,
    ),
    (
        "via-point-outside-the-box",
        "extends: sim-iiwa\ntask:\n  kind: via_points\n  points:\n"
        "    - {time: 0.5, position: [0.7, 0.0, 0.01]}\n",
        (),
        "task.points[0].position",
        "outside limits.workspace",
        None,
    ),
    (
        "joint-via-point-beyond-the-limits",
        "extends: sim-iiwa\nprimitive:\n  space: joint\n  goal_offset: [0, 0, 0, 0.2, 0, 0, 0]\n"
        "task:\n  kind: via_points\n  points:\n"
        "    - {time: 0.5, space: joint, position: [0, 0, 0, -2.2, 0, 0, 0]}\n",
        (),
        "task.points[0].position[3]",
        "beyond joint 3's limits",
        None,
    ),
    (
        "via-point-after-the-end",
        "extends: sim-iiwa\ntask:\n  kind: via_points\n  points:\n"
        "    - {time: 2.0, position: [0.72, 0.03, 0.61]}\n",
        (),
        "task.points[0].time",
        "after the end",
        None,
    ),
    (
        "letter-out-of-reach",
        "extends: sim-ur5\ntask:\n  centre: [1.3, 0.0, 0.2]\n"
        "limits:\n  workspace: {min: [-2.0, -2.0, -0.1], max: [2.0, 2.0, 1.2]}\n",
        (),
        "task.centre",
        "cannot reach the whole letter",
        None,
    ),
    (
        "letter-outside-the-box",
        "extends: sim-ur5\ntask:\n  centre: [0.45, 0.15, -0.2]\n",
        (),
        "task.centre",
        "leaves limits.workspace",
        None,
    ),
    (
        "advice-only-with-policy-search",
        "extends: sim-iiwa\ntask: {kind: advice_only}\nlearner: {method: hybrid}\n",
        (),
        "learner.method",
        "no cost to search on",
        None,
    ),
    (
        "reuse-every-sample",
        "extends: sim\nlearner:\n  reuse: 10\n",
        (),
        "learner.reuse",
        "below rollouts_per_update (10)",
        "reuse",
    ),
    (
        "teacher-slower-than-credit",
        "extends: sim\nteacher:\n  delay_max: 0.4\n",
        (),
        "teacher.delay_max",
        "COACH credits corrections only up to learner.coach.delay_max",
        "delay_max",
    ),
    (
        "state-faster-than-the-loop",
        "extends: sim-letters\ntelemetry:\n  state_rate: 500\n",
        (),
        "telemetry.state_rate",
        "above the loop's 100",
        "state_rate",
    ),
    (
        "written-twice",
        "extends: sim\nloop:\n  rate: 500\n  rate: 250\n",
        (),
        "loop.rate",
        "written twice",
        "rate: 250",
    ),
    ("not-yaml", "extends: sim\nloop: [rate\n", (), "", "not valid YAML", None),
    ("extends-unknown", "extends: simm\n", (), "extends", "unknown profile 'simm'", "extends"),
    ("missing-section", "robot: {description: planar_2dof}\n", (), "loop", "missing", None),
    (
        "override-not-key-value",
        "extends: sim\n",
        ("loop.rate",),
        "loop.rate",
        "KEY.PATH=VALUE",
        None,
    ),
    (
        "override-bad-value",
        "extends: sim\n",
        ("loop.rate=-5",),
        "loop.rate",
        "greater than 0",
        None,
    ),
    (
        "can-motor-count",
        "extends: can-arm\ndriver:\n  type: can_mit\n  motors: [{id: 1}]\n",
        (),
        "driver.motors",
        "1 motors for 2 joints",
        "motors",
    ),
    (
        "can-bus-load",
        "extends: can-arm\ndriver:\n  type: can_mit\n  bitrate: 125000\n",
        (),
        "loop.rate",
        "of 125000 bit/s",
        None,
    ),
]


@pytest.mark.parametrize(
    ("text", "overrides", "path", "reason", "line_of"),
    [c[1:] for c in CASES],
    ids=[c[0] for c in CASES],
)
def test_each_class_of_mistake_is_named(
    tmp_path: Path,
    text: str,
    overrides: tuple[str, ...],
    path: str,
    reason: str,
    line_of: str | None,
) -> None:
    file = _write(tmp_path, text)
    with pytest.raises(ProfileError) as caught:
        load_profile(file, overrides)
    problems = caught.value.problems
    matching = [p for p in problems if p.path == path and reason in p.reason]
    assert matching, f"wanted {path}: …{reason}…, got:\n{caught.value}"
    assert len(problems) == 1 or path == "loop", f"more than the one mistake:\n{caught.value}"
    problem = matching[0]
    if overrides:
        assert problem.file == "--set"
    elif line_of is not None:  # else the key was written in the profile extended
        assert problem.file == str(file)
        assert problem.line == _line_of(text, line_of)
    assert f"{path}: " in str(caught.value) if path else str(file) in str(caught.value)


def test_all_problems_are_reported_at_once(tmp_path: Path) -> None:
    text = """
    extends: sim
    loop:
      rate: 500
      spin: -1
    learner:
      coach: {beta: 2.0}
      method: greedy
    bogus: true
    """
    with pytest.raises(ProfileError) as caught:
        load_profile(_write(tmp_path, text))
    paths = {p.path for p in caught.value.problems}
    assert paths == {"loop.spin", "learner.coach.beta", "learner.method", "bogus"}


def test_a_problem_in_the_profile_extended_points_into_that_file(tmp_path: Path) -> None:
    base = tmp_path / "base.yaml"
    base.write_text("extends: sim\nloop:\n  settle_time: 99\n")
    child = tmp_path / "child.yaml"
    child.write_text("extends: base.yaml\nloop:\n  rate: 250\n")
    with pytest.raises(ProfileError) as caught:
        load_profile(child)
    (problem,) = caught.value.problems
    assert (problem.file, problem.line, problem.path) == (str(base), 3, "loop.settle_time")


def test_extends_in_a_circle_is_refused(tmp_path: Path) -> None:
    (tmp_path / "a.yaml").write_text("extends: b.yaml\n")
    (tmp_path / "b.yaml").write_text("extends: a.yaml\n")
    with pytest.raises(ProfileError, match="extends itself"):
        load_profile(tmp_path / "a.yaml")


def test_extending_merges_sections_and_a_new_driver_replaces_the_old(tmp_path: Path) -> None:
    loaded = load_profile(
        _write(tmp_path, "extends: sim-iiwa\ndriver: {type: kuka_fri}\nloop: {rate: 500}\n")
    )
    p = loaded.profile
    assert p.driver.type == "kuka_fri" and p.driver.port == 30200  # mujoco keys gone, defaults
    assert p.loop.rate == 500 and p.primitive.space == "cartesian"  # the rest inherited
    assert [f.name for f in loaded.files] == ["lab.yaml", "sim-iiwa.yaml"]


def test_overrides_are_validated_and_scientific_notation_is_a_number(tmp_path: Path) -> None:
    loaded = load_profile("sim", ["loop.spin=1e-4", "task.via_time=0.25", "bus.connect=[tcp/x:1]"])
    assert loaded.profile.loop.spin == 1e-4
    assert loaded.profile.task.via_time == 0.25
    assert loaded.profile.bus.connect == ["tcp/x:1"]
    letters = load_profile("sim-letters", ["task.letter=c"])
    assert letters.profile.task.letter == "c"
    setup = sim_setup(letters)
    assert setup.primitive.n_basis == 30


def test_a_lab_s_own_urdf_is_used_relative_to_the_profile(tmp_path: Path) -> None:
    from coachd.robots.planar_urdf import planar_arm_urdf

    (tmp_path / "arm.urdf").write_text(planar_arm_urdf((0.3, 0.3), name="lab_arm"))
    text = """
    extends: sim-ur5
    robot: {description: arm.urdf, frame: tip, task_axes: [0, 1], home: [0.0, 0.5]}
    limits: {velocity: 3.0}
    primitive: {type: dmp, space: joint, n_basis: 10, duration: 1.5, initial: reach,
                goal_offset: [0.5, -0.5]}
    task: {kind: none}
    """
    setup = sim_setup(load_profile(_write(tmp_path, text)))
    assert setup.robot.name == "arm" and setup.robot.kinematics().n_joints == 2
    x = setup.primitive.rollout().x
    np.testing.assert_allclose(x[0], [0.0, 0.5], atol=1e-9)
    np.testing.assert_allclose(x[-1], [0.5, 0.0], atol=1e-3)


def test_config_commands(tmp_path: Path) -> None:
    good = _write(tmp_path, "extends: sim\nloop: {rate: 250}\n")
    bad = tmp_path / "bad.yaml"
    bad.write_text("extends: sim\nloop: {rate: 250, rtae: 1}\n")
    run = [sys.executable, "-m", "coachd.cli", "config"]
    ok = subprocess.run([*run, "check", str(good), "sim"], capture_output=True, text=True)
    assert ok.returncode == 0, ok.stderr
    assert ok.stdout.count(": ok") == 2
    fail = subprocess.run([*run, "check", str(good), str(bad)], capture_output=True, text=True)
    assert fail.returncode == 1
    assert f"{bad}:2: loop.rtae: unknown key (did you mean 'rate'?)" in fail.stderr
    show = subprocess.run(
        [*run, "show", "ur5-rtde", "--set", "driver.host=10.0.0.5"], capture_output=True, text=True
    )
    assert show.returncode == 0, show.stderr
    shown = yaml.safe_load(show.stdout)
    assert shown["driver"]["host"] == "10.0.0.5" and shown["driver"]["gain"] == 300.0
    assert shown["loop"]["settle_time"] == 0.2  # defaults filled in
    daemon = subprocess.run(
        [sys.executable, "-m", "coachd.cli", "daemon", "--no-bus", "--config", str(bad)],
        capture_output=True,
        text=True,
    )
    assert daemon.returncode == 78 and "loop.rtae: unknown key" in daemon.stderr


def test_a_lab_s_profile_folder_comes_first_and_may_extend_the_shipped_one(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("COACHD_PROFILE_PATH", str(tmp_path))
    (tmp_path / "sim.yaml").write_text("extends: sim\nloop: {rate: 250}\n")
    loaded = load_profile("sim")
    assert loaded.name == "sim" and loaded.profile.loop.rate == 250
    assert loaded.files[0] == tmp_path / "sim.yaml" and loaded.files[1].parent.name == "profiles"
    with pytest.raises(ProfileError, match="unknown profile 'lab'; known: can-arm"):
        load_profile("lab")


def test_sighup_reload_takes_only_the_keys_a_process_may_change(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    import os
    import signal

    from coachd.config.reload import ProfileReloader

    file = _write(tmp_path, "extends: sim\n")
    reloader = ProfileReloader(load_profile(file), ("learner.coach",), "learner").install()
    try:
        assert reloader.take() is None  # nothing asked
        file.write_text("extends: sim\nlearner: {coach: {beta: 0.3}}\nloop: {rate: 250}\n")
        os.kill(os.getpid(), signal.SIGHUP)
        reload = reloader.take()
        assert reload is not None
        assert reload.applied == ("learner.coach.beta",) and reload.refused == ("loop.rate",)
        assert reload.profile.profile.learner.coach.beta == 0.3
        assert "loop.rate changed; applied only on a restart" in caplog.text
        assert reloader.take() is None  # one signal, one reload
        file.write_text("extends: sim\nlearner: {coach: {beta: 7}}\n")
        os.kill(os.getpid(), signal.SIGHUP)
        assert reloader.take() is None  # invalid: nothing changes, the problem is logged
        assert "does not load, nothing changed" in caplog.text
        assert "learner.coach.beta: should be less than or equal to 1" in caplog.text
    finally:
        reloader.uninstall()


def test_profile_reference_doc_is_generated_from_the_schema() -> None:
    from coachd.config.schema_doc import render

    doc = Path(__file__).resolve().parents[1] / "docs" / "profiles.md"
    assert doc.read_text() == render(), (
        "regenerate: python -m coachd.config.schema_doc > docs/profiles.md"
    )


def test_a_profile_error_exits_78_so_systemd_does_not_retry_it(tmp_path: Path) -> None:
    units = Path(__file__).resolve().parents[1] / "systemd"
    for unit in ("coachd-daemon@.service", "coachd-learner@.service", "coachd-record@.service"):
        assert "RestartPreventExitStatus=78" in (units / unit).read_text()
    file = _write(tmp_path, "extends: sim-iiwa\ntask: {kind: none}\n")
    learner = subprocess.run(
        [sys.executable, "-m", "coachd.cli", "learner", "--profile", str(file)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert learner.returncode == 78
    assert "lab.yaml: task.kind: none: nothing to learn" in learner.stderr
