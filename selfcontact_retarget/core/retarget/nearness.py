"""How near each of the performer's targets is to touching (the nearest element it may touch),
through the one-pole exponential filter that steadies the reach assists it weighs
(:func:`nearness`, by ``kernels.solver.nearness_kernel``; its numpy reference is
``tests/core/reference/solver.py``)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ..kernels import solver as solver_kernels
from ..kernels.arrays import writable
from .live_state import DEFAULT_CHUNK, LiveState

Array = NDArray[np.float64]


NEARNESS_SMOOTHING = 0.03
"""Seconds: the time constant of the exponential filter the performer's nearness goes through
before it weighs the reach assists (:func:`nearness`). Longer steadies the shoulder
further (0.05 s: its jitter p95 in the heavy body's shoulder and arms-crossed holds 12 mm
rather than 13) but lags the assist behind the elbow reaching its contact (the tall body's
elbow contact gap p95 26 mm rather than 24)."""

NEARNESS_FAR = 1.0
"""Metres: nearness is capped here before filtering (no target without an element it may
touch, inf, or a held non-finite one reaches the filter's sums; every weight is 0 far sooner)."""


def nearness(touchable: NDArray[np.bool_], distances: Array, times: Array,
             state: LiveState) -> Array:
    """How near (F, P) each of the performer's targets is to the nearest element it may touch
    (``touchable`` (P, E): its own limb and the floor left out), metres, from their signed
    ``distances`` (F, P, E) at ``times`` (F,), through a one-pole exponential filter over the
    frames' times, time constant :data:`NEARNESS_SMOOTHING`, continuing from ``state`` (updated
    in place): y_t = a_t y_(t-1) + (1 - a_t) x_t with a_t = exp(-dt_t / tau), x capped at
    :data:`NEARNESS_FAR` (non-finite: far).

    The nearness of a target gliding along the torso's faces flickers by a centimetre from one
    frame to the next (the nearest face changes), and the elbow's contact weight, which turns
    the clavicle by up to 30 degrees, flickered with it: the shoulder shook by up to 6 cm a
    frame entering and leaving a hold (its jitter p95 over the heavy body's shoulder and
    arms-crossed holds 21 mm, 13 mm filtered, 8 mm without the assist). One kernel call per
    block of at most :data:`DEFAULT_CHUNK` frames; a batch of frames and frames one at a time
    give the same values."""
    if distances.ndim != 3 or times.shape != distances.shape[:1]:
        raise ValueError(f"expected signed distances (F, P, E) at times (F,), got arrays of "
                         f"shape {distances.shape} and {times.shape}")
    out = np.empty(distances.shape[:2])
    for start in range(0, len(times), DEFAULT_CHUNK):
        rows = slice(start, start + DEFAULT_CHUNK)
        block = out[rows]
        previous = state.near is not None
        solver_kernels.nearness_kernel(
            writable(distances[rows]), touchable, writable(times[rows]), previous,
            state.near if previous else block[0], state.near_time, NEARNESS_SMOOTHING,
            NEARNESS_FAR, block)
        state.near = block[-1].copy()
        state.near_time = float(times[rows][-1])
    return out
