"""How near each of the performer's targets is to touching (:func:`source_nearness`), through
the exponential filter that steadies the reach assists it weighs (:func:`smoothed_nearness`;
:func:`nearness` both, compiled where ``kernels.solver`` serve)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ..kernels import solver as solver_kernels
from .avatar_rig import writable
from .live_state import DEFAULT_CHUNK, LiveState

Array = NDArray[np.float64]


def source_nearness(touchable: NDArray[np.bool_], distances: Array) -> Array:
    """How near (F, P) each of the performer's targets is to the nearest element it may touch,
    metres, from their signed ``distances`` (F, P, E) to the performer's elements;
    ``touchable`` (P, E) the elements each may touch (its own limb and the floor left out)."""
    return np.minimum.reduce(np.where(touchable, np.abs(distances), np.inf), axis=-1)


NEARNESS_SMOOTHING = 0.03
"""Seconds: the time constant of the exponential filter the performer's nearness goes through
before it weighs the reach assists (:func:`smoothed_nearness`). Longer steadies the shoulder
further (0.05 s: its jitter p95 in the heavy body's shoulder and arms-crossed holds 12 mm
rather than 13) but lags the assist behind the elbow reaching its contact (the tall body's
elbow contact gap p95 26 mm rather than 24)."""

NEARNESS_FAR = 1.0
"""Metres: nearness is capped here before filtering (no target without an element it may
touch, inf, or a held non-finite one reaches the filter's sums; every weight is 0 far sooner)."""


def nearness(touchable: NDArray[np.bool_], distances: Array, times: Array,
             state: LiveState) -> Array:
    """:func:`source_nearness` through :func:`smoothed_nearness` (F, P), from the signed
    ``distances`` (F, P, E) at ``times`` (F,), continuing from ``state`` (updated in place);
    one compiled call per block of frames where ``solver_kernels`` serve."""
    if not (solver_kernels.compiled() and distances.ndim == 3 and len(times)):
        return smoothed_nearness(source_nearness(touchable, distances), times, state)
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


def smoothed_nearness(near: Array, times: Array, state: LiveState) -> Array:
    """``near`` (F, P) through a one-pole exponential filter over the frames' ``times`` (F,),
    time constant :data:`NEARNESS_SMOOTHING`, continuing from ``state`` (updated in place):
    y_t = a_t y_(t-1) + (1 - a_t) x_t with a_t = exp(-dt_t / tau).

    The nearness of a target gliding along the torso's faces flickers by a centimetre from one
    frame to the next (the nearest face changes), and the elbow's contact weight, which turns
    the clavicle by up to 30 degrees, flickered with it: the shoulder shook by up to 6 cm a
    frame entering and leaving a hold (its jitter p95 over the heavy body's shoulder and
    arms-crossed holds 21 mm, 13 mm filtered, 8 mm without the assist). Each block of at most
    :data:`DEFAULT_CHUNK` frames is one product with the matrix of the recurrence's weights,
    so a batch of frames and frames one at a time give the same values."""
    x = np.where(np.isfinite(near), np.minimum(near, NEARNESS_FAR), NEARNESS_FAR)
    if len(times) <= DEFAULT_CHUNK:
        return filtered_block(x, times, state)
    return np.concatenate([filtered_block(x[k:k + DEFAULT_CHUNK], times[k:k + DEFAULT_CHUNK],
                                          state) for k in range(0, len(times), DEFAULT_CHUNK)])


def filtered_block(x: Array, times: Array, state: LiveState) -> Array:
    """:func:`smoothed_nearness` of one block of frames ``x`` (F, P) at ``times`` (F,)."""
    if len(times) == 0:
        return x
    previous = np.concatenate([[state.near_time], times[:-1]])
    decay = np.maximum(times - previous, 0.0) / NEARNESS_SMOOTHING  # -log a_t
    gain = 1.0 - np.exp(-decay)
    if state.near is None:
        gain[0] = 1.0  # the first frame starts the filter at its own value
    since = np.cumsum(np.concatenate([[0.0], decay[1:]]))  # -log of a_1 ... a_t
    lower = np.tril(np.exp(-np.maximum(since[:, None] - since[None, :], 0.0)))
    y = (lower * gain[None, :]) @ x
    if state.near is not None:
        y += np.exp(-(decay[0] + since))[:, None] * state.near[None, :]
    state.near = y[-1].copy()
    state.near_time = float(times[-1])
    return y
