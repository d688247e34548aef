"""The avatar's skin for its profile: the skinned rest mesh decimated to a vertex budget, its
bone weights moved onto the canonical bones, each vertex's body region.

Weights: a rig bone that the rig map names moves as its canonical bone does; an unmapped deform
bone (a twist bone, a breast bone) is carried by its parent with its rest offset (as the bake
and the live step leave it), so it moves as its nearest mapped ancestor's canonical bone; a
bone with no mapped ancestor stays in rest (the "static" bone, index B). A vertex keeps its four
heaviest canonical bones, renormalised, as Blender's Armature modifier normalises them: the
skin's coarse description (its regions, the solver's solid).

Given the rig (``blender.skin_rig`` reads it), each vertex also keeps every deform bone the
mesh blends it by, as Blender's Armature modifier blends them: onto the canonical motions, the
B-bones' segments and the bones constraints drive (``skin_rig``), so that the profile's skin is
the mesh Blender shows.

Decimation: vertex clustering on a grid, never across two dominant bones, with a finer grid on
the hands and fingers (fingertip contacts are measured there); each cluster is represented by
its original vertex nearest the cluster's mean, so a kept vertex moves exactly as that vertex of
the full mesh does. Every triangle is remapped onto the representatives and only the collapsed
ones are dropped, so a closed mesh stays a closed surface for the winding numbers.
"""

from __future__ import annotations

import itertools
import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..core.formats.avatar_skin import AvatarSkin
from ..core.geometry import transforms
from ..core.geometry.skin import INFLUENCES, Skin
from ..core.model.body_model import Skeleton
from ..core.model.control_rigs import deform_twins
from ..core.model.humanoid import BoneKind, Topology
from ..core.model.pose import world_from_local
from ..core.model.skin_regions import REGION_INDEX, bone_regions
from ..core.model.skin_rig import SkinRig
from .skin_rig import RigDescription, RigSamples, SkinColumns, skin_columns

Array = NDArray[np.float64]
IntArray = NDArray[np.int64]

logger = logging.getLogger(__name__)

SKIN_VERTEX_BUDGET = 6000
"""Vertices the profile's skin keeps at most (about 0.4 MB in the profile)."""

HAND_REFINEMENT = 3.0
"""The hands' and fingers' grid cell is the body's divided by this."""

SAMPLE_POSES = 24
"""Poses over which a vertex with more than four bones picks the four that serve it best."""

SAMPLE_ANGLES = {BoneKind.PELVIS: 0.0, BoneKind.SPINE: 0.25, BoneKind.HEAD: 0.3,
                 BoneKind.CLAVICLE: 0.3, BoneKind.UPPER_ARM: 2.0, BoneKind.FOREARM: 1.5,
                 BoneKind.HAND: 0.8, BoneKind.METACARPAL: 0.2, BoneKind.PHALANX: 1.2,
                 BoneKind.THIGH: 1.2, BoneKind.SHIN: 1.5, BoneKind.FOOT: 0.6}
"""Radians: how far each kind of bone turns from its parent in those poses, at most (about the
range a body moves it through: an upper arm far more than a vertebra)."""

MAX_SOURCE_BONES = 8
"""A vertex's heaviest bones considered for its four (the rest give theirs to the kept)."""

MISFIT_PENALTY = 20.0
"""Metres of distance from its cluster's mean that a millimetre of four-bone misfit counts as
(over the sample poses): a cluster is represented by a vertex that four bones move exactly
wherever it has one within centimetres of its mean."""

_FINE_PARTS = ("hand", "fingers")


@dataclass(frozen=True, eq=False)
class SkinnedMesh:
    """The rest mesh an armature deforms, as the scene shows it before the Armature modifier:
    world ``vertices`` (N, 3), ``triangles`` (T, 3), and its vertex-group weights in rows:
    vertex n's groups are ``group_index[group_starts[n]:group_starts[n + 1]]`` (into
    ``group_names``) with weights ``group_weight`` likewise; ``name`` the mesh object(s)."""

    vertices: Array
    triangles: IntArray
    group_starts: IntArray
    group_index: IntArray
    group_weight: Array
    group_names: tuple[str, ...]
    name: str = ""

    def __post_init__(self) -> None:
        v = np.asarray(self.vertices, dtype=np.float64)
        if v.ndim != 2 or v.shape[1] != 3 or not np.all(np.isfinite(v)):
            raise ValueError(f"SkinnedMesh.vertices: expected finite (N, 3), got {v.shape}")
        starts = np.asarray(self.group_starts, dtype=np.int64)
        if starts.shape != (len(v) + 1,) or starts[0] != 0 or np.any(np.diff(starts) < 0):
            raise ValueError(f"SkinnedMesh.group_starts: expected {len(v) + 1} ascending "
                             f"offsets from 0, got shape {starts.shape}")
        index = np.asarray(self.group_index, dtype=np.int64)
        weight = np.asarray(self.group_weight, dtype=np.float64)
        if index.shape != (starts[-1],) or weight.shape != index.shape:
            raise ValueError(f"SkinnedMesh: expected {starts[-1]} group entries, got "
                             f"{index.shape} and {weight.shape}")
        if index.size and (index.min() < 0 or index.max() >= len(self.group_names)):
            raise ValueError("SkinnedMesh.group_index: expected indices into group_names")
        object.__setattr__(self, "vertices", v)
        object.__setattr__(self, "triangles", np.asarray(self.triangles, dtype=np.int64))
        object.__setattr__(self, "group_starts", starts)
        object.__setattr__(self, "group_index", index)
        object.__setattr__(self, "group_weight", weight)


def canonical_followers(rig_names: Sequence[str], rig_parents: Sequence[int],
                        bone_map: Mapping[str, str], topology: Topology,
                        twins: Mapping[str, str] | None = None) -> IntArray:
    """For each rig bone (R,), the canonical bone index whose motion it follows: its own if the
    map names it, else its nearest mapped ancestor's, else B (it stays in rest). A parent
    may be the bone a constraint makes it follow (which can loop: a loop stays in rest). ``twins``:
    bones that move as another does though neither is the other's ancestor (a control rig's
    mechanism bone and its deform twin, ``control_rigs.deform_twins``); an ancestor whose twin
    is mapped is taken as that twin."""
    static = len(topology.bones)
    own = {rig: topology.bone_index[c] for c, rig in bone_map.items() if c in topology.bone_index}
    twins = twins or {}
    out = np.full(len(rig_names), static, dtype=np.int64)
    for r in range(len(rig_names)):
        b, steps = r, 0
        while b >= 0 and steps <= len(rig_names):  # (a parent taken from a constraint may loop)
            name = rig_names[b]
            if name in own or twins.get(name) in own:
                out[r] = own[name if name in own else twins[name]]
                break
            b, steps = rig_parents[b], steps + 1
    return out


ROOT_SAMPLE_TURN = 0.6
"""Radians: how far sample poses with a root motion turn the pelvis, at most."""

ROOT_SAMPLE_SHIFT = 0.3
"""Metres: how far sample poses with a root motion move the pelvis, at most along each axis."""


def sample_poses(skeleton: Skeleton, count: int = SAMPLE_POSES, seed: int = 0,
                 scale: float = 1.0, root_motion: bool = False) -> tuple[Array, Array, Array]:
    """``count`` poses of ``skeleton``: local rotations (S, B, 4) (w, x, y, z), every bone
    turned from rest about a random axis by up to ``scale`` times its kind's ``SAMPLE_ANGLES``
    (seeded), the root's positions (S, 3) and their world frames (S, B, 4, 4). The root stays
    in rest unless ``root_motion``: then the pelvis turns (up to ``ROOT_SAMPLE_TURN``) and
    moves (up to ``ROOT_SAMPLE_SHIFT``) too."""
    rng = np.random.default_rng(seed)
    n = len(skeleton.topology.bones)
    axis = rng.normal(size=(count, n, 3))
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    most = scale * np.array([SAMPLE_ANGLES[b.kind] for b in skeleton.topology.bones])
    if root_motion:
        most = np.where([b.kind == BoneKind.PELVIS for b in skeleton.topology.bones],
                        ROOT_SAMPLE_TURN, most)
    angle = rng.uniform(0.0, 1.0, size=(count, n, 1)) * most[:, None]
    quats = np.concatenate([np.cos(angle / 2), np.sin(angle / 2) * axis], axis=-1)
    roots = np.broadcast_to(skeleton.rest_frames[0, :3, 3], (count, 3)).copy()
    if root_motion:
        roots += rng.uniform(-ROOT_SAMPLE_SHIFT, ROOT_SAMPLE_SHIFT, size=(count, 3))
    return quats, roots, world_from_local(skeleton, quats, roots).frames


def sample_motions(skeleton: Skeleton, count: int = SAMPLE_POSES, seed: int = 0) -> Array:
    """Each skinning bone's motion (S, B + 1, 4, 4) over ``count`` poses of ``skeleton``
    (:func:`sample_poses`), the static bone unmoved."""
    return motions_of(skeleton, sample_poses(skeleton, count, seed)[2])


def motions_of(skeleton: Skeleton, frames: Array) -> Array:
    """The skinning bones' motions (S, B + 1, 4, 4) at world frames (S, B, 4, 4): W W0^-1, and
    the identity for the static bone."""
    out = np.empty((len(frames), frames.shape[1] + 1, 4, 4))
    out[:, :-1] = frames @ transforms.rigid_inverse(skeleton.rest_frames)
    out[:, -1] = np.eye(4)
    return out


def canonical_weights(mesh: SkinnedMesh, followers: Mapping[str, int], motions: Array
                      ) -> tuple[IntArray, Array, Array]:
    """Each vertex's canonical bones (N, 4), their weights (N, 4) summing to 1, and how far
    (RMS over the samples, metres) the four leave it from its full blend (N,), from the groups
    named for deform bones (``followers``: deform rig bone name -> canonical index).
    ``motions`` (S, B + 1, 4, 4) sample motions of the bones (:func:`sample_motions`): a
    vertex weighed by more than four bones keeps the four that reproduce its full blend best
    over them, with weights fitted to it (a bone beside the shoulder moves nothing like a
    vertebra whose weight is smaller). A vertex no deform bone weighs stays in rest (the
    static bone, the last)."""
    n, bones = len(mesh.vertices), motions.shape[1]
    column = np.array([followers.get(g, -1) for g in mesh.group_names], dtype=np.int64)
    cols = column[mesh.group_index] if mesh.group_index.size else mesh.group_index
    rows = np.repeat(np.arange(n), np.diff(mesh.group_starts))
    keep = (cols >= 0) & (mesh.group_weight > 0)
    dense = np.zeros((n, bones))
    np.add.at(dense, (rows[keep], cols[keep]), mesh.group_weight[keep])
    dense[dense.sum(axis=1) <= 0, bones - 1] = 1.0
    dense /= dense.sum(axis=1, keepdims=True)
    order = np.argsort(-dense, axis=1, kind="stable")
    top = order[:, :INFLUENCES].copy()
    weights = np.take_along_axis(dense, top, axis=1)
    misfit = np.zeros(n)
    for v in np.flatnonzero(np.count_nonzero(dense, axis=1) > INFLUENCES):
        used = order[v, :int(np.count_nonzero(dense[v]))][:MAX_SOURCE_BONES]
        top[v], weights[v], misfit[v] = _best_four(mesh.vertices[v], used, dense[v, used],
                                                   motions)
    weights /= weights.sum(axis=1, keepdims=True)
    return top.astype(np.int64), weights, misfit


def _best_four(rest: Array, bones: IntArray, weights: Array, motions: Array
               ) -> tuple[IntArray, Array, float]:
    """Of a vertex's bones (K,) with weights (K,), the four and their weights (summing to 1,
    fitted by least squares) whose blend is nearest its full blend over the sample
    ``motions`` (S, B + 1, 4, 4), and how far from it they leave the vertex (RMS, metres)."""
    m = motions[:, bones]
    moved = m[..., :3, :3] @ rest + m[..., :3, 3]  # (S, K, 3)
    full = np.einsum("k,skj->sj", weights / weights.sum(), moved).ravel()
    columns = np.moveaxis(moved, 1, -1).reshape(-1, len(bones))  # (3 S, K)
    best, best_error = (bones[:INFLUENCES], weights[:INFLUENCES] / weights[:INFLUENCES].sum()), \
        np.inf
    kkt = np.zeros((INFLUENCES + 1, INFLUENCES + 1))
    kkt[-1, :-1] = kkt[:-1, -1] = 1.0
    for kept in itertools.combinations(range(len(bones)), INFLUENCES):
        a = columns[:, list(kept)]
        # least squares with the weights summing to one (Lagrange), negatives cut
        kkt[:-1, :-1] = 2.0 * a.T @ a
        rhs = np.concatenate([2.0 * a.T @ full, [1.0]])
        try:
            w = np.linalg.solve(kkt, rhs)[:-1]
        except np.linalg.LinAlgError:
            w = weights[list(kept)].copy()
        w = np.maximum(w, 0.0)
        if w.sum() <= 0:
            continue
        w /= w.sum()
        error = float(np.square(a @ w - full).sum())
        if error < best_error:
            best, best_error = (bones[list(kept)], w), error
    return best[0], best[1], float(np.sqrt(max(best_error, 0.0) / len(motions)))


def _clusters(points: Array, dominant: IntArray, fine: NDArray[np.bool_], cell: float
              ) -> IntArray:
    """Cluster index (N,) of each vertex: one per (dominant bone, grid cell), the cell
    ``cell`` or, where ``fine``, ``cell / HAND_REFINEMENT``."""
    size = np.where(fine, cell / HAND_REFINEMENT, cell)[:, None]
    keys = np.column_stack([dominant, fine, np.floor(points / size).astype(np.int64)])
    _, inverse = np.unique(keys, axis=0, return_inverse=True)
    return inverse.reshape(-1)


def decimation_clusters(points: Array, dominant: IntArray, fine: NDArray[np.bool_],
                        budget: int) -> IntArray:
    """Clusters (N,) with at most ``budget`` of them, as few cells merged as that allows (the
    grid cell found by bisection; the mesh as it is when it is within the budget)."""
    if len(points) <= budget:
        return np.arange(len(points))
    extent = float(np.ptp(points, axis=0).max()) or 1.0
    low, high = 1e-5 * extent, extent
    for _ in range(40):
        mid = np.sqrt(low * high)
        if _clusters(points, dominant, fine, mid).max() + 1 > budget:
            low = mid
        else:
            high = mid
    return _clusters(points, dominant, fine, high)


def palette_influences(mesh: SkinnedMesh, keep: IntArray, deform: set[str],
                       columns: SkinColumns, armature: Array, static: int
                       ) -> tuple[IntArray, Array]:
    """Each kept vertex's palette columns and weights (V, K) as Blender's Armature modifier
    blends them: every group of a deform bone (``deform``), its weight over their sum, a
    B-bone's weight split between the two segment boundaries its rest position falls between;
    a vertex with no deform weight stays in rest (the static bone)."""
    inverse = np.linalg.inv(armature)
    names = mesh.group_names
    rows: list[dict[int, float]] = []
    for v in keep:
        lo, hi = mesh.group_starts[v], mesh.group_starts[v + 1]
        pairs = [(names[g], w) for g, w in zip(mesh.group_index[lo:hi], mesh.group_weight[lo:hi],
                                               strict=True) if w > 0 and names[g] in deform]
        total = sum(w for _, w in pairs)
        row: dict[int, float] = {}
        if total <= 1e-4:
            row[static] = 1.0
        for name, w in pairs if total > 1e-4 else ():
            for column, part in columns.influences(name, w / total, mesh.vertices[v], inverse):
                row[column] = row.get(column, 0.0) + part
        rows.append(row)
    width = max((len(r) for r in rows), default=1)
    out_c = np.full((len(rows), width), static, dtype=np.int64)
    out_w = np.zeros((len(rows), width))
    for k, row in enumerate(rows):
        out_c[k, :len(row)] = list(row)
        out_w[k, :len(row)] = list(row.values())
    return out_c, out_w


def avatar_skin(mesh: SkinnedMesh, rig_names: Sequence[str], rig_parents: Sequence[int],
                deform: Sequence[bool], bone_map: Mapping[str, str], skeleton: Skeleton,
                budget: int = SKIN_VERTEX_BUDGET, rig: RigDescription | None = None,
                samples: RigSamples | None = None) -> AvatarSkin:
    """The profile's skin of ``mesh`` (see the module's docstring). ``rig_names`` (R,),
    ``rig_parents`` (R,) (-1 for a root) and ``deform`` (R,) describe the armature's bones;
    ``bone_map`` maps canonical bone names to rig bone names; ``skeleton`` is the avatar's
    canonical skeleton. A control rig's deform bones that hang from its mechanism bones
    follow those bones' mapped deform twins (Rigify's breasts and pelvis from ``ORG-spine``).
    ``rig``: the armature's bones, constraints and B-bones (:mod:`.skin_rig`); with it the skin
    also reproduces what constraints and B-bones make of the mesh; ``samples`` the rig posed as
    the retarget poses it (a control rig), which says which bones keep to which canonical
    bone."""
    if budget < 100:
        raise ValueError(f"expected a skin vertex budget of at least 100, got {budget}")
    if len(mesh.triangles) == 0:
        raise ValueError(f"the mesh {mesh.name!r} has no faces to make a skin of")
    topology = skeleton.topology
    twins = deform_twins(rig_names)
    follow = canonical_followers(rig_names, rig_parents, bone_map, topology, twins)
    followers = {n: int(f) for n, f, d in zip(rig_names, follow, deform, strict=True) if d}
    index, weights, misfit = canonical_weights(mesh, followers, sample_motions(skeleton))
    dominant = index[:, 0]
    regions = bone_regions(topology)[dominant]
    fine_regions = [REGION_INDEX[f"{p}_{s}"] for p in _FINE_PARTS for s in ("l", "r")]
    fine = np.isin(regions, fine_regions)
    cluster = decimation_clusters(mesh.vertices, dominant, fine, budget)
    count = int(cluster.max()) + 1
    # the representative: the vertex nearest its cluster's mean, the four-bone misfit
    # counting as a distance (an exact vertex where the cluster has one)
    sums = np.zeros((count, 3))
    np.add.at(sums, cluster, mesh.vertices)
    mean = sums / np.bincount(cluster, minlength=count)[:, None]
    score = np.linalg.norm(mesh.vertices - mean[cluster], axis=1) + MISFIT_PENALTY * misfit
    order = np.lexsort((score, cluster))
    first = np.flatnonzero(np.diff(cluster[order], prepend=-1))
    keep = order[first]  # (count,), cluster c's representative at row c
    tri = cluster[mesh.triangles]
    tri = tri[(tri[:, 0] != tri[:, 1]) & (tri[:, 1] != tri[:, 2]) & (tri[:, 0] != tri[:, 2])]
    skin = Skin(mesh.vertices[keep], index[keep], weights[keep], tri, regions[keep])
    logger.info("skin of %r: %d of %d vertices, %d triangles; four-bone misfit over the "
                "sample poses at most %.2f mm RMS", mesh.name, count, len(mesh.vertices),
                len(tri), 1e3 * float(misfit[keep].max(initial=0.0)))
    if rig is None:
        return AvatarSkin(skin, dominant[keep], keep.astype(np.int64), mesh.name)
    mapped = set(bone_map.values())
    anchors = {mechanism for mechanism, twin in twins.items() if twin in mapped}
    static = len(topology.bones)
    deform_names = set(followers)
    used = sorted({mesh.group_names[g] for v in keep
                   for g, w in zip(mesh.group_index[mesh.group_starts[v]:mesh.group_starts[v + 1]],
                                   mesh.group_weight[mesh.group_starts[v]:
                                                     mesh.group_starts[v + 1]], strict=True)
                   if w > 0 and mesh.group_names[g] in deform_names})
    columns = skin_columns(rig, follow, anchors, used, static, samples)
    c, w = palette_influences(mesh, keep, deform_names, columns, rig.armature, static)
    if columns.rig is None and np.count_nonzero(w > 0, axis=1).max(initial=0) <= INFLUENCES:
        return AvatarSkin(skin, dominant[keep], keep.astype(np.int64), mesh.name)
    # the mesh's own blend: every deform bone of a vertex, as many as it has
    skin_rig = columns.rig if columns.rig is not None else SkinRig.empty(rig.armature)
    return AvatarSkin(skin, dominant[keep], keep.astype(np.int64), mesh.name, skin_rig, c, w)


def skinned_mesh(vertices: ArrayLike, triangles: ArrayLike, groups: Sequence[Sequence[tuple[
        int, float]]], group_names: Sequence[str], name: str = "") -> SkinnedMesh:
    """A :class:`SkinnedMesh` from per-vertex lists of (group index, weight) pairs."""
    counts = np.array([len(g) for g in groups], dtype=np.int64)
    flat = [pair for g in groups for pair in g]
    return SkinnedMesh(np.asarray(vertices, dtype=np.float64), np.asarray(triangles),
                       np.concatenate([[0], np.cumsum(counts)]).astype(np.int64),
                       np.array([p[0] for p in flat], dtype=np.int64),
                       np.array([p[1] for p in flat], dtype=np.float64),
                       tuple(group_names), name)


__all__ = ["HAND_REFINEMENT", "SKIN_VERTEX_BUDGET", "SkinnedMesh", "avatar_skin",
           "canonical_followers", "canonical_weights", "decimation_clusters", "motions_of",
           "palette_influences", "sample_motions", "sample_poses",
           "skinned_mesh"]
