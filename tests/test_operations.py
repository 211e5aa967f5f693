"""Operations: the systemd units verify, and the daemon speaks sd_notify on a real socket."""

from __future__ import annotations

import contextlib
import json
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

from coachd.daemon.main import REST_SPEED
from coachd.daemon.notify import SystemdNotifier
from tests.systemd_helpers import private_systemd

UNITS = Path(__file__).resolve().parents[1] / "systemd"
REPEAT = ("--mode", "repeat", "--no-bus")
NO_ROBOT = ("--no-bus", "--driver-param", "host=127.0.0.97")
# the shipped sim-ur5 draws a letter; the stop tests need a fast joint-space reach
SIM_UR5_REACH = str(Path(__file__).parent / "data" / "sim-ur5-reach.yaml")
DAEMON = (sys.executable, "-m", "coachd.cli", "daemon")


def test_systemd_units_verify_cleanly(tmp_path: Path) -> None:
    analyze = shutil.which("systemd-analyze")
    assert analyze, "systemd-analyze is needed (Debian: apt-get install systemd)"
    files = []
    for unit in sorted(UNITS.glob("coachd*")):
        inst = tmp_path / unit.name.replace("@.", "@sim.")  # an instance, as systemctl loads it
        inst.write_text(unit.read_text())
        files.append(str(inst))
    assert len(files) == 5
    out = subprocess.run([analyze, "verify", *files], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and out.stdout.strip() == "" and out.stderr.strip() == "", (
        out.stdout + out.stderr
    )
    daemon = (UNITS / "coachd-daemon@.service").read_text()
    for setting in ("Type=notify", "WatchdogSec=", "LimitRTPRIO=", "LimitMEMLOCK=", "KillSignal="):
        assert setting in daemon


def test_every_unit_is_hardened_below_exposure_2(tmp_path: Path) -> None:
    analyze = shutil.which("systemd-analyze")
    assert analyze, "systemd-analyze is needed (Debian: apt-get install systemd)"
    for unit in sorted(UNITS.glob("coachd*.service")):
        out = subprocess.run(
            [analyze, "security", "--offline=true", str(unit)],
            capture_output=True,
            text=True,
            timeout=60,
        )
        last = out.stdout.strip().splitlines()[-1]
        score = float(last.split(":")[1].split()[0])
        assert score < 2.0 and " OK " in last, (unit.name, last)
        text = unit.read_text()
        for setting in ("PrivateDevices=yes", "SystemCallFilter=@system-service", "UMask=0077"):
            assert setting in text, (unit.name, setting)
    for name in ("learner", "record"):
        assert "WatchdogSec=" in (UNITS / f"coachd-{name}@.service").read_text()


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
    from coachd.daemon.setup import build_core, daemon_setup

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
def test_daemon_under_a_real_notify_socket(tmp_path: Path, popen) -> None:
    sock = NotifySocket(tmp_path / "notify.sock")
    env = {**os.environ, "NOTIFY_SOCKET": str(tmp_path / "notify.sock"), "WATCHDOG_USEC": "200000"}
    proc = popen(
        [sys.executable, "-m", "coachd.cli", "daemon", "--profile", "sim", *REPEAT],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.monotonic() + 60  # start-up takes seconds more on a loaded machine
        while not sock.times("READY=1").size and time.monotonic() < deadline:
            sock.pump(0.2)
        sock.pump(1.5)  # then the running loop: ~15 pings

        def executing() -> bool:
            return any("executing: roll-out" in m for _, m in sock.got)

        deadline = time.monotonic() + 10  # the first roll-out begins (a loaded machine)
        while not executing() and time.monotonic() < deadline:
            sock.pump(0.2)
        ready = sock.times("READY=1")
        assert len(ready) == 1, sock.got[:5]
        assert sock.got[0][1].startswith("READY=1")  # nothing before READY
        pings = sock.times("WATCHDOG=1")
        gaps = np.diff(pings[pings > ready[0]])
        assert len(gaps) > 10 and 0.08 < np.median(gaps) < 0.15, gaps  # every ~100 ms
        assert executing()
        # the loop stalls (the whole process stopped): no watchdog until it runs again
        os.kill(proc.pid, signal.SIGSTOP)
        stopped = time.monotonic()
        sock.pump(0.6)
        os.kill(proc.pid, signal.SIGCONT)
        resumed = time.monotonic()
        sock.pump(0.6)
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


def _watch_states(endpoint: str, profile: str):
    from coachd.bus.messages import State
    from coachd.bus.session import open_bus
    from coachd.config import load_profile
    from coachd.wiring import bus_config, profile_dims

    loaded = load_profile(profile)
    bus = open_bus(bus_config(loaded.profile, endpoint), "client", profile_dims(loaded))
    return bus, bus.mailbox(State)


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_sigterm_during_a_rollout_comes_to_rest_within_the_limits_and_exits_0(popen) -> None:
    from coachd.config import load_profile
    from coachd.launch.processes import free_port

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    proc = popen(
        [*DAEMON, "--config", SIM_UR5_REACH, "--mode", "repeat", "--bus", endpoint],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    bus, box = _watch_states(endpoint, SIM_UR5_REACH)
    try:
        samples: list[tuple[float, np.ndarray]] = []
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:  # well into a roll-out: moving fast
            st = box.get(0.5)
            if st is not None and st.phase == "executing" and st.rollout_time > 0.5:
                break
        proc.send_signal(signal.SIGTERM)
        while (st := box.get(1.0)) is not None:
            samples.append((st.robot_time, st.q.copy()))
        out, err = proc.communicate(timeout=30)
    finally:
        bus.close()
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err[-2000:]
    result = json.loads(out[out.index("{") :])
    stop = result["stop"]
    assert stop["from"] == "executing" and result["phase"] == "disarmed"
    assert result["fault"] is None and result["completed"] == result["rollouts"] - 1
    v_max = load_profile(SIM_UR5_REACH).profile.limits.velocity
    assert stop["peak_speed_of_limit"] <= 1.0 + 1e-6  # never faster than the limit
    assert stop["final_speed"] < REST_SPEED and 0 < stop["seconds"] < 3.0  # at rest
    t = np.array([s[0] for s in samples])
    q = np.array([s[1] for s in samples])
    speed = np.max(np.abs(np.diff(q, axis=0)) / np.diff(t)[:, None], axis=1)  # 100 Hz states
    assert speed.max() > 0.1 and speed.max() <= v_max * 1.05 and speed[-1] < 0.01, speed


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_started_real_time_only_the_control_loop_runs_fifo(tmp_path: Path, popen) -> None:
    """What CPUSchedulingPolicy=fifo does: the whole process starts SCHED_FIFO."""
    from coachd.launch.processes import free_port

    chrt = shutil.which("chrt")
    assert chrt, "chrt (util-linux) is needed"
    sock = NotifySocket(tmp_path / "notify.sock")
    env = {**os.environ, "NOTIFY_SOCKET": str(tmp_path / "notify.sock")}
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    proc = popen(
        [chrt, "-f", "10", *DAEMON, "--profile", "sim", "--bus", endpoint],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.monotonic() + 60
        while not sock.times("READY=1").size and time.monotonic() < deadline:
            sock.pump(0.2)
        assert sock.times("READY=1").size, "no READY"
        time.sleep(0.5)
        policies = {}
        for task in Path(f"/proc/{proc.pid}/task").iterdir():
            stat = (task / "stat").read_text()
            fields = stat[stat.rindex(")") + 2 :].split()
            policies[task.name] = int(fields[38])  # field 41: the scheduling policy
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err[-2000:]
    fifo = [tid for tid, policy in policies.items() if policy == os.SCHED_FIFO]
    assert len(policies) > 3 and fifo == [str(proc.pid)], policies  # Zenoh's threads are not
    assert "SCHED_FIFO priority 10" in json.loads(out[out.index("{") :])["realtime"]


@pytest.mark.slow
@pytest.mark.timeout(180)
def test_sighup_reloads_the_learner_between_rollouts_and_never_touches_the_daemon(
    tmp_path: Path, processes
) -> None:
    from coachd.bus.messages import Progress
    from coachd.bus.session import open_bus
    from coachd.config import load_profile
    from coachd.launch.processes import coachd_command, free_port
    from coachd.wiring import bus_config, profile_dims

    lab = tmp_path / "lab.yaml"
    lab.write_text("extends: sim\n")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    group = processes  # logs in tmp_path / "logs"; whatever happens, ended after the test
    config = ("--config", str(lab), "--bus", endpoint)
    loaded = load_profile(lab)
    bus = open_bus(bus_config(loaded.profile, endpoint), "client", profile_dims(loaded))
    progress = bus.mailbox(Progress)
    try:
        daemon = group.start("daemon", coachd_command("daemon", *config, "--mode", "auto"))
        learner = group.start(
            "learner", coachd_command("learner", *config, "--checkpoint", str(tmp_path / "c.npz"))
        )

        def completed(n: int) -> None:
            seen = 0
            deadline = time.monotonic() + 60
            while seen < n and time.monotonic() < deadline:
                msg = progress.get(0.5)
                seen += isinstance(msg, Progress) and msg.completed
            assert seen >= n, learner.stderr.read_text()[-2000:]

        completed(1)
        lab.write_text("extends: sim\nlearner: {coach: {beta: 0.3}}\nloop: {rate: 250}\n")
        for child in (learner, daemon):
            child.process.send_signal(signal.SIGHUP)
        completed(2)
        lab.write_text("extends: sim\nloop: {rate: fast}\n")
        learner.process.send_signal(signal.SIGHUP)
        completed(1)
        assert daemon.running and learner.running
    finally:
        bus.close()
        codes = group.stop_all()
    assert codes == {"learner": 0, "daemon": 0}
    learner_log = (tmp_path / "logs" / "learner.log").read_text()
    daemon_log = (tmp_path / "logs" / "daemon.log").read_text()
    assert "learner: SIGHUP: loop.rate changed; applied only on a restart" in learner_log
    assert "learner: SIGHUP: applying learner.coach.beta" in learner_log
    assert "COACH constants from the reloaded profile: CoachConfig(" in learner_log
    assert "beta=0.3" in learner_log
    assert f"{lab}:2: loop.rate: should be a valid number" in learner_log
    assert "SIGHUP: the daemon takes no profile changes while running" in daemon_log


@pytest.mark.slow
@pytest.mark.timeout(240)
def test_the_units_run_hardened_under_a_real_systemd(tmp_path: Path) -> None:
    """coachd@sim.target under systemd itself: READY, the watchdog, SIGTERM, the sandbox."""
    with private_systemd(tmp_path) as sd:
        _run_the_target(sd)


def _run_the_target(sd) -> None:
    daemon, learner, record = (f"coachd-{u}@sim.service" for u in ("daemon", "learner", "record"))
    sd.ctl("start", "coachd@sim.target")  # returns once the notify units said READY=1
    for unit in (daemon, learner, record):
        assert sd.show(unit, "ActiveState") == "active", (unit, sd.journal(unit)[-2000:])
    assert "disarmed" in sd.show(daemon, "StatusText")  # serve mode: a start never arms
    pid = sd.show(daemon, "MainPID")
    status = sd.run("cat", f"/proc/{pid}/status").stdout
    assert "NoNewPrivs:\t1" in status and "Seccomp:\t2" in status  # the filter is in force
    assert "CapEff:\t0000000000000000" in status  # and no capability at all
    # started SCHED_FIFO 80 with reset-on-fork by systemd: the daemon says what it got, and
    # only the control loop (the main thread) may be real-time
    threads = sd.run("ls", f"/proc/{pid}/task").stdout.split()
    fifo = [t for t in threads if sd.run("chrt", "-p", t).stdout.count("SCHED_FIFO")]
    log = sd.journal(daemon)
    assert "started with real-time priority 80" in log, log[-2000:]
    if "SCHED_FIFO priority 80" in log:
        assert fifo == [pid], fifo
    else:  # not allowed here (e.g. a container's RLIMIT_RTPRIO hard limit of 0)
        assert "SCHED_FIFO not permitted" in log and fifo == [], (fifo, log[-2000:])
    # a stalled loop: no WATCHDOG=1 for 2 s, so systemd kills it and starts it again
    sd.run("kill", "-STOP", pid)
    deadline = time.monotonic() + 60
    while sd.show(daemon, "NRestarts") == "0" and time.monotonic() < deadline:
        time.sleep(0.2)
    assert "Watchdog timeout" in sd.run("journalctl", "--no-pager", "-u", daemon).stdout
    while sd.show(daemon, "ActiveState") != "active" and time.monotonic() < deadline:
        time.sleep(0.2)
    assert sd.show(daemon, "ActiveState") == "active" and sd.show(daemon, "MainPID") != pid
    # stopping the target: SIGTERM, a controlled stop, exit 0 (no unit ends failed)
    sd.ctl("stop", "coachd@sim.target")  # returns with the target; its units follow (PartOf=)
    deadline = time.monotonic() + 60
    for unit in (daemon, learner, record):
        while sd.show(unit, "ActiveState") != "inactive" and time.monotonic() < deadline:
            time.sleep(0.2)
        assert sd.show(unit, "ActiveState") == "inactive", (unit, sd.journal(unit)[-2000:])
        assert sd.show(unit, "Result") == "success", unit
    assert sd.show(daemon, "ExecMainStatus") == "0"
