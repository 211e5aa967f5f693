"""Small checks that turn bad input into a ParameterError naming what was wrong."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any, TypeVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from coachd.errors import ParameterError, UnknownParameterError

T = TypeVar("T")


def as_finite_array(
    name: str, value: ArrayLike, shape: tuple[int | None, ...] | None = None
) -> NDArray[np.float64]:
    """Return ``value`` as a float64 array; reject NaN/Inf and a wrong shape.

    ``shape`` entries of ``None`` match any length along that axis.
    """
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ParameterError(f"{name}: not a numeric array ({exc})") from exc
    if shape is not None:
        ok = arr.ndim == len(shape) and all(
            want is None or want == got for want, got in zip(shape, arr.shape, strict=False)
        )
        if not ok:
            pretty = tuple("*" if s is None else s for s in shape)
            raise ParameterError(f"{name}: expected shape {pretty}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ParameterError(f"{name}: contains NaN or Inf")
    return arr


def check_positive(name: str, value: float, *, allow_zero: bool = False) -> float:
    value = float(value)
    if not np.isfinite(value) or value < 0 or (value == 0 and not allow_zero):
        bound = ">= 0" if allow_zero else "> 0"
        raise ParameterError(f"{name}: must be finite and {bound}, got {value}")
    return value


def check_range(name: str, value: float, low: float, high: float) -> float:
    value = float(value)
    if not (np.isfinite(value) and low <= value <= high):
        raise ParameterError(f"{name}: must lie in [{low}, {high}], got {value}")
    return value


def from_mapping(cls: type[T], options: Mapping[str, Any], *, where: str = "") -> T:
    """Build the dataclass ``cls`` from a mapping, rejecting unknown keys by name.

    dmpbbo's demos silently ignored misspelled options; we refuse them.
    """
    known = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(options) - known)
    if unknown:
        prefix = f"{where}: " if where else ""
        raise UnknownParameterError(
            f"{prefix}unknown option(s) {unknown} for {cls.__name__}; known: {sorted(known)}"
        )
    return cls(**options)
