"""Summary figures of a set of measured values (the quality reports' medians and tails)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


@dataclass(frozen=True)
class Stats:
    """Summary of a set of values in millimetres; ``count`` values (0: all fields 0)."""

    median: float
    p95: float
    max: float
    count: int

    @classmethod
    def of(cls, values_m: Array) -> Stats:
        v = np.asarray(values_m, dtype=np.float64).ravel() * 1000.0
        v = v[np.isfinite(v)]
        if v.size == 0:
            return cls(0.0, 0.0, 0.0, 0)
        return cls(float(np.median(v)), float(np.percentile(v, 95)), float(v.max()), int(v.size))


__all__ = ["Stats"]
