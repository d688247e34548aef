"""The numpy reference of the closed shell's inside test the kernels take
(``core/kernels/surface.py``): generalised winding numbers (Van Oosterom and Strackee's
solid angles), which the agreement tests and the inside tests hold them to."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]


def winding_numbers(points: ArrayLike, triangles: ArrayLike) -> Array:
    """Generalised winding numbers (..., P) of points (..., P, 3) with respect to triangles
    (..., T, 3, 3): the sum of the triangles' signed solid angles seen from each point (Van
    Oosterom and Strackee's formula) over 4 pi. For a closed surface wound counter-clockwise
    seen from outside it is 1 inside and 0 outside; it degrades smoothly across holes, which is
    why one half is the inside threshold."""
    p = np.asarray(points, dtype=np.float64)
    t = np.asarray(triangles, dtype=np.float64)
    # vertex minus point, one (..., P, T) array per vertex and component: far less memory
    # traffic than (..., P, T, 3, 3) slices
    (ax, ay, az), (bx, by, bz), (cx, cy, cz) = (
        [t[..., None, :, k, i] - p[..., :, None, i] for i in range(3)] for k in range(3))
    la = np.sqrt(ax * ax + ay * ay + az * az)
    lb = np.sqrt(bx * bx + by * by + bz * bz)
    lc = np.sqrt(cx * cx + cy * cy + cz * cz)
    triple = ax * (by * cz - bz * cy) + ay * (bz * cx - bx * cz) + az * (bx * cy - by * cx)
    den = (la * lb * lc + (ax * bx + ay * by + az * bz) * lc
           + (ax * cx + ay * cy + az * cz) * lb + (bx * cx + by * cy + bz * cz) * la)
    return np.arctan2(triple, den).sum(axis=-1) / (2.0 * np.pi)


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
