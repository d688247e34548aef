"""The numpy reference of the skin kernels (``core/kernels/skin.py``): linear-blend skinning,
the clusters' statistics at a pose, and winding numbers and distances over the clusters
(:class:`~selfcontact_retarget.core.geometry.skin.PosedClusters`), in whole-array numpy over
(point, triangle) pairs gathered in chunks, which the agreement tests hold the kernels to.

The one difference of method: the kernels test a group of clusters for its dipole before its
clusters, this reference each cluster alone (winding numbers agree within the dipole's error,
distances exactly)."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from selfcontact_retarget.core.geometry.closest import normals_of
from selfcontact_retarget.core.geometry.skin import (
    FAR_FACTOR,
    PosedClusters,
    Skin,
    SurfaceClusters,
)
from tests.core.reference.closest import closest_triangles
from tests.core.reference.winding import winding_numbers as triangle_winding_numbers

Array = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]

PAIR_CHUNK = 1 << 18
"""Point-triangle pairs evaluated at a time (a few tens of MB of temporaries)."""

FRAME_CHUNK = 32
"""Frames skinned at a time."""


def posed(skin: Skin, matrices: ArrayLike) -> Array:
    """:meth:`Skin.posed`: vertex positions (..., V, 3) for bone matrices (..., B, 4, 4)."""
    m = np.asarray(matrices, dtype=np.float64)
    lead = m.shape[:-3]
    flat = m.reshape(-1, *m.shape[-3:])
    out = np.empty((len(flat), skin.vertex_count, 3))
    for start in range(0, len(flat), FRAME_CHUNK):
        block = flat[start:start + FRAME_CHUNK]
        # blend the 3x4 matrices first (weights summing to 1), then move each vertex once
        blended = np.einsum("vk,fvkij->fvij", skin.weights, block[:, skin.bones, :3, :])
        out[start:start + FRAME_CHUNK] = (
            np.einsum("fvij,vj->fvi", blended[..., :3], skin.rest) + blended[..., 3])
    return out.reshape(*lead, skin.vertex_count, 3)


def at(clusters: SurfaceClusters, vertices: ArrayLike) -> PosedClusters:
    """:meth:`SurfaceClusters.at`: the clusters over vertex positions (V, 3) of one pose."""
    v = np.asarray(vertices, dtype=np.float64)
    c, g = clusters.count, len(clusters.groups) - 1
    corners = v[clusters.triangles[clusters.order]]  # (T, 3, 3), sorted by cluster
    cross = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    area = 0.5 * np.linalg.norm(cross, axis=1)
    starts = clusters.starts[:-1]
    # the dipole of a cluster: its area-weighted normal at its area-weighted centroid
    moment = np.add.reduceat(0.5 * cross, starts, axis=0)
    total = np.add.reduceat(area, starts)
    middle = corners.mean(axis=1)
    plain = np.add.reduceat(middle, starts, axis=0) / np.diff(clusters.starts)[:, None]
    centre = _weighted_centres(np.add.reduceat(area[:, None] * middle, starts, axis=0), total,
                               plain)
    owner = np.repeat(np.arange(c), np.diff(clusters.starts))
    reach = np.linalg.norm(corners - centre[owner][:, None, :], axis=2).max(axis=1)
    radius = np.maximum.reduceat(reach, starts)
    first = clusters.groups[:-1]
    group_area = np.add.reduceat(total, first)
    group_plain = np.add.reduceat(centre, first, axis=0) / np.diff(clusters.groups)[:, None]
    group_centre = _weighted_centres(np.add.reduceat(total[:, None] * centre, first, axis=0),
                                     group_area, group_plain)
    member = np.repeat(np.arange(g), np.diff(clusters.groups))
    group_radius = np.maximum.reduceat(
        np.linalg.norm(centre - group_centre[member], axis=1) + radius, first)
    return PosedClusters(clusters, corners, centre, radius, moment, group_centre, group_radius,
                         np.add.reduceat(moment, first, axis=0))


def _weighted_centres(weighted: Array, total: Array, plain: Array) -> Array:
    """``weighted / total`` (N, 3), or ``plain`` where the total is 0."""
    return np.where(total[:, None] > 0, weighted / np.maximum(total, 1e-300)[:, None], plain)


def _pairs(posed: PosedClusters, points: IntArray, clusters: IntArray
           ) -> tuple[IntArray, IntArray]:
    """The (point, triangle) pairs (N,) of every triangle of each listed cluster, the
    triangles as rows of ``corners``."""
    starts = posed.clusters.starts
    size = starts[clusters + 1] - starts[clusters]
    point = np.repeat(points, size)
    first = np.repeat(starts[clusters] - np.cumsum(size) + size, size)
    return point, first + np.arange(len(point))


def winding_numbers(posed: PosedClusters, points: ArrayLike,
                    labels: BoolArray | None = None) -> Array:
    """:meth:`PosedClusters.winding_numbers`: near clusters exactly, far ones by their
    dipoles."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    chosen = posed._chosen(labels)
    out = np.zeros(len(p))
    if len(p) == 0 or len(chosen) == 0:
        return out
    block = max(1, PAIR_CHUNK // len(chosen))
    for lo in range(0, len(p), block):
        q = p[lo:lo + block]
        offset = posed.centre[chosen][None] - q[:, None]  # (n, C, 3)
        distance = np.linalg.norm(offset, axis=2)
        far = distance > FAR_FACTOR * posed.radius[chosen][None]
        dipole = np.einsum("ncj,cj->nc", offset, posed.moment[chosen])
        term = np.where(far, dipole / np.maximum(distance, 1e-300) ** 3, 0.0)
        out[lo:lo + block] = term.sum(axis=1) / (4.0 * np.pi)
        near_point, near_cluster = np.nonzero(~far)
        _add_exact(posed, q, near_point, chosen[near_cluster], out[lo:lo + block])
    return out


def _add_exact(posed: PosedClusters, q: Array, point: IntArray, cluster: IntArray,
               out: Array) -> None:
    """Add the exact winding numbers of clusters' triangles to ``out`` at each (point,
    cluster) pair, in chunks of pairs."""
    pair_point, pair_tri = _pairs(posed, point, cluster)
    for lo in range(0, len(pair_point), PAIR_CHUNK):
        pp = pair_point[lo:lo + PAIR_CHUNK]
        w = triangle_winding_numbers(q[pp][:, None, :],
                                     posed.corners[pair_tri[lo:lo + PAIR_CHUNK]][:, None])[:, 0]
        out += np.bincount(pp, weights=w, minlength=len(out))


def distances(posed: PosedClusters, points: ArrayLike, labels: BoolArray | None = None
              ) -> Array:
    """:meth:`PosedClusters.distances`: unsigned distances (P,) to the chosen triangles; inf
    where none is chosen."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    chosen = posed._chosen(labels)
    out = np.full(len(p), np.inf)
    if len(p) == 0 or len(chosen) == 0:
        return out
    block = max(1, PAIR_CHUNK // len(chosen))
    for lo in range(0, len(p), block):
        q = p[lo:lo + block]
        centre = np.linalg.norm(posed.centre[chosen][None] - q[:, None], axis=2)
        radius = posed.radius[chosen][None]
        # every point of a cluster lies within its radius of its centre: the nearest surface
        # point is no farther than the best upper bound, and a cluster can hold it only where
        # its lower bound is below that
        upper = (centre + radius).min(axis=1)
        near_point, near_cluster = np.nonzero(centre - radius <= upper[:, None])
        out[lo:lo + block] = _nearest(posed, q, near_point, chosen[near_cluster])
    return out


def _nearest(posed: PosedClusters, q: Array, point: IntArray, cluster: IntArray) -> Array:
    """The smallest distance (n,) from each of points ``q`` (n, 3) to the listed clusters'
    triangles, over the (point, cluster) pairs."""
    best = np.full(len(q), np.inf)
    pair_point, pair_tri = _pairs(posed, point, cluster)
    for lo in range(0, len(pair_point), PAIR_CHUNK):
        pp = pair_point[lo:lo + PAIR_CHUNK]
        tri = posed.corners[pair_tri[lo:lo + PAIR_CHUNK]][:, None]
        _, d, _, _ = closest_triangles(q[pp][:, None, :], tri, normals_of(tri), full=False)
        np.minimum.at(best, pp, np.abs(d[:, 0, 0]))
    return best


def region_gap(posed: PosedClusters, points: ArrayLike, touched: BoolArray) -> float:
    """:func:`~selfcontact_retarget.core.geometry.skin.region_gap`: the smallest distance from
    points (P, 3) to the chosen triangles; inf where there is none of either."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    chosen = posed._chosen(touched)
    if len(p) == 0 or len(chosen) == 0:
        return float("inf")
    centre = np.linalg.norm(posed.centre[chosen][None] - p[:, None], axis=2)
    radius = posed.radius[chosen][None]
    # one bound for all the points: only the pairs that can beat the best of them
    upper = float((centre + radius).min())
    near_point, near_cluster = np.nonzero(centre - radius <= upper)
    return float(_nearest(posed, p, near_point, chosen[near_cluster]).min())


def penetration_depths(posed: PosedClusters, points: ArrayLike, body: BoolArray
                       ) -> tuple[Array, BoolArray]:
    """:func:`~selfcontact_retarget.core.geometry.skin.penetration_depths` on this
    reference's winding numbers and distances."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    inside = winding_numbers(posed, p, body) > 0.5
    depth = np.zeros(len(p))
    if inside.any():
        depth[inside] = distances(posed, p[inside], body)
    return depth, inside
