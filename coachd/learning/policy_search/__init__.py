"""Policy Search updaters: samples + costs → new distribution (dmpbbo's Updater idea).

* :class:`PI2` — step-based PI² (Theodorou et al. 2010), as the paper uses it;
* :class:`PIBB` — episode-based reward-weighted averaging with covariance
  adaptation (PI-BB, Stulp & Sigaud 2012).

Both implement :class:`PolicyUpdater`, so the hybrid scheme works with either.
"""

from coachd.learning.policy_search.base import (
    NoiseSchedule,
    PolicyUpdater,
    Sample,
    best_samples,
    eliteness_weights,
)
from coachd.learning.policy_search.pi2 import PI2
from coachd.learning.policy_search.pibb import PIBB

__all__ = [
    "PI2",
    "PIBB",
    "NoiseSchedule",
    "PolicyUpdater",
    "Sample",
    "best_samples",
    "eliteness_weights",
]
