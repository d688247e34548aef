"""Closest points on the surface elements: their answer (:class:`ClosestPoints`: the points,
signed distances, element parameters and normals; ``model.surface`` says what the parameters
are) and the triangles' outward normals. The compiled kernels (``kernels.surface``) compute
them; ``tests/core/reference/closest.py`` is their numpy reference, kind by kind."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class ClosestPoints:
    """Closest points of P query points on E elements (leading batch axes ``...``).

    ``points`` (..., P, E, 3) on the surfaces; ``distances`` (..., P, E) signed (negative
    inside a capsule or sphere, behind a triangle, below the floor); ``parameters``
    (..., P, E, 4) as described in the module docstring; ``normals`` (..., P, E, 3) unit: the
    capsule axis for capsules, the outward normal for triangles and the floor, the outward
    radial direction for spheres."""

    points: Array
    distances: Array
    parameters: Array
    normals: Array


def empty_closest(lead: tuple[int, ...], count: int, full: bool = True) -> ClosestPoints:
    """Uninitialised :class:`ClosestPoints` for ``count`` elements, leading axes ``lead``
    (without ``full``, the parameters and normals NaN: they are not computed)."""
    if full:
        parameters, normals = np.empty((*lead, count, 4)), np.empty((*lead, count, 3))
    else:
        parameters, normals = np.full((*lead, count, 4), np.nan), np.full((*lead, count, 3),
                                                                          np.nan)
    return ClosestPoints(np.empty((*lead, count, 3)), np.empty((*lead, count)), parameters,
                         normals)


def normals_of(t: Array) -> Array:
    """Outward unit normals (..., T, 3) of triangles (..., T, 3, 3)."""
    a = t[..., 1, :] - t[..., 0, :]
    b = t[..., 2, :] - t[..., 0, :]
    # np.cross and np.linalg.norm written out (the same products, differences and sums)
    n = np.empty(a.shape)
    n[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    n[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    n[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    x, y, z = n[..., 0:1], n[..., 1:2], n[..., 2:3]
    return n / np.maximum(np.sqrt(x * x + y * y + z * z), 1e-300)

