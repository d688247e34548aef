"""A skinned triangle mesh: linear-blend skinning for a batch of poses, and the measures taken
on the deformed skin (the gap between two parts, how deep points sink into the body, the share
of vertices inside it).

Everything works on integer part labels that the caller gives meaning to (the avatar profile
labels vertices with body regions); nothing here knows about bones by name.

Inside/outside is decided on the whole body, never by the side of one part's nearest face: a
point is inside where its generalised winding number with respect to the body's triangles is
above one half. The triangles the query points themselves belong to (a hand's own arm) are left
out of the sum; the hole that leaves (at the shoulder) subtends a small solid angle from
anywhere the points can reach, so the number degrades by that little.

Speed: the triangles are grouped at rest into clusters that never span two labels (a grid over
the rest positions, per label), and neighbouring clusters into groups. At a pose, a group or a
cluster seen from farther than ``FAR_FACTOR`` times its radius adds its dipole term (its
area-weighted normal over the distance cubed, Barill et al. 2018, order one); nearer clusters
add their triangles' exact solid angles. Distances to the surface take only the clusters whose
bounding sphere can hold the nearest point.

The arithmetic runs in the compiled loops of ``kernels.skin`` (their only implementation; as
plain Python where numba is missing or ``compiled.use_kernels(False)``); this module holds the
skin's data, its checks and the measures' API. The numpy reference the tests hold the loops to
is ``tests/core/reference/skin.py``.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..kernels import skin as skin_kernels
from ..kernels.arrays import contiguous

Array = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]

INFLUENCES = 4
"""Bone influences per vertex."""

FAR_FACTOR = 2.5
"""A cluster farther than this many of its radii adds its dipole term, not its triangles."""

CLUSTER_CELL = 0.03
"""Metres: the grid cell that groups triangles into clusters at rest."""

GROUP_FACTOR = 4
"""Clusters are grouped on a grid this many times coarser (the second level of the
queries)."""

WEIGHT_TOLERANCE = 1e-6


@dataclass(frozen=True, eq=False)
class Skin:
    """A skinned mesh in rest: ``rest`` (V, 3) positions, ``bones`` (V, 4) the bone index of
    each influence (into the bone axis of the matrices :meth:`posed` takes), ``weights`` (V, 4)
    their weights (non-negative, each row summing to 1; an unused influence has weight 0),
    ``triangles`` (T, 3) vertex indices wound counter-clockwise seen from outside, and
    ``labels`` (V,) a part label per vertex (any non-negative integers)."""

    rest: Array
    bones: IntArray
    weights: Array
    triangles: IntArray
    labels: IntArray

    def __post_init__(self) -> None:
        rest = np.asarray(self.rest, dtype=np.float64)
        v = len(rest)
        checks = (("rest", rest, (v, 3)),
                  ("bones", np.asarray(self.bones), (v, INFLUENCES)),
                  ("weights", np.asarray(self.weights), (v, INFLUENCES)),
                  ("labels", np.asarray(self.labels), (v,)))
        for name, value, shape in checks:
            if value.shape != shape:
                raise ValueError(f"Skin.{name}: expected shape {shape}, got {value.shape}")
        tri = np.asarray(self.triangles)
        if tri.ndim != 2 or tri.shape[1] != 3:
            raise ValueError(f"Skin.triangles: expected shape (T, 3), got {tri.shape}")
        weights = np.asarray(self.weights, dtype=np.float64)
        if not (np.all(np.isfinite(rest)) and np.all(np.isfinite(weights))):
            raise ValueError("Skin: expected finite rest positions and weights")
        if np.any(weights < 0) or np.any(np.abs(weights.sum(axis=1) - 1.0) > WEIGHT_TOLERANCE):
            raise ValueError("Skin.weights: expected non-negative weights summing to 1 per "
                             "vertex")
        if tri.size and (tri.min() < 0 or tri.max() >= v):
            raise ValueError(f"Skin.triangles: expected vertex indices in [0, {v}), got "
                             f"[{tri.min()}, {tri.max()}]")
        bones = np.asarray(self.bones, dtype=np.int64)
        if bones.size and bones.min() < 0:
            raise ValueError("Skin.bones: expected non-negative bone indices")
        labels = np.asarray(self.labels, dtype=np.int64)
        if labels.size and labels.min() < 0:
            raise ValueError("Skin.labels: expected non-negative labels")
        object.__setattr__(self, "rest", contiguous(rest))
        object.__setattr__(self, "weights", contiguous(weights))
        object.__setattr__(self, "bones", contiguous(bones))
        object.__setattr__(self, "triangles", tri.astype(np.int64))
        object.__setattr__(self, "labels", labels)

    @property
    def vertex_count(self) -> int:
        return len(self.rest)

    def posed(self, matrices: ArrayLike) -> Array:
        """Linear-blend skinning: vertex positions (..., V, 3) for bone matrices
        (..., B, 4, 4) (each bone's rigid motion from rest to the pose, in the rest positions'
        space): sum over influences of weight * (M_bone @ rest)."""
        m = np.asarray(matrices, dtype=np.float64)
        if m.ndim < 3 or m.shape[-2:] != (4, 4):
            raise ValueError(f"expected bone matrices (..., B, 4, 4), got shape {m.shape}")
        if self.bones.size and self.bones.max() >= m.shape[-3]:
            raise ValueError(f"the skin uses bone {int(self.bones.max())}, the matrices have "
                             f"{m.shape[-3]} bones")
        lead = m.shape[:-3]
        flat = m.reshape(-1, *m.shape[-3:])
        out = np.empty((len(flat), self.vertex_count, 3))
        skin_kernels.blend_skin(self.rest, self.bones, self.weights, contiguous(flat), out)
        return out.reshape(*lead, self.vertex_count, 3)


def triangle_labels(skin: Skin, priority: ArrayLike) -> IntArray:
    """A label per triangle (T,): of its three vertices' labels, the one with the highest
    ``priority`` (L,) (a triangle with a fingertip vertex belongs to the finger)."""
    rank = np.asarray(priority, dtype=np.float64)[skin.labels[skin.triangles]]
    pick = np.argmax(rank, axis=1)
    return skin.labels[skin.triangles[np.arange(len(pick)), pick]]


# ----------------------------------------------------------------------------- clusters


@dataclass(frozen=True, eq=False)
class SurfaceClusters:
    """Triangles (T, 3) grouped for fast queries: ``order`` (T,) the triangles sorted by
    cluster, ``starts`` (C + 1,) where each cluster's run begins in ``order``, ``label`` (C,)
    each cluster's triangle label, and ``groups`` (G + 1,) where each group of neighbouring
    clusters (a grid ``GROUP_FACTOR`` times coarser, one label) begins among the clusters."""

    triangles: IntArray
    order: IntArray
    starts: IntArray
    label: IntArray
    groups: IntArray

    @classmethod
    def of(cls, rest: ArrayLike, triangles: ArrayLike, labels: ArrayLike,
           cell: float = CLUSTER_CELL) -> SurfaceClusters:
        """Clusters of ``triangles`` (T, 3) over vertices ``rest`` (V, 3): one per (label,
        grid cell of side ``cell`` holding the triangle's centroid); ``labels`` (T,)."""
        tri = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
        lab = np.asarray(labels, dtype=np.int64).reshape(-1)
        if len(lab) != len(tri):
            raise ValueError(f"expected one label per triangle ({len(tri)}), got {len(lab)}")
        if cell <= 0:
            raise ValueError(f"expected a positive cluster cell, got {cell}")
        if len(tri) == 0:
            raise ValueError("expected at least one triangle to cluster")
        centroid = np.asarray(rest, dtype=np.float64)[tri].mean(axis=1)
        coarse = np.floor(centroid / (cell * GROUP_FACTOR)).astype(np.int64)
        fine = np.floor(centroid / cell).astype(np.int64)
        # sorted by (label, group cell, cell): a group's clusters are consecutive
        keys = np.column_stack([lab, coarse, fine])
        unique, cluster = np.unique(keys, axis=0, return_inverse=True)
        cluster = cluster.reshape(-1)
        order = np.argsort(cluster, kind="stable")
        counts = np.bincount(cluster, minlength=len(unique))
        starts = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        group_of = np.unique(unique[:, :4], axis=0, return_inverse=True)[1].reshape(-1)
        groups = np.concatenate([[0], np.cumsum(np.bincount(group_of))]).astype(np.int64)
        return cls(tri, order, starts, unique[:, 0].copy(), groups)

    @property
    def count(self) -> int:
        return len(self.starts) - 1

    def at(self, vertices: ArrayLike) -> PosedClusters:
        """The clusters over vertex positions (V, 3) of one pose."""
        v = np.asarray(vertices, dtype=np.float64)
        c, g = self.count, len(self.groups) - 1
        arrays = [np.empty((1, len(self.order), 3, 3)), np.empty((c, 3)), np.empty(c),
                  np.empty((c, 3)), np.empty((g, 3)), np.empty(g), np.empty((g, 3))]
        skin_kernels.pose_clusters(contiguous(v), self._sorted, self.starts, self.groups,
                                   *arrays)
        return PosedClusters(self, arrays[0][0], *arrays[1:])

    @cached_property
    def _sorted(self) -> IntArray:
        """The triangles (T, 3) in cluster order."""
        return contiguous(self.triangles[self.order])


@dataclass(frozen=True, eq=False)
class PosedClusters:
    """:class:`SurfaceClusters` at one pose: ``corners`` (T, 3, 3) the triangles in cluster
    order, per cluster its ``centre`` (C, 3), ``radius`` (C,) (every corner within it) and
    dipole ``moment`` (C, 3) (half the sum of its triangles' edge cross products), and the same
    per group of clusters (G, 3), (G,), (G, 3)."""

    clusters: SurfaceClusters
    corners: Array
    centre: Array
    radius: Array
    moment: Array
    group_centre: Array
    group_radius: Array
    group_moment: Array

    def _chosen(self, labels: BoolArray | None) -> IntArray:
        """The clusters whose label is chosen by ``labels`` (L,) (None: all)."""
        c = self.clusters
        if labels is None:
            return np.arange(c.count)
        chosen = np.asarray(labels, dtype=bool)
        within = c.label < len(chosen)
        keep = np.zeros(c.count, dtype=bool)
        keep[within] = chosen[c.label[within]]
        return np.flatnonzero(keep)

    def _mask(self, chosen: IntArray) -> BoolArray:
        mask = np.zeros(self.clusters.count, dtype=np.bool_)
        mask[chosen] = True
        return mask

    def _kernel_distances(self, p: Array, chosen: IntArray, shared: bool, out: Array
                            ) -> None:
        c = self.clusters
        skin_kernels.cluster_distances(contiguous(p), self._constants, c.starts, self.centre,
                                       self.radius, c.groups, self.group_centre,
                                       self.group_radius, self._mask(chosen), shared, out)

    @cached_property
    def _corners4(self) -> Array:
        """``corners`` (1, T, 3, 3) as the compiled kernels take them."""
        return contiguous(self.corners[None])

    @cached_property
    def _constants(self) -> Array:
        """The triangles' closest-point constants (T, 16) for the compiled kernels."""
        out = np.empty((len(self.corners), 16))
        skin_kernels.triangle_constants(self._corners4, out)
        return out

    def winding_numbers(self, points: ArrayLike, labels: BoolArray | None = None) -> Array:
        """Generalised winding numbers (P,) of points (P, 3) with respect to the triangles
        whose label is chosen by ``labels`` (L,) of bool (None: all): near clusters exactly,
        far ones by their dipoles."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        chosen = self._chosen(labels)
        out = np.zeros(len(p))
        if len(p) == 0 or len(chosen) == 0:
            return out
        c = self.clusters
        skin_kernels.cluster_winding(contiguous(p), self._corners4, c.starts, self.centre,
                                     self.radius, self.moment, c.groups, self.group_centre,
                                     self.group_radius, self.group_moment, self._mask(chosen),
                                     FAR_FACTOR, out)
        return out

    def distances(self, points: ArrayLike, labels: BoolArray | None = None) -> Array:
        """Unsigned distances (P,) from points (P, 3) to the triangles whose label is chosen
        by ``labels`` (None: all); inf where no triangle is chosen."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        chosen = self._chosen(labels)
        out = np.full(len(p), np.inf)
        if len(p) == 0 or len(chosen) == 0:
            return out
        self._kernel_distances(p, chosen, False, out)
        return out


# ----------------------------------------------------------------------------- measures


def penetration_depths(posed: PosedClusters, points: ArrayLike, body: BoolArray
                       ) -> tuple[Array, BoolArray]:
    """How deep points (P, 3) lie inside the body made of the triangles whose label ``body``
    (L,) chooses (their winding number above one half), metres (P,) (0 outside), and which
    are inside (P,)."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    inside = posed.winding_numbers(p, body) > 0.5
    depth = np.zeros(len(p))
    if inside.any():
        depth[inside] = posed.distances(p[inside], body)
    return depth, inside


def region_gap(posed: PosedClusters, points: ArrayLike, touched: BoolArray) -> float:
    """The smallest distance (metres) from points (P, 3) (the toucher's vertices) to the
    triangles whose label ``touched`` (L,) chooses; inf where there is none of either."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    chosen = posed._chosen(touched)
    if len(p) == 0 or len(chosen) == 0:
        return float("inf")
    out = np.empty(len(p))
    posed._kernel_distances(p, chosen, True, out)
    return float(out.min())


def inside_share(inside: ArrayLike) -> float:
    """The share of points inside the body (the penetration ratio of MeshRet, NeurIPS 2024),
    over every frame and point of ``inside`` (..., P) of bool; 0 for none."""
    a = np.asarray(inside, dtype=bool)
    return float(a.mean()) if a.size else 0.0


__all__ = ["CLUSTER_CELL", "FAR_FACTOR", "INFLUENCES", "PosedClusters", "Skin",
           "SurfaceClusters", "inside_share", "penetration_depths", "region_gap",
           "triangle_labels"]
