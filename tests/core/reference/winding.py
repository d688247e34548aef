"""The numpy reference of the closed shell's inside test the kernels take
(``core/kernels/surface.py``): generalised winding numbers (Van Oosterom and Strackee's
solid angles), which the agreement tests and the inside tests hold them to."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

# the numpy winding numbers are production's own (the skin measure's pairs use them)
from selfcontact_retarget.core.geometry.triangles import winding_numbers

Array = NDArray[np.float64]


def inside_shell(points: Array, closed: Array, low: Array, high: Array) -> NDArray[np.bool_]:
    """Whether points (..., P, 3) are inside their closed triangles (..., P, T, 3, 3): the
    winding number, taken only for the points within the triangles' bounding box ``low`` to
    ``high`` (broadcasting with the points) (most targets, most of the time, are nowhere near
    the trunk)."""
    near = np.nonzero(np.logical_and.reduce((points >= low) & (points <= high), axis=-1))
    inside = np.zeros(points.shape[:-1], dtype=bool)
    if near[0].size:
        inside[near] = winding_numbers(points[near][:, None, :], closed[near])[:, 0] > 0.5
    return inside


