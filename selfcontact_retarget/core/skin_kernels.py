"""Compiled kernels of the skin measures (:mod:`.geometry.skin`): winding numbers and distances
over clustered triangles, one pose at a time.

The same arithmetic as the numpy path of :class:`.geometry.skin.PosedClusters` (a far
cluster's dipole term, a near one's exact solid angles by :func:`.kernels._winding_number`, the
closest point on a triangle by :func:`.kernels._closest_on_triangle`), as loops over (point,
cluster, triangle): the numpy path must gather every (point, triangle) pair it evaluates, which
costs more than the arithmetic. Conventions as in :mod:`.kernels`: float64 C-contiguous arrays,
int64 indices, outputs written into arrays the caller gives.
"""

from __future__ import annotations

import math

import numpy as np

from .compiled import AVAILABLE, jit
from .kernels import _closest_on_triangle, _triangle_frame, _winding_number

ENABLED = AVAILABLE
"""Whether the compiled kernels serve the skin measures (flip it to run the numpy path)."""


def active() -> bool:
    """Whether the compiled path serves now."""
    return ENABLED and AVAILABLE


@jit
def triangle_constants(corners, out):
    """Per-triangle constants (T, 16) of ``corners`` (1, T, 3, 3), as
    :func:`.kernels._triangle_frame` writes them."""
    for t in range(corners.shape[1]):
        _triangle_frame(corners, 0, t, out)


@jit
def cluster_winding(points, corners, starts, centre, radius, moment, chosen, far_factor, out):
    """Winding numbers ``out`` (P,) of ``points`` (P, 3) with respect to the chosen clusters
    (``chosen`` (C,) of bool) of triangles ``corners`` (1, T, 3, 3) in cluster order (cluster
    c's run ``starts[c]:starts[c + 1]``): a cluster farther than ``far_factor`` times its
    ``radius`` (C,) from its ``centre`` (C, 3) adds its dipole ``moment`` (C, 3) term."""
    quarter = 1.0 / (4.0 * math.pi)
    for j in range(points.shape[0]):
        px, py, pz = points[j, 0], points[j, 1], points[j, 2]
        total = 0.0
        for c in range(centre.shape[0]):
            if not chosen[c]:
                continue
            ox, oy, oz = centre[c, 0] - px, centre[c, 1] - py, centre[c, 2] - pz
            d = math.sqrt(ox * ox + oy * oy + oz * oz)
            if d > far_factor * radius[c]:
                total += (ox * moment[c, 0] + oy * moment[c, 1] + oz * moment[c, 2]) \
                    * quarter / (d * d * d)
            else:
                total += _winding_number(px, py, pz, corners[:, starts[c]:starts[c + 1]], 0)
        out[j] = total


@jit
def cluster_distances(points, constants, starts, centre, radius, chosen, shared, out):
    """Unsigned distances ``out`` (P,) from ``points`` (P, 3) to the chosen clusters' triangles
    (``constants`` (T, 16) in cluster order); a cluster is opened only where its bounding
    sphere can hold a point nearer than the best so far. With ``shared`` the best carries from
    one point to the next (only the smallest distance over all the points is then exact: the
    others are bounded below by it)."""
    best = np.inf
    for j in range(points.shape[0]):
        px, py, pz = points[j, 0], points[j, 1], points[j, 2]
        if not shared:
            best = np.inf
        for c in range(centre.shape[0]):
            if chosen[c]:
                ox, oy, oz = centre[c, 0] - px, centre[c, 1] - py, centre[c, 2] - pz
                upper = math.sqrt(ox * ox + oy * oy + oz * oz) + radius[c]
                if upper < best:
                    best = upper
        for c in range(centre.shape[0]):
            if not chosen[c]:
                continue
            ox, oy, oz = centre[c, 0] - px, centre[c, 1] - py, centre[c, 2] - pz
            if math.sqrt(ox * ox + oy * oy + oz * oz) - radius[c] > best:
                continue
            for t in range(starts[c], starts[c + 1]):
                _, _, _, qx, qy, qz = _closest_on_triangle(px, py, pz, constants, t)
                d = math.sqrt(qx * qx + qy * qy + qz * qz)
                if d < best:
                    best = d
        out[j] = best
