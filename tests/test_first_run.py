"""First run on a robot: the workspace box recorded from where the arm was moved."""

from __future__ import annotations

import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from coachd.config import load_profile
from coachd.daemon.setup import daemon_setup
from coachd.launch.processes import ProcessGroup, coachd_command, free_port


def _await_first_state(endpoint: str, timeout: float = 60.0) -> None:
    from coachd.bus.messages import State
    from coachd.bus.session import open_bus
    from coachd.wiring import bus_config, profile_dims

    loaded = load_profile("sim-iiwa")
    with open_bus(bus_config(loaded.profile, endpoint), "client", profile_dims(loaded)) as bus:
        box = bus.mailbox(State)
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if isinstance(box.get(0.2), State):
                return
    raise AssertionError("no state from the daemon")


@pytest.mark.slow
@pytest.mark.timeout(180)
def test_workspace_record_writes_the_box_the_arm_moved_in_with_a_margin(tmp_path: Path) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    group = ProcessGroup(tmp_path / "logs")
    out = tmp_path / "lab.yaml"
    try:
        # the daemon moves the arm (as a person hand-guiding it would) and publishes its joints
        group.start(
            "daemon",
            coachd_command(
                "daemon",
                "--profile",
                "sim-iiwa",
                "--mode",
                "repeat",
                "--bus",
                endpoint,
                "--set",
                "loop.max_consecutive_misses=100",  # a loaded shared machine; not about timing
            ),
        )
        _await_first_state(endpoint)  # a loaded machine may take seconds to start it
        rec = subprocess.run(
            coachd_command(
                "workspace",
                "record",
                "--profile",
                "sim-iiwa",
                "--bus",
                endpoint,
                "--duration",
                "6",
                "--margin",
                "0.05",
                "--out",
                str(out),
            ),
            capture_output=True,
            text=True,
            timeout=120,
        )
    finally:
        group.stop_all()
    assert rec.returncode == 0, rec.stderr[-2000:]
    assert f"{out}: limits.workspace min [" in rec.stdout
    data = yaml.safe_load(out.read_text())
    assert data["extends"] == "sim-iiwa" and set(data) == {"extends", "limits"}
    lab = load_profile(out)  # a valid profile: every other key from sim-iiwa
    assert lab.profile.primitive == load_profile("sim-iiwa").profile.primitive
    box = lab.profile.limits.workspace
    lo, hi = np.array(box.min), np.array(box.max)
    path = daemon_setup("sim-iiwa").primitive.rollout().x  # where the flange went
    assert np.all(lo <= path.min(axis=0) - 0.05 + 0.01) and np.all(
        hi >= path.max(axis=0) + 0.05 - 0.01
    )
    assert np.all(lo >= path.min(axis=0) - 0.05 - 0.03) and np.all(
        hi <= path.max(axis=0) + 0.05 + 0.03
    )

    again = subprocess.run(
        coachd_command("workspace", "record", "--profile", "sim-iiwa", "--out", str(out)),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert again.returncode == 2 and "exists" in again.stderr and "Traceback" not in again.stderr


def test_workspace_record_without_a_daemon_says_so(tmp_path: Path) -> None:
    from coachd.ops.workspace import WorkspaceError, record_workspace

    with pytest.raises(WorkspaceError, match="is it running"):
        record_workspace(
            load_profile("sim-iiwa"),
            tmp_path / "lab.yaml",
            endpoint=f"tcp/127.0.0.1:{free_port()}",
            duration=1.0,
        )
    assert not (tmp_path / "lab.yaml").exists()
