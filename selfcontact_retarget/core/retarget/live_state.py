"""What a solve carries from one batch of frames to the next (:class:`LiveState`: the held
trackers, the last good pose, the filtered nearness, the skin keep-out's carry and swing),
the batches' size, and the frames whose result is not finite held (:func:`hold_non_finite`)."""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from .reconstruction import HoldState, TrackerArrays
from .skin_solid import SkinState

log = logging.getLogger(__name__)

Array = NDArray[np.float64]

DEFAULT_CHUNK = 64
"""Frames per vectorised batch in :meth:`RetargetSolver.solve` (bounds memory; about the
fastest size on a machine with a few MB of cache per core)."""


@dataclass
class LiveState:
    hold: HoldState = field(default_factory=HoldState.empty)
    last_quats: Array | None = None
    last_root: Array | None = None
    warned_nan: bool = False
    near: Array | None = None
    near_time: float = 0.0
    skin: SkinState | None = None


def slice_arrays(data: TrackerArrays, start: int, stop: int) -> TrackerArrays:
    return TrackerArrays(data.times[start:stop], data.poses[start:stop],
                         data.pose_valid[start:stop], data.markers[start:stop],
                         data.marker_valid[start:stop], data.curls[start:stop])


def hold_non_finite(quats: Array, root: Array, state: LiveState, times: Array
                    ) -> NDArray[np.bool_]:
    """Replace frames with any non-finite value by the last good frame (in place); returns
    which frames were replaced."""
    if len(quats) and np.isfinite(quats).all() and np.isfinite(root).all():
        # every frame good (the common case, in two checks)
        state.last_quats = quats[-1].copy()
        state.last_root = root[-1].copy()
        return np.zeros(len(quats), dtype=bool)
    bad = ~(np.all(np.isfinite(quats), axis=(-2, -1)) & np.all(np.isfinite(root), axis=-1))
    if not bad.any():
        if len(bad):
            state.last_quats = quats[-1].copy()
            state.last_root = root[-1].copy()
        return bad
    for k in range(len(bad)):
        if bad[k]:
            if not state.warned_nan:
                log.warning("the retargeted pose at t=%.3f s is not finite; holding the last "
                            "good pose", times[k])
                state.warned_nan = True
            if state.last_quats is None:
                quats[k] = np.array([1.0, 0.0, 0.0, 0.0])
                root[k] = 0.0
            else:
                quats[k] = state.last_quats
                root[k] = state.last_root
        else:
            state.last_quats = quats[k].copy()
            state.last_root = root[k].copy()
    return bad
