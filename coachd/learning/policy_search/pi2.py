"""PI² — Policy Improvement with Path Integrals, step-based (Theodorou et al. 2010).

Per update, for roll-outs k and samples t (cost-to-go S_{k,t} = Σ_{j≥t} r_{k,j}):

1. P_{k,t} = exp(−h (S_{k,t} − min_k S)/(max_k S − min_k S)), normalised over k
   (eliteness h = 10);
2. ε_{k,t} = [θ_k]_t − θ: the exploration actually executed at step t,
   recomputed against the current mean, so reused and human-corrected
   roll-outs are handled like any other;
3. δθ_t = Σ_k P_{k,t} M_t ε_{k,t}, M_t = g_t g_tᵀ/(g_tᵀ g_t): the noise projected
   on the basis active at t (control-cost matrix R = I, no control cost term);
4. δθ_b = Σ_t (N − t) g_{t,b} δθ_{t,b} / Σ_t (N − t) g_{t,b}: per-step updates
   averaged with weights favouring early steps and the steps each basis
   function was active;
5. θ ← θ + δθ, per output dimension (one shared cost).

Exploration follows the noise schedule (Schaal's linear anneal), or, with
``adapt_exploration``, the samples — PI² with covariance matrix adaptation
(PI²-CMA, Stulp & Sigaud 2012), one covariance per output dimension over its
basis weights: Σ_d ← (1 − λ)·Σ_d + λ·Σ_k P_k ε_{k,d} ε_{k,d}ᵀ, with P_k the
episode-level eliteness of the noise-explored roll-outs (human-guided ones did
not use the noise) and ε against the current mean (for a reused sample not the
mean it explored around: measured against its own, the noise does not narrow —
bench/ball_in_cup_probes.py, variant "own"). Exploration
widens along the directions the better roll-outs took and narrows where the
best roll-outs are those nearest the mean; its eigenvalues never fall below
(the schedule's floor × the initial std)².

``adapt_from="all"`` (opt-in; ball-in-a-cup's hybrid) adapts from every sample of
the update, human-guided ones included: a guided roll-out is often the batch's best
and takes a noise-explored roll-out's place, so adapting from the explored ones alone
leaves the hybrid fewer, worse samples than Policy Search alone and its exploration
narrows later (measured: bench/ball_in_cup_probes.py, docs/benchmarks.md). A guided
sample is not a draw of the noise; it enters as a solution injected into the
estimate, weighted by its eliteness like any other. The default, ``"explored"``,
is the behaviour the via-points and letters were measured with.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from coachd.errors import ParameterError
from coachd.learning.policy_search.base import NoiseSchedule, Sample, eliteness_weights
from coachd.learning.primitive import ParameterLayout
from coachd.validation import as_finite_array, check_positive, check_range

FloatArray = NDArray[np.float64]


class PI2:
    def __init__(
        self,
        layout: ParameterLayout,
        features: ArrayLike,
        mean: ArrayLike,
        noise: NoiseSchedule,
        *,
        eliteness: float = 10.0,
        adapt_exploration: bool = False,
        adaptation_rate: float = 0.5,
        adapt_from: Literal["explored", "all"] = "explored",
    ):
        self.layout = layout
        self.features = as_finite_array("features", features, (None, layout.n_basis))
        self._mean = as_finite_array("mean", mean, (layout.size,)).copy()
        self.noise = noise
        self._std = noise.std_per_dim(len(layout.dims))
        self.eliteness = check_positive("eliteness", eliteness)
        self.adapt_exploration = bool(adapt_exploration)
        self.adaptation_rate = check_range("adaptation_rate", adaptation_rate, 0.0, 1.0)
        if adapt_from not in ("explored", "all"):
            raise ParameterError(f"adapt_from must be 'explored' or 'all', got {adapt_from!r}")
        self.adapt_from = adapt_from
        eye = np.eye(layout.n_basis)
        self._cov = np.stack([s**2 * eye for s in self._std])  # (D, B, B), used when adapting
        self._factor = np.stack([s * eye for s in self._std])  # Σ_d = F_d F_dᵀ
        g = self.features
        n = g.shape[0]
        self._g_norm2 = np.maximum(np.einsum("tb,tb->t", g, g), 1e-12)
        time_weight = (n - np.arange(n))[:, None] * g  # (N − t)·activation
        self._time_weight = time_weight / np.maximum(time_weight.sum(axis=0), 1e-12)
        self._n_updates = 0
        # updates counted for the noise schedule: each weighted by the share of its new
        # roll-outs that explored by noise (human-guided ones did not use the noise)
        self._noise_updates = 0.0

    @property
    def mean(self) -> FloatArray:
        return self._mean.copy()

    def set_mean(self, mean: ArrayLike) -> None:
        self._mean = as_finite_array("mean", mean, (self.layout.size,)).copy()

    @property
    def n_updates(self) -> int:
        return self._n_updates

    def state_arrays(self) -> dict[str, FloatArray]:
        """Everything an update changes, for a checkpoint."""
        return {
            "mean": self._mean.copy(),
            "n_updates": np.array(self._n_updates),
            "noise_updates": np.array(self._noise_updates),
            "exploration_cov": self._cov.copy(),
            "exploration_factor": self._factor.copy(),
        }

    def load_state_arrays(self, state: dict[str, FloatArray]) -> None:
        self.set_mean(state["mean"])
        self._n_updates = int(state["n_updates"])
        # checkpoints written before the schedule followed PS roll-outs: every update counted
        self._noise_updates = float(state.get("noise_updates", self._n_updates))
        if "exploration_cov" in state:  # checkpoints from before the adaptation: unadapted
            shape = self._cov.shape
            self._cov = as_finite_array("exploration_cov", state["exploration_cov"], shape).copy()
            factor = state["exploration_factor"]
            self._factor = as_finite_array("exploration_factor", factor, shape).copy()

    def exploration_std(self) -> FloatArray:
        """Per output dimension (adapting: the rms over its basis weights)."""
        if self.adapt_exploration:
            return np.sqrt(np.einsum("dbb->d", self._cov) / self.layout.n_basis)
        return self._std * self.noise.factor(self._noise_updates)

    def exploration(self, rng: np.random.Generator) -> FloatArray:
        if self.adapt_exploration:
            z = rng.standard_normal((len(self.layout.dims), self.layout.n_basis))
            return self._mean + self.layout.flatten(np.einsum("dij,dj->di", self._factor, z))
        std = np.repeat(self.exploration_std(), self.layout.n_basis)
        return self._mean + std * rng.standard_normal(self.layout.size)

    def update(self, samples: Sequence[Sample], *, exploration_share: float = 1.0) -> FloatArray:
        """New mean from the samples; ``exploration_share`` of the new ones explored by noise."""
        if len(samples) < 2:
            raise ParameterError("PI² needs at least 2 samples per update")
        check_range("exploration_share", exploration_share, 0.0, 1.0)
        n = self.features.shape[0]
        params = np.stack([s.params for s in samples])  # (K, N, P)
        if params.shape[1:] != (n, self.layout.size):
            raise ParameterError(
                f"sample params: expected ({n}, {self.layout.size}), got {params.shape[1:]}"
            )
        costs = np.stack([s.step_costs for s in samples])  # (K, N)
        cost_to_go = np.cumsum(costs[:, ::-1], axis=1)[:, ::-1]
        prob = eliteness_weights(cost_to_go, self.eliteness)  # (K, N)
        eps = self.layout.unflatten(params - self._mean)  # (K, N, D, B)
        g = self.features
        proj = np.einsum("kndb,nb->knd", eps, g) / self._g_norm2[None, :, None]
        dtheta_t = np.einsum("kn,knd,nb->ndb", prob, proj, g)  # Σ_k P M ε
        dtheta = np.einsum("ndb,nb->db", dtheta_t, self._time_weight)
        if self.adapt_exploration:
            self._adapt(samples, eps[:, 0])
        self._mean = self._mean + self.layout.flatten(dtheta)
        self._n_updates += 1
        self._noise_updates += exploration_share
        return self.mean

    def _adapt(self, samples: Sequence[Sample], eps: FloatArray) -> None:
        """Σ_d from the samples' ε (K, D, B) around the mean: the noise-explored ones, or all."""
        explored = np.array([self.adapt_from == "all" or not s.guided for s in samples])
        if explored.sum() < 2:
            return
        costs = np.array([s.total_cost for s in samples])[explored]
        p = eliteness_weights(costs[:, None], self.eliteness)[:, 0]
        e = eps[explored]
        rate = self.adaptation_rate
        self._set_cov((1 - rate) * self._cov + rate * np.einsum("k,kdi,kdj->dij", p, e, e))

    def _set_cov(self, cov: FloatArray) -> None:
        # K < B samples give a rank-deficient estimate: floor its eigenvalues (as PI-BB does)
        vals, vecs = np.linalg.eigh(0.5 * (cov + np.swapaxes(cov, 1, 2)))
        vals = np.maximum(vals, ((self.noise.floor * self._std) ** 2)[:, None])
        self._cov = np.einsum("dij,dj,dkj->dik", vecs, vals, vecs)
        self._factor = vecs * np.sqrt(vals)[:, None, :]
