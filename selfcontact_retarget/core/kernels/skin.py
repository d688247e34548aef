"""Compiled kernels of the skin measures (:mod:`..geometry.skin`): skinning, and winding
numbers and distances over clustered triangles, one pose at a time.

Loops over (point, group, cluster, triangle): a far group's or cluster's dipole term, a near
cluster's exact solid angles by :func:`.surface._winding_number`, the closest point on a
triangle by :func:`.surface._closest_on_triangle`. They are the only implementation of these
measures (plain Python where numba cannot be imported, see ``core.compiled``); their numpy
reference, which the agreement tests hold them to, is ``tests/core/reference/skin.py``.
Conventions as in :mod:`.surface`: float64 C-contiguous arrays, int64 indices, outputs written
into arrays the caller gives.
"""

from __future__ import annotations

import math

import numpy as np

from ..compiled import jit
from .surface import _closest_on_triangle, _triangle_frame, _winding_number

__all__ = ["blend_skin", "cluster_distances", "cluster_winding", "pose_clusters",
           "triangle_constants"]


@jit
def triangle_constants(corners, out):
    """Per-triangle constants (T, 16) of ``corners`` (1, T, 3, 3), as
    :func:`.surface._triangle_frame` writes them."""
    for t in range(corners.shape[1]):
        _triangle_frame(corners, 0, t, out)


@jit
def bone_motions(frames, rest_inverse, out):
    """Each bone's motion from its rest at F poses: world ``frames`` (F, B, 4, 4) times
    ``rest_inverse`` (B, 4, 4), W_b W0_b^-1, and the identity for the static bone B, into
    ``out`` (F, B + 1, 4, 4)."""
    b_count = frames.shape[1]
    for f in range(frames.shape[0]):
        for b in range(b_count):
            for i in range(4):
                for j in range(4):
                    out[f, b, i, j] = (frames[f, b, i, 0] * rest_inverse[b, 0, j]
                                       + frames[f, b, i, 1] * rest_inverse[b, 1, j]
                                       + frames[f, b, i, 2] * rest_inverse[b, 2, j]
                                       + frames[f, b, i, 3] * rest_inverse[b, 3, j])
        for i in range(4):
            for j in range(4):
                out[f, b_count, i, j] = 1.0 if i == j else 0.0


@jit
def blend_skin(rest, bones, weights, matrices, out):
    """Linear-blend skinning: ``out`` (F, V, 3) from ``rest`` (V, 3), ``bones`` and
    ``weights`` (V, 4) and bone motions ``matrices`` (F, B, 4, 4)."""
    for f in range(matrices.shape[0]):
        for v in range(rest.shape[0]):
            x, y, z = rest[v, 0], rest[v, 1], rest[v, 2]
            for i in range(3):
                total = 0.0
                for k in range(bones.shape[1]):
                    w = weights[v, k]
                    if w != 0.0:
                        m = matrices[f, bones[v, k]]
                        total += w * (m[i, 0] * x + m[i, 1] * y + m[i, 2] * z + m[i, 3])
                out[f, v, i] = total


@jit
def pose_clusters(vertices, triangles, starts, groups, corners, centre, radius, moment,
                  group_centre, group_radius, group_moment):
    """One pose's clusters: ``corners`` (1, T, 3, 3) of ``triangles`` (T, 3) (vertex indices
    into ``vertices`` (V, 3), in cluster order), and per cluster (``starts`` (C + 1,)) and
    per group of clusters (``groups`` (G + 1,)) the area-weighted centre, the radius that
    holds every corner and the dipole moment (half the sum of the edge cross products)."""
    for t in range(triangles.shape[0]):
        for k in range(3):
            for i in range(3):
                corners[0, t, k, i] = vertices[triangles[t, k], i]
    area = np.empty(centre.shape[0])
    for c in range(centre.shape[0]):
        mx = my = mz = 0.0
        cx = cy = cz = 0.0
        px = py = pz = 0.0
        total = 0.0
        for t in range(starts[c], starts[c + 1]):
            ax, ay, az = corners[0, t, 0, 0], corners[0, t, 0, 1], corners[0, t, 0, 2]
            ux, uy, uz = corners[0, t, 1, 0] - ax, corners[0, t, 1, 1] - ay, \
                corners[0, t, 1, 2] - az
            vx, vy, vz = corners[0, t, 2, 0] - ax, corners[0, t, 2, 1] - ay, \
                corners[0, t, 2, 2] - az
            nx, ny, nz = uy * vz - uz * vy, uz * vx - ux * vz, ux * vy - uy * vx
            a = 0.5 * math.sqrt(nx * nx + ny * ny + nz * nz)
            mx += 0.5 * nx
            my += 0.5 * ny
            mz += 0.5 * nz
            gx = (3.0 * ax + ux + vx) / 3.0
            gy = (3.0 * ay + uy + vy) / 3.0
            gz = (3.0 * az + uz + vz) / 3.0
            cx += a * gx
            cy += a * gy
            cz += a * gz
            px += gx
            py += gy
            pz += gz
            total += a
        n = starts[c + 1] - starts[c]
        if total > 0:
            centre[c, 0], centre[c, 1], centre[c, 2] = cx / total, cy / total, cz / total
        else:
            centre[c, 0], centre[c, 1], centre[c, 2] = px / n, py / n, pz / n
        moment[c, 0], moment[c, 1], moment[c, 2] = mx, my, mz
        area[c] = total
        reach = 0.0
        for t in range(starts[c], starts[c + 1]):
            for k in range(3):
                dx = corners[0, t, k, 0] - centre[c, 0]
                dy = corners[0, t, k, 1] - centre[c, 1]
                dz = corners[0, t, k, 2] - centre[c, 2]
                reach = max(reach, math.sqrt(dx * dx + dy * dy + dz * dz))
        radius[c] = reach
    _group_stats(groups, centre, radius, moment, area, group_centre, group_radius,
                 group_moment)


@jit
def _group_stats(groups, centre, radius, moment, area, group_centre, group_radius,
                 group_moment):
    """Per group of clusters: the area-weighted centre of its clusters' centres, a radius
    holding each cluster's sphere, and the sum of their moments."""
    for g in range(group_centre.shape[0]):
        total = 0.0
        for i in range(3):
            group_centre[g, i] = 0.0
            group_moment[g, i] = 0.0
        n = groups[g + 1] - groups[g]
        for c in range(groups[g], groups[g + 1]):
            total += area[c]
        for c in range(groups[g], groups[g + 1]):
            w = area[c] / total if total > 0 else 1.0 / n
            for i in range(3):
                group_centre[g, i] += w * centre[c, i]
                group_moment[g, i] += moment[c, i]
        reach = 0.0
        for c in range(groups[g], groups[g + 1]):
            dx = centre[c, 0] - group_centre[g, 0]
            dy = centre[c, 1] - group_centre[g, 1]
            dz = centre[c, 2] - group_centre[g, 2]
            reach = max(reach, math.sqrt(dx * dx + dy * dy + dz * dz) + radius[c])
        group_radius[g] = reach


@jit
def cluster_winding(points, corners, starts, centre, radius, moment, groups, group_centre,
                    group_radius, group_moment, chosen, far_factor, out):
    """Winding numbers ``out`` (P,) of ``points`` (P, 3) with respect to the chosen clusters
    (``chosen`` (C,) of bool) of triangles ``corners`` (1, T, 3, 3) in cluster order (cluster
    c's run ``starts[c]:starts[c + 1]``): a group of clusters (``groups`` (G + 1,)) or a
    cluster farther than ``far_factor`` times its radius from its centre adds its dipole term,
    a nearer cluster its triangles' solid angles."""
    quarter = 1.0 / (4.0 * math.pi)
    for j in range(points.shape[0]):
        px, py, pz = points[j, 0], points[j, 1], points[j, 2]
        total = 0.0
        for g in range(group_centre.shape[0]):
            if not chosen[groups[g]]:
                continue
            ox, oy, oz = group_centre[g, 0] - px, group_centre[g, 1] - py, \
                group_centre[g, 2] - pz
            d = math.sqrt(ox * ox + oy * oy + oz * oz)
            if d > far_factor * group_radius[g]:
                total += (ox * group_moment[g, 0] + oy * group_moment[g, 1]
                          + oz * group_moment[g, 2]) * quarter / (d * d * d)
                continue
            for c in range(groups[g], groups[g + 1]):
                ox, oy, oz = centre[c, 0] - px, centre[c, 1] - py, centre[c, 2] - pz
                d = math.sqrt(ox * ox + oy * oy + oz * oz)
                if d > far_factor * radius[c]:
                    total += (ox * moment[c, 0] + oy * moment[c, 1] + oz * moment[c, 2]) \
                        * quarter / (d * d * d)
                else:
                    total += _winding_number(px, py, pz, corners[:, starts[c]:starts[c + 1]],
                                             0)
        out[j] = total


@jit
def cluster_distances(points, constants, starts, centre, radius, groups, group_centre,
                      group_radius, chosen, shared, out):
    """Unsigned distances ``out`` (P,) from ``points`` (P, 3) to the chosen clusters' triangles
    (``constants`` (T, 16) in cluster order); a group or a cluster is opened only where its
    bounding sphere can hold a point nearer than the best so far. With ``shared`` the best
    carries from one point to the next (only the smallest distance over all the points is
    then exact: the others are bounded below by it)."""
    best = np.inf
    for j in range(points.shape[0]):
        px, py, pz = points[j, 0], points[j, 1], points[j, 2]
        if not shared:
            best = np.inf
        for g in range(group_centre.shape[0]):
            if chosen[groups[g]]:
                ox, oy, oz = group_centre[g, 0] - px, group_centre[g, 1] - py, \
                    group_centre[g, 2] - pz
                upper = math.sqrt(ox * ox + oy * oy + oz * oz) + group_radius[g]
                if upper < best:
                    best = upper
        for g in range(group_centre.shape[0]):
            if not chosen[groups[g]]:
                continue
            ox, oy, oz = group_centre[g, 0] - px, group_centre[g, 1] - py, \
                group_centre[g, 2] - pz
            if math.sqrt(ox * ox + oy * oy + oz * oz) - group_radius[g] > best:
                continue
            for c in range(groups[g], groups[g + 1]):
                ox, oy, oz = centre[c, 0] - px, centre[c, 1] - py, centre[c, 2] - pz
                if math.sqrt(ox * ox + oy * oy + oz * oz) - radius[c] > best:
                    continue
                for t in range(starts[c], starts[c + 1]):
                    _, _, _, qx, qy, qz = _closest_on_triangle(px, py, pz, constants, t)
                    d = math.sqrt(qx * qx + qy * qy + qz * qz)
                    if d < best:
                        best = d
        out[j] = best
