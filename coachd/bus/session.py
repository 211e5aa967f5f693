"""Zenoh session set-up and the typed send/receive ends every process uses.

Default: peer mode on loopback — the daemon listens on
``tcp/127.0.0.1:17447``, everyone else connects to it and listens on an
ephemeral loopback port; multicast scouting is off (nothing leaves the
machine), gossip over those TCP links lets clients reach the learner
directly. ``COACHD_BUS`` (or the profile) overrides the endpoint; a router
and remote endpoints go in :class:`BusConfig`.

Receiving, two shapes:

* :class:`Inbox` — a RingChannel polled with ``try_recv`` (the control loop:
  never blocks, never stalls other subscriptions);
* :class:`Mailbox` — callbacks feeding one queue the process blocks on (the
  learner and the clients: lowest latency, no polling).

Both decode with :func:`~coachd.bus.schema.decode`, refuse a sequence
number that goes back for the same sender, and log every rejection with
its reason (rate-limited, and counted).
"""

from __future__ import annotations

import json
import logging
import os
import queue
import secrets
import signal
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Generic, TypeVar

import zenoh

from coachd.bus.keys import Keys
from coachd.bus.messages import (
    Advice,
    AdviceResult,
    Command,
    Event,
    Observation,
    Plan,
    Policy,
    PolicyAck,
    Progress,
    Rollout,
    State,
)
from coachd.bus.ports import listener_owner, port_of, process_owner
from coachd.bus.schema import BusMessageError, Dims, Message, decode, encode
from coachd.bus.security import (
    BusSecurity,
    BusSecurityError,
    is_loopback,
    settings_json,
    with_scheme,
)
from coachd.errors import BusError

log = logging.getLogger("coachd.bus")
M = TypeVar("M", bound=Message)
DEFAULT_ENDPOINT = "tcp/127.0.0.1:17447"

# what must not be lost blocks the sender rather than being dropped (docs/protocol.md)
RELIABLE_KINDS = {Policy, PolicyAck, Rollout, Command, Event, Progress, Advice, AdviceResult, Plan}


# Zenoh drops a message larger than this on receipt, before anything reaches Python (its
# default is 1 GiB): the largest message is a roll-out record (Rollout.MAX_BYTES)
MAX_MESSAGE_BYTES = Rollout.MAX_BYTES + (1 << 20)


@dataclass(frozen=True)
class BusConfig:
    robot: str = "sim"
    endpoint: str = ""  # where the others connect; "" → $COACHD_BUS or DEFAULT_ENDPOINT
    listen: str = ""  # the daemon's (or router's) listener; "" → the endpoint
    mode: str = "peer"  # or "client" to go through a router
    connect: tuple[str, ...] = ()  # extra endpoints (a router, a remote daemon)
    listen_any: bool = False  # True: listen on all interfaces (a lab network; use TLS/ACL)
    lease_ms: int = 1000  # liveliness of a frozen peer expires after about this
    security: BusSecurity = field(default_factory=BusSecurity)

    @property
    def resolved_endpoint(self) -> str:
        return self.endpoint or os.environ.get("COACHD_BUS", "") or DEFAULT_ENDPOINT

    def is_hub(self, role: str) -> bool:
        """The process every other connects to: the router, or a daemon in peer mode."""
        return role == "router" or (role == "daemon" and self.mode == "peer")

    def endpoints(self, role: str) -> tuple[str, list[str], list[str]]:
        """(Zenoh mode, listen endpoints, connect endpoints) of a role."""
        sec = self.security
        tls = sec.enabled and sec.tls
        ep = with_scheme(self.resolved_endpoint, tls)
        host = "0.0.0.0" if self.listen_any else "127.0.0.1"
        own = with_scheme(self.listen, tls) if self.listen else ep.replace("127.0.0.1", host)
        if role == "router":
            return "router", [own], list(self.connect)
        if role == "daemon" and self.mode == "peer":
            return "peer", [own], list(self.connect)
        if sec.enabled or self.mode == "client" or role == "daemon":
            return "client", [], [ep, *self.connect]  # through the hub only
        return self.mode, [f"tcp/{host}:0"], [ep, *self.connect]

    def check_exposure(self, role: str) -> str | None:
        """Refuse a listener beyond loopback without TLS and ACL; the warning if insecure."""
        _, listen, _ = self.endpoints(role)
        exposed = [e for e in listen if not is_loopback(e)]
        if not exposed:
            return None
        sec = self.security
        if sec.enabled and sec.tls and sec.acl:
            return None
        what = f"the {role} would listen on {', '.join(exposed)} without TLS and access control"
        if not sec.insecure:
            raise BusSecurityError(
                f"{what}: set bus.security (see `coachd security init`), listen on loopback, "
                "or say bus.security.insecure: true"
            )
        return (
            f"INSECURE: {what} (bus.security.insecure: true) — anyone on the network can "
            "command this robot"
        )

    def zenoh_config(self, role: str) -> zenoh.Config:
        mode, listen, connect = self.endpoints(role)
        c = zenoh.Config()
        c.insert_json5("mode", json.dumps(mode))
        c.insert_json5("scouting/multicast/enabled", "false")
        c.insert_json5("scouting/gossip/enabled", "false" if self.security.enabled else "true")
        c.insert_json5("scouting/delay", "0")
        c.insert_json5("transport/link/tx/lease", str(self.lease_ms))
        c.insert_json5("transport/link/rx/max_message_size", str(MAX_MESSAGE_BYTES))
        c.insert_json5("connect/exit_on_failure", "false")
        c.insert_json5("connect/timeout_ms", "-1")
        c.insert_json5(
            "connect/retry",
            '{"period_init_ms": 100, "period_max_ms": 500, "period_increase_factor": 1.5}',
        )
        c.insert_json5("listen/endpoints", json.dumps(listen))
        c.insert_json5("connect/endpoints", json.dumps(connect))
        if self.security.enabled:
            settings = self.security.zenoh_settings(self.robot, role, self.is_hub(role))
            for key, value in settings_json(settings).items():
                c.insert_json5(key, value)
        return c


def key_for(k: Keys, cls: type[Message]) -> str:
    """The key expression each message kind travels on."""
    return {
        State: k.state,
        Advice: k.advice,
        Command: k.command,
        Policy: k.policy,
        PolicyAck: k.policy_ack,
        Rollout: k.rollout,
        Event: k.event,
        Progress: k.progress,
        AdviceResult: k.advice_result,
        Observation: k.observation,
        Plan: k.plan,
    }[cls]


def sender_id(role: str) -> str:
    return f"{role}-{socket.gethostname()}-{os.getpid()}-{secrets.token_hex(2)}"


# a genuine sender counts up by one per message: a jump this large is a forgery, and
# recording it would make every later genuine message look like a replay
MAX_SEQ_JUMP = 1 << 20


class _Decoder(Generic[M]):
    """Decode + sequence check + rejection logging, shared by both receive shapes.

    The payload's size is checked before it is copied out of Zenoh. A sequence
    number is only *recorded* by :meth:`accept`, once the message passed every
    other check (the receiver's too: a policy's preview), so a forged message
    can never make the genuine ones that follow look like replays.
    """

    def __init__(self, cls: type[M], dims: Dims, *, record_seq: bool = True):
        self.cls = cls
        self.dims = dims
        self.record_seq = record_seq  # False: the receiver calls accept() after its own checks
        self.rejected = 0
        self.last_reason = ""
        self._last_seq: dict[str, int] = {}

    def sample(self, sample: zenoh.Sample) -> M | None:
        size = len(sample.payload)
        if size > self.cls.MAX_BYTES:  # refused before any copy
            return self.reject(f"{self.cls.KIND}: {size} bytes, more than {self.cls.MAX_BYTES}")
        return self(sample.payload.to_bytes())

    def __call__(self, payload: bytes) -> M | None:
        try:
            msg = decode(self.cls, payload, self.dims)
            last = self._last_seq.get(msg.sender)
            if last is not None and msg.seq <= last:
                raise BusMessageError(
                    f"{self.cls.KIND}: seq {msg.seq} from {msg.sender} after {last} (replay)"
                )
            if last is not None and msg.seq > last + MAX_SEQ_JUMP:
                raise BusMessageError(
                    f"{self.cls.KIND}: seq {msg.seq} from {msg.sender} jumps ahead of {last}"
                )
        except BusMessageError as exc:
            return self.reject(str(exc))
        if self.record_seq:
            self.accept(msg)
        return msg

    def accept(self, msg: Message) -> None:
        """Record the sequence number of a message the receiver has taken."""
        if len(self._last_seq) > 4096 and msg.sender not in self._last_seq:
            self._last_seq.clear()  # senders come and go (a restart is a new sender): bounded
        self._last_seq[msg.sender] = max(msg.seq, self._last_seq.get(msg.sender, -1))

    def reject(self, reason: str) -> None:
        self.rejected += 1
        self.last_reason = reason
        if self.rejected <= 20 or self.rejected % 1000 == 0:
            log.warning("rejected message (%d so far): %s", self.rejected, reason)
        return None


class RateLimit:
    """Token bucket per sender: ``rate`` messages/s sustained, ``burst`` at once.

    Drops are counted, never logged per message (a flood must not become a log flood).
    """

    def __init__(self, rate: float, burst: float):
        self.rate = rate
        self.burst = burst
        self.dropped = 0
        self._buckets: dict[str, tuple[float, float]] = {}  # sender → (tokens, last time)

    def allow(self, sender: str, now: float | None = None) -> bool:
        now = time.monotonic() if now is None else now
        tokens, last = self._buckets.get(sender, (self.burst, now))
        tokens = min(self.burst, tokens + (now - last) * self.rate)
        if tokens < 1.0:
            self._buckets[sender] = (tokens, now)
            self.dropped += 1
            return False
        if len(self._buckets) > 4096 and sender not in self._buckets:
            self._buckets.clear()
        self._buckets[sender] = (tokens - 1.0, now)
        return True


class Inbox(Generic[M]):
    """Non-blocking receive end for the control loop (RingChannel + try_recv)."""

    def __init__(
        self, bus: Bus, key: str, cls: type[M], capacity: int = 64, *, record_seq: bool = True
    ):
        self._decode = _Decoder(cls, bus.dims, record_seq=record_seq)
        self._sub = bus.session.declare_subscriber(key, zenoh.handlers.RingChannel(capacity))
        self._out: list[M] = []

    def poll(self, limit: int = 64) -> list[M]:
        """What arrived since the last poll (the same list object, valid until the next poll)."""
        out = self._out
        out.clear()  # no new list per control cycle when nothing arrived
        for _ in range(limit):
            sample = self._sub.try_recv()
            if sample is None:
                break
            msg = self._decode.sample(sample)
            if msg is not None:
                out.append(msg)
        return out

    def accept(self, msg: M) -> None:
        """The receiver took ``msg`` (after its own checks): record its sequence number."""
        self._decode.accept(msg)

    @property
    def rejected(self) -> int:
        return self._decode.rejected

    @property
    def last_reason(self) -> str:
        return self._decode.last_reason


STOP_COMMANDS = ("stop", "estop")


class StopLatch:
    """The daemon's stop and e-stop inbox: counted as they arrive, never queued, never dropped.

    A callback (in Zenoh's thread) decodes each message on the stop key and
    bumps a counter; the control loop compares the counters with what it has
    seen, once per cycle, ahead of everything else. Stops are idempotent, so a
    count loses nothing that a queue would keep, and no flood on any other key
    shares this subscription. Sequence numbers are not checked: a replayed
    stop stops the robot, which is what a stop may always do.
    """

    def __init__(self, bus: Bus):
        self._decode: _Decoder[Command] = _Decoder(Command, bus.dims, record_seq=False)
        self.estops = 0
        self.stops = 0
        self.last_sender = ""
        self._sub = bus.session.declare_subscriber(bus.keys.stop, self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        msg = self._decode.sample(sample)
        if msg is None:
            return
        self.last_sender = msg.sender
        if msg.name == "estop":
            self.estops += 1
        elif msg.name == "stop":
            self.stops += 1
        else:
            self._decode.reject(f"command {msg.name!r} on the stop key (only stop, estop)")

    @property
    def rejected(self) -> int:
        return self._decode.rejected

    @property
    def last_reason(self) -> str:
        return self._decode.last_reason


class Mailbox:
    """Callback subscriptions feeding one queue; ``get`` blocks (learner, clients)."""

    def __init__(self, bus: Bus):
        self.bus = bus
        self._queue: queue.SimpleQueue[tuple[_Decoder[Any], bytes]] = queue.SimpleQueue()
        self._decoders: list[_Decoder[Any]] = []
        self._limits: dict[type[Message], RateLimit] = {}
        self._subs: list[Any] = []

    def subscribe(self, key: str, cls: type[Message], limit: RateLimit | None = None) -> None:
        dec: _Decoder[Any] = _Decoder(cls, self.bus.dims)
        self._decoders.append(dec)
        if limit is not None:
            self._limits[cls] = limit
        q = self._queue

        def on_sample(sample: zenoh.Sample) -> None:
            size = len(sample.payload)
            if size > cls.MAX_BYTES:  # refused before any copy
                dec.reject(f"{cls.KIND}: {size} bytes, more than {cls.MAX_BYTES}")
                return
            q.put((dec, sample.payload.to_bytes()))

        self._subs.append(self.bus.session.declare_subscriber(key, on_sample))

    def get(self, timeout: float) -> Message | None:
        """The next valid message, or None after ``timeout`` s with nothing valid."""
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            try:
                if left > 0:
                    dec, payload = self._queue.get(timeout=left)
                else:
                    dec, payload = self._queue.get_nowait()
            except queue.Empty:
                return None
            msg = dec(payload)
            if msg is None:
                continue
            limit = self._limits.get(dec.cls)
            if limit is not None and not limit.allow(msg.sender):
                continue  # counted in limit.dropped
            return msg

    @property
    def rate_limited(self) -> int:
        return sum(lim.dropped for lim in self._limits.values())

    @property
    def rejected(self) -> int:
        return sum(d.rejected for d in self._decoders)

    @property
    def last_reasons(self) -> list[str]:
        return [d.last_reason for d in self._decoders if d.last_reason]


class Presence:
    """Who of a role is alive, from liveliness tokens (polled, non-blocking)."""

    def __init__(self, bus: Bus, role: str):
        self._sub = bus.session.liveliness().declare_subscriber(
            bus.keys.alive_all(role), zenoh.handlers.RingChannel(64), history=True
        )
        self.members: set[str] = set()

    def poll(self) -> bool:
        """Update from pending liveliness changes; returns True if anyone changed."""
        changed = False
        while (sample := self._sub.try_recv()) is not None:
            key = str(sample.key_expr)
            if sample.kind == zenoh.SampleKind.PUT:
                changed |= key not in self.members
                self.members.add(key)
            else:
                changed |= key in self.members
                self.members.discard(key)
        return changed

    @property
    def alive(self) -> bool:
        return bool(self.members)


@dataclass
class Bus:
    """One process's Zenoh session: typed publishers with per-kind QoS, receivers, presence."""

    config: BusConfig
    role: str
    dims: Dims
    session: Any = field(init=False)
    sender: str = field(init=False)
    keys: Keys = field(init=False)

    def __post_init__(self) -> None:
        self.keys = Keys(self.config.robot)
        self.sender = sender_id(self.role)
        warning = self.config.check_exposure(self.role)
        if warning is not None:
            log.warning("%s", warning)  # at every start, in the journal
        try:
            self.session = open_session(self.config, self.role)
        except zenoh.ZError as exc:
            raise _bus_error(self.config.resolved_endpoint, self.role, exc) from None
        self._pubs: dict[type[Message], Any] = {}
        self._stop_pub: Any = None
        self._seq = 0
        self._token: Any = None

    def __enter__(self) -> Bus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        if self.session is not None:
            try:
                self.session.close()
            finally:
                self.session = None

    def key_for(self, cls: type[Message]) -> str:
        return key_for(self.keys, cls)

    def publisher(self, cls: type[Message]) -> Any:
        pub = self._pubs.get(cls)
        if pub is None:
            if cls in RELIABLE_KINDS:
                qos = {
                    "congestion_control": zenoh.CongestionControl.BLOCK,
                    "reliability": zenoh.Reliability.RELIABLE,
                }
            else:
                qos = {
                    "congestion_control": zenoh.CongestionControl.DROP,
                    "reliability": zenoh.Reliability.BEST_EFFORT,
                }
            # REAL_TIME is the stop key's alone: Zenoh serves each priority as its own
            # queue on every hop (client → router → daemon), so no flood of policies,
            # commands or advice can sit in front of an e-stop
            pri = zenoh.Priority.INTERACTIVE_HIGH if cls in (Policy, Command, Advice) else None
            if pri is not None:
                qos["priority"] = pri
            pub = self.session.declare_publisher(self.key_for(cls), **qos)
            self._pubs[cls] = pub
        return pub

    def send(self, msg: Message) -> None:
        payload = self.encode(msg)
        if isinstance(msg, Command) and msg.name in STOP_COMMANDS:
            self._stop_publisher().put(payload)  # their own key: never behind other traffic
        else:
            self.publisher(type(msg)).put(payload)

    def encode(self, msg: Message) -> bytes:
        """The wire form of ``msg`` with this session's next sequence number (for a
        sender that publishes the bytes later, from another thread: the daemon's outbox)."""
        self._seq += 1
        return encode(msg, self.sender, self._seq, time.time())

    def _stop_publisher(self) -> Any:
        if self._stop_pub is None:
            self._stop_pub = self.session.declare_publisher(
                self.keys.stop,
                congestion_control=zenoh.CongestionControl.BLOCK,
                reliability=zenoh.Reliability.RELIABLE,
                priority=zenoh.Priority.REAL_TIME,
                express=True,
            )
        return self._stop_pub

    def put_raw(self, cls: type[Message], payload: bytes) -> None:
        """Publish bytes as they are (tests and tools that probe the decoders)."""
        self.publisher(cls).put(payload)

    def inbox(self, cls: type[M], capacity: int = 64, *, record_seq: bool = True) -> Inbox[M]:
        return Inbox(self, self.key_for(cls), cls, capacity, record_seq=record_seq)

    def stop_latch(self) -> StopLatch:
        return StopLatch(self)

    def mailbox(
        self, *kinds: type[Message], limits: dict[type[Message], RateLimit] | None = None
    ) -> Mailbox:
        box = Mailbox(self)
        for cls in kinds:
            box.subscribe(self.key_for(cls), cls, (limits or {}).get(cls))
            if cls is Command:  # stop and e-stop travel on their own key
                box.subscribe(self.keys.stop, cls, (limits or {}).get(cls))
        return box

    def presence(self, role: str) -> Presence:
        return Presence(self, role)

    def announce(self) -> None:
        """Declare this process's liveliness token."""
        if self._token is None:
            self._token = self.session.liveliness().declare_token(
                self.keys.alive(self.role, self.ident)
            )

    @property
    def ident(self) -> str:
        """``<pid>-<random>``: this process in its liveliness token."""
        return self.sender.rsplit("-", 2)[-2] + "-" + self.sender.rsplit("-", 1)[-1]


def _bus_error(endpoint: str, role: str, exc: Exception) -> BusError:
    """Zenoh's error, as one line that says what to do."""
    text = str(exc)
    if "Address already in use" in text:
        port = port_of(endpoint)
        owner = listener_owner(port) if port is not None else None
        whose = f" (a socket of user {owner})" if owner else ""
        return BusError(
            f"cannot listen on {endpoint}: the port is in use{whose}, perhaps by another "
            "person's daemon; give this system its own port with --bus tcp/127.0.0.1:PORT "
            "(or $COACHD_BUS) and its own robot name with --set bus.robot=NAME"
        )
    return BusError(f"cannot open the bus as {role} on {endpoint}: {text.split(' at /')[0]}")


def others_serving(bus: Bus, wait: float) -> list[str]:
    """Other daemons' liveliness tokens for this bus's robot (seen within ``wait`` s).

    A process of this machine is named with its pid and user (``/proc``); one of
    another machine by its token.
    """
    presence = bus.presence("daemon")
    mine = bus.keys.alive("daemon", bus.ident)
    end = time.monotonic() + wait
    while True:
        presence.poll()
        others = presence.members - {mine}
        if others or time.monotonic() >= end:
            break
        time.sleep(0.02)
    who = []
    for key in sorted(others):
        ident = key.rsplit("/", 1)[-1]
        pid = ident.split("-", 1)[0]
        owner = process_owner(int(pid)) if pid.isdigit() else None
        who.append(f"pid {pid} of user {owner}" if owner else f"{ident} (another machine?)")
    return who


def open_session(config: BusConfig, role: str) -> Any:
    """``zenoh.open``, which blocks while a client's router is down — in a thread, so that
    SIGTERM still ends the process, and saying what it waits for."""
    zconfig = config.zenoh_config(role)
    mode, _, connect = config.endpoints(role)
    if mode != "client":
        return zenoh.open(zconfig)
    result: dict[str, Any] = {}

    def opener() -> None:
        try:
            result["session"] = zenoh.open(zconfig)
        except Exception as exc:  # handed to the caller's thread
            result["error"] = exc

    def give_up(signum: int, frame: object) -> None:
        log.warning("%s: stopped while waiting for the router at %s", role, ", ".join(connect))
        raise SystemExit(128 + signum)

    thread = threading.Thread(target=opener, name="zenoh-open", daemon=True)
    thread.start()
    thread.join(2.0)
    if not thread.is_alive():
        return _opened(result)
    main = threading.current_thread() is threading.main_thread()
    old = {s: signal.signal(s, give_up) for s in (signal.SIGTERM, signal.SIGINT)} if main else {}
    try:
        while thread.is_alive():
            log.warning("%s: waiting for the router at %s", role, ", ".join(connect))
            thread.join(5.0)  # signal handlers run in between: SIGTERM ends the wait
    finally:
        for signum, handler in old.items():
            signal.signal(signum, handler)
    return _opened(result)


def _opened(result: dict[str, Any]) -> Any:
    if "error" in result:
        raise result["error"]
    return result["session"]


def open_bus(config: BusConfig, role: str, dims: Dims, *, announce: bool = True) -> Bus:
    bus = Bus(config, role, dims)
    if announce:
        bus.announce()
    return bus


def wait_for(predicate: Callable[[], bool], timeout: float, poll: float = 0.01) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(poll)
    return predicate()
