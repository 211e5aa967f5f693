"""URSim-lite: enough of a Universal Robots controller for the unmodified ``ur-rtde`` client.

RTDE on TCP 30004 (protocol and controller version, output/input recipes
with the standard UR types, data packages at 500 Hz, start/pause), the
script port 30003 (an uploaded ``def …: … end`` script makes runtime_state
PLAYING), the dashboard on 29999 answering as a controller does ("Stopped",
"could not understand: '…'"), the register command handshake (ready/done on
output_int_register_0, command id on input_int_register_0; the control
script's 16 real-time ids signal ready at once) and a first-order joint
plant following servoJ targets. Teach mode (``teachMode()``, the control
script's command 18; ``endTeachMode()``, 19) stands in for a person moving
the arm by hand: the joints follow a scripted hand-guided motion — a smooth
push of ``teach_offset`` rad per joint over ``teach_seconds`` from where
teach mode began, then at rest — and servo targets are ignored until it ends.

Time is the controller's: tick k is stamped k·period and carries the q of
that tick, one package per tick. After the process was stopped (SIGSTOP)
the clock jumps over the gap, as a controller's kept running, instead of
replaying it. Bind it to any loopback address: the client's ports are fixed.

One thread is the controller: once a client sent start, its RTDE inputs are
read there at the start of each cycle, before the watchdog is checked and the
plant stepped, as a controller applies its inputs. (Read by a thread of their
own, sharing the GIL, packages waited 100-180 ms in the socket with two CPU
hogs while the watchdog check ran on time and stopped the script.) With
``--realtime-priority`` that thread alone runs at SCHED_FIFO: keep it below
the daemon's loop on a shared machine.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field

import numpy as np

log = logging.getLogger("coachd.emulate.ur")

# wire formats of the RTDE types (big-endian)
TYPE_FORMATS = {
    "BOOL": "?",
    "UINT8": "B",
    "UINT32": "I",
    "UINT64": "Q",
    "INT32": "i",
    "DOUBLE": "d",
    "VECTOR3D": "3d",
    "VECTOR6D": "6d",
    "VECTOR6INT32": "6i",
    "VECTOR6UINT32": "6I",
}

_V6 = "VECTOR6D"
OUTPUT_TYPES: dict[str, str] = {
    "timestamp": "DOUBLE",
    "target_q": _V6,
    "target_qd": _V6,
    "target_qdd": _V6,
    "target_current": _V6,
    "target_moment": _V6,
    "actual_q": _V6,
    "actual_qd": _V6,
    "actual_current": _V6,
    "joint_control_output": _V6,
    "actual_TCP_pose": _V6,
    "actual_TCP_speed": _V6,
    "actual_TCP_force": _V6,
    "target_TCP_pose": _V6,
    "target_TCP_speed": _V6,
    "actual_digital_input_bits": "UINT64",
    "joint_temperatures": _V6,
    "actual_execution_time": "DOUBLE",
    "robot_mode": "INT32",
    "joint_mode": "VECTOR6INT32",
    "safety_mode": "INT32",
    "safety_status": "INT32",
    "actual_tool_accelerometer": "VECTOR3D",
    "speed_scaling": "DOUBLE",
    "target_speed_fraction": "DOUBLE",
    "actual_momentum": "DOUBLE",
    "actual_main_voltage": "DOUBLE",
    "actual_robot_voltage": "DOUBLE",
    "actual_robot_current": "DOUBLE",
    "actual_joint_voltage": _V6,
    "actual_digital_output_bits": "UINT64",
    "runtime_state": "UINT32",
    "standard_analog_input0": "DOUBLE",
    "standard_analog_input1": "DOUBLE",
    "standard_analog_output0": "DOUBLE",
    "standard_analog_output1": "DOUBLE",
    "robot_status_bits": "UINT32",
    "safety_status_bits": "UINT32",
    "ft_raw_wrench": _V6,
    "payload": "DOUBLE",
    "payload_cog": "VECTOR3D",
    "payload_inertia": _V6,
    "elbow_position": "VECTOR3D",
    "elbow_velocity": "VECTOR3D",
    "output_bit_registers0_to_31": "UINT32",
    "output_bit_registers32_to_63": "UINT32",
    "tool_mode": "UINT32",
    "tool_analog_input0": "DOUBLE",
    "tool_analog_input1": "DOUBLE",
    "tool_output_voltage": "INT32",
    "tool_output_current": "DOUBLE",
    "tool_temperature": "DOUBLE",
}
INPUT_TYPES: dict[str, str] = {
    "speed_slider_mask": "UINT32",
    "speed_slider_fraction": "DOUBLE",
    "standard_digital_output_mask": "UINT8",
    "standard_digital_output": "UINT8",
    "configurable_digital_output_mask": "UINT8",
    "configurable_digital_output": "UINT8",
    "tool_digital_output_mask": "UINT8",
    "tool_digital_output": "UINT8",
    "standard_analog_output_mask": "UINT8",
    "standard_analog_output_type": "UINT8",
    "standard_analog_output_0": "DOUBLE",
    "standard_analog_output_1": "DOUBLE",
    "input_bit_registers0_to_31": "UINT32",
    "input_bit_registers32_to_63": "UINT32",
    "external_force_torque": _V6,
    "payload_mass": "DOUBLE",
    "payload_cog": "VECTOR3D",
}
for _i in range(48):
    OUTPUT_TYPES[f"output_int_register_{_i}"] = "INT32"
    OUTPUT_TYPES[f"output_double_register_{_i}"] = "DOUBLE"
    OUTPUT_TYPES[f"output_bit_register_{_i + 64}"] = "BOOL"
    INPUT_TYPES[f"input_int_register_{_i}"] = "INT32"
    INPUT_TYPES[f"input_double_register_{_i}"] = "DOUBLE"
    INPUT_TYPES[f"input_bit_register_{_i + 64}"] = "BOOL"

FAULTS = (
    "protective_stop",
    "estop",
    "stopped",
    "drop",
    "delay",
    "freeze",
    "close",
    "in_use",
    "not_found",
)
# the ids ur-rtde's control script (1.6.5) answers with "ready" at once instead of
# processing once and answering "done": servoJ/L/C-like streaming and queries
REALTIME_COMMANDS = {6, 9, 10, 11, 24, 25, 26, 27, 38, 58, 66, 67, 68, 69, 70, 71}
CMD_MOVEJ, CMD_SPEEDJ, CMD_SERVOJ, CMD_SPEEDSTOP, CMD_SERVOSTOP = 1, 9, 11, 15, 16
CMD_SET_WATCHDOG, CMD_KICK_WATCHDOG, CMD_STOP_SCRIPT = 35, 99, 255
CMD_TEACH_MODE, CMD_END_TEACH_MODE = 18, 19
TEACH_OFFSET = (0.3, -0.2, 0.25, 0.15, 0.2, -0.1)  # rad: the scripted hand-guided push
PLAYING, STOPPED, PAUSED = 2, 1, 4
MAX_CATCH_UP = 5  # ticks a late emulator thread replays; a longer gap is jumped over


def _package(kind: str, payload: bytes) -> bytes:
    return struct.pack(">HB", len(payload) + 3, ord(kind)) + payload


@dataclass
class Recipe:
    names: list[str]
    fmt: struct.Struct


@dataclass
class ControllerState:
    q: np.ndarray
    qd: np.ndarray = field(default_factory=lambda: np.zeros(6))
    target: np.ndarray = field(default_factory=lambda: np.zeros(6))
    runtime_state: int = STOPPED
    robot_mode: int = 7  # RUNNING
    safety_mode: int = 1  # NORMAL
    safety_status_bits: int = 1  # normal mode
    int_out: list[int] = field(default_factory=lambda: [0] * 48)
    double_out: list[float] = field(default_factory=lambda: [0.0] * 48)
    inputs: dict[str, object] = field(default_factory=dict)
    t0: float = field(default_factory=time.monotonic)
    busy_command: int = 0  # a non-real-time command being processed
    servo_commands: int = 0  # servoJ packages received (not ticks spent servoing)
    scripts_uploaded: int = 0
    ticks: int = 0  # the controller's clock: timestamp = ticks · period
    moving: bool = False  # a moveJ in progress: "done" once the joints arrive
    watchdog_period: float | None = None
    last_kick: float = 0.0
    watchdog_expired: bool = False
    teach_from: np.ndarray | None = None  # in teach mode: the joints when it began
    teach_tick: int = 0


class URControllerEmulator:
    def __init__(
        self,
        host: str = "127.0.0.2",
        frequency: float = 500.0,
        initial_q: tuple[float, ...] = (0.0, -1.2, 1.5, -1.8, -1.57, 0.0),
        tau: float = 0.01,
        faults: list | None = None,
        teach_offset: tuple[float, ...] = TEACH_OFFSET,
        teach_seconds: float = 2.0,
        realtime_priority: int | None = None,
    ):
        self.host = host
        # the controller thread's SCHED_FIFO priority (None: normal scheduling): a real
        # controller's cycle is real-time on a machine of its own; here, sharing the PC,
        # below the daemon's loop so that the daemon is never the one starved
        self.realtime_priority = realtime_priority
        self.teach_offset = np.asarray(teach_offset, float)
        self.teach_seconds = float(teach_seconds)
        self.frequency = frequency
        self.tau = tau
        self.state = ControllerState(np.array(initial_q, dtype=float))
        self.state.target[:] = self.state.q
        self.lock = threading.Lock()
        self.stop = threading.Event()
        self._streams: list[tuple[socket.socket, int, Recipe]] = []
        # started RTDE connections and their unparsed bytes: the controller thread's alone
        self._owned: list[list] = []
        self._started: set[socket.socket] = set()
        self._input_recipes: dict[int, Recipe] = {}
        self._servers: list[socket.socket] = []
        self.rejected = 0  # malformed packages refused
        self.faults = faults or []
        self._closed = False
        self._fired: set[int] = set()
        self._frozen: dict[str, object] | None = None

    # -- servers ----------------------------------------------------------------------

    def start(self) -> None:
        for port, handler in ((30004, self._rtde), (30003, self._script), (29999, self._dash)):
            srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            srv.bind((self.host, port))
            srv.listen(8)
            srv.settimeout(0.2)
            self._servers.append(srv)
            threading.Thread(target=self._accept, args=(srv, handler), daemon=True).start()
        threading.Thread(target=self._tick, daemon=True).start()

    def _accept(self, srv: socket.socket, handler) -> None:  # type: ignore[no-untyped-def]
        while not self.stop.is_set():
            try:
                conn, _ = srv.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            threading.Thread(target=handler, args=(conn,), daemon=True).start()

    def _dash(self, conn: socket.socket) -> None:
        conn.sendall(b"Connected: Universal Robots Dashboard Server\n")
        buf = b""
        with conn:
            while not self.stop.is_set():
                try:
                    data = conn.recv(1024)
                except OSError:
                    return
                if not data:
                    return
                buf += data
                while b"\n" in buf:
                    line, buf = buf.split(b"\n", 1)
                    cmd = line.decode(errors="replace").strip()
                    reply = self._dashboard_reply(cmd)
                    conn.sendall((reply + "\n").encode())
                    if cmd == "quit":
                        return

    def _dashboard_reply(self, cmd: str) -> str:
        """The dashboard server's answer (e-Series 5.x wording, UR's dashboard documentation)."""
        s = self.state
        with self.lock:
            if cmd == "stop":  # idempotent: ur-rtde stops its script, then sends "stop"
                s.runtime_state = STOPPED
                return "Stopped"
            if cmd == "pause":
                if s.runtime_state == PLAYING:
                    s.runtime_state = PAUSED
                    return "Pausing program"
                return "Failed to execute: pause"
            if cmd == "play":
                return "Failed to execute: play"  # no .urp program is loaded
            if cmd == "running":
                return f"Program running: {str(s.runtime_state == PLAYING).lower()}"
            if cmd == "programState":
                name = "<unnamed>"
                return {PLAYING: "PLAYING", PAUSED: "PAUSED"}.get(s.runtime_state, "STOPPED") + (
                    f" {name}"
                )
            fixed = {
                "PolyscopeVersion": "URSoftware 5.9.0.0 (Jan 01 2021)",
                "get serial number": "20185500000",
                "get robot model": "UR5",
                "is in remote control": "true",
                "robotmode": "Robotmode: RUNNING",
                "safetymode": "Safetymode: "
                + {1: "NORMAL", 3: "PROTECTIVE_STOP", 7: "SYSTEM_EMERGENCY_STOP"}.get(
                    s.safety_mode, "FAULT"
                ),
                "safetystatus": "Safetystatus: "
                + {1: "NORMAL", 3: "PROTECTIVE_STOP", 7: "SYSTEM_EMERGENCY_STOP"}.get(
                    s.safety_mode, "FAULT"
                ),
                "get loaded program": "No program loaded",
                "close popup": "closing popup",
                "close safety popup": "closing safety popup",
                "quit": "Disconnected",
            }
            if cmd in fixed:
                return fixed[cmd]
        return f"could not understand: '{cmd}'"

    def _script(self, conn: socket.socket) -> None:
        text = b""
        with conn:
            while not self.stop.is_set():
                data = conn.recv(65536)
                if not data:
                    return
                text += data
                if b"def " in text and text.rstrip().endswith(b"end"):
                    with self.lock:
                        self.state.scripts_uploaded += 1
                        self.state.watchdog_period = None  # a new program: no watchdog yet
                        self.state.busy_command = 0
                        self.state.runtime_state = PLAYING
                        self.state.int_out[0] = 1  # the script is ready for commands
                    text = b""

    def _rtde(self, conn: socket.socket) -> None:
        """The set-up of one RTDE connection; once its client sent start, the controller
        thread reads it (as a controller applies its inputs at the start of each cycle)."""
        buf = b""
        with contextlib.ExitStack() as closing:
            closing.callback(conn.close)
            while not self.stop.is_set():
                try:
                    data = conn.recv(65536)
                except OSError:
                    return
                if not data:
                    return
                buf = self._consume(conn, buf + data)
                if buf is None:
                    return
                if conn in self._started:  # the controller thread reads and closes it now
                    self._owned.append([conn, buf])
                    closing.pop_all()
                    return

    def _consume(self, conn: socket.socket, buf: bytes) -> bytes | None:
        """Handle every whole package in ``buf``; the rest, or None to drop the client."""
        while len(buf) >= 3:
            size, kind = struct.unpack(">HB", buf[:3])
            if size < 3 or len(buf) < size:
                break
            payload, buf = buf[3:size], buf[size:]
            try:
                self._handle(conn, chr(kind), payload)
            except (struct.error, UnicodeDecodeError, ValueError, KeyError) as exc:
                self.rejected += 1
                log.warning("rejected RTDE package %r (%d bytes): %s", chr(kind), len(payload), exc)
        if len(buf) >= 3 and struct.unpack(">H", buf[:2])[0] < 3:
            log.warning("rejected RTDE stream: package size below the header")
            return None  # a size below the header can never resync: drop the client
        return buf

    def _read_inputs(self) -> None:
        """The controller cycle's first step: every package its started clients sent
        since the last cycle. In the controller's own thread, so a watchdog check never
        counts the time a package waited for another thread (one that shares the GIL
        and, on a loaded machine, ran 100-180 ms late) as the client's silence."""
        for entry in list(self._owned):
            conn, buf = entry
            try:
                while True:
                    data = conn.recv(65536, socket.MSG_DONTWAIT)
                    if not data:
                        raise ConnectionError("the client closed the connection")
                    buf += data
            except BlockingIOError:
                pass
            except OSError:
                buf = None
            if buf is not None:
                try:  # an answer (to a pause, a new recipe) to a client that went away
                    buf = self._consume(conn, buf)
                except OSError:
                    buf = None
            if buf is None:
                self._owned.remove(entry)
                with self.lock:
                    self._streams = [x for x in self._streams if x[0] is not conn]
                with contextlib.suppress(OSError):
                    conn.close()
            else:
                entry[1] = buf

    def _handle(self, conn: socket.socket, kind: str, payload: bytes) -> None:
        if kind == "V":
            conn.sendall(_package("V", b"\x01"))
        elif kind not in "vOISPU":
            raise ValueError(f"unknown package type {ord(kind)}")
        elif kind == "v":
            conn.sendall(_package("v", struct.pack(">IIII", 5, 9, 0, 0)))
        elif kind == "O":
            freq = struct.unpack(">d", payload[:8])[0]
            names = [n for n in payload[8:].decode().split(",") if n]
            types = [OUTPUT_TYPES.get(n, "NOT_FOUND") for n in names]
            if any(f.kind == "not_found" for f in self.faults) and types:
                types[-1] = "NOT_FOUND"  # a controller too old for one of the names
            rid = len(self._streams) + 1
            fmt = ">B" + "".join(TYPE_FORMATS[t] for t in types if t != "NOT_FOUND")
            conn.sendall(_package("O", bytes([rid]) + ",".join(types).encode()))
            if "NOT_FOUND" not in types:
                self._pending_out = (conn, rid, Recipe(names, struct.Struct(fmt)), freq)
        elif kind == "I":
            names = [n for n in payload.decode().split(",") if n]
            types = [INPUT_TYPES.get(n, "NOT_FOUND") for n in names]
            if any(f.kind == "in_use" for f in self.faults) and "input_int_register_0" in names:
                types = [
                    "IN_USE" if n == "input_int_register_0" else t
                    for n, t in zip(names, types, strict=True)
                ]
            rid = len(self._input_recipes) + 1
            conn.sendall(_package("I", bytes([rid]) + ",".join(types).encode()))
            if "NOT_FOUND" not in types and "IN_USE" not in types:
                fmt = ">" + "".join(TYPE_FORMATS[t] for t in types)
                self._input_recipes[rid] = Recipe(names, struct.Struct(fmt))
        elif kind == "S":
            pending = getattr(self, "_pending_out", None)
            if pending is not None and pending[0] is conn:
                with self.lock:
                    self._streams.append(pending[:3])
            conn.sendall(_package("S", b"\x01"))
            self._started.add(conn)  # its set-up thread hands it to the controller thread
        elif kind == "P":
            with self.lock:
                self._streams = [s for s in self._streams if s[0] is not conn]
            conn.sendall(_package("P", b"\x01"))
        elif kind == "U" and payload:
            recipe = self._input_recipes.get(payload[0])
            if recipe is None or len(payload) - 1 != recipe.fmt.size:
                raise ValueError(f"data package for unknown recipe {payload[0]} or wrong size")
            values = recipe.fmt.unpack(payload[1:])
            flat: dict[str, object] = {}
            i = 0
            for name in recipe.names:
                n = 6 if INPUT_TYPES[name] == _V6 else 3 if INPUT_TYPES[name] == "VECTOR3D" else 1
                flat[name] = values[i] if n == 1 else values[i : i + n]
                i += n
            with self.lock:
                self.state.inputs.update(flat)
                if "input_int_register_0" in flat:  # what rtde_set_watchdog watches
                    self.state.last_kick = time.monotonic()
                    if flat["input_int_register_0"] == CMD_SERVOJ:
                        self.state.servo_commands += 1

    # -- the controller -----------------------------------------------------------------

    def _command(self) -> None:
        s = self.state
        if s.runtime_state != PLAYING:
            return
        cmd = int(s.inputs.get("input_int_register_0", 0))  # type: ignore[arg-type]
        d = [float(s.inputs.get(f"input_double_register_{i}", 0.0)) for i in range(8)]  # type: ignore[arg-type]
        if cmd == 0:
            s.busy_command = 0
            s.int_out[0] = 1
        elif cmd in REALTIME_COMMANDS:
            if cmd == CMD_SERVOJ:
                s.target[:] = d[:6]
            elif cmd == CMD_SPEEDJ:  # joint speeds: integrate the target
                s.target += np.asarray(d[:6]) / self.frequency
            s.int_out[0] = 1
        elif s.busy_command != cmd:
            s.busy_command = cmd
            done = True
            if cmd == CMD_MOVEJ:
                s.target[:] = d[:6]
                s.moving, done = True, False
            elif cmd in (CMD_SERVOSTOP, CMD_SPEEDSTOP):
                s.target[:] = s.q
            elif cmd == CMD_SET_WATCHDOG:
                s.watchdog_period = 1.0 / d[0] if d[0] > 0 else None
                s.last_kick = time.monotonic()
            elif cmd == CMD_KICK_WATCHDOG:
                s.last_kick = time.monotonic()
            elif cmd == CMD_STOP_SCRIPT:
                s.runtime_state = STOPPED
            elif cmd == CMD_TEACH_MODE:
                s.teach_from, s.teach_tick = s.q.copy(), s.ticks
            elif cmd == CMD_END_TEACH_MODE:
                s.teach_from = None
                s.target[:] = s.q
            s.int_out[0] = 2 if done else 0  # done: the client now sends 0
        elif s.moving and float(np.max(np.abs(s.q - s.target))) < 1e-3:
            s.moving = False
            s.int_out[0] = 2

    def _faults(self, t: float) -> None:
        s = self.state
        for f in self.faults:
            if f.duration > 0:
                if not f.at <= t < f.at + f.duration:
                    continue
            elif t < f.at or id(f) in self._fired:
                continue
            else:  # an instantaneous event fires once, even if a tick came late
                self._fired.add(id(f))
            if f.kind == "protective_stop":
                s.safety_status_bits = 1 << 2
                s.safety_mode = 3
            elif f.kind == "estop":
                s.safety_status_bits = 1 << 7
                s.safety_mode = 7
            elif f.kind == "stopped":
                s.runtime_state = STOPPED
            elif f.kind == "close" and not self._closed:
                self._closed = True
                for conn, _, _ in self._streams:
                    with contextlib.suppress(OSError):
                        conn.shutdown(socket.SHUT_RDWR)
                self._streams = []

    def _sending(self, t: float) -> bool:
        """False while a 'drop' fault holds the data packages back."""
        return not any(f.kind == "drop" and f.at <= t < f.at + f.duration for f in self.faults)

    def _tick(self) -> None:
        if self.realtime_priority is not None:
            from coachd.daemon.realtime import enable_realtime

            enable_realtime(self.realtime_priority, lock_memory=False)  # this thread only
        period = 1.0 / self.frequency
        alpha = 1.0 - np.exp(-period / self.tau)
        start = time.monotonic()
        while not self.stop.is_set():
            s = self.state
            due = int((time.monotonic() - start) / period)  # ticks the controller's clock owes
            if due - s.ticks > MAX_CATCH_UP:
                # the process was stopped (SIGSTOP) or starved: a controller kept running
                # meanwhile, so its clock and the plant jump over the gap in one exact step
                gap = (due - s.ticks) * period
                with self.lock:
                    s.q += (1.0 - np.exp(-gap / self.tau)) * (s.target - s.q)
                    s.ticks = due - 1
            self._read_inputs()
            self._step(period, alpha)
            remaining = start + (s.ticks + 1) * period - time.monotonic()
            if remaining > 0:
                time.sleep(remaining)

    def _step(self, period: float, alpha: float) -> None:
        """One controller tick: faults, the script's command, the plant, one package."""
        with self.lock:
            s = self.state
            s.ticks += 1
            now_t = s.ticks * period
            self._faults(now_t)
            self._command()
            if (
                s.watchdog_period is not None
                and s.runtime_state == PLAYING
                and time.monotonic() - s.last_kick > s.watchdog_period
            ):
                # the RTDE watchdog: the client went silent, the program stops
                s.runtime_state = STOPPED
                s.watchdog_expired = True
            if s.runtime_state != PLAYING or s.safety_status_bits != 1:
                s.target[:] = s.q  # nothing moves the arm without a running program
                s.teach_from = None
            elif s.teach_from is not None:  # the person's hand moves the arm
                u = min((s.ticks - s.teach_tick) * period / self.teach_seconds, 1.0)
                s.target[:] = s.teach_from + self.teach_offset * (10 - 15 * u + 6 * u * u) * u**3
            prev = s.q.copy()
            s.q += alpha * (s.target - s.q)
            s.qd[:] = (s.q - prev) / period
            streams = list(self._streams)
            snapshot = self._values(s, now_t)  # this tick's stamp with this tick's q
        if not self._sending(now_t):
            streams = []
        if any(f.kind == "delay" and f.at <= now_t < f.at + f.duration for f in self.faults):
            time.sleep(3 * period)  # each package leaves three periods late
        if any(f.kind == "freeze" and f.at <= now_t < f.at + f.duration for f in self.faults):
            snapshot = self._frozen if self._frozen is not None else snapshot
            self._frozen = snapshot
        else:
            self._frozen = None
        for conn, rid, recipe in streams:
            try:
                conn.sendall(_package("U", recipe.fmt.pack(rid, *self._pack(recipe, snapshot))))
            except OSError:
                with self.lock:
                    self._streams = [x for x in self._streams if x[0] is not conn]

    def _values(self, s: ControllerState, stamp: float) -> dict[str, object]:
        running = s.runtime_state == PLAYING
        v: dict[str, object] = {
            "timestamp": stamp,
            "actual_q": tuple(s.q),
            "actual_qd": tuple(s.qd),
            "target_q": tuple(s.target),
            "robot_mode": s.robot_mode,
            "safety_mode": s.safety_mode,
            "runtime_state": s.runtime_state,
            "safety_status_bits": s.safety_status_bits,
            "robot_status_bits": 1 | (2 if running else 0),
            "speed_scaling": 1.0,
            "target_speed_fraction": 1.0,
            "joint_mode": (253,) * 6,
        }
        for i in range(48):
            v[f"output_int_register_{i}"] = s.int_out[i]
            v[f"output_double_register_{i}"] = s.double_out[i]
        return v

    @staticmethod
    def _pack(recipe: Recipe, values: dict[str, object]) -> list[object]:
        out: list[object] = []
        for name in recipe.names:
            t = OUTPUT_TYPES[name]
            n = {"VECTOR6D": 6, "VECTOR6INT32": 6, "VECTOR6UINT32": 6, "VECTOR3D": 3}.get(t, 1)
            default: object = False if t == "BOOL" else 0.0 if "D" in t[-1:] else 0
            val = values.get(name)
            if val is None:
                val = (
                    (0.0,) * n
                    if t in ("VECTOR6D", "VECTOR3D")
                    else (0,) * n
                    if n > 1
                    else (0.0 if t == "DOUBLE" else default)
                )
            out.extend(val if n > 1 else [val])  # type: ignore[arg-type]
        return out

    def close(self) -> None:
        self.stop.set()
        for srv in self._servers:
            srv.close()


def wait_until_listening(host: str, port: int = 30004, timeout: float = 10.0) -> bool:
    """True once something accepts TCP connections on host:port (an emulator started)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        with socket.socket() as s:
            if s.connect_ex((host, port)) == 0:
                return True
        time.sleep(0.05)
    return False


def spawn(
    host: str,
    duration: float,
    faults: tuple[str, ...] = (),
    realtime_priority: int | None = None,
) -> subprocess.Popen[str]:
    """Start ``coachd emulate ur`` in its own process and wait until RTDE listens.

    ``realtime_priority``: the controller thread's SCHED_FIFO priority (where permitted).

    Its own process because ur-rtde's constructors hold the GIL while they
    connect: an emulator thread in the client's process would never answer.
    """
    cmd = [
        sys.executable,
        "-m",
        "coachd.cli",
        "emulate",
        "ur",
        "--host",
        host,
        "--duration",
        str(duration),
    ]
    for f in faults:
        cmd += ["--fault", f]
    if realtime_priority is not None:
        cmd += ["--realtime-priority", str(realtime_priority)]
    # a session of its own: whoever started it can end it with everything it started
    proc = subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True
    )
    if not wait_until_listening(host, timeout=30.0):  # a loaded machine starts Python slowly
        proc.kill()
        proc.wait()
        raise RuntimeError(f"the UR emulator did not start on {host}")
    return proc


def add_parser(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser("ur", help="Universal Robots controller (RTDE, script, dashboard)")
    p.add_argument("--host", default="127.0.0.2")
    p.add_argument("--frequency", type=float, default=500.0)
    p.add_argument("--duration", type=float, default=None, help="seconds, then exit")
    p.add_argument(
        "--fault",
        action="append",
        default=[],
        help="kind@t[+duration] (t = usr1: from the next SIGUSR1 on): " + ", ".join(FAULTS),
    )
    p.add_argument(
        "--teach-offset",
        type=float,
        nargs=6,
        default=list(TEACH_OFFSET),
        metavar="RAD",
        help="teach mode: how far the scripted hand moves each joint",
    )
    p.add_argument(
        "--teach-seconds", type=float, default=2.0, help="teach mode: over how long (min-jerk)"
    )
    p.add_argument(
        "--realtime-priority",
        type=int,
        default=None,
        metavar="N",
        help="the controller thread at SCHED_FIFO N where permitted (keep it below the daemon's)",
    )
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from coachd.tools.emulators.fri import FaultSpec

    faults = []
    on_signal: list[tuple[str, float]] = []  # kind@usr1+D: from the next SIGUSR1 on
    for text in args.fault:
        kind, _, rest = text.partition("@")
        at, _, dur = rest.partition("+")
        if kind not in FAULTS:
            raise SystemExit(f"unknown fault {kind!r}")
        if at == "usr1":
            on_signal.append((kind, float(dur) if dur else 0.0))
            continue
        faults.append(FaultSpec(kind, float(at), float(dur) if dur else 0.0))
    emu = URControllerEmulator(
        args.host,
        args.frequency,
        faults=faults,
        teach_offset=tuple(args.teach_offset),
        teach_seconds=args.teach_seconds,
        realtime_priority=args.realtime_priority,
    )

    def arm_faults(signum: int, frame: object) -> None:
        with emu.lock:
            now = emu.state.ticks / emu.frequency
            emu.faults = [*emu.faults, *(FaultSpec(k, now, d) for k, d in on_signal)]

    if on_signal:
        signal.signal(signal.SIGUSR1, arm_faults)
    ended = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):  # also when started with SIGINT ignored
        signal.signal(sig, lambda signum, frame: ended.set())
    emu.start()
    t0 = time.monotonic()
    while not ended.is_set() and (args.duration is None or time.monotonic() - t0 < args.duration):
        ended.wait(0.05)
    emu.close()
    with emu.lock:
        json.dump(
            {
                "servo_commands": emu.state.servo_commands,
                "scripts_uploaded": emu.state.scripts_uploaded,
                "final_q": emu.state.q.tolist(),
                "runtime_state": emu.state.runtime_state,
                "rejected": emu.rejected,
                "watchdog_expired": emu.state.watchdog_expired,
            },
            sys.stdout,
        )
    sys.stdout.write("\n")
    return 0


def dashboard(host: str, command: str, timeout: float = 2.0) -> str:
    """One dashboard command's reply (tests and benchmarks)."""
    with socket.create_connection((host, 29999), timeout=timeout) as conn:
        f = conn.makefile("rb")
        f.readline()  # the welcome line
        conn.sendall(command.encode() + b"\n")
        return f.readline().decode().strip()


# A daemon that, like one in serve mode, stays up in FAULT (for ``hold`` s) until its
# operator acts, then exits as ``coachd daemon`` does: the stop report as JSON, exit 3.
_HOLDING_DAEMON = r"""
import json, sys, time
from dataclasses import replace
from coachd.daemon.setup import daemon_setup
from coachd.daemon.core import Phase
from coachd.daemon.main import _stop_to_standstill
from coachd.daemon.setup import build_core, with_loop
host, hold = sys.argv[1], float(sys.argv[2])
params = {"host": host, "stale_timeout": 0.3}  # shorter than any stall, longer than a pause
setup = replace(daemon_setup("ur5-rtde"), driver_params=params)
core = build_core(with_loop(setup, max_consecutive_misses=50))
core.start()
core.arm()
core.run(5)
core.start_rollout()
core.run(until=lambda: core.phase is Phase.FAULT)
core.run(round(hold / core.config.period))
stop = _stop_to_standstill(core)
core.close()
fault = core.gate.latched.detail if core.gate.latched else None
print(json.dumps({"fault": fault, "stop": stop}))
sys.exit(3 if fault else 0)
"""


def stall_trial(
    host: str, stall: float, *, hold: float | None = None, how: str = "sigstop"
) -> dict[str, object]:
    """A daemon servoing the emulated UR5 while the controller is stopped (SIGSTOP) for
    ``stall`` s and then resumes: how the daemon ended and how the controller was left.

    ``how``: ``sigstop`` stops the whole controller (data, dashboard, script port);
    ``drop`` stops only its RTDE data packages (the controller answers otherwise).
    ``hold`` None: ``coachd daemon --mode repeat`` (exits at the fault); else the daemon
    stays up in FAULT for ``hold`` s (as in serve mode), then exits.
    """
    from coachd.launch.processes import standalone_daemon

    faults = (f"drop@usr1+{stall}",) if how == "drop" else ()
    emu = spawn(host, stall + 120.0 + (hold or 0.0), faults)  # ended by SIGTERM below
    if hold is None:
        cmd = standalone_daemon("--profile", "ur5-rtde", "--driver-param", f"host={host}")
        # about the link, not the PC: a loaded machine's pauses must not fault first
        cmd += ["--set", "loop.max_consecutive_misses=50", "--driver-param", "stale_timeout=0.3"]
    else:
        cmd = [sys.executable, "-c", _HOLDING_DAEMON, host, str(hold)]
    daemon = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline:  # the client's script runs: the daemon is up
            with contextlib.suppress(OSError):
                if dashboard(host, "programState").startswith("PLAYING"):
                    break
            time.sleep(0.1)
        time.sleep(1.0)  # arming, moving
        stalled_at = time.monotonic()
        if how == "drop":
            emu.send_signal(signal.SIGUSR1)
        else:
            emu.send_signal(signal.SIGSTOP)
            time.sleep(stall)
            emu.send_signal(signal.SIGCONT)
        out, err = daemon.communicate(timeout=stall + 40.0 + (hold or 0.0))
        # the controller has resumed and its watchdog (one period) had time to act
        time.sleep(max(0.5, stalled_at + stall + 0.5 - time.monotonic()))
        try:
            state = dashboard(host, "programState")
        except OSError as exc:
            state = f"no answer ({exc})"
        emu.send_signal(signal.SIGTERM)  # the emulator's report: what reached the controller
        emu_out, _ = emu.communicate(timeout=20.0)
    finally:
        for p in (daemon, emu):
            if p.poll() is None:
                with contextlib.suppress(OSError):
                    p.send_signal(signal.SIGCONT)
                p.kill()
                p.communicate()
    result = json.loads(out[out.index("{") :]) if "{" in out else None
    report = json.loads(emu_out)
    return {
        "stall_s": stall,
        "how": how,
        "returncode": daemon.returncode,
        "fault": None if result is None else result["fault"],
        "final_speed": None if result is None else result["stop"].get("final_speed"),
        "stop": None if result is None else result["stop"],
        "program_after": state,
        "scripts_uploaded": report["scripts_uploaded"],
        "runtime_state": report["runtime_state"],
        "stderr_tail": err[-600:],
    }
