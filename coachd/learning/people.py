"""Simulated teachers that behave like people (a documented model, drawn per participant).

The older :class:`~coachd.learning.teachers.SimulatedTeacher` presses at a
fixed rate with a delay inside the learner's credit window by construction.
A person differs in ways that matter to COACH; this model keeps each one as
a parameter of a :class:`Person`, drawn for every participant from a stated
:class:`Population` and fixed before the run (never tuned to a benchmark):

============================  ==========================  ==========================================
what                          population (default)        source
============================  ==========================  ==========================================
reaction delay, median        U(0.35, 0.50) s             choice reaction time between a few keys
                                                          (Hick's law; simple visual reactions
                                                          are 0.20-0.25 s, choice 0.35-0.5 s)
reaction delay, spread        log-normal, σ_log U(.1,.2)  reaction-time distributions are
                                                          right-skewed (ex-Gaussian/log-normal)
perceptual threshold          U(1, 3) % of the workspace  position discrimination on a screen or
                              (via-point: 1-3 cm of 1 m)  in the room: a Weber fraction of a few %
                                                          of the extent watched
perception noise              σ = threshold / 2           the threshold is where a miss is seen
                                                          about 3 times out of 4 (d' ≈ 1.35)
wrong presses                 U(2, 8) % of presses        error rates of speeded two-choice tasks
repeated presses              0.2-0.3 s apart, ≤ 3        deliberate tapping, 3-5 presses a second
engagement                    U(0.7, 0.95) per episode    people skip some corrections they could
                                                          give; it falls as the task gets boring
fatigue                       U(0, 0.3) per 100 episodes  slower reactions and fewer presses over
                                                          a session (vigilance decrement)
attention lapse               U(2, 8) % of episodes       a whole movement not watched
============================  ==========================  ==========================================

Closed loop. The teacher reacts to what it sees now: every episode shows it
the effect of its earlier presses (COACH applies them at once and carries
them into the next roll-out), and it judges that, not a plan. It presses
more the larger the miss looks — perceived magnitude grows with the log of
the ratio to the threshold (Weber-Fechner): one press up to 4× the
threshold, two up to 16×, three beyond — stops once the miss is below its
threshold, and presses the other way when the arm overshoots.

The via-point person judges the miss where the task defines it: the tip as
it passes the via time, against the via point, once per episode.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from coachd.errors import ParameterError
from coachd.learning.teachers import Advice, PathReference, ViaPointReference
from coachd.validation import check_positive, check_range

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Person:
    """One simulated participant; every field is part of the documented model."""

    reaction_median: float = 0.42  # s
    reaction_log_sd: float = 0.15
    threshold: float = 0.02  # task units
    wrong_press: float = 0.05
    press_interval: float = 0.25  # s between repeated presses
    max_presses: int = 3  # per axis and look
    engagement: float = 0.85
    fatigue: float = 0.15  # per 100 episodes
    lapse: float = 0.05
    # a fixed uniform delay instead of the log-normal (benchmark conditions: "a slow person")
    delay_range: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        check_positive("reaction_median", self.reaction_median)
        check_positive("reaction_log_sd", self.reaction_log_sd, allow_zero=True)
        check_positive("threshold", self.threshold, allow_zero=True)
        check_range("wrong_press", self.wrong_press, 0.0, 1.0)
        check_positive("press_interval", self.press_interval)
        if self.max_presses < 1:
            raise ParameterError("max_presses must be >= 1")
        check_range("engagement", self.engagement, 0.0, 1.0)
        check_positive("fatigue", self.fatigue, allow_zero=True)
        check_range("lapse", self.lapse, 0.0, 1.0)
        if self.delay_range is not None and not 0 <= self.delay_range[0] <= self.delay_range[1]:
            raise ParameterError(f"delay_range must be 0 <= lo <= hi, got {self.delay_range}")

    def fatigue_factor(self, episode: int) -> float:
        return 1.0 + self.fatigue * episode / 100.0

    def draw_delay(self, rng: np.random.Generator, episode: int = 0) -> float:
        """One reaction delay (s): from seeing a miss to the press reaching the learner."""
        slow = self.fatigue_factor(episode)
        if self.delay_range is not None:
            return slow * float(rng.uniform(*self.delay_range))
        return slow * self.reaction_median * float(np.exp(self.reaction_log_sd * rng.normal()))

    def react_to_cue(self, rng: np.random.Generator, n: int) -> tuple[list[float], int]:
        """A calibration session: n cues → (delays of the right key, wrong keys)."""
        delays, wrong = [], 0
        for _ in range(n):
            if rng.random() < self.wrong_press:
                wrong += 1
            else:
                delays.append(self.draw_delay(rng))
        return delays, wrong


@dataclass(frozen=True)
class Population:
    """The distribution participants are drawn from (defaults: the table in the module doc)."""

    reaction_median: tuple[float, float] = (0.35, 0.50)
    reaction_log_sd: tuple[float, float] = (0.10, 0.20)
    threshold: tuple[float, float] = (0.01, 0.03)  # fraction of the workspace extent
    wrong_press: tuple[float, float] = (0.02, 0.08)
    press_interval: tuple[float, float] = (0.20, 0.30)
    engagement: tuple[float, float] = (0.70, 0.95)
    fatigue: tuple[float, float] = (0.0, 0.3)
    lapse: tuple[float, float] = (0.02, 0.08)

    def draw(self, rng: np.random.Generator, extent: float = 1.0) -> Person:
        """A participant; ``extent`` is the size of what they watch, in task units."""

        def u(r: tuple[float, float]) -> float:
            return float(rng.uniform(*r))

        return Person(
            reaction_median=u(self.reaction_median),
            reaction_log_sd=u(self.reaction_log_sd),
            threshold=u(self.threshold) * extent,
            wrong_press=u(self.wrong_press),
            press_interval=u(self.press_interval),
            engagement=u(self.engagement),
            fatigue=u(self.fatigue),
            lapse=u(self.lapse),
        )


def presses_for(miss: float, threshold: float, max_presses: int) -> int:
    """How many presses a miss of this size gets: 0 below threshold, then log₄ steps."""
    a = abs(miss)
    if a <= threshold:
        return 0
    if threshold <= 0:
        return max_presses
    return min(max_presses, 1 + math.floor(math.log(a / threshold, 4.0)))


class ViaPointPerson:
    """A person watching the arm pass the via point, pressing after each pass.

    Same interface as :class:`~coachd.learning.teachers.SimulatedTeacher`:
    ``begin_episode``, ``observe`` (called every sample), ``presses``,
    ``latest_delivery``. Its own seeded generator draws everything.
    """

    def __init__(self, person: Person, seed: int | None = None):
        self.person = person
        self.rng = np.random.default_rng(seed)
        self._pending: list[Advice] = []
        self._episode = 0
        self._watching = True
        self._judged = False
        self._last: tuple[float, FloatArray] | None = None
        self.presses = 0

    def react_to_cue(self, rng: np.random.Generator, n: int) -> tuple[list[float], int]:
        """This participant's calibration session (coachd advise calibrate, simulated)."""
        return self.person.react_to_cue(rng, n)

    def begin_episode(self, episode: int) -> None:
        self._episode = episode
        self._pending.clear()
        self._judged = False
        self._last = None
        self.presses = 0
        self._watching = self.rng.random() >= self.person.lapse

    def _engagement(self) -> float:
        return self.person.engagement / self.person.fatigue_factor(self._episode)

    def observe(self, t: float, x: ArrayLike, reference: object) -> Advice | None:
        if not isinstance(reference, ViaPointReference):
            raise ParameterError("ViaPointPerson needs a ViaPointReference")
        pos = np.asarray(x, dtype=float)
        if self._watching and not self._judged and t + 1e-12 >= reference.time:
            # the tip as it passes the via time (between the last two frames seen)
            seen = pos
            if self._last is not None and t > self._last[0]:
                f = (reference.time - self._last[0]) / (t - self._last[0])
                seen = self._last[1] + min(max(f, 0.0), 1.0) * (pos - self._last[1])
            self._judged = True
            self._judge(t, reference.point - seen)
        self._last = (t, pos)
        if self._pending and self._pending[0].t <= t + 1e-12:
            return self._pending.pop(0)
        return None

    def _judge(self, t: float, miss: FloatArray) -> None:
        p, rng = self.person, self.rng
        if rng.random() >= self._engagement():
            return
        perceived = miss + rng.normal(0.0, p.threshold / 2, miss.shape)
        counts = [presses_for(m, p.threshold, p.max_presses) for m in perceived]
        for k in range(max(counts, default=0)):
            h = np.array(
                [np.sign(m) if c > k else 0.0 for m, c in zip(perceived, counts, strict=True)]
            )
            flip = rng.random(h.shape) < p.wrong_press
            h = np.where(flip, -h, h)
            if not np.any(h):
                continue
            arrive = t + p.draw_delay(rng, self._episode) + k * p.press_interval
            bisect.insort(self._pending, Advice(arrive, h, t), key=lambda a: a.t)
            self.presses += int(np.count_nonzero(h))

    @property
    def latest_delivery(self) -> float:
        return self._pending[-1].t if self._pending else -math.inf


def slow_person(person: Person, delay: tuple[float, float]) -> Person:
    """The same participant with a fixed uniform reaction delay (e.g. U(0.5, 1.0) s)."""
    return replace(person, delay_range=delay, reaction_log_sd=0.0)


# Watching a letter drawn over its reference on a screen (the paper's Fig. 7) is judging a gap
# between two drawn lines: a few pixels. On a glyph some 500 px high, 1.5-5 px is 0.3-1 % of
# its size; line-offset (Vernier) thresholds are finer still, a moving pen and a curved path
# coarser. (The 1-3 % of the default population is for a point judged in the room, with no
# reference drawn.)
SCREEN_POPULATION = Population(threshold=(0.003, 0.01))


class PathPerson:
    """A person tracing a letter with their eyes while the arm draws it over the reference.

    Closed loop, like :class:`ViaPointPerson`, but all along the path: every
    look it compares the pen with the nearest reference point near the same
    progress (a person follows the letter, not the clock), perceives that
    miss with noise, and presses the sign of each axis whose miss it sees
    (0 below threshold, so it stops once the pen is on the line and presses
    the other way after an overshoot); a miss many thresholds large gets up
    to ``max_presses`` presses, ``press_interval`` apart. It looks again
    ``press_interval`` later (it taps 3-5 times a second while tracking), or
    after a burst once the burst is over. It corrects
    with the keys the paper used (two per axis); the correction it asked for
    changes the path behind the pen, so it sees its effect in the next episode.
    """

    def __init__(self, person: Person, seed: int | None = None, *, see_each_press: bool = False):
        self.person = person
        self.rng = np.random.default_rng(seed)
        # the paused path (coachd.learning.paused): after pressing, the person looks again
        # only once the press has moved the pen, one press_interval after it arrived
        self.see_each_press = see_each_press
        self._pending: list[Advice] = []
        self._episode = 0
        self._watching = True
        self._next_look = 0.0
        self.presses = 0

    def react_to_cue(self, rng: np.random.Generator, n: int) -> tuple[list[float], int]:
        return self.person.react_to_cue(rng, n)

    def begin_episode(self, episode: int) -> None:
        self._episode = episode
        self._pending.clear()
        self._next_look = 0.0
        self.presses = 0
        self._watching = self.rng.random() >= self.person.lapse

    def observe(self, t: float, x: ArrayLike, reference: object) -> Advice | None:
        if not isinstance(reference, PathReference):
            raise ParameterError("PathPerson needs a PathReference")
        times = reference.times
        if self._watching and t + 1e-12 >= self._next_look and t <= times[-1] + 1e-9:
            self._next_look = t + self.person.press_interval
            pos = np.asarray(x, dtype=float)
            span = reference.search_window * (times[-1] - times[0])
            pts = reference.points[np.abs(times - t) <= span]
            nearest = pts[np.argmin(np.sum((pts - pos) ** 2, axis=1))]
            self._judge(t, nearest - pos)
        if self._pending and self._pending[0].t <= t + 1e-12:
            return self._pending.pop(0)
        return None

    def _judge(self, t: float, miss: FloatArray) -> None:
        p, rng = self.person, self.rng
        if rng.random() >= self.person.engagement / p.fatigue_factor(self._episode):
            return
        perceived = miss + rng.normal(0.0, p.threshold / 2, miss.shape)
        counts = [presses_for(m, p.threshold, p.max_presses) for m in perceived]
        n = max(counts, default=0)
        delay = p.draw_delay(rng, self._episode)
        for k in range(n):
            h = np.array(
                [np.sign(m) if c > k else 0.0 for m, c in zip(perceived, counts, strict=True)]
            )
            h = np.where(rng.random(h.shape) < p.wrong_press, -h, h)
            if not np.any(h):
                continue
            arrive = t + delay + k * p.press_interval
            bisect.insort(self._pending, Advice(arrive, h, t), key=lambda a: a.t)
            self.presses += int(np.count_nonzero(h))
        if n > 1:  # busy pressing: the next look follows the burst
            self._next_look = t + n * p.press_interval
        if self.see_each_press and n > 0:
            self._next_look = max(self._next_look, t + delay + n * p.press_interval)

    @property
    def latest_delivery(self) -> float:
        return self._pending[-1].t if self._pending else -math.inf
