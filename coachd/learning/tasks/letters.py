"""Letter writing (paper §6.1): reference symbols, synthetic demonstrations, DTW error.

* Reference symbols are glyphs of the Hershey *cursive* font (shipped by the
  ``hershey-fonts`` package): a, c, l, z, 2 and V are one stroke there; m,
  p, s and U have 2–3 strokes, which we join in the font's order with
  straight segments — a pen-up move drawn as part of the path, as a person
  drawing the letter in one movement for a camera would. The path is
  resampled by arc length and normalised: centred on its bounding box and
  scaled so that its larger side is 1 (unit-less, as in the paper).
* Synthetic demonstrations are the reference with smooth, human-like
  deviations: a small random affine distortion (scale, shear, rotation), a
  low-frequency random displacement along the path, a random speed profile
  (a monotone time warp) and total duration, sampled at a camera's 30 Hz
  with 1 ‰ measurement noise. Seeded.
* Error: Euclidean distance between the executed path and the reference
  after dynamic-time-warping alignment (``dtw-python``, symmetric2 steps),
  averaged over the alignment path; both resampled by arc length to 1000
  points first, so that sampling density sets no error floor.
* Execution: the Cartesian policy's pen target goes through per-step IK of a
  drawing arm (the 3-DoF planar arm, or the UR5 drawing on a horizontal
  plane); the executed pen path is the FK of the IK solution.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import numpy as np
from numpy.typing import NDArray

from coachd.errors import ParameterError
from coachd.learning.promp import ProMP
from coachd.learning.tasks.base import CostBreakdown, Task
from coachd.learning.teachers import PathReference, path_reference
from coachd.learning.trajectory import Demonstration, Trajectory
from coachd.robots.kinematics import Kinematics
from coachd.robots.models import planar_arm_3dof, ur5

FloatArray = NDArray[np.float64]
FONT = "cursive"


@cache
def _font():  # type: ignore[no-untyped-def]
    from HersheyFonts import HersheyFonts

    font = HersheyFonts()
    font.load_default_font(FONT)
    font.normalize_rendering(1.0)
    return font


def glyph_strokes(char: str) -> list[FloatArray]:
    if len(char) != 1:
        raise ParameterError(f"one character at a time, got {char!r}")
    strokes = [np.asarray(s, dtype=float) for s in _font().strokes_for_text(char)]
    strokes = [s for s in strokes if len(s) >= 2]
    if not strokes:
        raise ParameterError(f"the {FONT} font has no glyph for {char!r}")
    return strokes


def resample_by_arc_length(path: FloatArray, n: int) -> FloatArray:
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    keep = np.concatenate([[True], seg > 1e-12])
    path = path[keep]
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])
    grid = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(grid, s, path[:, d]) for d in range(path.shape[1])], axis=1)


def reference_symbol(char: str, n_points: int = 200) -> FloatArray:
    """The normalised single-path reference of ``char``, ``(n_points, 2)``."""
    path = np.concatenate(glyph_strokes(char))  # consecutive strokes joined by straight moves
    path = resample_by_arc_length(path, n_points)
    lo, hi = path.min(axis=0), path.max(axis=0)
    return (path - (lo + hi) / 2) / np.max(hi - lo)


def join_length(char: str) -> float:
    """Length of the pen-up moves added to join the glyph's strokes (font units)."""
    st = glyph_strokes(char)
    return float(sum(np.linalg.norm(st[i + 1][0] - st[i][-1]) for i in range(len(st) - 1)))


@dataclass(frozen=True)
class DemoNoise:
    """How far a synthetic demonstrator strays (normalised units, fractions)."""

    displacement: float = 0.03  # amplitude of the smooth displacement along the path
    affine: float = 0.04  # scale/shear spread
    rotation_deg: float = 3.0
    speed: float = 0.25  # amplitude of the speed-profile warp
    duration_spread: float = 0.1
    camera_rate: float = 30.0
    measurement: float = 0.001


def synthetic_demonstration(
    reference: FloatArray,
    rng: np.random.Generator,
    duration: float,
    noise: DemoNoise | None = None,
) -> Demonstration:
    """One human-like demonstration of the reference, as a camera would record it."""
    nz = noise or DemoNoise()
    n = reference.shape[0]
    s = np.linspace(0.0, 1.0, n)
    # smooth displacement: a few low-frequency components with decaying amplitude
    disp = np.zeros((n, 2))
    for k in range(1, 5):
        amp = nz.displacement / k
        disp += amp * rng.normal(size=2) * np.sin(np.pi * k * s[:, None] + rng.uniform(0, np.pi))
    ang = np.deg2rad(rng.normal(0.0, nz.rotation_deg))
    rot = np.array([[np.cos(ang), -np.sin(ang)], [np.sin(ang), np.cos(ang)]])
    affine = rot @ (np.eye(2) + nz.affine * rng.normal(size=(2, 2)))
    path = reference @ affine.T + disp
    # time: a monotone warp of progress (a person slows in curves, speeds up on lines)
    total = duration * (1.0 + nz.duration_spread * rng.normal())
    total = max(total, 0.5 * duration)
    tau = np.linspace(0.0, 1.0, n)
    warp = tau.copy()
    for k in range(1, 4):
        warp += nz.speed / (np.pi * k * 2) * rng.normal() * np.sin(np.pi * k * tau)
    warp = np.maximum.accumulate(np.clip(warp, 0.0, 1.0))
    warp = (warp - warp[0]) / (warp[-1] - warp[0])
    t_cam = np.arange(0.0, total, 1.0 / nz.camera_rate)
    if t_cam[-1] < total:
        t_cam = np.append(t_cam, total)
    progress = np.interp(t_cam / total, tau, warp)  # fraction of the path reached at t
    xy = np.stack([np.interp(progress, s, path[:, d]) for d in range(2)], axis=1)
    xy += nz.measurement * rng.normal(size=xy.shape)
    return Demonstration(t_cam, xy)


DTW_POINTS = 1000


def dtw_error(path: FloatArray, reference: FloatArray, n_points: int = DTW_POINTS) -> float:
    """Mean Euclidean distance along the DTW alignment of ``path`` to ``reference``.

    Both are first resampled by arc length to ``n_points``: two samplings of
    one curve are a fraction of their spacing apart after alignment, so
    coarse sampling alone would set an error floor (~0.4·10⁻² at 200 points).
    """
    from dtw import dtw

    path = resample_by_arc_length(path, n_points)
    reference = resample_by_arc_length(reference, n_points)
    al = dtw(path, reference, dist_method="euclidean")
    d = np.linalg.norm(path[al.index1] - reference[al.index2], axis=1)
    return float(d.mean())


@dataclass(frozen=True)
class DrawingArm:
    """Where and with what the letters are drawn: normalised letter ↔ arm task space."""

    name: str
    kinematics: Kinematics
    centre: FloatArray  # task-space point of the letter's centre
    scale: float  # metres per normalised unit
    seed: FloatArray  # joint posture to start the IK from
    plane_z: float | None = None  # spatial arms draw on a horizontal plane

    def to_task(self, xy: FloatArray) -> FloatArray:
        pts = self.centre[:2] + self.scale * xy
        if self.plane_z is None:
            return pts
        return np.concatenate([pts, np.full((*pts.shape[:-1], 1), self.plane_z)], axis=-1)

    def to_letter(self, x: FloatArray) -> FloatArray:
        return (x[..., :2] - self.centre[:2]) / self.scale

    def execute(self, xy: FloatArray) -> tuple[FloatArray, float]:
        """Executed pen path (letter units) for pen targets ``xy``; and the worst IK residual."""
        targets = self.to_task(xy)
        q = self.seed.copy()
        out = np.empty_like(targets)
        worst = 0.0
        for i in range(targets.shape[0]):
            res = self.kinematics.ik(targets[i], q, max_iter=100, tol=1e-7)
            q = res.q
            out[i] = self.kinematics.fk(q)
            worst = max(worst, res.error)
        return self.to_letter(out), worst


def planar_drawing_arm() -> DrawingArm:
    kin = planar_arm_3dof().kinematics()
    seed = kin.ik(np.array([0.55, 0.2]), np.array([0.3, 0.6, 0.6])).q
    return DrawingArm("planar_3dof", kin, np.array([0.55, 0.2]), 0.3, seed)


def ur5_drawing_arm() -> DrawingArm:
    kin = ur5().kinematics()
    centre = np.array([0.45, 0.15, 0.2])
    seed = kin.ik(centre, np.array([0.3, -1.3, 1.6, -1.9, -1.57, 0.0])).q
    return DrawingArm("ur5", kin, centre, 0.3, seed, plane_z=float(centre[2]))


@dataclass(frozen=True)
class LetterTask(Task):
    """Draw ``char``: a Cartesian ProMP of the pen in letter units, judged by DTW error."""

    char: str
    duration: float = 3.0
    dt: float = 0.01
    n_basis: int = 30
    n_reference: int = 200
    overlap: float = 0.6  # basis width σ in units of the centre spacing (coachd.learning.basis)

    @property
    def task_axes(self) -> tuple[str, ...]:  # type: ignore[override]
        return ("x", "y")

    @property
    def reference_path(self) -> FloatArray:
        return reference_symbol(self.char, self.n_reference)

    @property
    def reference(self) -> PathReference:
        """The path in time, as the teacher expects to see it drawn (constant speed)."""
        times = np.linspace(0.0, self.duration, self.n_reference)
        return path_reference(times, self.reference_path, search_window=0.1)

    def new_policy(self) -> ProMP:
        return ProMP(
            ("x", "y"),
            duration=self.duration,
            dt=self.dt,
            n_basis=self.n_basis,
            overlap=self.overlap,
        )

    def initial_primitive(self) -> ProMP:
        raise ParameterError("a letter policy comes from demonstrations: use fit_policy()")

    def fit_policy(self, demos: list[Demonstration]) -> ProMP:
        return self.new_policy().fit(demos)

    def task_positions(self, x: FloatArray) -> FloatArray:
        return x

    def error(self, path: FloatArray) -> float:
        return dtw_error(path, self.reference_path)

    def evaluate(self, trajectory: Trajectory) -> CostBreakdown:
        err = self.error(trajectory.x)
        steps = np.zeros(trajectory.t.shape[0])
        steps[-1] = err
        return CostBreakdown(steps, {"dtw_error": steps})


def demonstrated_policy(
    task: LetterTask, n_demos: int = 5, seed: int = 0, noise: DemoNoise | None = None
) -> ProMP:
    """The letter policy a person would start from: fit to seeded synthetic demonstrations."""
    rng = np.random.default_rng(seed)
    demos = [
        synthetic_demonstration(task.reference_path, rng, task.duration, noise)
        for _ in range(n_demos)
    ]
    return task.fit_policy(demos)


def to_task_frame(policy: ProMP, arm: DrawingArm) -> ProMP:
    """The same policy in the arm's task coordinates (metres).

    The ProMP basis is normalised (Σ g = 1), so x' = c + s·x is exactly the
    policy with weights c + s·w.
    """
    out = ProMP(
        policy.layout.dims,
        duration=policy.duration,
        dt=policy.dt,
        n_basis=policy.n_basis,
        overlap=policy.overlap,
    )
    out.weights = arm.centre[: policy.n_dims, None] + arm.scale * policy.weights
    return out
