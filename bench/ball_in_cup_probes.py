"""Probes of why the interactive methods are not faster on ball-in-a-cup (docs/benchmarks.md).

Each variant changes one rule of the learning core *inside this process only*
(the shipped code is unchanged) and runs the benchmark's own
``run_ball_in_cup`` with the daemon's preview, printing one JSON line per run:

* ``base``: the shipped rules, for comparison;
* ``trace``: the shipped rules, with PI²-CMA's exploration std after every update;
* ``own``: PI²-CMA's covariance from each noise-explored sample's noise around the
  mean *it* explored around (a reused sample's older mean), not the current mean —
  tests whether the mean's jumps toward guided roll-outs widen the hybrid's exploration;
* ``all``: PI²-CMA's covariance from every sample, the guided ones included;
* ``approve``: a guided roll-out the person watched without a correction, no worse
  than every sample PI² holds, keeps guidance on (silence as approval, as COACH alone).

``uv run python bench/ball_in_cup_probes.py VARIANT METHOD START CUP ROLLOUTS SEEDS``,
e.g. ``... own hybrid demo big 60 0,1,2,3,4,5,6,7,8,9``.
"""

from __future__ import annotations

import json
import sys

import numpy as np

import coachd.learning.ball_in_cup as bic
from coachd.daemon.dry_run import DaemonPreview
from coachd.learning import hybrid as hy
from coachd.learning.policy_search import pi2 as pi2mod
from coachd.learning.policy_search.base import eliteness_weights
from coachd.learning.tasks.ball_in_cup import BallInCupTask

STDS: list[list[float]] = []


def _own(self, samples, eps) -> None:  # type: ignore[no-untyped-def]
    explored = np.array([not s.guided for s in samples])
    if explored.sum() < 2:
        return
    here = self._here
    pairs = zip(samples, here, strict=True)
    e = np.stack([self.layout.unflatten(s.params[0] - o) for s, o in pairs])
    costs = np.array([s.total_cost for s in samples])[explored]
    p = eliteness_weights(costs[:, None], self.eliteness)[:, 0]
    r = self.adaptation_rate
    cov = np.einsum("k,kdi,kdj->dij", p, e[explored], e[explored])
    self._set_cov((1 - r) * self._cov + r * cov)


def _all(self, samples, eps) -> None:  # type: ignore[no-untyped-def]
    costs = np.array([s.total_cost for s in samples])
    p = eliteness_weights(costs[:, None], self.eliteness)[:, 0]
    r = self.adaptation_rate
    self._set_cov((1 - r) * self._cov + r * np.einsum("k,kdi,kdj->dij", p, eps, eps))


def install(variant: str) -> None:
    update = pi2mod.PI2.update

    def traced(self, samples, **kw):  # type: ignore[no-untyped-def]
        origins = getattr(self, "_origin", {})
        self._here = [origins.get(s.params[0].tobytes(), self.mean) for s in samples]
        out = update(self, samples, **kw)
        self._origin = {s.params[0].tobytes(): o for s, o in zip(samples, self._here, strict=True)}
        STDS.append(self.exploration_std().round(5).tolist())
        return out

    pi2mod.PI2.update = traced
    if variant == "own":
        pi2mod.PI2._adapt = _own
    elif variant == "all":
        pi2mod.PI2._adapt = _all
    elif variant == "approve":
        finish = hy.HybridLearner.finish

        def approving(self, sample, *, advice_used, final_weights=None):  # type: ignore[no-untyped-def]
            known = [s.total_cost for s in self._batch + self._reused]
            done = finish(self, sample, advice_used=advice_used, final_weights=final_weights)
            silent = sample.guided and not advice_used
            best = not known or sample.total_cost <= min(known)
            if silent and best and self.config.human_guidance and not self.guidance_suspended:
                self.human_guidance = True
            return done

        hy.HybridLearner.finish = approving
    elif variant not in ("base", "trace"):
        raise SystemExit(f"unknown variant {variant!r}")


def main() -> None:
    variant, method, start, cup, n, seeds = sys.argv[1:7]
    install(variant)
    for seed in (int(s) for s in seeds.split(",")):
        STDS.clear()
        r = bic.run_ball_in_cup(
            BallInCupTask(cup=cup),
            method=method,
            start=start,
            n_rollouts=int(n),
            seed=seed,
            preview=DaemonPreview.ball_in_cup(cup),
        )
        marks = zip(r.caught, r.guided, strict=True)
        row = {
            "variant": variant,
            "key": f"{start}/{cup}/{method}",
            "seed": seed,
            "reliable_from": r.reliable_from(),
            "policy_reliable_from": r.policy_reliable_from(),
            "first_catch": r.first_catch(),
            "guided_share": float(r.guided.mean()),
            "final_cost": r.final_cost,
            "refused_plans": int(r.refused_plans.sum()),
            # G guided and caught, g guided and missed, 1 PS and caught, . PS and missed
            "rollouts": "".join("Gg"[not c] if g else "1."[not c] for c, g in marks),
        }
        if variant == "trace":
            row["exploration_std_per_update"] = list(STDS)
        print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
