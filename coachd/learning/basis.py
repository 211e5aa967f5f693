"""Normalised Gaussian (RBF) basis functions on a phase variable."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from coachd.errors import ParameterError

FloatArray = NDArray[np.float64]


class GaussianBasis:
    """ψ_b(z) = exp(-(z - c_b)² / (2 σ_b²)), normalised so Σ_b g_b(z) = 1.

    ``overlap`` is σ_b in units of the spacing to the next centre: 0.6 makes
    neighbouring functions cross at ~0.5 of their peak, so a weight change
    acts on a local stretch of the movement (what COACH relies on).
    """

    def __init__(self, centres: ArrayLike, widths: ArrayLike):
        self.centres = np.asarray(centres, dtype=float)
        self.widths = np.asarray(widths, dtype=float)
        if self.centres.ndim != 1 or self.centres.size < 1:
            raise ParameterError("basis centres must be a non-empty 1-D array")
        if self.widths.shape != self.centres.shape or np.any(self.widths <= 0):
            raise ParameterError("basis widths must be positive, one per centre")

    @property
    def n_basis(self) -> int:
        return int(self.centres.size)

    @classmethod
    def on_phase(cls, centres: ArrayLike, overlap: float = 0.6) -> GaussianBasis:
        c = np.asarray(centres, dtype=float)
        if c.size == 1:
            return cls(c, np.array([1.0]))
        spacing = np.abs(np.diff(c))
        spacing = np.append(spacing, spacing[-1])
        return cls(c, overlap * spacing)

    def __call__(self, z: ArrayLike) -> FloatArray:
        """Normalised basis vectors, shape ``(len(z), n_basis)``."""
        z = np.atleast_1d(np.asarray(z, dtype=float))
        psi = np.exp(-0.5 * ((z[:, None] - self.centres) / self.widths) ** 2)
        return psi / np.maximum(psi.sum(axis=1, keepdims=True), 1e-300)
