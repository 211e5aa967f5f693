"""The message types on the bus; docs/protocol.md is generated from these declarations."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from coachd.bus.schema import BusMessageError, Dims, Field, Message

PHASES = ("disarmed", "armed", "moving_to_start", "executing", "settling", "fault")
COMMANDS = ("arm", "disarm", "start", "stop", "estop", "rearm", "guidance_on", "guidance_off")
MODES = ("ps", "coach")
EVENT_KINDS = (
    "transition",
    "fault",
    "refused",
    "policy_rejected",
    "learner_lost",
    "learner_back",
    "message_rejected",
    "info",
    "guidance",
)
SOURCES = ("keyboard", "gamepad", "voice", "teacher", "other")
# why a policy version was not used: a newer one came in the same cycle; not newer than the
# last from its learner; a correction with no roll-out executing; the preview refused it
REFUSALS = ("", "superseded", "stale", "not_executing", "unsafe")
# what the learner did with one press: credited (to the running COACH roll-out, or to the
# weights a PS roll-out ran, which the next roll-out starts from); noted (method ps: never
# applied); refused (no roll-out running); too late (it maps past the credit window)
ADVICE_OUTCOMES = ("applied", "noted", "refused", "too_late")
_BIG = 1e9


@dataclass(frozen=True)
class State(Message):
    KIND: ClassVar[str] = "state"
    DOC: ClassVar[str] = (
        "daemon → all, best effort, decimated (about 100 Hz). What the robot does now; "
        "clients and the learner map advice onto roll-out time with it."
    )
    FIELDS: ClassVar[tuple[Field, ...]] = (
        Field("phase", "str", "roll-out state machine phase", choices=PHASES),
        Field("rollout", "int", "index of the running (or last) roll-out", 0, _BIG),
        Field("executing", "bool", "true while EXECUTING or SETTLING"),
        Field("rollout_time", "float", "s since the roll-out's execution began", 0, _BIG),
        Field("sample", "int", "primitive sample index being executed", 0, _BIG),
        Field("robot_time", "float", "the driver's clock, s", -_BIG, _BIG),
        Field("version", "int", "policy version in force", 0, _BIG),
        Field("q", "array", "measured joint positions, rad", shape=("n_joints",)),
        Field("q_target", "array", "executor output, rad", shape=("n_joints",)),
        Field("q_command", "array", "after Ruckig and the gate, rad", shape=("n_joints",)),
        Field("x_task", "array", "task-space position of the target", shape=("n_task",)),
        Field("lateness_us", "float", "lateness of the last cycle, µs", 0, _BIG),
        Field("missed", "int", "missed deadlines since start", 0, _BIG),
        Field("fault", "str", "latched fault, empty when none", max_len=1024),
        Field("learner_alive", "bool", "a learner's liveliness token is present"),
        Field(
            "estops",
            "int",
            "bus e-stops applied since start (also those that found the robot already in a fault)",
            0,
            _BIG,
        ),
    )
    phase: str
    rollout: int
    executing: bool
    rollout_time: float
    sample: int
    robot_time: float
    version: int
    q: np.ndarray
    q_target: np.ndarray
    q_command: np.ndarray
    x_task: np.ndarray
    lateness_us: float
    missed: int
    fault: str
    learner_alive: bool
    estops: int = 0


@dataclass(frozen=True)
class Advice(Message):
    KIND: ClassVar[str] = "advice"
    DOC: ClassVar[str] = (
        "client → learner, reliable. One press: h ∈ {−1, 0, +1} per task axis "
        "(the profile's task axes, e.g. x, y), stamped with the client's clock when pressed."
    )
    FIELDS: ClassVar[tuple[Field, ...]] = (
        Field("h", "array", "advice per task axis", -1, 1, dtype="|i1", shape=("n_task",)),
        Field("pressed_at", "float", "client wall clock at the press, Unix s", 0, 1e11),
        Field("source", "str", "kind of client", choices=SOURCES),
    )
    h: np.ndarray
    pressed_at: float
    source: str = "other"


@dataclass(frozen=True)
class Command(Message):
    KIND: ClassVar[str] = "command"
    DOC: ClassVar[str] = (
        "operator → daemon (arm … rearm) and learner (guidance_on/off), reliable. "
        "The daemon applies it at the next cycle boundary if its state allows."
    )
    FIELDS: ClassVar[tuple[Field, ...]] = (Field("name", "str", "the command", choices=COMMANDS),)
    name: str


@dataclass(frozen=True)
class Policy(Message):
    KIND: ClassVar[str] = "policy"
    DOC: ClassVar[str] = (
        "learner → daemon, reliable. A parameter set; the daemon previews it over its "
        "whole horizon, swaps it in at a cycle boundary and answers with policy/ack."
    )
    FIELDS: ClassVar[tuple[Field, ...]] = (
        Field("version", "int", "strictly increasing per learner state", 1, _BIG),
        Field("rollout", "int", "roll-out index this parameter set is for", 0, _BIG),
        Field("mode", "str", "exploration of that roll-out", choices=MODES),
        Field("correction", "bool", "a COACH correction during the roll-out"),
        Field("weights", "array", "primitive weights", shape=("n_dims", "n_basis")),
    )
    version: int
    rollout: int
    mode: str
    correction: bool
    weights: np.ndarray


@dataclass(frozen=True)
class PolicyAck(Message):
    KIND: ClassVar[str] = "policy_ack"
    DOC: ClassVar[str] = "daemon → learner, reliable. Whether a policy version was accepted."
    FIELDS: ClassVar[tuple[Field, ...]] = (
        Field("version", "int", "the policy version answered", 0, _BIG),
        Field("accepted", "bool", "queued for execution"),
        Field("refusal", "str", "kind of refusal; empty when accepted", choices=REFUSALS),
        Field("reason", "str", "why it was refused; empty when accepted", max_len=2048),
    )
    version: int
    accepted: bool
    refusal: str = ""
    reason: str = ""


@dataclass(frozen=True)
class Rollout(Message):
    KIND: ClassVar[str] = "rollout"
    MAX_BYTES: ClassVar[int] = 64 * 1024 * 1024
    DOC: ClassVar[str] = (
        "daemon → learner, reliable. The full record of one roll-out, one row per "
        "control cycle of EXECUTING and SETTLING."
    )
    FIELDS: ClassVar[tuple[Field, ...]] = (
        Field("index", "int", "roll-out index", 0, _BIG),
        Field("completed", "bool", "false when a stop or a fault ended it early"),
        Field("period", "float", "control period, s", 1e-5, 1.0),
        Field("t", "array", "robot time, s", shape=("n",)),
        Field("version", "array", "policy version used per cycle", dtype="<i8", shape=("n",)),
        Field("settling", "array", "cycle belongs to SETTLING", dtype="|b1", shape=("n",)),
        Field("q", "array", "measured joints", shape=("n", "n_joints")),
        Field("q_target", "array", "executor output", shape=("n", "n_joints")),
        Field("q_command", "array", "command sent to the driver", shape=("n", "n_joints")),
        Field("x_task", "array", "task-space target", shape=("n", "n_task")),
        Field("lateness_ns", "array", "cycle lateness", dtype="<i8", shape=("n",)),
        Field("events", "strs", "safety events during the roll-out", max_len=1024),
    )
    index: int
    completed: bool
    period: float
    t: np.ndarray
    version: np.ndarray
    settling: np.ndarray
    q: np.ndarray
    q_target: np.ndarray
    q_command: np.ndarray
    x_task: np.ndarray
    lateness_ns: np.ndarray
    events: tuple[str, ...] = ()

    def validate(self, dims: Dims) -> None:
        n = self.t.shape[0]
        for name in ("version", "settling", "q", "q_target", "q_command", "x_task", "lateness_ns"):
            if getattr(self, name).shape[0] != n:
                raise BusMessageError(f"rollout.{name}: {getattr(self, name).shape[0]} rows, t {n}")

    @property
    def n_executed(self) -> int:
        return int(np.count_nonzero(~self.settling))


@dataclass(frozen=True)
class Event(Message):
    KIND: ClassVar[str] = "event"
    DOC: ClassVar[str] = "any process → all, reliable. Transitions, faults and refusals."
    FIELDS: ClassVar[tuple[Field, ...]] = (
        Field("kind", "str", "what happened", choices=EVENT_KINDS),
        Field("phase", "str", "daemon phase after it, or empty", max_len=32),
        Field("detail", "str", "human-readable detail", max_len=4096),
    )
    kind: str
    phase: str = ""
    detail: str = ""


@dataclass(frozen=True)
class Progress(Message):
    KIND: ClassVar[str] = "progress"
    DOC: ClassVar[str] = "learner → all, reliable. After every evaluated roll-out."
    FIELDS: ClassVar[tuple[Field, ...]] = (
        Field("rollout", "int", "roll-outs evaluated so far", 0, _BIG),
        Field("updates", "int", "Policy Search updates so far", 0, _BIG),
        Field("mode", "str", "exploration of the last roll-out", choices=MODES),
        Field("completed", "bool", "the last roll-out ran to its end"),
        Field("rollout_cost", "float", "cost of the executed roll-out (< 0: a −reward)"),
        Field("policy_cost", "float", "cost of the noise-free mean policy"),
        Field("initial_cost", "float", "cost of the initial policy"),
        Field("corrections", "int", "advice applied during the last roll-out", 0, _BIG),
        Field("guidance", "bool", "HumanGuidance for the next roll-out"),
        Field("version", "int", "latest policy version", 0, _BIG),
        Field("components", "floats", "cost components of the executed roll-out", max_len=32),
    )
    rollout: int
    updates: int
    mode: str
    completed: bool
    rollout_cost: float
    policy_cost: float
    initial_cost: float
    corrections: int
    guidance: bool
    version: int
    components: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class Observation(Message):
    KIND: ClassVar[str] = "observation"
    MAX_BYTES: ClassVar[int] = 16 * 1024
    DOC: ClassVar[str] = (
        "tracker → learner (and recorder), best effort, one per tracker frame "
        "(120 Hz from the simulation; a lab's motion-capture bridge at its camera rate). "
        "Positions of named tracked bodies, in metres in the robot's base frame, "
        "stamped with the wall clock of the frame's exposure."
    )
    FIELDS: ClassVar[tuple[Field, ...]] = (
        Field("frame", "int", "tracker frame number, increasing", 0, _BIG),
        Field("captured_at", "float", "wall clock at the frame's exposure, Unix s", 0, 1e11),
        Field("bodies", "strs", "names of the tracked bodies, one per row", max_len=64),
        Field("positions", "array", "body positions, m, robot base frame", shape=("n", 3)),
        Field("tracked", "array", "false where a body was occluded", dtype="|b1", shape=("n",)),
    )
    frame: int
    captured_at: float
    bodies: tuple[str, ...]
    positions: np.ndarray
    tracked: np.ndarray

    def validate(self, dims: Dims) -> None:
        n = len(self.bodies)
        if self.positions.shape[0] != n or self.tracked.shape[0] != n:
            raise BusMessageError(
                f"observation: {n} bodies, {self.positions.shape[0]} positions, "
                f"{self.tracked.shape[0]} tracked flags"
            )
        if len(set(self.bodies)) != n or not all(0 < len(b) <= 64 for b in self.bodies):
            raise BusMessageError("observation.bodies: names must be unique, 1–64 characters")
        if np.any(np.abs(self.positions) > 100.0):
            raise BusMessageError("observation.positions: more than 100 m from the robot")

    def position(self, body: str) -> np.ndarray | None:
        """Position of ``body``, or None when it is not in this frame or was occluded."""
        try:
            i = self.bodies.index(body)
        except ValueError:
            return None
        return self.positions[i] if bool(self.tracked[i]) else None


@dataclass(frozen=True)
class AdviceResult(Message):
    KIND: ClassVar[str] = "advice_result"
    DOC: ClassVar[str] = (
        "learner → clients, reliable. What became of one press, so that the person who "
        "pressed sees it; the client finds its press by ``pressed_at`` and ``source``."
    )
    FIELDS: ClassVar[tuple[Field, ...]] = (
        Field("pressed_at", "float", "the press's ``pressed_at``, Unix s", 0, 1e11),
        Field("source", "str", "the press's kind of client", choices=SOURCES),
        Field("outcome", "str", "what the learner did with it", choices=ADVICE_OUTCOMES),
        Field("rollout", "int", "the learner's roll-out index, -1 when none", -1, _BIG),
        Field("mode", "str", "exploration of that roll-out, empty when none", max_len=8),
        Field("detail", "str", "why, in words", max_len=256),
    )
    pressed_at: float
    source: str
    outcome: str
    rollout: int = -1
    mode: str = ""
    detail: str = ""


@dataclass(frozen=True)
class Plan(Message):
    KIND: ClassVar[str] = "plan"
    DOC: ClassVar[str] = (
        "learner → clients, reliable. The roll-out the learner has planned, sent when a "
        "client appears: one started after that roll-out's policy was published names it. "
        "Its policy versions run from ``version`` up to the next plan's."
    )
    FIELDS: ClassVar[tuple[Field, ...]] = (
        Field("version", "int", "the roll-out's first policy version", 1, _BIG),
        Field("rollout", "int", "the learner's roll-out index", 0, _BIG),
        Field("mode", "str", "exploration of that roll-out", choices=MODES),
    )
    version: int
    rollout: int
    mode: str


ALL: tuple[type[Message], ...] = (
    State,
    Advice,
    Command,
    Policy,
    PolicyAck,
    Rollout,
    Event,
    Progress,
    AdviceResult,
    Observation,
    Plan,
)


def rollout_from_record(record: Any, period: float) -> Rollout:
    """The bus form of a daemon :class:`~coachd.daemon.record.RolloutRecord`."""
    n = record.n
    return Rollout(
        index=record.index,
        completed=record.completed,
        period=period,
        t=record.t[:n],
        version=record.version[:n],
        settling=record.settling[:n],
        q=record.q[:n],
        q_target=record.q_target[:n],
        q_command=record.q_command[:n],
        x_task=record.x_task[:n],
        lateness_ns=record.lateness_ns[:n],
        events=tuple(
            f"{e.rule.value}/{e.action.value} at {e.t:.4f}: {e.detail}" for e in record.events
        ),
    )
