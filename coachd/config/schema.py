"""The typed schema of a profile: what each key is, its type, range and default.

Every section is a strict pydantic model that forbids unknown keys, so a typo
is an error and not a silently ignored setting. Defaults come from the
dataclasses of the libraries the values end up in (learning, bus), so such a
number is written down once; the loop's and the simulation's are stated here,
because config/ does not import the daemon or the drivers, and a test checks
they equal :class:`~coachd.daemon.core.LoopConfig`'s and
:class:`~coachd.drivers.mujoco_sim.MujocoParams`'. Checks that need more than
one key, or the robot description, live in :mod:`coachd.config.consistency`.
"""

from __future__ import annotations

from typing import Annotated, Literal

from annotated_types import Len
from pydantic import BaseModel, ConfigDict, Field

from coachd.bus.session import BusConfig
from coachd.learning.coach import CoachConfig
from coachd.learning.experiment import LearnerSettings
from coachd.learning.hybrid import HybridConfig
from coachd.learning.teachers import TeacherConfig

Finite = Annotated[float, Field(allow_inf_nan=False)]
Positive = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNegative = Annotated[float, Field(ge=0, allow_inf_nan=False)]
Probability = Annotated[float, Field(ge=0, le=1, allow_inf_nan=False)]
Vec3 = Annotated[list[Finite], Len(3, 3)]
PerJoint = Positive | Annotated[list[Positive], Len(1)]  # a scalar applies to every joint
Port = Annotated[int, Field(ge=1, le=65535)]


class Section(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, frozen=True)


class Robot(Section):
    description: str = Field(
        description="a shipped model (planar_2dof, planar_3dof, iiwa14, ur5) or a URDF path, "
        "relative to the profile file"
    )
    frame: str | None = Field(None, description="task frame (default: the shipped model's)")
    task_axes: list[Annotated[int, Field(ge=0, le=2)]] | None = Field(
        None, description="which of x, y, z the task space uses (default: the shipped model's)"
    )
    home: list[Finite] | None = Field(
        None, description="rad: where the simulation starts and reach primitives begin"
    )
    tcp: Vec3 | None = Field(
        None,
        description="m: the tool centre point (a pen's tip, a gripper's fingers) in the task "
        "frame; the task space, the workspace box and the costs then use its position",
    )


class Mujoco(Section):
    type: Literal["mujoco"]
    kp: Positive = Field(
        5000.0,
        description="N·m/rad: the simulated position servo (industrial arms track stiffly)",
    )
    kv: Positive = Field(50.0, description="N·m·s/rad: its damping (tracking lag ≈ kv/kp)")
    armature: NonNegative = Field(
        0.05, description="kg·m² added per joint (keeps light links stable)"
    )
    damping: NonNegative = Field(0.5, description="N·m·s/rad joint viscous damping")
    substeps: Annotated[int, Field(ge=1, le=100)] = Field(
        2, description="physics steps per control period"
    )
    gravity: bool = Field(True, description="simulate gravity")


class KukaFri(Section):
    type: Literal["kuka_fri"]
    bind: str = Field("0.0.0.0", description="address the robot's FRI packets arrive at")
    port: Port = Field(30200, description="UDP port set in the robot's FRI configuration")
    robot: str | None = Field(
        None,
        description="the controller's address (host or host:port); datagrams from anywhere "
        "else are ignored. Unset: the first sender of a valid FRI message",
    )
    version: Literal["1.x", "2.5", "2.7"] = Field(
        "1.x", description="FRI version of the controller (Sunrise 1.x, 2.5 or 2.7 framing)"
    )
    timeout_periods: Annotated[float, Field(ge=1, le=100)] = Field(
        20.0,
        description="robot periods without a packet before a communication fault (the "
        "robot grades the link over about 20 replies and ends commanding itself when it is "
        "bad: the driver waits that long for its verdict before calling it gone)",
    )
    connect_timeout: Positive = Field(10.0, description="s to wait for the robot's first packet")
    busy_poll_us: Annotated[int, Field(ge=0, le=1000)] = Field(
        0,
        description="µs the receive spins in the NIC driver before sleeping (SO_BUSY_POLL; "
        "a NIC with NAPI, CAP_NET_ADMIN above net.core.busy_read; 0: off)",
    )
    codec: Literal["compiled", "python"] = Field(
        "compiled",
        description="the per-message path: compiled (C++, coachd_native: the steady state's "
        "receive, decode, session and reply, and the command's encode and send) or the "
        "pure-Python reference of the same steps",
    )


class UrRtde(Section):
    type: Literal["ur_rtde"]
    host: str = Field("127.0.0.1", description="the controller's address")
    lookahead: Annotated[float, Field(ge=0.03, le=0.2)] = Field(
        0.1, description="s: servoJ look-ahead time"
    )
    gain: Annotated[float, Field(ge=100, le=2000)] = Field(
        300.0, description="servoJ proportional gain"
    )
    watchdog_hz: Positive = Field(
        10.0, description="the robot stops if commands arrive slower than this"
    )
    stale_timeout: Positive = Field(
        0.05, description="s without new RTDE data before a timeout fault"
    )
    controller: Literal["e-series", "cb3"] = Field(
        "e-series", description="sets the highest RTDE rate: 500 Hz e-Series, 125 Hz CB3"
    )


class CanMotor(Section):
    id: Annotated[int, Field(ge=1, le=0x7FF)] = Field(
        description="the motor's CAN id (its command frames' arbitration id)"
    )
    position: Positive = Field(12.5, description="±rad the drive's 16-bit position spans")
    velocity: Positive = Field(50.0, description="±rad/s of the 12-bit velocity")
    torque: Positive = Field(12.0, description="±N·m of the 12-bit torque")
    kp_max: Positive = Field(500.0, description="the drive's Kp span (12 bit)")
    kd_max: Positive = Field(5.0, description="the drive's Kd span (12 bit)")
    direction: Literal[1, -1] = Field(1, description="-1: the motor turns against the joint")
    offset: Finite = Field(0.0, description="rad: joint angle when the motor reads 0")
    kp: Annotated[float, Field(ge=0, allow_inf_nan=False)] | None = Field(
        None, description="this joint's Kp (default: the driver's)"
    )
    kd: Annotated[float, Field(ge=0, allow_inf_nan=False)] | None = Field(
        None, description="this joint's Kd (a heavier joint needs more damping)"
    )


class CanMit(Section):
    type: Literal["can_mit"]
    interface: str = Field("socketcan", description="python-can interface (virtual in tests)")
    channel: str = Field("can0", description="python-can channel (can0, a multicast group, …)")
    bitrate: Annotated[int, Field(ge=10_000, le=1_000_000)] = Field(
        1_000_000, description="bit/s of the bus"
    )
    firmware: Literal["cubemars", "damiao"] = Field(
        "cubemars", description="the reply layout (Damiao: error code and temperatures)"
    )
    kp: Annotated[float, Field(ge=0, allow_inf_nan=False)] = Field(
        100.0, description="N·m/rad while commanding"
    )
    kd: Annotated[float, Field(ge=0, allow_inf_nan=False)] = Field(2.5, description="N·m·s/rad")
    damping: Annotated[float, Field(ge=0, allow_inf_nan=False)] = Field(
        1.0, description="N·m·s/rad while not commanding (Kp = 0): the arm brakes, holds nothing"
    )
    reply_timeout: Positive = Field(0.002, description="s: a motor silent this long faults")
    max_temperature: Positive = Field(80.0, description="°C")
    connect_timeout: Positive = Field(1.0, description="s for every motor to answer at start")
    feedforward: Literal["inverse_dynamics", "none"] = Field(
        "inverse_dynamics",
        description="τ_ff: the description's RNEA torque for the planned motion, or none",
    )
    motors: Annotated[list[CanMotor], Len(1)]


Driver = Annotated[Mujoco | KukaFri | UrRtde | CanMit, Field(discriminator="type")]


class Loop(Section):
    rate: Annotated[float, Field(gt=0, le=10_000)] = Field(description="control rate, Hz")
    spin: Annotated[float, Field(ge=0, le=0.005)] = Field(
        200e-6, description="s before a deadline the loop stops sleeping and spins"
    )
    max_consecutive_misses: Annotated[int, Field(ge=1, le=1000)] = Field(
        5, description="missed deadlines in a row that fault the loop"
    )
    settle_time: Annotated[float, Field(ge=0, le=10)] = Field(
        0.2, description="s of holding the final target after a roll-out"
    )
    start_tolerance: Annotated[float, Field(gt=0, le=0.5)] = Field(
        1e-3, description="rad: at the start pose when the move there has finished"
    )
    late_threshold: Annotated[float, Field(gt=0, le=0.01)] = Field(
        100e-6, description="s: a cycle later than this counts as late"
    )
    plan_reserve: Annotated[float, Field(ge=0, le=0.01)] = Field(
        250e-6,
        description="s before the loop's sleep ends that planning in its slack stops",
    )
    realtime_priority: Annotated[int, Field(ge=1, le=99)] | None = Field(
        None, description="SCHED_FIFO priority of the loop thread (when permitted)"
    )
    lock_memory: bool = Field(False, description="mlockall (when permitted)")
    isolate_cpu: Annotated[int, Field(ge=0, le=1023)] | None = Field(
        None,
        description="pin the loop thread to this CPU and the daemon's other threads, the "
        "movable interrupts, the unbound work queues and kernel threads to the others (root "
        "for the system's part; restored at exit)",
    )
    kernel: Literal["compiled", "reference"] = Field(
        "compiled",
        description="the cycle's numbers (interpolation, Ruckig, gate, clamp): one compiled "
        "call, or the pure-Python reference",
    )
    planner: Literal["thread", "slack"] = Field(
        "thread",
        description="where the compiled planner computes a new plan: its own thread (no GIL), "
        "or the loop's slack before each deadline",
    )


class Box(Section):
    min: Vec3
    max: Vec3


class JointRange(Section):
    lower: list[Finite]
    upper: list[Finite]


class Limits(Section):
    velocity: PerJoint = Field(description="rad/s, scalar or per joint; ≤ the description's")
    acceleration: PerJoint = Field(description="rad/s²")
    jerk: PerJoint = Field(description="rad/s³")
    position: JointRange | None = Field(
        None, description="rad: narrower than the description's joint limits"
    )
    workspace: Box = Field(description="m: the tool frame stays inside this box")
    velocity_margin: Annotated[float, Field(ge=1, le=3)] = Field(
        1.2, description="the gate faults when a measured speed exceeds velocity × this"
    )


class Primitive(Section):
    type: Literal["dmp", "promp"] = Field(description="DMP or ProMP")
    space: Literal["joint", "cartesian"] = Field(
        description="joint angles, or the task frame through per-cycle IK"
    )
    orientation: Literal["free", "hold"] = Field(
        "free",
        description="cartesian: hold keeps the tool at its orientation at robot.home while the "
        "IK reaches each position (a pen upright, a cup level); free leaves it to the IK",
    )
    n_basis: Annotated[int, Field(ge=2, le=500)] = Field(
        description="basis functions per dimension"
    )
    duration: Annotated[float, Field(gt=0, le=120)] = Field(description="s")
    dt: Annotated[float, Field(gt=0, le=0.1)] = Field(
        0.01,
        description="s: the primitive's own sampling (what the learner optimises and "
        "receives); the loop plays it back at any rate ≥ 1/dt by C2 interpolation",
    )
    initial: Literal["task", "reach", "scratch", "demonstration", "skill"] = Field(
        description="task: the task's first policy (a letter's demonstration); reach: min-jerk "
        "from home by goal_offset; scratch: zero weights (a DMP springs from home to home + "
        "goal_offset, a ProMP holds home); demonstration: fitted to the demonstrations' mean; "
        "skill: the weights of a skill file (go on refining a learned skill)"
    )
    demonstrations: list[str] | None = Field(
        None,
        description="demonstration: recorded files (.csv with .json side-car, or .npz), "
        "relative to the profile file",
    )
    skill: str | None = Field(
        None,
        description="skill: a skill file (coachd skill list shows them), relative to the "
        "profile file; its primitive must match this section's type, space, n_basis and "
        "duration",
    )
    goal_offset: list[Finite] | None = Field(
        None, description="reach, scratch: goal − start (rad in joint space, m in Cartesian)"
    )


class NoTask(Section):
    kind: Literal["none"]


class ViaPoint(Section):
    kind: Literal["viapoint"]
    via_time: Positive = Field(0.3, description="s: when the tip should pass the via-point")
    via_weight: Positive = Field(1e8, description="weight of the via-point term of the cost")


class Letter(Section):
    kind: Literal["letter"]
    letter: Annotated[str, Len(1, 1)] = Field(
        "a", description="the character drawn (Hershey cursive)"
    )
    centre: Vec3 | None = Field(
        None,
        description="m: the letter's centre in the robot's base frame; a spatial arm draws on "
        "the horizontal plane through it (default: the planar_3dof arm's (0.55, 0.2))",
    )
    size: Positive = Field(0.3, description="m: the letter's larger side")


class ViaPointSpec(Section):
    time: Positive = Field(description="s after the start of the movement")
    position: Annotated[list[Finite], Len(1)] = Field(
        description="rad per joint (space joint), or m on the task axes (cartesian)"
    )
    space: Literal["joint", "cartesian"] = Field(
        "cartesian", description="joint angles, or the tool's position in the base frame"
    )
    weight: Positive = Field(1.0e4, description="cost per rad² or m² of distance² at the time")


class ViaPoints(Section):
    kind: Literal["via_points"]
    points: Annotated[list[ViaPointSpec], Len(1)] = Field(
        description="pass (or end at) each position at its time (eq. 7-8 on any arm)"
    )
    smoothness: NonNegative = Field(
        0.0, description="weight of the mean squared acceleration of the policy output"
    )
    effort: NonNegative = Field(
        0.0, description="weight of the mean squared joint torque (joint-space policies)"
    )


class AdviceOnly(Section):
    kind: Literal["advice_only"] = Field(
        description="no cost: COACH alone, the person's advice is the only signal"
    )


class BallInCup(Section):
    kind: Literal["ball_in_cup"] = Field(
        description="ball-in-a-cup (the paper's §6.2.2): a Cartesian ProMP of the rim centre, "
        "the cup held upright; the cost (eq. 9-10) from tracked ball and rim positions "
        "(`observation` messages); robot.description must be the iiwa14"
    )
    cup: Literal["big", "small"] = Field(
        "big", description="big: twice the ball's diameter; small: 1.3 times"
    )
    start: Literal["demo", "scratch"] = Field(
        "demo",
        description="demo: a synthetic kinesthetic demonstration (a swing that almost works); "
        "scratch: a policy that holds the cup still",
    )
    demo_seed: Annotated[int, Field(ge=0)] = Field(
        0, description="which synthetic demonstration (its human-like variability)"
    )
    alpha: Positive = Field(100.0, description="1/m²: the width of eq. 9's reward at the rim")
    tracker: Literal["scene", "bus"] | None = Field(
        None,
        description="who sees the ball: scene — the MuJoCo driver simulates cup, string and "
        "ball and publishes the tracker frames; bus — a motion-capture bridge publishes "
        "`observation` messages (a lab's, or `coachd emulate tracker`); default: scene with "
        "the mujoco driver, else bus",
    )


Task = Annotated[
    NoTask | ViaPoint | Letter | ViaPoints | AdviceOnly | BallInCup, Field(discriminator="kind")
]

_COACH = CoachConfig()
_TEACHER = TeacherConfig()
_LEARNER = LearnerSettings()
_HYBRID = HybridConfig()


class Coach(Section):
    error_magnitude: Positive | Annotated[list[Positive], Len(1)] = Field(
        description="e per task dimension, task units, chosen before learning (docs/learning.md: "
        "via-point 0.2 m; a letter 0.05 to refine, 0.2 to reuse another letter's policy)"
    )
    beta: Probability = Field(_COACH.beta, description="learning rate of the human feedback model")
    bias: Probability = Field(_COACH.bias, description="α = |H| + bias")
    delay_min: NonNegative = Field(
        _COACH.delay_min, description="s: youngest sample a correction is credited to"
    )
    delay_max: Positive = Field(_COACH.delay_max, description="s: oldest one")
    delay_window: Literal["online", "fixed"] = Field(
        _LEARNER.delay_window,
        description="online: estimated from the roll-outs, starting from delay_min-max; "
        "fixed: delay_min-max as given (coachd learner --person uses a calibration)",
    )
    max_alpha: Annotated[float, Field(ge=1e-6, le=10)] = Field(
        _COACH.max_alpha, description="upper bound of α"
    )
    credit_at_press: Annotated[float, Field(ge=0, le=10)] = Field(
        _COACH.credit_at_press,
        description="weight of the basis functions active when a press arrives, added to the "
        "reaction window's (which sums to 1): the correction reaches the pen and the path still "
        "to be drawn, as well as what the person saw (docs/learning.md); 0: the window only",
    )


class Learner(Section):
    method: Literal["hybrid", "ps", "coach"] = Field(
        "hybrid", description="hybrid: Algorithm 4; ps: PI² alone; coach: COACH alone"
    )
    updater: Literal["pi2", "pibb"] = Field(
        _LEARNER.updater, description="Policy Search update rule"
    )
    exploration_std: Positive = Field(
        _LEARNER.exploration_std,
        description="exploration noise, primitive output units × weight scale",
    )
    anneal_updates: Annotated[int, Field(ge=1)] = Field(
        _LEARNER.anneal_updates, description="updates over which exploration decays"
    )
    exploration: Literal["anneal", "adapt"] = Field(
        _LEARNER.exploration,
        description="PI²'s exploration: anneal — decays over anneal_updates; adapt — follows "
        "the roll-outs (covariance adaptation, PI²-CMA)",
    )
    eliteness: Positive = Field(_LEARNER.eliteness, description="PI² temperature (h)")
    rollouts_per_update: Annotated[int, Field(ge=2, le=1000)] = Field(
        _HYBRID.rollouts_per_update, description="K: roll-outs per PS update, reused ones included"
    )
    reuse: Annotated[int, Field(ge=0)] = Field(
        _HYBRID.reuse, description="best roll-outs carried into the next update"
    )
    coach: Coach


class Teacher(Section):
    feedback_probability: Probability = Field(
        _TEACHER.feedback_probability, description="p₀: chance of correcting a seen error"
    )
    probability_decay: NonNegative = Field(_TEACHER.probability_decay, description="λ per episode")
    delay_min: NonNegative = Field(_TEACHER.delay_min, description="s: reaction delay, shortest")
    delay_max: NonNegative = Field(_TEACHER.delay_max, description="s: longest")
    dead_band: NonNegative = Field(
        _TEACHER.dead_band, description="task units: errors below are not corrected"
    )
    wrong_sign_probability: Probability = Field(
        _TEACHER.wrong_sign_probability, description="per axis: a press in the wrong direction"
    )
    judge_interval: Positive = Field(
        _TEACHER.judge_interval, description="s between looks (a key press takes ~50 ms)"
    )


_BUS = BusConfig()


class BusSecuritySection(Section):
    credentials: str = Field(
        "", description="folder written by `coachd security init` (empty: no bus security)"
    )
    usrpwd: bool = Field(True, description="Zenoh user/password authentication per identity")
    tls: bool = Field(True, description="TLS with mutual (certificate) authentication")
    acl: bool = Field(True, description="access control on the hub (router or daemon)")
    robots: list[Annotated[str, Field(pattern=r"^[A-Za-z0-9_-]+$")]] = Field(
        default_factory=list, description="more robots a router serves (key prefixes)"
    )
    insecure: bool = Field(
        False,
        description="allow listening beyond loopback without TLS and ACL (logged at every start)",
    )


class Bus(Section):
    robot: Annotated[str, Field(pattern=r"^[A-Za-z0-9_-]+$")] = Field(
        description="the key prefix: coachd/<robot>/…"
    )
    endpoint: str = Field(
        _BUS.endpoint,
        description="where the processes connect (the daemon, or a router); "
        "empty: $COACHD_BUS or the default",
    )
    listen: str = Field(
        _BUS.listen, description="the daemon's (or router's) own listener; empty: the endpoint"
    )
    mode: Literal["peer", "client"] = Field("peer", description="peer, or client of a Zenoh router")
    connect: list[str] = Field(default_factory=list, description="a router, a remote daemon")
    listen_any: bool = Field(
        _BUS.listen_any,
        description="listen on every interface (a lab network: use TLS and access control)",
    )
    lease_ms: Annotated[int, Field(ge=100, le=60_000)] = Field(
        _BUS.lease_ms, description="a frozen peer's liveliness expires after about this"
    )
    security: BusSecuritySection = BusSecuritySection()


class Telemetry(Section):
    state_rate: Annotated[float, Field(gt=0, le=1000)] = Field(
        100.0, description="Hz of the daemon's state messages (a divisor of the loop rate)"
    )
    save: str | None = Field(None, description="coachd record: .rrd file (default: none)")
    viewer: bool = Field(False, description="coachd record: spawn the native Rerun viewer")
    connect: str | None = Field(None, description="coachd record: a running viewer's URL")


class Profile(Section):
    description: str = ""
    robot: Robot
    driver: Driver
    loop: Loop
    limits: Limits
    primitive: Primitive
    task: Task
    learner: Learner
    teacher: Teacher = Teacher()
    bus: Bus
    telemetry: Telemetry = Telemetry()
