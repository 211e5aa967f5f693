"""Operations: the systemd units verify, and the daemon speaks sd_notify on a real socket."""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from coachd.daemon.notify import SystemdNotifier

UNITS = Path(__file__).resolve().parents[1] / "systemd"
REPEAT = ("--mode", "repeat", "--no-bus")
NO_ROBOT = ("--no-bus", "--driver-param", "host=127.0.0.97")


def test_systemd_units_verify_cleanly(tmp_path: Path) -> None:
    analyze = shutil.which("systemd-analyze")
    assert analyze, "systemd-analyze is needed (Debian: apt-get install systemd)"
    files = []
    for unit in sorted(UNITS.glob("coachd*")):
        inst = tmp_path / unit.name.replace("@.", "@sim.")  # an instance, as systemctl loads it
        inst.write_text(unit.read_text())
        files.append(str(inst))
    assert len(files) == 4
    out = subprocess.run([analyze, "verify", *files], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and out.stdout.strip() == "" and out.stderr.strip() == "", (
        out.stdout + out.stderr
    )
    daemon = (UNITS / "coachd-daemon@.service").read_text()
    for setting in ("Type=notify", "WatchdogSec=", "LimitRTPRIO=", "LimitMEMLOCK=", "KillSignal="):
        assert setting in daemon


class NotifySocket:
    def __init__(self, path: Path):
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(str(path))
        self.sock.settimeout(0.05)
        self.got: list[tuple[float, str]] = []

    def pump(self, seconds: float) -> list[tuple[float, str]]:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            with contextlib.suppress(TimeoutError):
                self.got.append((time.monotonic(), self.sock.recv(4096).decode()))
        return self.got

    def times(self, key: str) -> np.ndarray:
        return np.array([t for t, m in self.got if key in m.split("\n")])


def test_notifier_never_pings_an_unhealthy_loop(tmp_path: Path) -> None:
    sock = NotifySocket(tmp_path / "n.sock")
    n = SystemdNotifier({"NOTIFY_SOCKET": str(tmp_path / "n.sock"), "WATCHDOG_USEC": "1000"})
    from coachd.config.build import daemon_setup
    from coachd.daemon.setup import build_core

    core = build_core(daemon_setup("sim"))
    for _ in range(5):
        n.after_cycle(core, healthy=False)
        time.sleep(0.002)
    sock.pump(0.1)
    assert len(sock.times("WATCHDOG=1")) == 0 and any("STATUS=" in m for _, m in sock.got)
    n.after_cycle(core, healthy=True)
    sock.pump(0.1)
    assert len(sock.times("WATCHDOG=1")) == 1
    assert SystemdNotifier({}).enabled is False  # outside systemd: a no-op


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_daemon_under_a_real_notify_socket(tmp_path: Path) -> None:
    sock = NotifySocket(tmp_path / "notify.sock")
    env = {**os.environ, "NOTIFY_SOCKET": str(tmp_path / "notify.sock"), "WATCHDOG_USEC": "200000"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "coachd.cli", "daemon", "--profile", "sim", *REPEAT],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        sock.pump(6.0)
        ready = sock.times("READY=1")
        assert len(ready) == 1, sock.got[:5]
        assert sock.got[0][1].startswith("READY=1")  # nothing before READY
        pings = sock.times("WATCHDOG=1")
        gaps = np.diff(pings[pings > ready[0]])
        assert len(gaps) > 10 and 0.08 < np.median(gaps) < 0.15, gaps  # every ~100 ms
        status = [m for _, m in sock.got if m.startswith("STATUS=")]
        assert any("executing: roll-out" in m for m in status)
        # the loop stalls (the whole process stopped): no watchdog until it runs again
        os.kill(proc.pid, signal.SIGSTOP)
        stopped = time.monotonic()
        sock.pump(1.0)
        os.kill(proc.pid, signal.SIGCONT)
        resumed = time.monotonic()
        sock.pump(1.0)
        during = [t for t in sock.times("WATCHDOG=1") if stopped + 0.05 < t < resumed]
        assert during == [] and any(t > resumed for t in sock.times("WATCHDOG=1"))
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    sock.pump(0.2)
    assert proc.returncode == 0, err[-2000:]
    assert len(sock.times("STOPPING=1")) == 1
    assert '"phase": "disarmed"' in out


@pytest.mark.timeout(60)
def test_no_ready_when_the_driver_cannot_connect(tmp_path: Path) -> None:
    sock = NotifySocket(tmp_path / "notify.sock")
    env = {**os.environ, "NOTIFY_SOCKET": str(tmp_path / "notify.sock")}
    out = subprocess.run(
        # no controller at that address
        [sys.executable, "-m", "coachd.cli", "daemon", "--profile", "ur5-rtde", *NO_ROBOT],
        env=env,
        capture_output=True,
        text=True,
        timeout=50,
    )
    sock.pump(0.3)
    assert out.returncode != 0
    assert sock.times("READY=1").size == 0


def test_systemd_install_points_the_units_at_this_environment(tmp_path: Path) -> None:
    dest = tmp_path / "units"
    out = subprocess.run(
        [sys.executable, "-m", "coachd.cli", "systemd", "install", "--dest", str(dest)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 0, out.stderr
    names = sorted(p.name for p in dest.iterdir())
    assert names == sorted(p.name for p in UNITS.glob("coachd*"))
    daemon = (dest / "coachd-daemon@.service").read_text()
    assert f"PATH={Path(sys.executable).parent}:" in daemon and "/opt/coachd/.venv" not in daemon
    inst = tmp_path / "coachd-daemon@sim.service"
    inst.write_text(daemon)
    check = subprocess.run(["systemd-analyze", "verify", str(inst)], capture_output=True, text=True)
    assert check.returncode == 0 and not (check.stdout + check.stderr).strip()
