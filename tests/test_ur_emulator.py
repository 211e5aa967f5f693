"""The unmodified ur-rtde client against our URSim-lite over real TCP."""

import contextlib
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from coachd.launch.processes import standalone_daemon
from coachd.tools.emulators.ur import dashboard, spawn

# Real processes over real sockets on a shared 2-core VM: a scheduling hiccup of
# tens of ms can upset one run. Each test is re-run up to twice before it fails.
pytestmark = pytest.mark.flaky(reruns=3, reruns_delay=1)

_next = [20]
# the shipped ur5-rtde draws a letter; these tests need a short, fast joint-space reach
UR5_REACH = str(Path(__file__).parent / "data" / "ur5-rtde-reach.yaml")


def rtde_daemon(host: str, *extra: str) -> list[str]:
    """``coachd daemon`` alone (no bus, no learner) on the UR profile against ``host``.

    With a data timeout a loaded 2-core VM's pauses do not reach (these tests are not
    about it; test_ur_link.py's are)."""
    return standalone_daemon(
        "--config", UR5_REACH, "--driver-param", f"host={host}",
        "--driver-param", "stale_timeout=0.5", *extra,
    )  # fmt: skip


def loopback_host() -> str:
    """A loopback address of its own per emulator: ur-rtde's ports are fixed."""
    _next[0] += 1
    return f"127.0.0.{_next[0]}"


def start(host: str, duration: float = 20.0, faults: tuple[str, ...] = ()) -> subprocess.Popen:
    """The emulator with its controller thread real-time as a robot's controller is, below
    the daemon's loop (where permitted): the controller is another machine in a lab, here
    it shares the PC with the daemon, its client and, under test, CPU-bound neighbours."""
    from coachd.daemon.main import HAND_STARTED_PRIORITY

    return spawn(host, duration, faults, realtime_priority=HAND_STARTED_PRIORITY - 10)


def adopt(popen, proc: subprocess.Popen) -> subprocess.Popen:
    """Hand a process started elsewhere (in its own session) to the ``popen`` fixture's
    teardown, which ends its whole group whatever the test does."""
    popen.adopt(proc)
    return proc


CLIENT = r"""
import json, sys, numpy as np, rtde_receive, rtde_control
host = sys.argv[1]
r = rtde_receive.RTDEReceiveInterface(host)
c = rtde_control.RTDEControlInterface(host)
out = {"recv": r.isConnected(), "ctrl": c.isConnected(), "running": c.isProgramRunning(),
       "q0": r.getActualQ(), "runtime0": r.getRuntimeState()}
q0 = np.array(out["q0"])
for i in range(250):
    t = c.initPeriod()
    c.servoJ((q0 + [0.2 * i / 250, 0, 0, 0, 0, 0]).tolist(), 0.5, 0.5, 0.002, 0.1, 300)
    c.waitPeriod(t)
out["servo_stop"] = c.servoStop()
out["q_after"] = r.getActualQ()
out["stop_script"] = c.stopScript()
import time; time.sleep(0.1)
out["runtime_after"] = r.getRuntimeState()
r.disconnect(); c.disconnect()
print(json.dumps(out))
"""


def run_client(host: str) -> dict:
    import json

    proc = subprocess.run(
        [sys.executable, "-c", CLIENT, host], capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


@pytest.mark.slow
def test_unmodified_ur_rtde_client_connects_servos_and_stops():
    host = loopback_host()
    emu = start(host)
    try:
        out = run_client(host)
    finally:
        emu.kill()
        emu.wait()
    assert out["recv"] and out["ctrl"] and out["running"]
    assert out["runtime0"] == 2  # PLAYING once the control script was uploaded
    np.testing.assert_allclose(out["q0"], [0.0, -1.2, 1.5, -1.8, -1.57, 0.0])
    assert out["q_after"][0] == pytest.approx(0.2, abs=0.02)  # the plant followed servoJ
    assert out["runtime_after"] == 1  # stopScript: STOPPED


@pytest.mark.slow
def test_malformed_rtde_packages_do_not_crash_the_emulator():
    host = loopback_host()
    emu = start(host)
    try:
        for junk in (
            b"\x00\x01V",
            b"\x00\x00\x00",
            b"\xff\xffZ" + b"x" * 50,
            struct.pack(">HB", 10, ord("O")) + b"\x00" * 7,
            struct.pack(">HB", 5, ord("I")) + b"\xff\xfe",
            struct.pack(">HB", 6, ord("U")) + b"\x07abc",
            bytes(range(256)),
        ):
            with socket.create_connection((host, 30004), timeout=2) as s:
                s.sendall(junk)
                time.sleep(0.05)
        out = run_client(host)  # still serves a real client afterwards
        assert out["recv"] and out["ctrl"] and out["running"]
        assert emu.poll() is None
    finally:
        emu.kill()
        emu.wait()


def run_daemon_over_rtde(faults=()):
    from dataclasses import replace

    from coachd.daemon.core import Phase
    from coachd.daemon.main import HAND_STARTED_PRIORITY
    from coachd.daemon.setup import daemon_setup, with_loop
    from tests.daemon_helpers import core_with_records

    host = loopback_host()
    emu = start(host, 20, tuple(faults))
    core = None
    try:
        # these tests are about the driver's faults; a shared VM's scheduling hiccups
        # must not latch DEADLINE or a data timeout first (those have their own tests)
        about_data = any(f.startswith(("drop", "freeze")) for f in faults)
        params = {"host": host} if about_data else {"host": host, "stale_timeout": 0.5}
        setup = replace(daemon_setup(UR5_REACH), driver_params=params)
        # the loop at the daemon's own priority (SCHED_FIFO where permitted, as in CI): its
        # records feed the RTDE watchdog through the client, every 0.1 s at the least
        setup = with_loop(setup, max_consecutive_misses=50, realtime_priority=HAND_STARTED_PRIORITY)
        core, records = core_with_records(setup)
        core.start()
        core.arm()
        core.run(5)
        core.start_rollout()
        core.run(
            5000,
            until=lambda: (
                (core.rollouts > 0 and core.phase is Phase.ARMED) or core.phase is Phase.FAULT
            ),
        )
        phase = core.phase
        if phase is Phase.ARMED:
            core.disarm()
            core.run(3)
    finally:
        if core is not None:  # whatever failed: normal scheduling again (close restores it)
            core.close()
        emu.kill()
        emu.wait()
    return phase, core, records


@pytest.mark.slow
def test_daemon_executes_a_primitive_on_the_emulated_ur5():
    from coachd.daemon.core import Phase

    phase, core, records = run_daemon_over_rtde()
    assert phase is Phase.ARMED, core.gate.latched
    rec = records[0]
    assert rec["completed"]
    assert np.abs(rec["q"] - rec["q_command"]).max() < 0.02  # the plant follows servoJ
    np.testing.assert_allclose(rec["q"][-1], core.executor.primitive.goal, atol=5e-3)


@pytest.mark.slow
@pytest.mark.parametrize(
    ("fault", "kind", "text"),
    [
        ("protective_stop@1.5+0.5", "robot_safety", "protective stop"),
        ("estop@1.5+0.5", "robot_safety", "emergency stop"),
        ("stopped@1.5", "protocol", "not running"),
        ("drop@1.5+0.5", "timeout", "no new RTDE data"),
    ],
)
def test_each_ur_fault_is_typed_and_stops_the_arm(fault, kind, text):
    from coachd.daemon.core import Phase
    from coachd.drivers.base import Lifecycle

    phase, core, records = run_daemon_over_rtde(faults=(fault,))
    assert phase is Phase.FAULT
    faults = core.driver.health.faults
    assert any(f.kind.value == kind and text in f.message for f in faults), faults
    assert core.driver.lifecycle is not Lifecycle.ACTIVE
    assert records and not records[-1]["completed"]


@pytest.mark.slow
def test_the_rtde_watchdog_stops_the_robot_when_the_daemon_is_killed(popen):
    import json
    import signal

    host = loopback_host()
    emu = adopt(popen, start(host, duration=6.0))
    daemon = popen(
        rtde_daemon(host),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:  # the daemon's client runs its script: it is up
        with contextlib.suppress(OSError):
            if dashboard(host, "programState").startswith("PLAYING"):
                break
        time.sleep(0.1)
    time.sleep(1.5)  # mid-roll-out
    daemon.send_signal(signal.SIGKILL)  # the daemon alone: its ur-rtde client must notice
    daemon.wait()
    out, _ = emu.communicate(timeout=30)
    report = json.loads(out)
    # the ur-rtde client process sees its daemon gone and stops the script; had it died
    # too, the RTDE watchdog would have: either way the program ended, the arm holds
    assert report["runtime_state"] == 1
    assert report["servo_commands"] > 100


@pytest.mark.slow
@pytest.mark.parametrize(
    ("fault", "match"), [("in_use@0", "cannot connect"), ("not_found@0", "cannot connect")]
)
def test_setup_refusals_are_named_errors(fault, match):
    from coachd.drivers.base import DriverError
    from coachd.drivers.ur_rtde import URDriver

    host = loopback_host()
    emu = start(host, 15, (fault,))
    try:
        time.sleep(1.0)
        drv = URDriver(host=host)
        with pytest.raises(DriverError, match=match):
            drv.configure()
    finally:
        emu.kill()
        emu.wait()


@pytest.mark.slow
def test_frozen_data_faults_the_driver():
    from coachd.daemon.core import Phase

    phase, core, _ = run_daemon_over_rtde(faults=("freeze@1.5+0.5",))
    assert phase is Phase.FAULT
    assert core.driver.health.faults[0].kind.value == "timeout"


@pytest.mark.slow
def test_a_closed_socket_never_leaves_the_robot_moving(popen):
    """The client's reaction to a closed RTDE socket is ur-rtde's; the robot must stop anyway."""
    import json

    host = loopback_host()
    emu = adopt(popen, start(host, 6, ("close@2.0",)))
    time.sleep(1.0)
    daemon = popen(
        rtde_daemon(host, "--duration", "4"),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    d_out, _ = daemon.communicate(timeout=60)
    out, _ = emu.communicate(timeout=60)
    report = json.loads(out)
    if d_out.strip():  # the daemon survived the loss: it must have latched a fault
        result = json.loads(d_out[d_out.index("{") :])
        assert result["phase"] == "fault" and result["fault"]
    # either way the robot is not left executing: the watchdog or the fault stopped it
    assert report["watchdog_expired"] or report["runtime_state"] == 1 or d_out.strip()


@pytest.mark.slow
def test_delayed_packages_are_survived_or_faulted_never_ignored():
    from coachd.daemon.core import Phase

    phase, core, records = run_daemon_over_rtde(faults=("delay@1.5+0.3",))
    if phase is Phase.FAULT:  # late data is a fault of its own kind …
        assert core.driver.health.faults[0].kind.value in ("timeout", "robot_safety")
    else:  # … or, if within limits, the roll-out completes
        assert records[-1]["completed"]


@pytest.mark.slow
def test_rearm_after_a_stopped_script_restarts_it_and_runs_again():
    from dataclasses import replace

    from coachd.daemon.core import Phase
    from coachd.daemon.main import HAND_STARTED_PRIORITY
    from coachd.daemon.setup import daemon_setup, with_loop
    from tests.daemon_helpers import core_with_records

    host = loopback_host()
    emu = start(host, 20, ("stopped@1.5",))
    core = None
    try:
        time.sleep(1.0)
        # as run_daemon_over_rtde: about the re-arm, not the loop's or the link's timing (it
        # latched 5 consecutive missed deadlines with two CPU hogs)
        setup = replace(daemon_setup(UR5_REACH), driver_params={"host": host, "stale_timeout": 0.5})
        setup = with_loop(setup, max_consecutive_misses=50, realtime_priority=HAND_STARTED_PRIORITY)
        core, records = core_with_records(setup)
        core.start()
        core.arm()
        core.run(5)
        core.start_rollout()
        core.run(5000, until=lambda: core.phase is Phase.FAULT)
        assert core.phase is Phase.FAULT  # the script stopped under us
        core.rearm()
        core.run(5)
        assert core.phase is Phase.DISARMED  # a re-arm never moves by itself
        core.arm()
        core.run(5)
        core.start_rollout()
        n = core.rollouts
        core.run(
            5000,
            until=lambda: (
                (core.rollouts > n and core.phase is Phase.ARMED) or core.phase is Phase.FAULT
            ),
        )
        assert core.phase is Phase.ARMED, core.gate.latched
        assert records[-1]["completed"]
        core.disarm()
        core.run(3)
    finally:
        if core is not None:  # whatever failed: normal scheduling again (close restores it)
            core.close()
        emu.kill()
        emu.wait()
