"""FRI reply latency and lost replies: the daemon against the robot emulator over UDP.

    uv run python bench/fri_latency.py              # 60 s of commanding at 5, 2 and 1 ms
    uv run python bench/fri_latency.py --seconds 600 --periods 5   # a 10-minute session
    uv run python bench/fri_latency.py --in-process   # receive→reply inside the client
    uv run python bench/fri_latency.py --seconds 600 --periods 2 --kernel-trace --isolate

Starts ``coachd emulate fri`` (the robot side, the clock) and ``coachd daemon
--profile iiwa-fri`` (exactly as on the robot: it listens on 30200) as two
processes; the daemon arms when the robot reaches COMMANDING_ACTIVE and runs
roll-outs back to back. The robot runs as a robot would: a process of its
own, SCHED_FIFO 80 where permitted (a controller is real-time), on a CPU of
its own (the daemon, SCHED_FIFO 70, on another), with the driver's socket
options. Latency is what the robot sees: monitoring message sent → command
arrived (the kernel's stamp); the daemon's own response time (its
robot-clocked lateness: from when the datagram was there for a waiting daemon —
its kernel arrival stamp, or the receive call if later — to the reply sent) and
its wake-up delay come from its timing record. When
the daemon's session ends, the robot is switched off (SIGTERM) and reports.
Writes ``results.json`` and ``table.md`` to ``--out`` (default
``bench/results/fri``).

``--in-process`` runs the daemon core in this process against the emulator
and measures inside the client: datagram received (``recvmsg`` returned) →
reply sent (``sendto`` returned), and → ``sendto`` called, per message,
split by whether the driver was commanding (the reply waits for the whole
control cycle: decode, executor, Ruckig, gate, encode) or not (answered on
receipt), and per stage (``STAGES``); for each send period with the
compiled codec and with the pure-Python one (``--codec``), in one run; plus
the decoding cost alone, of the compiled and the Python cycle decoder and of
the full one. Writes ``in_process.json``.

Where a late reply came from: the driver stamps each datagram with the
kernel's arrival time (SO_TIMESTAMPNS) and splits its own share — queued
behind the daemon's earlier work, woken late by the kernel (or the
hypervisor), the GIL, its cycle; the robot reports each reply it got a send
period or more after sending (by sequence and time); a sampler reads each
CPU's steal time (``/proc/stat``, in 10 ms ticks) meanwhile. Both modes join
the three for the slowest late replies (``late_replies``, and the table's
"slowest late reply" column). With ``--kernel-trace`` (root) the kernel's
scheduling trace tells each of them, and each stall of the robot emulator
itself, by what held the CPU (``coachd.daemon.kernel_trace``); ``--isolate``
gives the daemon's loop a CPU of its own (``loop.isolate_cpu``).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import socket
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from coachd.daemon.kernel_trace import (
    KernelTrace,
    attribute_file,
    our_threads,
    parse_trace,
    run_gaps,
    verdict_class,
)
from coachd.drivers.base import Lifecycle
from coachd.drivers.kuka_fri.fast_decode import MonitoringDecoder
from coachd.drivers.kuka_fri.messages import (
    ClientCommandMode,
    ControlMode,
    DriveState,
    FriVersion,
    Monitoring,
    OperationMode,
    OverlayType,
    Quality,
    SafetyState,
    SessionState,
    decode_monitoring,
    encode_monitoring,
)
from coachd.launch.processes import standalone_daemon

OUT = Path(__file__).resolve().parent / "results" / "fri"


def _cpus() -> tuple[int | None, int | None]:
    """(robot's CPU, client's CPU): the robot is a machine of its own, so on a host with two
    or more CPUs the emulator gets one and the client another (None: share)."""
    cpus = sorted(os.sched_getaffinity(0))
    return (cpus[-1], cpus[0]) if len(cpus) >= 2 else (None, None)


def _emulator_command(port: int, period_ms: int, seconds: float) -> list[str]:
    """The robot side: ``coachd emulate fri`` sending to the daemon on ``port``, as a robot
    runs: its own process, SCHED_FIFO 80 where permitted, its own CPU."""
    robot_cpu, _ = _cpus()
    cpu = [] if robot_cpu is None else ["--cpu", str(robot_cpu)]
    return [
        sys.executable,
        "-m",
        "coachd.cli",
        "emulate",
        "fri",
        "--client",
        f"127.0.0.1:{port}",
        "--send-period",
        str(period_ms),
        "--active",
        str(seconds),
        "--realtime-priority",
        "80",
        *cpu,
    ]


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


STEAL_SAMPLER = Path(__file__).resolve().parent / "steal_sampler.py"


class StealSampler:
    """bench/steal_sampler.py in a process of its own, niced (it must not be what it
    measures), every 50 ms: each CPU's steal time (/proc/stat counts it in 10 ms ticks)."""

    def __init__(self, out: Path):
        self.out = out
        self.proc = subprocess.Popen(
            ["nice", "-n", "10", sys.executable, "-I", str(STEAL_SAMPLER), str(out)]
        )
        time.sleep(0.2)  # its handler for SIGTERM is set (the standard library only)

    def stop(self) -> dict:
        self.proc.send_signal(signal.SIGTERM)
        self.proc.wait(timeout=10)
        if not self.out.exists():
            return {"tick_s": 0.01, "samples": []}
        data = json.loads(self.out.read_text())
        self.out.unlink()
        return data


def steal_between(steal: dict, cpu: int | None, t0: float, t1: float) -> float | None:
    """Steal time (ms) on ``cpu`` in the samples around [t0, t1] (monotonic s): from the last
    sample before t0 to the first after t1 (None: no CPU, or no sample covers it)."""
    if cpu is None:
        return None
    samples = steal["samples"]
    before = [s for s in samples if s[0] <= t0]
    after = [s for s in samples if s[0] >= t1]
    if not before or not after:
        return None
    return (after[0][1 + cpu] - before[-1][1 + cpu]) * steal["tick_s"] * 1e3


def total_steal_s(steal: dict, cpu: int | None) -> float | None:
    samples = steal["samples"]
    if cpu is None or len(samples) < 2:
        return None
    return (samples[-1][1 + cpu] - samples[0][1 + cpu]) * steal["tick_s"]


# the FRI driver's shutdown line (FriDriver.late_summary), one entry per late reply
_LATE_ENTRY = re.compile(
    r"message (\d+): (\d+) µs = (\d+) queued behind the daemon's work \+ (\d+) woken late "
    r"\+ (\d+) GIL \+ (\d+) cycle"
)
PARTS = ("queued", "woken_late", "gil", "cycle")


def parse_late_replies(text: str) -> dict[int, dict[str, float]]:
    """The daemon's late replies from its log, by the robot's sequence counter (µs)."""
    out = {}
    for m in _LATE_ENTRY.finditer(text):
        seq, total, *parts = (int(g) for g in m.groups())
        out[seq] = {"arrival_to_sent_us": total, **dict(zip(PARTS, parts, strict=True))}
    return out


def attribute(
    robot_late: list,
    daemon_late: dict[int, dict],
    steal: dict,
    cpus: dict,
    slowest: int = 10,
    robot_lost: list | None = None,
) -> list[dict]:
    """Where each reply the robot counted lost, and each of its slowest late replies, came
    from (lost ones first: they are what lowers the robot's quality most).

    The robot's latency runs from its send to the reply's arrival (kernel stamps on
    both sides of the loopback). The daemon's record splits its own share: its datagram
    waited queued behind the daemon's earlier work, the kernel (or the hypervisor) woke it
    late, it waited for the GIL, its cycle ran. A late reply the daemon answered within a
    period of its datagram's arrival was late outside the daemon (the robot's side or the
    kernel's delivery). Steal time on each CPU around it says whether the hypervisor took
    the CPU away meanwhile.
    """
    rows = []
    lost = [(seq, None, sent) for seq, sent in (robot_lost or [])[:slowest]]
    for seq, latency_us, sent in lost + sorted(robot_late, key=lambda r: -r[1])[:slowest]:
        d = daemon_late.get(seq)
        row: dict = {
            "sequence": seq,
            "sent_s": sent,  # the robot's send (CLOCK_MONOTONIC)
            # None: lost (no reply within the robot's limit; it may have come later)
            "robot_latency_us": None if latency_us is None else round(latency_us),
        }
        if d is None and latency_us is None:
            continue  # lost while the daemon was not answering at all (the session's end)
        t1 = sent + (d["arrival_to_sent_us"] if latency_us is None else latency_us) * 1e-6
        row["steal_ms"] = {who: steal_between(steal, cpu, sent, t1) for who, cpu in cpus.items()}
        if d is None:
            row["daemon"] = None
            row["cause"] = "outside the daemon (it answered within a period of arrival)"
        else:
            row["daemon"] = d
            part = max(PARTS, key=lambda k: d[k])
            cause = {
                "queued": "the daemon's own work (busy with the cycle before)",
                "woken_late": "the kernel woke the daemon late",
                "gil": "the daemon's other threads (GIL)",
                "cycle": "the daemon's own work (its cycle)",
            }[part]
            stolen = row["steal_ms"].get("client")
            if part == "woken_late" and stolen:
                cause = f"the hypervisor: {stolen:.0f} ms stolen from the daemon's CPU"
            row["cause"] = cause
        rows.append(row)
    return rows


def trace_late_replies(
    rows: list[dict], trace: Path, loop_tid: int, ours: dict[int, str], period_ms: int
) -> dict:
    """Each late or lost reply of ``rows`` told by the kernel trace kept in ``trace`` (in
    place: ``rows[i].kernel_trace``): what ran on the daemon's CPU from the robot's send to
    the reply's arrival (a lost one: to three periods after the send). The daemon's loop is
    woken by the robot's datagram, not by a timer. Returns the counts by verdict and the
    span the trace covers (a long session keeps its last part)."""
    windows = []
    for r in rows:
        sent = round(r["sent_s"] * 1e9)
        latency = r["robot_latency_us"]
        end = sent + (3 * period_ms * 1_000_000 if latency is None else round(latency * 1e3))
        windows.append((sent, end))
    found, span = attribute_file(trace, windows, loop_tid, ours, timer=False)
    detail: dict[str, int] = {}
    classes: dict[str, int] = {}
    for r, got in zip(rows, found, strict=True):
        r["kernel_trace"] = got
        v = str(got["verdict"])
        detail[v] = detail.get(v, 0) + 1
        classes[verdict_class(v)] = classes.get(verdict_class(v), 0) + 1
    return {
        "span_s": None if span is None else [span[0] / 1e9, span[1] / 1e9],
        "kept": str(trace),
        "late_reply_trace": classes,
        "late_reply_trace_detail": detail,
    }


def trace_robot_stalls(
    trace: Path, robot_pid: int, ours: dict[int, str], period_ms: int, most: int = 20
) -> dict:
    """The robot emulator's own stalls in the kernel trace kept in ``trace``: each time its
    thread was not switched in again within two send periods (it then skips ticks, and
    the daemon hears nothing), the longest ``most`` of them told by :func:`attribute` as
    for the loop (the robot sleeps on its own timer), with the robot as ``loop``."""
    import gzip

    needle = f"next_pid={robot_pid} "
    with gzip.open(trace, "rt", errors="replace") as f:
        switches = parse_trace(line for line in f if needle in line)
    period = period_ms * 1_000_000
    gaps = run_gaps(switches, robot_pid, 2 * period, steady=5)  # in its periodic loop
    longest = sorted(gaps, key=lambda g: g[0] - g[1])[:most]
    windows = [(begin + period, end) for begin, end in longest]
    found, _ = attribute_file(trace, windows, robot_pid, ours)
    stalls = []
    detail: dict[str, int] = {}
    for (begin, end), got in zip(longest, found, strict=True):
        v = "robot" if got["verdict"] == "loop" else str(got["verdict"])
        detail[v] = detail.get(v, 0) + 1
        got.pop("lines", None)
        stalls.append({"at_s": begin / 1e9, "not_run_ms": (end - begin) / 1e6, **got})
    return {"count": len(gaps), "by_verdict": detail, "longest": stalls}


def _time_in(states: list, name: str, end: float) -> float:
    """Seconds the robot's session spent in ``name`` (its state log: [t, state] changes)."""
    total = 0.0
    for (t, state), (t_next, _) in zip(states, [*states[1:], [end, None]], strict=True):
        if state == name:
            total += t_next - t
    return total


TRACE_KB = 262_144  # per CPU: a 10-minute session's last few minutes at least


def run(
    period_ms: int, seconds: float, out_dir: Path, trace: bool = False, isolate: bool = False
) -> dict:
    load_before = os.getloadavg()
    port = _free_udp_port()  # not 30200: another daemon on this machine may hold it
    out_dir.mkdir(parents=True, exist_ok=True)
    # a file, not a pipe: nobody reads a pipe while the session runs, and a full one
    # would block the daemon's log writer
    log = (out_dir / f"daemon_{period_ms}ms.log").open("w")
    daemon = subprocess.Popen(
        standalone_daemon(
            "--profile",
            "iiwa-fri",
            "--rate",
            str(1000 // period_ms),
            "--realtime-priority",
            "70",
            "--set",
            "driver.bind=127.0.0.1",
            "--set",
            f"driver.port={port}",
            *(["--set", f"loop.isolate_cpu={_cpus()[1]}"] if isolate else []),
        ),
        stdout=subprocess.PIPE,
        stderr=log,
        text=True,
    )
    tracer = KernelTrace(f"coachd_fri_{os.getpid()}", TRACE_KB) if trace else None
    trace_note = tracer.start() if tracer is not None else ""
    _, client_cpu = _cpus()
    if client_cpu is not None:  # off the robot's CPU (its threads, started later, inherit it)
        os.sched_setaffinity(daemon.pid, {client_cpu})
    time.sleep(1.5)  # the daemon binds its port and waits for the robot
    steal = StealSampler(out_dir / f"steal_{period_ms}ms.json")
    emu = subprocess.Popen(
        _emulator_command(port, period_ms, seconds),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    # the daemon ends when the session does: then the robot is switched off (SIGTERM: it
    # ends its script and reports), rather than the bench waiting out the whole script
    deadline = time.monotonic() + seconds + 60
    while emu.poll() is None and daemon.poll() is None and time.monotonic() < deadline:
        time.sleep(0.5)
    if emu.poll() is None:
        emu.send_signal(signal.SIGTERM)
    robot_out, robot_err = emu.communicate(timeout=60)
    out, _ = daemon.communicate(timeout=60)
    log.close()
    stolen = steal.stop()
    kept = out_dir / "traces" / f"session_{period_ms}ms.txt.gz"
    if tracer is not None:
        tracer.stop(kept)
        tracer.close()
    if emu.returncode != 0:
        raise SystemExit(f"the FRI emulator failed: {robot_err.strip()[-500:]}")
    robot = json.loads(robot_out)
    d = json.loads(out[out.index("{") :])
    states = robot["states"]
    robot_cpu, client_cpu = _cpus()
    cpus = {"robot": robot_cpu, "client": client_cpu}
    daemon_late = parse_late_replies((out_dir / f"daemon_{period_ms}ms.log").read_text())
    late = attribute(
        robot["late_replies"], daemon_late, stolen, cpus, robot_lost=robot["lost_replies"]
    )
    traced = None
    if tracer is not None:
        ours = {int(k): v for k, v in d.get("threads", {}).items()}
        ours[emu.pid] = "robot emulator"
        traced = trace_late_replies(late, kept, int(d["loop_tid"]), ours, period_ms)
        traced["note"] = trace_note
        traced["robot_stalls"] = trace_robot_stalls(kept, emu.pid, ours, period_ms)
        traced["robot_pid"] = emu.pid
    return {
        "send_period_ms": period_ms,
        "commanding_s": seconds,
        "isolated": isolate,
        "daemon_notes": d.get("realtime", []),
        "kernel_trace": traced,
        # how long the robot kept the overlay: the whole ``seconds`` unless the session ended
        "commanding_held_s": round(_time_in(states, "COMMANDING_ACTIVE", states[-1][0]), 3),
        "loadavg_before": load_before,
        "loadavg_after": os.getloadavg(),
        "robot": robot,
        "daemon": {k: d[k] for k in ("rollouts", "completed", "phase", "fault", "timing")},
        "cpus": cpus,
        "steal_s": {who: total_steal_s(stolen, cpu) for who, cpu in cpus.items()},
        "late_replies": late,
    }


def _percentiles(values_ns: np.ndarray) -> dict[str, float]:
    us = values_ns / 1e3
    if us.size == 0:
        return {"n": 0}
    return {
        "n": int(us.size),
        "p50_us": float(np.percentile(us, 50)),
        "p99_us": float(np.percentile(us, 99)),
        "max_us": float(us.max()),
    }


def decode_cost(repeats: int = 20_000) -> dict[str, dict[str, float]]:
    """Decoding one typical FRI 1.x monitoring message (all four joint vectors, time stamp)."""
    n = 7
    msg = Monitoring(
        sequence=123_456,
        reflected=789,
        session_state=SessionState.COMMANDING_ACTIVE,
        quality=Quality.EXCELLENT,
        send_period_ms=2,
        receive_multiplier=1,
        n_joints=n,
        safety_state=SafetyState.NORMAL_OPERATION,
        operation_mode=OperationMode.AUTOMATIC,
        control_mode=ControlMode.POSITION,
        drive_states=(DriveState.ACTIVE,) * n,
        measured_q=np.linspace(-1, 1, n),
        measured_torque=np.linspace(-10, 10, n),
        external_torque=np.linspace(-1, 1, n),
        commanded_q=np.linspace(-1, 1, n),
        ipo_q=np.linspace(-1, 1, n),
        client_command_mode=ClientCommandMode.POSITION,
        overlay_type=OverlayType.JOINT,
        timestamp=(1_700_000_000, 123_456_789),
    )
    data = encode_monitoring(msg, FriVersion.V1)
    fast = MonitoringDecoder(n, FriVersion.V1)
    compiled = MonitoringDecoder(n, FriVersion.V1, compiled=True)
    compiled.rx[: len(data)] = data
    out = {}
    for name, decode in (
        ("compiled_cycle_decoder", lambda d: compiled.decode_received(len(d))),
        ("cycle_decoder", fast.decode),
        ("full_decoder", lambda d: decode_monitoring(d, FriVersion.V1)),
    ):
        times = np.zeros(repeats, dtype=np.int64)
        for i in range(repeats):
            t0 = time.perf_counter_ns()
            decode(data)
            times[i] = time.perf_counter_ns() - t0
        out[name] = _percentiles(times)
    return out


STAGES = (  # the commanding cycle, in order: (name, from stamp, to stamp) of FriDriver
    # the datagram in the kernel, the daemon waiting (ready: the later of arrival and the
    # receive call) → recvmsg returned: the kernel (or the hypervisor) woke the daemon
    ("woken_late", "ready_ns", "returned_ns"),
    # → the compiled steady step done: decode, sequence, state, reply, joint state in C++,
    # without the GIL (codec "compiled", a steady message; else 0)
    ("compiled_step", "returned_ns", "stepped_ns"),
    ("gil", "stepped_ns", "rx_ns"),  # → Python running again (the GIL taken back)
    ("decode", "rx_ns", "decoded_ns"),  # → the message decoded in Python (else 0)
    ("session", "decoded_ns", "read_end_ns"),  # the Python session (or its bookkeeping)
    ("core", "read_end_ns", "write_ns"),  # the daemon's cycle between read() and write()
    ("command", "write_ns", "send_ns"),  # the command into the reply
    ("encode_send", "send_ns", "tx_ns"),  # encode + sendto (on loopback: + the robot's receive)
)
RECEIVED = "returned_ns"  # "receive → reply" runs from recvmsg returning to sendto returning


def _late_from_driver(drv) -> dict[int, dict[str, float]]:
    """The driver's own record of its late replies (FriDriver.late_log), as the daemon's log
    line gives them (:func:`parse_late_replies`), µs."""
    out = {}
    for seq, arrived, called, returned, rx, tx in drv.late_log[: drv.late_replies].tolist():
        ready = max(arrived, called)
        out[seq] = {
            "arrival_to_sent_us": round((tx - arrived) / 1e3),
            "queued": round(max(0, called - arrived) / 1e3),
            "woken_late": round((returned - ready) / 1e3),
            "gil": round((rx - returned) / 1e3),
            "cycle": round((tx - rx) / 1e3),
        }
    return out


def in_process(
    period_ms: int,
    seconds: float,
    codec: str = "compiled",
    out=None,
    trace: bool = False,
    isolate: bool = False,
) -> dict:
    """Receive → reply inside the client, the daemon core running roll-outs back to back."""
    import threading

    from coachd.daemon.core import Phase
    from coachd.daemon.setup import build_core, daemon_setup

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    setup = daemon_setup("iiwa-fri", rate=1000 / period_ms)
    setup = replace(
        setup,
        driver_params={
            "bind": "127.0.0.1",
            "port": port,
            "connect_timeout": 60.0,
            "codec": codec,
        },
    )
    _, client_cpu = _cpus()
    # before this process is pinned: the robot's CPU is read from this process's affinity,
    # and a robot started after the pinning would share (and, FIFO 80, preempt) the
    # daemon's CPU, as it did before this was found in a kernel trace
    robot_command = _emulator_command(port, period_ms, seconds)
    affinity = os.sched_getaffinity(0)
    if client_cpu is not None:
        os.sched_setaffinity(0, {client_cpu})
    core = build_core(setup)
    drv = core.driver
    emu = subprocess.Popen(
        robot_command,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    capacity = int((seconds + 5) * 1000 / period_ms)
    latency = np.zeros(capacity, dtype=np.int64)
    from_arrival = np.zeros(capacity, dtype=np.int64)  # the kernel's arrival → sendto returned
    queued = np.zeros(capacity, dtype=np.int64)  # arrived while the daemon was still busy
    driver_part = np.zeros(capacity, dtype=np.int64)  # decode + session + encode + send
    stages = np.zeros((len(STAGES), capacity), dtype=np.int64)
    commanding = np.zeros(capacity, dtype=bool)
    n = 0
    core.config = replace(
        core.config,
        realtime_priority=70,
        isolate_cpu=client_cpu if isolate and client_cpu is not None else None,
    )
    out_dir = OUT if out is None else out
    out_dir.mkdir(parents=True, exist_ok=True)
    steal = StealSampler(out_dir / f"steal_in_process_{period_ms}ms_{codec}.json")
    tracer = KernelTrace(f"coachd_fri_inproc_{os.getpid()}", TRACE_KB) if trace else None
    trace_note = tracer.start() if tracer is not None else ""
    kept = out_dir / "traces" / f"in_process_{period_ms}ms_{codec}.txt.gz"
    notes: list[str] = []
    try:
        notes = core.start()
        threads = our_threads()
        while n < capacity and core.phase is not Phase.FAULT:
            active = drv.lifecycle is Lifecycle.ACTIVE
            sent = drv.sent
            core.cycle()
            if drv.sent > sent:  # this message's reply went out
                latency[n] = drv.tx_ns - drv.returned_ns
                from_arrival[n] = drv.tx_ns - drv.arrival_ns
                queued[n] = max(0, drv.called_ns - drv.arrival_ns)
                commanding[n] = active and drv.lifecycle is Lifecycle.ACTIVE
                if commanding[n]:  # the cycle between read and write is the core's
                    driver_part[n] = (drv.read_end_ns - drv.returned_ns) + (
                        drv.tx_ns - drv.write_ns
                    )
                    for k, (_, start, stop) in enumerate(STAGES):
                        stages[k, n] = getattr(drv, stop) - getattr(drv, start)
                n += 1
            if core.phase is Phase.DISARMED and drv.session.state.name == "COMMANDING_ACTIVE":
                core.arm()
            elif core.phase is Phase.ARMED and core.settled:
                core.start_rollout()
    finally:
        core.close()
        # the client is done (its roll-outs ran out, or the robot ended the session, which a
        # 1 ms period on a shared VM does within seconds): switch the robot off rather than
        # wait out its script; on SIGTERM it reports as usual
        if emu.poll() is None:
            emu.send_signal(signal.SIGTERM)
        out_text, err = emu.communicate(timeout=60)
        stolen = steal.stop()
        if tracer is not None:
            tracer.stop(kept)
            tracer.close()
        os.sched_setaffinity(0, affinity)
    if emu.returncode != 0:
        raise SystemExit(f"the FRI emulator failed: {err.strip()[-500:]}")
    robot = json.loads(out_text)
    states = robot["states"]
    cpus = {"robot": _cpus()[0], "client": client_cpu}
    daemon_late = _late_from_driver(drv)
    late = attribute(
        robot["late_replies"], daemon_late, stolen, cpus, robot_lost=robot["lost_replies"]
    )
    traced = None
    if tracer is not None:
        me = threading.get_native_id()
        ours = {k: v for k, v in threads.items() if k != me}
        ours[emu.pid] = "robot emulator"
        traced = trace_late_replies(late, kept, me, ours, period_ms)
        traced["note"] = trace_note
        traced["robot_stalls"] = trace_robot_stalls(kept, emu.pid, ours, period_ms)
        traced["robot_pid"] = emu.pid
    return {
        "send_period_ms": period_ms,
        "commanding_s": seconds,
        "isolated": isolate,
        "daemon_notes": notes,
        "kernel_trace": traced,
        "commanding_held_s": round(_time_in(states, "COMMANDING_ACTIVE", states[-1][0]), 3),
        "receive_to_reply_commanding": _percentiles(latency[:n][commanding[:n]]),
        "receive_to_reply_not_commanding": _percentiles(latency[:n][~commanding[:n]]),
        "arrival_to_reply_commanding": _percentiles(from_arrival[:n][commanding[:n]]),
        "queued_commanding": _percentiles(queued[:n][commanding[:n]]),
        "steady_messages": drv.steady,
        "driver_part_commanding": _percentiles(driver_part[:n][commanding[:n]]),
        # receive → sendto called: the reply handed to the kernel, before loopback delivers it
        "receive_to_send_call_commanding": _percentiles(
            (latency[:n] - stages[-1, :n])[commanding[:n]]
        ),
        "stages_commanding": {
            name: _percentiles(stages[k, :n][commanding[:n]])
            for k, (name, _, _) in enumerate(STAGES)
        },
        "codec": codec,
        "cpus": cpus,
        "steal_s": {who: total_steal_s(stolen, cpu) for who, cpu in cpus.items()},
        "late_replies": late,
        "cycle_kernel": core.config.kernel,  # compiled: issue 15's one call; reference: Python
        "rollouts": core.rollouts,
        "robot_missed_replies": robot["missed_replies"],
        "robot_step_faults": robot["step_faults"],
        "robot_states": robot["states"],
        "robot_latency_us": robot["latency_us"],
        "robot_skipped_ticks": robot["skipped_ticks"],
        "robot_max_send_gap_ms": robot["max_send_gap_ms"],
        "robot_ended_by": robot["ended_by"],
        # the daemon's first fault (at the script's end: the robot leaving COMMANDING_ACTIVE)
        "ended_by": None if core.gate.latched is None else _fault_text(core.gate.latched),
        "load_average": os.getloadavg(),
    }


def _fault_text(event) -> str:
    return f"{event.rule.value}: {event.detail}" if event.detail else str(event)


def _ended_early_by(r: dict) -> str:
    """What ended commanding before the robot's script did (— if nothing did): a fault
    of the daemon's own, else the robot ending the overlay (quality, safety)."""
    ended = r["ended_by"] or ""
    if ended and "left COMMANDING_ACTIVE" not in ended:
        return f"daemon: {ended}"
    if r["robot_ended_by"]:
        return f"robot: {r['robot_ended_by']}"
    return "—"


def in_process_table(runs: list[dict]) -> str:
    """One row per run: receive → reply, its parts, and how the session went."""

    def pair(d: dict) -> str:
        return f"{d['p50_us']:.0f} / {d['p99_us']:.0f}" if d.get("n") else "—"

    names = [name for name, _, _ in STAGES]
    lines = [
        "| period | codec | receive → reply p50 / p99 (µs) | arrival → reply | → sendto called "
        "| driver part | "
        + " | ".join(n.replace("_", " ") for n in names)
        + " | held / asked (s) | slowest late reply | ended early by | load |",
        "| --- " * (len(names) + 10) + "|",
    ]
    for r in runs:
        st = r["stages_commanding"]
        lines.append(
            f"| {r['send_period_ms']} ms | {r['codec']} | {pair(r['receive_to_reply_commanding'])} "
            f"| {pair(r['arrival_to_reply_commanding'])} "
            f"| {pair(r['receive_to_send_call_commanding'])} "
            f"| {pair(r['driver_part_commanding'])} | "
            + " | ".join(pair(st[k]) for k in names)
            + f" | {r['commanding_held_s']:.1f} / {r['commanding_s']:.0f} "
            f"| {_slowest_text(r['late_replies'])} "
            f"| {_ended_early_by(r)} | {r['load_average'][0]:.1f} |"
        )
    return "\n".join(lines)


def _steal_text(steal: dict) -> str:
    def one(v: float | None) -> str:
        return "—" if v is None else f"{v:.2f}"

    return f"{one(steal.get('client'))} / {one(steal.get('robot'))}"


def _slowest_text(late: list[dict]) -> str:
    """The slowest late reply: the robot's latency, the daemon's split of it, the cause."""
    if not late:
        return "none late"
    r = late[0]
    d = r["daemon"]
    split = ""
    if d is not None:
        split = (
            f" ({d['queued']} queued + {d['woken_late']} woken late + {d['gil']} GIL + "
            f"{d['cycle']} cycle)"
        )
    traced = ""
    if "kernel_trace" in r:
        traced = f"; kernel trace: {r['kernel_trace']['verdict']}"
    if r["robot_latency_us"] is None:
        after = d["arrival_to_sent_us"] / 1e3
        return f"lost (answered {after:.2f} ms after arrival{split}): {r['cause']}{traced}"
    return f"{r['robot_latency_us'] / 1e3:.2f} ms{split}: {r['cause']}{traced}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--out", type=Path, default=OUT)
    ap.add_argument(
        "--in-process", action="store_true", help="receive→reply inside the client (see above)"
    )
    ap.add_argument(
        "--periods",
        type=int,
        nargs="+",
        default=None,
        help="send periods, ms (default: 5 2 1)",
    )
    ap.add_argument(
        "--codec",
        nargs="+",
        choices=["compiled", "python"],
        default=["compiled", "python"],
        help="with --in-process: the driver's codec(s), compared in one run",
    )
    ap.add_argument(
        "--kernel-trace",
        action="store_true",
        help="record the kernel's scheduling trace (tracefs, root) and name what ran on the "
        "daemon's CPU for each late or lost reply (kept under OUT/traces, not committed)",
    )
    ap.add_argument(
        "--isolate",
        action="store_true",
        help="give the daemon's loop its CPU (loop.isolate_cpu: its other threads, the movable "
        "interrupts, unbound work queues and kernel threads on the robot's CPU)",
    )
    args = ap.parse_args(argv)
    if args.in_process:
        periods = args.periods or [5, 2, 1]
        result = {
            "decode": decode_cost(),
            "runs": [
                in_process(p, args.seconds, c, args.out, args.kernel_trace, args.isolate)
                for p in periods
                for c in args.codec
            ],
        }
        args.out.mkdir(parents=True, exist_ok=True)
        name = (
            "in_process.json"
            if args.periods is None
            else f"in_process_{'_'.join(map(str, periods))}ms.json"
        )
        (args.out / name).write_text(json.dumps(result, indent=1))
        print(in_process_table(result["runs"]))
        return 0
    rows = [
        run(p, args.seconds, args.out, args.kernel_trace, args.isolate)
        for p in args.periods or [5, 2, 1]
    ]
    lines = [
        "| send period | commanding held / asked | replies / expected "
        "| lost replies while commanding "
        "| latency p50 / p99 / max (µs) | daemon response p50 / p99 / max (µs), missed "
        "| daemon woken late p99 / max (µs) | steal daemon / robot CPU (s) "
        "| slowest late reply: cause "
        "| roll-outs | daemon ended by | load avg |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        rb, lat, t = r["robot"], r["robot"]["latency_us"], r["daemon"]["timing"]
        lines.append(
            f"| {r['send_period_ms']} ms "
            f"| {r['commanding_held_s']:.1f} / {r['commanding_s']:.0f} s "
            f"| {rb['replies']} / "
            f"{rb['expected_replies']} | {rb['missed_while_commanding']} | {lat['p50']:.0f} / "
            f"{lat['p99']:.0f} / {lat['max']:.0f} | {t['lateness_p50_us']:.0f} / "
            f"{t['lateness_p99_us']:.0f} / {t['lateness_max_us']:.0f}, {t['missed_deadlines']} "
            f"| {t['wake_late_p99_us']:.0f} / {t['wake_late_max_us']:.0f} "
            f"| {_steal_text(r['steal_s'])} | {_slowest_text(r['late_replies'])} "
            f"| {r['daemon']['completed']} | {r['daemon']['fault']} | "
            f"{r['loadavg_before'][0]:.1f} |"
        )
    md = "\n".join(lines)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "results.json").write_text(json.dumps(rows, indent=1))
    (args.out / "table.md").write_text(md + "\n")
    print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
