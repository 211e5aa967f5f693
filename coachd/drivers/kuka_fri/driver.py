"""KUKA LBR over FRI: a robot-clocked driver on a UDP socket.

``configure`` binds the port; the first ``read`` waits up to
``connect_timeout`` for the robot (a :class:`DriverError` naming the port if
it never speaks). ``read`` blocks until the robot's next monitoring message
(the robot is the clock) — never longer than the read timeout, however many other datagrams
arrive — decodes and checks it. Every monitoring message is answered once,
as KUKA's client does: while the driver is not commanding, at once on
receipt; while it is, by ``write`` with this cycle's command. Only datagrams
from the robot's address count (``robot``, or else the first sender of a
valid monitoring message); the reply goes there.

Activation is allowed only in COMMANDING_ACTIVE — the Java application on
the robot starts the overlay, not us — and starts from the measured
position, so the first command never jumps. When the driver stops
commanding (a fault, a disarm), it keeps answering and continues the last
command to standstill within the motion filter's limits
(:meth:`limit_motion`), then holds there until the robot ends the overlay:
commanding the robot's IPO position instead would jump back by everything
our overlay has moved.

``codec``: ``"compiled"`` (the default) takes each steady-state monitoring
message whole in C++ (``coachd_native._fri.SessionStep``: receive, read by its
kept layout, judge, answer, the joint state — one call without the GIL) and
writes and sends each command in one more; everything else goes through the
Python session (``session.py``), which shares its registers. ``"python"`` is
the pure-Python reference of all of it. Tests hold both to the same replies,
counters and joint states.

Each datagram carries the kernel's arrival stamp (``SO_TIMESTAMPNS``): a reply's
delay is split into queued behind the daemon's earlier work, woken late, the
GIL and the cycle (:attr:`late_log`, :meth:`late_summary`).
"""

from __future__ import annotations

import errno
import logging
import math
import os
import socket
import struct
import time

import numpy as np
from numpy.typing import ArrayLike, NDArray

from coachd.drivers.base import (
    Clocking,
    Driver,
    DriverError,
    DriverFault,
    FaultKind,
    JointState,
    Lifecycle,
    LifecycleError,
)
from coachd.drivers.kuka_fri.command_template import CommandTemplate
from coachd.drivers.kuka_fri.fast_decode import MonitoringDecoder
from coachd.drivers.kuka_fri.messages import (
    Command,
    FriDecodeError,
    FriVersion,
    FriWrongMessageId,
    SessionState,
)
from coachd.drivers.kuka_fri.session import (
    R_DEFER,
    R_LAST_SEQ,
    R_LOST,
    R_PEER_IP,
    R_PEER_PORT,
    R_PENDING,
    R_PENDING_JOINTS,
    R_PENDING_REFLECTED,
    R_PENDING_SEQ,
    R_REPLY_KIND,
    R_SEND_ERRNO,
    R_SEND_NS,
    R_SENT,
    R_STEADY_LAYOUT,
    R_STEP_NS,
    R_TX_NS,
    FriSession,
)

FloatArray = NDArray[np.float64]

SO_BUSY_POLL = getattr(socket, "SO_BUSY_POLL", 46)  # Linux; not exported by every Python
SOCKET_PRIORITY = 6  # the highest SO_PRIORITY without CAP_NET_ADMIN: first in our queues
DSCP_EF = 0xB8  # IP_TOS "expedited forwarding": switches that honour DSCP send it first
_TIMEVAL = struct.Struct("@ll")
_TIMESPEC = struct.Struct("@qq")
# the kernel's receive time stamp of each datagram (Linux SO_TIMESTAMPNS = SCM_TIMESTAMPNS)
SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)
_ANCILLARY = socket.CMSG_SPACE(_TIMESPEC.size)
J_T0, J_PREV_T, J_HAVE_PREV, J_T = range(4)  # FriDriver._joint_clock (SessionStep's J_*)
# what the compiled SessionStep.receive did (coachd_native._fri's SLOW, REPLIED, ...)
_SLOW, _TAKEN, _REPLIED, _DEFERRED, _SEND_FAILED = range(5)
LATE_LOG = 4096  # replies later than one send period kept (the first ones; counted beyond)
log = logging.getLogger(__name__)


def parse_robot_address(text: str | None) -> tuple[str | None, int | None]:
    """``host`` or ``host:port`` (None: not configured)."""
    if not text:
        return None, None
    host, sep, port = text.rpartition(":")
    if not sep:
        return text, None
    try:
        return host, int(port)
    except ValueError:
        raise DriverError(f"kuka_fri: robot address {text!r}: use host or host:port") from None


def tune_socket(sock: socket.socket, busy_poll_us: int = 0) -> list[str]:
    """Set the FRI socket options; returns one note per option the system refused.

    SO_PRIORITY and DSCP EF put the datagrams first in our own queues and in
    switches that honour DSCP. Busy polling (``busy_poll_us``) spins in the NIC's
    driver instead of sleeping until the next datagram: it helps only on a NIC with
    NAPI (not on loopback) and needs CAP_NET_ADMIN above ``net.core.busy_read``.
    """
    options = [
        ("SO_PRIORITY", socket.SOL_SOCKET, socket.SO_PRIORITY, SOCKET_PRIORITY),
        ("IP_TOS", socket.IPPROTO_IP, socket.IP_TOS, DSCP_EF),
    ]
    if busy_poll_us > 0:
        options.append(("SO_BUSY_POLL", socket.SOL_SOCKET, SO_BUSY_POLL, busy_poll_us))
    notes = []
    for name, level, option, value in options:
        try:
            sock.setsockopt(level, option, value)
        except OSError as exc:
            notes.append(f"kuka_fri: socket option {name}={value} not set: {exc.strerror}")
    return notes


def _arrival(ancillary: list[tuple[int, int, bytes]], returned_ns: int) -> int:
    """When the datagram arrived on perf_counter_ns's clock (the kernel stamps it with the
    real-time clock); 0 without a stamp."""
    real = time.time_ns()
    for level, kind, payload in ancillary:
        if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS:
            sec, nsec = _TIMESPEC.unpack_from(payload)
            return min(returned_ns, returned_ns - (real - (sec * 1_000_000_000 + nsec)))
    return 0


class FriDriver(Driver):
    name = "kuka_fri"
    clocking = Clocking.ROBOT

    def __init__(
        self,
        n_joints: int = 7,
        period: float = 0.005,
        bind: str = "0.0.0.0",
        port: int = 30200,
        version: str | FriVersion = FriVersion.V1,
        timeout_periods: float = 20.0,
        connect_timeout: float = 10.0,
        robot: str | None = None,
        busy_poll_us: int = 0,
        codec: str = "compiled",
    ):
        super().__init__(n_joints, period)
        self.version = version if isinstance(version, FriVersion) else FriVersion(version)
        self.bind, self.port = bind, int(port)
        self.timeout = timeout_periods * period
        self.connect_timeout = connect_timeout
        # losing more messages in a row than a read timeout holds is a TIMEOUT anyway
        window = math.ceil(timeout_periods) + 1
        self.session = FriSession(n_joints, period=period, window=window)
        if codec not in ("compiled", "python"):
            raise DriverError(f"kuka_fri: codec {codec!r}: use compiled or python")
        self.codec = codec
        self._decoder = MonitoringDecoder(n_joints, self.version, compiled=codec == "compiled")
        self._template = CommandTemplate(n_joints, self.version)
        self._writer = None  # the compiled encoder and sender (codec "compiled")
        self._receiver = None  # ... and receiver (recvmsg with the kernel's stamp)
        # the compiled receiver's stamps: called, arrived, returned (ns), sender's IPv4, port
        self._stamps = np.zeros(5, dtype=np.int64)
        if codec == "compiled":
            from coachd_native import _fri

            self._tx = np.zeros(256 + 9 * n_joints, dtype=np.uint8)
            self._tx_joints = np.zeros(n_joints)
            self._writer = _fri.CommandWriter(
                self._tx, self._tx_joints, n_joints, self.version.framed
            )
            self._receiver = _fri.DatagramReceiver(
                np.frombuffer(self._decoder.rx, dtype=np.uint8), self._stamps
            )
        self._fd = -1
        self._checked_period: int | None = -1  # the send period last checked (-1: none yet)
        self.busy_poll_us = int(busy_poll_us)
        self.socket_notes: list[str] = []  # socket options the system refused (logged once)
        self._wait = -1.0  # the receive timeout now set on the socket (SO_RCVTIMEO), s
        self._robot_host, self._robot_port = parse_robot_address(robot)
        self._peer: tuple[str, int] | None = None  # where the robot sends from; replies go there
        self._peer_key = (-1, -1)  # ... as the compiled receiver reports it (IPv4 int, port)
        self._sock: socket.socket | None = None
        self._pending: Command | None = None
        self._prev_q = np.zeros(n_joints)
        # the joint state's clock: the monotonic origin (s), the last sample's time, whether
        # there is one, this sample's time (shared with the compiled SessionStep: J_*)
        self._joint_clock = np.zeros(4)
        self._step = None  # the compiled steady state (codec "compiled"), bound at first read
        self._bound_state: JointState | None = None
        self._rx = self._decoder.rx  # datagrams are received straight into the decoder's buffer
        self._rx_buffers = [self._rx]
        self._connecting = False
        self._silent = False  # the last read timed out: the robot is gone (for now)
        self._reported: set[FaultKind] = set()
        self.foreign = 0  # datagrams from another address than the robot's, ignored
        self.rejected = 0  # undecodable datagrams from the robot's address
        self.steady = 0  # messages the compiled steady state took whole (codec "compiled")
        self._owed = 0  # ... the last one's outcome, its bookkeeping not done yet (0: none)
        # When the last monitoring message arrived and was read, on perf_counter_ns's clock
        # (CLOCK_MONOTONIC): the receive was called (called_ns), the datagram arrived (the
        # kernel's stamp: arrival_ns; returned_ns if the system gives none), the receive
        # returned (returned_ns), the driver ran again (rx_ns: after the GIL, in Python).
        # A datagram that arrived before the call waited for the daemon (busy with the cycle
        # before); after it, for the kernel or the hypervisor to run the daemon.
        self.called_ns = 0
        self.arrival_ns = 0
        self.returned_ns = 0
        self.rx_ns = 0
        # max(arrival, called): when the daemon was waiting and the message was there — the
        # start of this cycle's own response (a message queued behind the cycle before was
        # late already: that cycle's work is counted, once, where it ran long)
        self.ready_ns = 0
        self.woke_late_ns = 0  # returned − ready: the wake-up, for the timing
        self.stepped_ns = 0  # the compiled steady step done (returned if it did not run)
        self.gil_wait_ns = 0  # rx − stepped: Python running again after the GIL
        self.tx_ns = 0  # ... and when its reply was sent
        self._period_ns = round(period * 1e9)
        # replies sent a send period or more after their message arrived: the robot's
        # sequence, arrival, called, returned, rx and tx stamps (the first LATE_LOG of them)
        self.late_log = np.zeros((LATE_LOG, 6), dtype=np.int64)
        self.late_replies = 0
        self._reply_arrival = 0  # the pending reply's message: arrival, robot's sequence
        self._reply_robot_seq = 0
        # the driver's own share of a commanding cycle: read ended, write began
        self.read_end_ns = 0
        self.write_ns = 0
        self.decoded_ns = 0  # the message decoded (before the session's logic)
        self.send_ns = 0  # the reply handed to the encoder and sendto (tx_ns: sendto returned)

    # -- lifecycle ---------------------------------------------------------------

    def limit_motion(self, velocity: ArrayLike, acceleration: ArrayLike, jerk: ArrayLike) -> None:
        """The motion filter's limits; the brake to standstill after a fault stays within them."""
        n = self.n_joints

        def per_joint(x: ArrayLike) -> FloatArray:
            return np.broadcast_to(np.asarray(x, dtype=float), (n,)).copy()

        self.session.limit_motion(per_joint(velocity), per_joint(acceleration), per_joint(jerk))

    @property
    def braking(self) -> bool:
        return self.session.braking and not self._silent

    def _on_configure(self) -> None:
        if self._robot_host is not None:
            try:
                self._robot_host = socket.gethostbyname(self._robot_host)
            except OSError as exc:
                raise DriverError(f"kuka_fri: robot address {self._robot_host!r}: {exc}") from None
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            sock.bind((self.bind, self.port))
        except OSError as exc:
            sock.close()
            raise DriverError(
                f"kuka_fri: cannot listen on {self.bind}:{self.port}: {exc}"
            ) from None
        self._tune(sock)
        try:  # the kernel stamps each datagram's arrival: a late reply is told by cause
            sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
        except OSError as exc:
            note = f"kuka_fri: socket option SO_TIMESTAMPNS not set: {exc.strerror}"
            self.socket_notes.append(note)
            log.warning(note)
        self._sock = sock
        self._fd = sock.fileno()
        self._wait = -1.0
        self._joint_clock[J_T0] = time.monotonic()
        self._connecting = True  # the first read waits up to connect_timeout for the robot

    def _tune(self, sock: socket.socket) -> None:
        """Socket options for the reply path (:func:`tune_socket`).

        The socket stays blocking with a kernel receive timeout (SO_RCVTIMEO), so a
        receive is one ``recvfrom`` system call (a Python timeout adds a ``poll`` before
        each). A signal whose handler returns restarts the kernel's wait (Python retries
        the call, PEP 475): such a read can last up to one timeout longer.
        """
        sock.settimeout(None)
        for note in tune_socket(sock, self.busy_poll_us):
            self.socket_notes.append(note)
            log.warning(note)  # configure() runs before the loop: no real time yet

    def _set_wait(self, seconds: float) -> None:
        """The kernel receive timeout; set only when it changes (one system call)."""
        if seconds == self._wait:
            return
        usec = max(1, round(seconds * 1e6))  # 0 would mean: wait forever
        assert self._sock is not None
        timeval = _TIMEVAL.pack(usec // 1_000_000, usec % 1_000_000)
        self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO, timeval)
        self._wait = seconds

    @property
    def sent(self) -> int:
        """Replies sent."""
        return int(self.session.registers[R_SENT])

    def _on_activate(self) -> None:
        s = self.session
        if s.brake is None:
            raise LifecycleError(
                "kuka_fri: no motion limits: call limit_motion() before arming, so a fault "
                "can bring the command to standstill"
            )
        if s.state != SessionState.COMMANDING_ACTIVE:
            raise LifecycleError(
                f"kuka_fri: robot session is {s.state.name}; start the FRI overlay "
                "on the robot (COMMANDING_ACTIVE) before arming"
            )
        refusal = s.refusal()
        if refusal is not None:
            raise LifecycleError(f"kuka_fri: {refusal}")
        if self.braking:
            raise LifecycleError("kuka_fri: still braking to standstill; arm again when at rest")
        s.start_commanding()
        s.registers[R_DEFER] = 1  # replies wait for write(): this cycle's command

    def _on_deactivate(self) -> None:
        self.session.stop_commanding()
        self.session.registers[R_DEFER] = 0

    def _on_shutdown(self) -> None:
        if self.late_replies:
            log.warning("%s", self.late_summary())
        if self._sock is not None:
            self._sock.close()
            self._sock = None
            self._fd = -1

    def clear_faults(self) -> None:
        super().clear_faults()
        self._reported.clear()
        self._checked_period = -1  # a wrong send period is reported again
        self.session.registers[R_STEADY_LAYOUT] = -1  # ... by the next message, in Python

    def _fault(self, kind: FaultKind, message: str) -> None:
        """Report the first fault of each kind since the last re-arm (a stream of bad
        datagrams must not grow the list without bound)."""
        if kind in self._reported:
            return
        self._reported.add(kind)
        self.report(DriverFault(kind, message, self._now()))

    # -- per cycle ---------------------------------------------------------------

    def _from_robot(self, addr: tuple[str, int]) -> bool:
        if self._robot_host is not None:
            return addr[0] == self._robot_host and (
                self._robot_port is None or addr[1] == self._robot_port
            )
        return self._peer is None or addr == self._peer

    def _bind(self, state: JointState):
        """The compiled steady state over this driver's, its session's and ``state``'s
        buffers (again if the loop hands over another state)."""
        if state is not self._bound_state:
            from coachd_native import _fri

            s, d = self.session, self._decoder
            self._step = _fri.SessionStep(
                self._receiver,
                d._native,
                self._writer,
                s.registers,
                s.clock,
                self._joint_clock,
                d._counters,
                d._measured,
                d._ipo,
                s.measured,
                s.ipo,
                s._position,
                s.target,
                s._history.reshape(-1),
                state.q,
                state.qd,
                self._prev_q,
                self.n_joints,
            )
            self._bound_state = state
        return self._step

    def _receive(self, state: JointState, first: bool = False) -> None:
        sock = self._sock
        assert sock is not None
        session = self.session
        regs = session.registers
        step = None if self._receiver is None else self._bind(state)
        if self._owed or regs[R_PENDING] or self._pending is not None:
            self._flush()  # one receive, one reply: an unsent reply goes out before the next
        wait = self.connect_timeout if first else self.timeout
        deadline = time.monotonic() + wait
        foreign, rejected = self.foreign, self.rejected
        decode = self._decoder.decode_received
        remaining = wait
        while True:
            if remaining <= 0:
                self._timed_out(wait, first, self.foreign - foreign, self.rejected - rejected)
                return
            self._set_wait(remaining)
            if step is not None:
                # recvmsg without the GIL; a steady-state message is taken whole, in C++
                k = step.receive(self._fd)
                self.rx_ns = time.perf_counter_ns()
                if k < 0:
                    if k == -errno.EINTR:  # a signal: its handler has run; wait on
                        remaining = deadline - time.monotonic()
                        continue
                    if k == -errno.EAGAIN:  # SO_RCVTIMEO ran out
                        self._timed_out(
                            wait, first, self.foreign - foreign, self.rejected - rejected
                        )
                        return
                    raise OSError(-k, os.strerror(-k))
                if k != _SLOW:  # taken whole: only what the cycle needs now
                    self._silent = False
                    state.t = self._joint_clock.item(J_T)
                    self._owed = k  # the bookkeeping: after the reply is out
                    if k != _DEFERRED:
                        self._settle()
                    return
                called, arrived, returned, host, port = self._stamps.tolist()
                n = step.last_length
                if (host, port) == self._peer_key:
                    addr = self._peer
                else:  # not the pinned robot's (or none pinned yet)
                    addr = (socket.inet_ntoa(host.to_bytes(4, "big")), port)
            else:
                called = time.perf_counter_ns()
                try:
                    n, ancillary, _, addr = sock.recvmsg_into(self._rx_buffers, _ANCILLARY)
                except (TimeoutError, BlockingIOError):  # SO_RCVTIMEO ran out (EAGAIN)
                    self._timed_out(wait, first, self.foreign - foreign, self.rejected - rejected)
                    return
                returned = self.rx_ns = time.perf_counter_ns()
                arrived = _arrival(ancillary, returned)
            if addr != self._peer and not self._from_robot(addr):
                self.foreign += 1
                remaining = deadline - time.monotonic()  # the wait is for the robot's message
                continue
            self._stamp_arrival(called, arrived, returned)
            try:
                msg = decode(n)
            except FriDecodeError as exc:
                self.rejected += 1
                kind = (
                    FaultKind.PROTOCOL
                    if isinstance(exc, FriWrongMessageId)
                    else FaultKind.DECODE_ERROR
                )
                self._fault(kind, str(exc))
                remaining = deadline - time.monotonic()
                continue  # wait for the next (good) one; the fault is latched
            self.decoded_ns = time.perf_counter_ns()
            faults = session.observe(msg)
            if not session.fresh:
                remaining = deadline - time.monotonic()
                continue  # a duplicate or out of the stream: not a new cycle
            self._silent = False
            if addr != self._peer:  # unconfigured: the first valid sender is the robot now
                self._pin(addr)
            self.health.lost_packets = session.lost_packets
            for f in faults:
                self._fault(f.kind, f.message)
            if session.send_period_ms != self._checked_period:  # once per value (and re-arm)
                self._check_period()
            reply = session.reply()  # after the faults: a fault's reply already brakes
            self._reply_arrival = self.arrival_ns
            self._reply_robot_seq = session.last_sequence
            if step is not None:
                # steady: the next message of this layout is the compiled cycle's
                steady = not faults and session.measured_fresh and not session.braking
                regs[R_STEADY_LAYOUT] = self._decoder.layout_id if steady else -1
                regs[R_REPLY_KIND] = session.steady_reply()
            if reply is not None:
                if step is not None:  # the compiled sender sends it (now or after write)
                    regs[R_PENDING] = 1
                    regs[R_PENDING_SEQ] = reply.sequence
                    regs[R_PENDING_REFLECTED] = reply.reflected
                    regs[R_PENDING_JOINTS] = reply.joint_position is not None
                    if self.lifecycle is not Lifecycle.ACTIVE:
                        self._flush()
                elif self.lifecycle is Lifecycle.ACTIVE:
                    self._pending = reply  # write() fills in this cycle's command
                else:
                    self._send(reply)
            break
        if session.measured_fresh:  # else the whole sample stays the last good message's
            clock = self._joint_clock
            t = self._now()
            state.q[:] = session.measured
            if clock[J_HAVE_PREV] and t > clock[J_PREV_T]:
                np.subtract(state.q, self._prev_q, out=state.qd)
                state.qd /= t - clock[J_PREV_T]
            self._prev_q[:] = state.q
            clock[J_PREV_T] = clock[J_T] = t
            clock[J_HAVE_PREV] = 1.0
            state.t = t

    def _settle(self) -> None:
        """The bookkeeping of a message the compiled steady state took (``_owed``: its
        outcome), once its reply is out: stamps, counts, the late-reply log."""
        k, self._owed = self._owed, 0
        regs = self.session.registers
        called, arrived, returned, _, _ = self._stamps.tolist()
        self.steady += 1
        self._stamp_arrival(called, arrived, returned)
        self.stepped_ns = stepped = int(regs[R_STEP_NS])
        self.gil_wait_ns = self.rx_ns - stepped
        self.decoded_ns = self.rx_ns
        self.health.lost_packets = int(regs[R_LOST])
        self._reply_arrival = self.arrival_ns
        self._reply_robot_seq = int(regs[R_LAST_SEQ])
        if k == _REPLIED:
            self._sent_now()
        elif k == _SEND_FAILED:
            self._send_failed()

    def _stamp_arrival(self, called: int, arrived: int, returned: int) -> None:
        self.called_ns, self.returned_ns = called, returned
        self.arrival_ns = arrived = arrived or returned  # no stamp: no wake-up measured
        self.ready_ns = ready = arrived if arrived > called else called
        self.woke_late_ns = returned - ready
        self.stepped_ns = returned  # the compiled steady step's end (else: nothing ran)
        self.gil_wait_ns = self.rx_ns - returned

    def _pin(self, addr: tuple[str, int]) -> None:
        """The robot's address: replies go there (and only its datagrams count)."""
        self._peer = addr
        ip = int.from_bytes(socket.inet_aton(addr[0]), "big")
        self._peer_key = (ip, addr[1])
        regs = self.session.registers
        regs[R_PEER_IP], regs[R_PEER_PORT] = ip, addr[1]
        if self._writer is not None:
            self._writer.set_peer(addr[0], addr[1])

    def _timed_out(self, wait: float, first: bool, foreign: int, rejected: int) -> None:
        others = ""
        if foreign or rejected:
            others = f" ({foreign} datagrams from other addresses, {rejected} undecodable)"
        message = f"no FRI message from the robot for {wait:.3f} s{others}"
        if first:
            raise DriverError(f"kuka_fri: {message} on port {self.port}")
        self._silent = True
        self._fault(FaultKind.TIMEOUT, message)

    def _check_period(self) -> None:
        ms = self._checked_period = self.session.send_period_ms
        if ms is not None and abs(ms * 1e-3 - self.period) > 1e-6:
            self._fault(
                FaultKind.PROTOCOL,
                f"the robot sends every {ms} ms, the loop runs every "
                f"{self.period * 1e3:g} ms: set loop.rate to {1000 / ms:g}"
                if ms
                else "the robot reports a send period of 0 ms",
            )

    def _now(self) -> float:
        """The robot's clock when it stamps its messages, else our receive time."""
        stamp = self.session.timestamp
        return stamp if stamp is not None else time.monotonic() - self._joint_clock[J_T0]

    def read(self, state: JointState) -> None:
        if self._sock is None:
            raise LifecycleError("kuka_fri: read before configure")
        if self._connecting:
            self._receive(state, first=True)  # a DriverError if the robot never speaks
            self._connecting = False
        else:
            self._receive(state)
        self.read_end_ns = time.perf_counter_ns()

    def _send(self, reply: Command) -> None:
        """The pure-Python reference's send (codec "python")."""
        if self._peer is None or self._sock is None:
            return
        self.send_ns = time.perf_counter_ns()
        data = self._template.encode(reply.sequence, reply.reflected, reply.joint_position)
        try:
            self._sock.sendto(data, self._peer)
        except OSError as exc:  # e.g. the network is down: the robot will miss this reply
            self._fault(FaultKind.CONNECTION_LOST, f"cannot send to {self._peer}: {exc}")
            return
        self.tx_ns = time.perf_counter_ns()
        self.session.registers[R_SENT] += 1
        self._late_check()

    def _sent_now(self) -> None:
        """The compiled sender sent the pending reply: its stamps."""
        regs = self.session.registers
        self.send_ns = int(regs[R_SEND_NS])
        self.tx_ns = int(regs[R_TX_NS])
        self._late_check()

    def _send_failed(self) -> None:
        err = int(self.session.registers[R_SEND_ERRNO])
        self._fault(
            FaultKind.CONNECTION_LOST,
            f"cannot send to {self._peer}: [Errno {err}] {os.strerror(err)}",
        )

    def _late_check(self) -> None:
        tx = self.tx_ns
        if tx - self._reply_arrival >= self._period_ns:  # late by the robot's deadline
            k = self.late_replies
            self.late_replies = k + 1
            if k < LATE_LOG:
                row = self.late_log[k]
                row[0] = self._reply_robot_seq
                row[1] = self._reply_arrival
                row[2] = self.called_ns
                row[3] = self.returned_ns
                row[4] = self.rx_ns
                row[5] = tx

    def late_summary(self, slowest: int = 10) -> str:
        """The replies sent a send period or more after their message arrived, the slowest
        ``slowest`` of them split by cause (outside real time: at shutdown, in benchmarks)."""
        n = min(self.late_replies, LATE_LOG)
        rows = self.late_log[:n]
        order = np.argsort(rows[:, 1] - rows[:, 5])[:slowest]  # the largest arrival → sent
        parts = []
        for seq, arrived, called, returned, rx, tx in rows[order].tolist():
            woken = max(arrived, called)
            parts.append(
                f"message {seq}: {(tx - arrived) / 1e3:.0f} µs = "
                f"{max(0, called - arrived) / 1e3:.0f} queued behind the daemon's work + "
                f"{(returned - woken) / 1e3:.0f} woken late + {(rx - returned) / 1e3:.0f} GIL + "
                f"{(tx - rx) / 1e3:.0f} cycle"
            )
        return (
            f"kuka_fri: {self.late_replies} replies a send period "
            f"({self._period_ns / 1e6:g} ms) or more after their message arrived; the slowest: "
            + "; ".join(parts)
        )

    def _step_sent(self, sent: int) -> None:
        """After the compiled step sent (> 0), had nothing to send (0) or failed (< 0)."""
        if self._owed:
            self._settle()
        if sent > 0:
            self._sent_now()
        elif sent < 0:
            self._send_failed()

    def _flush(self) -> None:
        step = self._step
        if step is not None:
            self._step_sent(step.flush(self._fd))
            return
        reply, self._pending = self._pending, None
        if reply is not None:
            self._send(reply)

    def write(self, q_command: FloatArray) -> None:
        self.write_ns = time.perf_counter_ns()
        step = self._step
        if step is not None:  # the command into the pending reply, and sent: one call
            self._step_sent(step.write(self._fd, q_command, self.lifecycle is Lifecycle.ACTIVE))
            return
        s = self.session
        if self.lifecycle is Lifecycle.ACTIVE:
            s.command(q_command)
            pending = self._pending
            if pending is not None and pending.joint_position is not None and s.commanding:
                pending.joint_position[:] = q_command
        self._flush()

    def advance(self) -> None:
        """Inactive cycle: the reply already went out on receipt; send anything left."""
        self._flush()
