"""Egocentric coordinates (Appendix C): encode targets on the source body, decode on another.

A target p_j is written, for every surface element s_i it may see, as the closest point x_ij
(kept as element parameters), the offset v_ij = p_j - x_ij, two normalised weights (lambda over
the body's elements, lambda_g over the elements and the floor) and the kinematic normalisation
tau_ij: the extent along v_ij's direction of the chain of bones from the element's root to the
target's bone (Eq. 2, absolute projections, DESIGN section 9). Decoding finds the same surface
points on the destination body (in its "raw" pose), scales each offset by tau'_ij / tau_ij and
blends with Eq. 1: the horizontal position from lambda, the vertical one from lambda_g with the
floor's height term.

Everything here is arrays with leading batch axes ``...`` (frames of a take, or nothing). The
one-off work lives in :class:`EgocentricMap`: the shared element set, the target table, the
own-limb exclusion mask and the tau chains as index arrays, one set per body.

Where numba is installed, :func:`encode_posed` and :func:`decode` hand the per-pair work to the
compiled kernels of :mod:`.kernels` (for inputs with at most one batch axis); the numpy code
here is their twin, with the same results, and serves everywhere else.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import NDArray

from ..conventions import DISTANCE_EPSILON
from ..kernels import egocentric as kernels
from ..model.body_model import BodyModel
from ..model.humanoid import FINGERS, SIDES, BoneKind, Topology, finger_bone_name
from ..model.pose import BodyPose
from ..model.surface import (
    FACE_BEHIND_DEPTH,
    ClosestPoints,
    PosedSurface,
    SurfaceElements,
    raw_weights,
)

Array = NDArray[np.float64]
IntArray = NDArray[np.int64]

TAU_EPSILON = 1e-6
"""Metres. A chain extent below this has no usable scale; its ratio tau'/tau is taken as 1."""


# ------------------------------------------------------------------------------- targets


@dataclass(frozen=True)
class TargetSpec:
    """One retargeted point: on ``bone``, at ``along`` bone lengths along its +Z and ``across``
    bone lengths along its +X, in that bone's frame. ``limb`` names the limb it belongs to
    ("arm_l", "leg_r", ...): the target ignores every element on that limb."""

    name: str
    bone: str
    along: float
    across: float
    limb: str


def _targets() -> tuple[TargetSpec, ...]:
    out: list[TargetSpec] = []
    for s in SIDES:
        # Three points of the hand's rigid frame (seed Figure 18): the wrist, the end of the
        # hand bone, and a point across the hand, so that its orientation is retargeted too.
        out += [TargetSpec(f"wrist_{s}", f"hand_{s}", 0.0, 0.0, f"arm_{s}"),
                TargetSpec(f"hand_end_{s}", f"hand_{s}", 1.0, 0.0, f"arm_{s}"),
                TargetSpec(f"hand_side_{s}", f"hand_{s}", 0.5, 0.5, f"arm_{s}")]
    for s in SIDES:
        out += [TargetSpec(f"ankle_{s}", f"foot_{s}", 0.0, 0.0, f"leg_{s}"),
                TargetSpec(f"toe_{s}", f"foot_{s}", 1.0, 0.0, f"leg_{s}"),
                TargetSpec(f"foot_side_{s}", f"foot_{s}", 0.5, 0.35, f"leg_{s}")]
    for s in SIDES:
        out += [TargetSpec(f"{f}_tip_{s}", finger_bone_name(f, "03", s), 1.0, 0.0, f"arm_{s}")
                for f in FINGERS]
    for s in SIDES:
        out.append(TargetSpec(f"elbow_{s}", f"forearm_{s}", 0.0, 0.0, f"arm_{s}"))
        out.append(TargetSpec(f"knee_{s}", f"shin_{s}", 0.0, 0.0, f"leg_{s}"))
    return tuple(out)


TARGETS: tuple[TargetSpec, ...] = _targets()
"""Every retargeted point (DESIGN section 5): three per hand, three per foot, the ten
fingertips, both elbows and both knees."""

_ARM_KINDS = frozenset({BoneKind.UPPER_ARM, BoneKind.FOREARM, BoneKind.HAND,
                        BoneKind.METACARPAL, BoneKind.PHALANX})
_LEG_KINDS = frozenset({BoneKind.THIGH, BoneKind.SHIN, BoneKind.FOOT})


def limb_of_bone(topology: Topology, bone: str) -> str | None:
    """The limb ("arm_l", "leg_r") a bone belongs to, None for the trunk and head.

    The exclusion rule: a target does not see the elements whose bone is on its own limb (a
    wrist target ignores its own arm, palm and fingers; a fingertip its own hand; a foot target
    its own leg and sole), so that only other body parts pull it. The floor is seen by all."""
    b = topology.bone(bone)
    if b.kind in _ARM_KINDS:
        return f"arm_{b.side}"
    if b.kind in _LEG_KINDS:
        return f"leg_{b.side}"
    return None


def available_targets(body: BodyModel) -> tuple[TargetSpec, ...]:
    """The targets a body can carry (fingertips only with fingers)."""
    index = body.topology.bone_index
    return tuple(t for t in TARGETS if t.bone in index)


@dataclass(frozen=True, eq=False)
class TargetArrays:
    """A target table as arrays for one body: ``bones`` (P,) bone indices, ``offsets`` (P, 2)
    (along, across) in bone lengths."""

    bones: IntArray
    offsets: Array

    @cached_property
    def last_bone(self) -> int:
        """The highest bone index the targets read (-1 for none): a pose for the compiled
        path needs more bones than this (the kernel does not check its indices)."""
        return int(self.bones.max(initial=-1))

    @classmethod
    def build(cls, topology: Topology, targets: Sequence[TargetSpec]) -> TargetArrays:
        return cls(np.array([topology.bone_index[t.bone] for t in targets], dtype=np.int64),
                   np.array([[t.along, t.across] for t in targets], dtype=np.float64)
                   .reshape(-1, 2))

    def positions(self, pose: BodyPose) -> Array:
        """World target positions (..., P, 3) at ``pose``."""
        frames = pose.frames
        if kernels.active() and frames.ndim <= 4 and frames.shape[-3] > self.last_bone:
            # one call, not a dozen numpy operations (the same products and sums)
            out = np.empty((*frames.shape[:-3], self.bones.size, 3))
            batched = frames.ndim == 4
            kernels.target_positions(kernels.contiguous(frames if batched else frames[None]),
                                     kernels.contiguous(pose.lengths if batched
                                                        else pose.lengths[None]),
                                     self.bones, self.offsets,
                                     out if batched else out[None])
            return out
        f = pose.frames[..., self.bones, :, :]
        length = pose.lengths[..., self.bones]
        scale = length[..., None] * self.offsets[:, 0:1]
        side = length[..., None] * self.offsets[:, 1:2]
        return f[..., :3, 3] + scale * f[..., :3, 2] + side * f[..., :3, 0]


# ------------------------------------------------------------------------------ chains


def chain_graph(topology: Topology) -> tuple[tuple[str, str], ...]:
    """Edges (head joint, tail joint) of the normalisation skeleton: every bone except the
    pelvis and the vertebrae, which the shortcut bones replace (pelvis -> hips, pelvis ->
    clavicle root, clavicle root -> skull base). It is a tree over joints that exist, by name,
    in every topology but for the clavicle root."""
    edges = [(b.head, b.tail) for b in topology.bones
             if b.kind not in (BoneKind.PELVIS, BoneKind.SPINE)]
    edges += [(s.head, s.tail) for s in topology.shortcut_bones]
    return tuple(edges)


def element_root_joint(topology: Topology, bone: str) -> str:
    """The root r_i of an element carried by ``bone``: the bone's head joint, except for the
    trunk (pelvis, vertebrae), whose elements are rooted at the pelvis so that bodies with
    different vertebra counts share the same chains."""
    b = topology.bone(bone)
    if b.kind in (BoneKind.PELVIS, BoneKind.SPINE):
        return "pelvis"
    return b.head


def chain_path(edges: Sequence[tuple[str, str]], start: str, end: str) -> list[int]:
    """Indices of the edges on the tree path from joint ``start`` to joint ``end``."""
    neighbours: dict[str, list[tuple[str, int]]] = {}
    for k, (a, b) in enumerate(edges):
        neighbours.setdefault(a, []).append((b, k))
        neighbours.setdefault(b, []).append((a, k))
    if start not in neighbours or end not in neighbours:
        raise KeyError(f"no chain from '{start}' to '{end}': not joints of the chain graph")
    previous: dict[str, tuple[str, int] | None] = {start: None}
    queue = [start]
    while queue:
        node = queue.pop(0)
        if node == end:
            break
        for other, k in neighbours[node]:
            if other not in previous:
                previous[other] = (node, k)
                queue.append(other)
    if end not in previous:
        raise KeyError(f"joints '{start}' and '{end}' are not connected in the chain graph")
    path: list[int] = []
    node = end
    while (step := previous[node]) is not None:
        node, k = step
        path.append(k)
    return path[::-1]


@dataclass(frozen=True, eq=False)
class BodyChains:
    """One body's tau chains as index arrays (K the longest chain).

    ``edge_heads``, ``edge_tails`` (N,) joint indices (into ``topology.joint_names``) of the
    chain graph's edges; ``chains`` (P, E, K) edge indices per (target, element), padded with N
    (a zero vector); ``floor_chains`` (P, 2, K) from the left and right ankles; ``roots`` (E,)
    joint index of each element's root (-1 for the floor); ``target_roots`` (P,) joint index of
    each target bone's head; ``ankles`` (2,) joint indices of the ankles (l, r)."""

    edge_heads: IntArray
    edge_tails: IntArray
    chains: IntArray
    floor_chains: IntArray
    roots: IntArray
    target_roots: IntArray
    ankles: IntArray
    flat_edges: IntArray
    flat_directions: IntArray
    segment_starts: IntArray
    segment_pairs: IntArray

    @classmethod
    def build(cls, topology: Topology, elements: SurfaceElements,
              targets: Sequence[TargetSpec], active: NDArray[np.bool_]) -> BodyChains:
        edges = chain_graph(topology)
        joint_index = {j: k for k, j in enumerate(topology.joint_names)}
        bone_names = topology.bone_names
        roots = [element_root_joint(topology, bone_names[b]) if b >= 0 else None
                 for b in elements.bones]
        starts = [topology.bone(t.bone).head for t in targets]
        paths: dict[tuple[str, str], list[int]] = {}

        def path(a: str, b: str) -> list[int]:
            if (a, b) not in paths:
                paths[(a, b)] = chain_path(edges, a, b)
            return paths[(a, b)]

        chains: list[list[list[int]]] = []
        for j, start in enumerate(starts):
            row = []
            for i, root in enumerate(roots):
                # Only pairs that can ever carry weight get a chain (excluded pairs never do).
                row.append(path(root, start) if root is not None and active[j, i] else [])
            chains.append(row)
        ankles = ["ankle_l", "ankle_r"]
        floor = [[path(a, start) for a in ankles] for start in starts]
        n = len(edges)
        longest = max([len(c) for row in chains for c in row]
                      + [len(c) for row in floor for c in row] + [1])

        def pad(rows: list[list[list[int]]]) -> IntArray:
            out = np.full((len(rows), len(rows[0]) if rows else 0, longest), n, dtype=np.int64)
            for j, row in enumerate(rows):
                for i, c in enumerate(row):
                    out[j, i, :len(c)] = c
            return out

        # The same chains unpadded, for the hot path: one entry per (pair, edge) of every
        # active body pair, grouped by pair; ``segment_starts`` where each pair with edges
        # begins and ``segment_pairs`` its flat (target * E + element) index.
        e = len(roots)
        flat_pairs, flat_edges, flat_dirs, bounds = [], [], [], [0]
        for j in range(len(starts)):
            for i in range(e - 1):
                if roots[i] is None or not active[j, i]:
                    continue
                flat_pairs.append(j * e + i)
                flat_edges += chains[j][i]
                flat_dirs += [j * e + i] * len(chains[j][i])
                bounds.append(len(flat_edges))
        bounds_ = np.array(bounds, dtype=np.int64)
        nonempty = bounds_[1:] > bounds_[:-1]
        return cls(
            flat_edges=np.array(flat_edges, dtype=np.int64),
            flat_directions=np.array(flat_dirs, dtype=np.int64),
            segment_starts=bounds_[:-1][nonempty],
            segment_pairs=np.array(flat_pairs, dtype=np.int64)[nonempty],
            edge_heads=np.array([joint_index[a] for a, _ in edges], dtype=np.int64),
            edge_tails=np.array([joint_index[b] for _, b in edges], dtype=np.int64),
            chains=pad(chains), floor_chains=pad(floor),
            roots=np.array([joint_index[r] if r is not None else -1 for r in roots],
                           dtype=np.int64),
            target_roots=np.array([joint_index[s] for s in starts], dtype=np.int64),
            ankles=np.array([joint_index[a] for a in ankles], dtype=np.int64),
        )

    @cached_property
    def joints_read(self) -> int:
        """How many joints (a prefix of ``topology.joint_names``) these chains read: the
        compiled kernels take joint arrays at least this long."""
        return 1 + max(int(a.max(initial=0)) for a in (
            self.edge_heads, self.edge_tails, self.roots, self.target_roots, self.ankles))

    @cached_property
    def kernel_arguments(self) -> tuple[IntArray, ...]:
        """These chains as the compiled kernels take them (contiguous, taken once): edge heads
        and tails, padded chains, floor chains, element roots, target roots, ankles."""
        return tuple(kernels.contiguous(a) for a in (
            self.edge_heads, self.edge_tails, self.chains, self.floor_chains, self.roots,
            self.target_roots, self.ankles))

    def edge_vectors(self, joints: Array) -> Array:
        """Edge vectors (..., N + 1, 3) from joint positions (..., J, 3); the last is zero
        (the padding of shorter chains)."""
        vec = joints[..., self.edge_tails, :] - joints[..., self.edge_heads, :]
        return np.concatenate([vec, np.zeros((*vec.shape[:-2], 1, 3))], axis=-2)


# --------------------------------------------------------------------------------- map


@dataclass(frozen=True, eq=False)
class EgocentricMap:
    """Everything precomputed once for retargeting from ``source`` to ``destination``.

    ``targets`` (P,) shared target table; ``names`` (E,) the shared element names (the floor
    last); ``active`` (P, E) whether target j may see element i (own-limb exclusion; the floor
    always); the element sets, target arrays and chains per body."""

    targets: tuple[TargetSpec, ...]
    names: tuple[str, ...]
    active: NDArray[np.bool_]
    kinds: IntArray
    source_elements: SurfaceElements
    destination_elements: SurfaceElements
    source_targets: TargetArrays
    destination_targets: TargetArrays
    source_chains: BodyChains
    destination_chains: BodyChains
    missing: tuple[str, ...]

    @classmethod
    def build(cls, source: BodyModel, destination: BodyModel,
              targets: Sequence[TargetSpec] | None = None) -> EgocentricMap:
        """The map between two bodies. Elements present on only one of them are left out (and
        listed in ``missing``); targets default to those both bodies can carry."""
        if targets is None:
            dest_bones = destination.topology.bone_index
            targets = tuple(t for t in available_targets(source) if t.bone in dest_bones)
        targets = tuple(targets)
        src_all = SurfaceElements.from_body(source)
        dst_all = SurfaceElements.from_body(destination)
        shared = set(src_all.names) & set(dst_all.names)
        missing = tuple(sorted((set(src_all.names) | set(dst_all.names)) - shared))
        src = SurfaceElements.from_body(source, only=shared)
        dst = SurfaceElements.from_body(destination, only=shared, order=src.names)
        if src.names != dst.names:
            raise ValueError("the two bodies' surface elements do not line up: "
                             f"{src.names} vs {dst.names}")
        active = np.ones((len(targets), len(src)), dtype=bool)
        topo = source.topology
        element_limbs = [limb_of_bone(topo, topo.bone_names[b]) if b >= 0 else None
                         for b in src.bones]
        for j, t in enumerate(targets):
            for i, limb in enumerate(element_limbs):
                if limb is not None and limb == t.limb:
                    active[j, i] = False
        return cls(
            targets=targets, names=src.names, active=active, kinds=src.kinds.copy(),
            source_elements=src, destination_elements=dst,
            source_targets=TargetArrays.build(source.topology, targets),
            destination_targets=TargetArrays.build(destination.topology, targets),
            source_chains=BodyChains.build(source.topology, src, targets, active),
            destination_chains=BodyChains.build(destination.topology, dst, targets, active),
            missing=missing,
        )

    @property
    def floor_index(self) -> int:
        return len(self.names) - 1

    @cached_property
    def torso_faces(self) -> NDArray[np.bool_]:
        """(E,) whether each element is a triangle of the torso crude mesh (built once: every
        frame asks)."""
        return np.array([m == "torso" for m in self.destination_elements.meshes])

    @cached_property
    def _pose_tables(self) -> dict[int, tuple[Topology, IntArray, Array, int]]:
        return {}

    def pose_tables(self, topology: Topology) -> tuple[IntArray, Array, int]:
        """What the compiled decoding places the destination's joints and raw targets from, for
        a pose of ``topology`` (built once per topology): the joints' owning bones then the
        targets' bones (J + P,), the joints' tail flags (1 for a tail joint, else 0; first
        column) then the targets' (along, across) (J + P, 2), and the highest bone index
        among them."""
        hit = self._pose_tables.get(id(topology))
        if hit is None or hit[0] is not topology:
            owners = [topology.joint_owner[j] for j in topology.joint_names]
            index = np.array([b for b, _ in owners] + self.destination_targets.bones.tolist(),
                             dtype=np.int64)
            flags = np.array([[1.0 if tail else 0.0, 0.0] for _, tail in owners],
                             dtype=np.float64).reshape(-1, 2)
            offsets = np.ascontiguousarray(np.concatenate([flags,
                                                           self.destination_targets.offsets]))
            hit = (topology, index, offsets, int(index.max(initial=-1)))
            self._pose_tables[id(topology)] = hit
        return hit[1:]


# ------------------------------------------------------------------------------ encoding


@dataclass(frozen=True, eq=False)
class Encoding:
    """Egocentric coordinates of P targets on E elements (batch axes ``...``).

    ``parameters`` (..., P, E, 4) element parameters of x_ij; ``offsets`` (..., P, E, 3) v_ij;
    ``lam`` (..., P, E) lambda (0 on the floor), ``lam_g`` (..., P, E) lambda_g; ``tau``
    (..., P, E) Eq. 2 on the source (the floor's from the supporting foot); ``height``
    (..., P) h_j; ``support`` (...) 0 or 1, the supporting (lower) ankle, left or right;
    ``directions`` (3, ..., P, E) the unit offsets, component first, as Eq. 2 took them on the
    source (None: not kept; the decoding takes them from ``offsets`` again)."""

    parameters: Array
    offsets: Array
    lam: Array
    lam_g: Array
    tau: Array
    height: Array
    support: IntArray
    directions: Array | None = None


def encoding_of_targets(encoding: Encoding, index: Sequence[int]) -> Encoding:
    """The encoding of some targets only (their positions ``index`` in the target table), for
    decoding them with a map built on those targets (:func:`decode` takes ``rows`` to do
    this without the copies)."""
    idx = np.asarray(index, dtype=np.int64)
    # np.take along the target axis: the same gather as an index after an ellipsis, at a
    # third of its set-up
    directions = None if encoding.directions is None else encoding.directions.take(idx, -2)
    return Encoding(encoding.parameters.take(idx, -3), encoding.offsets.take(idx, -3),
                    encoding.lam.take(idx, -2), encoding.lam_g.take(idx, -2),
                    encoding.tau.take(idx, -2), encoding.height.take(idx, -1),
                    encoding.support, directions)


_NO_DIRECTIONS = np.zeros((3, 1, 1, 1))
"""The directions argument of a kernel told that there are none (never read)."""

_ALL_ROWS = np.zeros(0, dtype=np.int64)
"""The rows argument of the decoding kernel for every target of the encoding, in order."""


def chain_extents(chains: BodyChains, chain_index: IntArray, directions: Array,
                  edge_vectors: Array) -> Array:
    """sum_k |d . b_k| over chains (..., P, E): ``chain_index`` (P, E, K) (or per-frame
    (..., P, E, K)), unit ``directions`` (..., P, E, 3), ``edge_vectors`` (..., N + 1, 3)."""
    batch = edge_vectors.shape[:-2]
    if chain_index.ndim == 3:
        flat = edge_vectors[..., chain_index.reshape(-1), :]
        vectors = flat.reshape(*batch, *chain_index.shape, 3)
    else:
        vectors = np.take_along_axis(edge_vectors[..., None, None, :, :],
                                     chain_index[..., None], axis=-2)
    return np.add.reduce(np.abs(_dot3(directions[..., None, :], vectors)), axis=-1)


def _edge_components(chains: BodyChains, joints: Array) -> Array:
    """:meth:`BodyChains.edge_vectors` component first (3, ..., N + 1): the same vectors,
    each component contiguous along the edges (the gathers below read one component
    at a time)."""
    vec = joints[..., chains.edge_tails, :] - joints[..., chains.edge_heads, :]
    out = np.zeros((3, *vec.shape[:-2], vec.shape[-2] + 1))
    out[..., :-1] = np.moveaxis(vec, -1, 0)
    return out


def _unit_components(v: Array) -> Array:
    """Unit offsets (3, ..., P, E), component first, of offsets ``v`` (..., P, E, 3) (zero
    where shorter than 1e-12); the floor's (last element) is straight up: its offset is
    vertical by construction, so its direction is kept even at zero height."""
    vx, vy, vz = v[..., 0], v[..., 1], v[..., 2]
    norm = np.sqrt(vx * vx + vy * vy + vz * vz)
    long_enough = norm > 1e-12
    out = np.zeros((3, *norm.shape))
    every = long_enough.all()
    for k, component in enumerate((vx, vy, vz)):
        if every:
            np.divide(component, norm, out=out[k])
        else:
            np.divide(component, norm, out=out[k], where=long_enough)
    out[:2, ..., -1] = 0.0
    out[2, ..., -1] = 1.0
    return out


def _body_chain_extents(chains: BodyChains, directions: Array, edges: Array) -> Array:
    """sum_k |d . b_k| (..., P, E) over the body elements' chains, from the unpadded entries:
    one dot product per chain edge, summed per pair (``np.add.reduceat``), for unit
    ``directions`` (3, ..., P, E) and edge vectors ``edges`` (3, ..., N + 1), both component
    first. Pairs without a chain (excluded, the floor, or a chain of no edges) get 0."""
    batch = directions.shape[1:-2]
    p, e = directions.shape[-2:]
    frames = math.prod(batch)
    dirs = directions.reshape(3, frames, p * e)
    edges = edges.reshape(3, frames, -1)
    out = np.zeros((frames, p * e))
    if chains.flat_edges.size:
        # a few frames at a time: the gathered entries of many frames would not stay in the
        # cache between the products (the same arithmetic, frame by frame)
        for start in range(0, frames, _CHAIN_BLOCK):
            rows = slice(start, start + _CHAIN_BLOCK)
            d = np.take(dirs[:, rows], chains.flat_directions, axis=-1)
            b = np.take(edges[:, rows], chains.flat_edges, axis=-1)
            dots = np.abs(d[0] * b[0] + d[1] * b[1] + d[2] * b[2])
            out[rows, chains.segment_pairs] = np.add.reduceat(dots, chains.segment_starts,
                                                              axis=-1)
    return out.reshape(*batch, p, e)


_CHAIN_BLOCK = 4
"""Frames per block in :func:`_body_chain_extents` (measured: about the fastest)."""


def _tau(chains: BodyChains, joints: Array, directions: Array, closest: Array,
         targets: Array, support: IntArray, active: NDArray[np.bool_]) -> Array:
    """Eq. 2 for every pair (..., P, E): chains from each element's root (the supporting ankle
    for the floor, last element) to the target's bone head, plus the two end segments.
    ``directions`` (3, ..., P, E) unit offsets, component first; ``closest`` (..., P, E, 3);
    ``targets`` (..., P, 3)."""
    edges = _edge_components(chains, joints)
    along = _body_chain_extents(chains, directions, edges)
    # the floor's chain, from the supporting ankle
    floor_index = chains.floor_chains  # (P, 2, K)
    if support.ndim == 0:
        per_frame = np.take(floor_index, support, axis=1)  # (P, K)
        floor_edges = edges[..., per_frame]  # (3, P, K)
    elif support.ndim == 1 and joints.ndim == 3:
        # one frame axis: each frame's chains gathered by (frame, edge) indices
        per_frame = floor_index.transpose(1, 0, 2)[support]  # (F, P, K)
        frame = np.arange(support.shape[0])
        floor_edges = edges[:, frame[:, None, None], per_frame]  # (3, F, P, K)
    else:
        per_frame = np.moveaxis(floor_index[:, support, :], 1, 0)  # (..., P, K)
        floor_edges = np.take_along_axis(edges[..., None, :], per_frame[None], axis=-1)
    fx, fy, fz = (directions[k, ..., -1:] for k in range(3))  # (..., P, 1)
    along[..., -1] = np.add.reduce(np.abs(fx * floor_edges[0] + fy * floor_edges[1]
                                   + fz * floor_edges[2]), axis=-1)
    roots = joints[..., np.maximum(chains.roots, 0), :]  # (..., E, 3)
    if support.ndim == 1 and joints.ndim == 3:
        roots[:, -1, :] = joints[np.arange(support.shape[0]), chains.ankles[support]]
    else:
        roots[..., -1, :] = np.take_along_axis(joints[..., chains.ankles, :],
                                               np.asarray(support)[..., None, None],
                                               axis=-2)[..., 0, :]
    heads = joints[..., chains.target_roots, :]  # (..., P, 3)
    to_target = targets - heads
    start = np.zeros(along.shape)
    end = np.zeros(along.shape)
    for k in range(3):
        start += directions[k] * (closest[..., k] - roots[..., None, :, k])
        end += directions[k] * to_target[..., :, None, k]
    return np.where(active, along + np.abs(start) + np.abs(end), 0.0)


def _dot3(a: Array, b: Array) -> Array:
    """Dot products (...) over a last axis of 3, component by component (a reduction over so
    short an axis costs more than the arithmetic)."""
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2]


def supporting_ankle(joints: Array, chains: BodyChains) -> IntArray:
    """0 or 1 (...): the lower of the two ankles (left on a tie)."""
    z = joints[..., chains.ankles, 2]
    return (z[..., 1] < z[..., 0]).astype(np.int64)


def encode(ego: EgocentricMap, pose: BodyPose, targets: Array | None = None) -> Encoding:
    """Egocentric coordinates of the targets (..., P, 3) (default: the source's own target
    points at ``pose``) on the source body at ``pose``."""
    posed = ego.source_elements.at_pose(pose)
    p = ego.source_targets.positions(pose) if targets is None else targets
    joints = pose.joint_positions()
    return encode_posed(ego, posed, p, joints, ego.source_chains)


def encode_posed(ego: EgocentricMap, posed: PosedSurface, p: Array, joints: Array,
                 chains: BodyChains, closest: ClosestPoints | None = None) -> Encoding:
    """:func:`encode` from an already posed surface and joint positions (..., J, 3).
    ``closest``: ``posed.closest(p)`` when the caller has it already (it is reused, not
    computed again)."""
    res = posed.closest(p) if closest is None else closest
    if kernels.active() and (parts := _encode_compiled(ego, p, joints, chains, res)) is not None:
        v, lam, lam_g, tau, support, directions = parts
        return Encoding(res.parameters, v, lam, lam_g, tau, p[..., 2], support, directions)
    f = p.shape[0]
    if p.ndim == 3 and joints.ndim == 3 and res.points.shape[0] == f > _FRAME_BLOCK:
        # many frames: in blocks whose temporaries stay in the cache (frame by frame the
        # same work)
        pieces = [_encode_rows(ego, p[rows], joints[rows], chains, res.points[rows],
                               res.normals[rows]) for rows in _blocks(f)]
        parts = [np.concatenate([piece[k] for piece in pieces]) for k in range(5)]
        parts.append(np.concatenate([piece[5] for piece in pieces], axis=1))
    else:
        parts = list(_encode_rows(ego, p, joints, chains, res.points, res.normals))
    v, lam, lam_g, tau, support, directions = parts
    return Encoding(res.parameters, v, lam, lam_g, tau, p[..., 2], support, directions)


_FRAME_BLOCK = 16
"""Frames per block of a many-frame encoding or decoding (measured: about the fastest)."""


def _blocks(frames: int) -> list[slice]:
    return [slice(start, start + _FRAME_BLOCK) for start in range(0, frames, _FRAME_BLOCK)]


def _encode_compiled(ego: EgocentricMap, p: Array, joints: Array, chains: BodyChains,
                     res: ClosestPoints
                     ) -> tuple[Array, Array, Array, Array, IntArray, Array] | None:
    """:func:`_encode_rows` by the compiled kernel, for targets ``p`` (P, 3) or (F, P, 3),
    ``joints`` and closest points with the same batch axes; None for any other shapes (the
    numpy path serves them)."""
    batch = p.shape[:-2]
    lead = (*batch, *ego.active.shape)
    if len(batch) > 1 or p.shape[-2:] != (lead[-2], 3) or res.points.shape != (*lead, 3) \
            or res.normals.shape != (*lead, 3) or not _fits_joints(joints, batch, chains) \
            or chains.chains.shape[:2] != lead[-2:]:
        return None
    v, lam, lam_g, tau = np.empty((*lead, 3)), np.empty(lead), np.empty(lead), np.empty(lead)
    support, directions = np.empty(batch or (1,), dtype=np.int64), np.empty((3, *lead))
    batched = bool(batch)

    def framed(x: Array) -> Array:
        return kernels.contiguous(x if batched else x[None])

    kernels.encode_rows(
        framed(p), framed(joints), framed(res.points), framed(res.normals), ego.kinds,
        ego.active, DISTANCE_EPSILON, FACE_BEHIND_DEPTH, *chains.kernel_arguments, framed(v),
        framed(lam), framed(lam_g), framed(tau), support,
        directions if batched else directions[:, None])
    return v, lam, lam_g, tau, (support if batched else support[0]), directions


def _fits_joints(joints: Array, batch: tuple[int, ...], chains: BodyChains) -> bool:
    """Whether joint positions (..., J, 3) have the batch axes ``batch`` and every joint the
    chains read (what the compiled kernels need: they do not check their indices)."""
    return joints.shape[:-2] == batch and joints.shape[-1] == 3 \
        and joints.shape[-2] >= chains.joints_read


def _encode_rows(ego: EgocentricMap, p: Array, joints: Array, chains: BodyChains,
                 points: Array, normals: Array
                 ) -> tuple[Array, Array, Array, Array, IntArray, Array]:
    """:func:`encode_posed`'s offsets, lambda, lambda_g, tau, support and unit offsets
    (component first) from the closest ``points`` and ``normals`` (..., P, E, 3)."""
    v = np.empty(points.shape)
    for k in range(3):  # component by component: p - x without an inner loop of 3 per pair
        np.subtract(p[..., :, None, k], points[..., k], out=v[..., k])
    raw = raw_weights(ego.kinds, v, normals) * ego.active
    lam_g = raw / np.add.reduce(raw, axis=-1, keepdims=True)
    body_raw = raw[..., :-1]
    body_sum = np.add.reduce(body_raw, axis=-1, keepdims=True)
    lam = np.zeros(raw.shape)
    np.divide(body_raw, np.where(body_sum > 0, body_sum, 1.0), out=lam[..., :-1])
    support = supporting_ankle(joints, chains)
    directions = _unit_components(v)
    tau = _tau(chains, joints, directions, points, p, support, ego.active & (raw > 0))
    return v, lam, lam_g, tau, support, directions


def decode(ego: EgocentricMap, encoding: Encoding, pose: BodyPose,
           posed: PosedSurface | None = None, rows: Sequence[int] | None = None) -> Array:
    """Target positions (..., P, 3) on the destination body, from its (raw) ``pose``, by Eq. 1:
    x, y from the body elements with lambda, z from the body elements and the floor with
    lambda_g, each offset scaled by tau'/tau along the same direction. ``posed``: the
    destination's elements at ``pose`` where the caller has them already (they are reused).
    ``rows`` (P,): decode only these targets of ``encoding`` (their positions in its target
    table; ``ego`` a map built on those targets), as ``decode(ego, encoding_of_targets(
    encoding, rows), ...)`` does, without gathering them first where the kernels serve."""
    if posed is None:
        posed = ego.destination_elements.at_pose(pose)
    picked = None if rows is None else np.asarray(rows, dtype=np.int64)
    if kernels.active() and (picked is None or picked.ndim == 1) \
            and (out := _decode_compiled(ego, encoding, pose, posed, picked)) is not None:
        return out
    if picked is not None:
        encoding = encoding_of_targets(encoding, picked)
    f = encoding.lam.shape[0]
    if encoding.lam.ndim == 3 and pose.frames.ndim == 4 and pose.frames.shape[0] == f \
            and encoding.support.shape == (f,) and f > _FRAME_BLOCK:
        # many frames: in blocks (see encode_posed)
        return np.concatenate([_decode_rows(ego, encoding_of_frames(encoding, rows), pose[rows],
                                            posed.of_frames(rows)) for rows in _blocks(f)])
    return _decode_rows(ego, encoding, pose, posed)


def _decode_compiled(ego: EgocentricMap, encoding: Encoding, pose: BodyPose,
                     posed: PosedSurface, rows: IntArray | None = None) -> Array | None:
    """:func:`_decode_rows` by the compiled kernel, for an encoding and a pose with the same
    batch axes, none or one frame axis (of the encoding's targets ``rows`` where given, see
    :func:`decode`); None for any other shapes (the numpy path serves them). The kernel
    places the destination's joints and raw targets itself, from the pose's frames (what
    :meth:`BodyPose.joint_positions` and :meth:`TargetArrays.positions` give, in the same
    order of operations)."""
    lam = encoding.lam
    frames = pose.frames
    lead = lam.shape
    batch = lead[:-2]
    arrays = posed.compiled_arrays
    directions = encoding.directions
    have = directions is not None
    support = np.asarray(encoding.support)
    # cheap checks only: what the kernel would read past, and nothing the encoding always has
    count, elements = ego.active.shape
    if arrays is None or len(batch) > 1 or lead[-1] != elements \
            or (lead[-2] != count if rows is None else rows.size != count) \
            or frames.shape[:-3] != batch or arrays.triangles.shape[0] != (batch[0] if batch
                                                                           else 1) \
            or arrays.element_count != lead[-1] or support.shape != batch \
            or support.dtype.kind not in "biu" or encoding.parameters.shape != (*lead, 4) \
            or encoding.offsets.shape != (*lead, 3) or encoding.lam_g.shape != lead \
            or encoding.tau.shape != lead or encoding.height.shape != batch + lead[-2:-1] \
            or (have and directions.shape != (3, *lead)):
        return None
    index, offsets, last_bone = ego.pose_tables(pose.topology)
    if frames.shape[-3] <= last_bone \
            or index.size - count < ego.destination_chains.joints_read:
        return None
    batched = bool(batch)

    def framed(x: Array) -> Array:
        return kernels.contiguous(x if batched else x[None])

    out = np.empty((*batch, count, 3))
    decoded = kernels.decode_pose(
        framed(encoding.parameters), framed(encoding.offsets), framed(lam),
        framed(encoding.lam_g), framed(encoding.tau), framed(encoding.height),
        kernels.contiguous(support.reshape(-1).astype(np.int64, copy=False)),
        (kernels.contiguous(directions if batched else directions[:, None]) if have
         else _NO_DIRECTIONS), have, _ALL_ROWS if rows is None else kernels.contiguous(rows),
        ego.active, TAU_EPSILON, *arrays.elements(),
        framed(frames), framed(pose.lengths), index, offsets,
        *ego.destination_chains.kernel_arguments, out if batched else out[None])
    return out if decoded else None


def encoding_of_frames(encoding: Encoding, rows: slice) -> Encoding:
    """The encoding of some frames only (``rows`` of its leading axis)."""
    directions = None if encoding.directions is None else encoding.directions[:, rows]
    return Encoding(encoding.parameters[rows], encoding.offsets[rows], encoding.lam[rows],
                    encoding.lam_g[rows], encoding.tau[rows], encoding.height[rows],
                    encoding.support[rows], directions)


def _decode_rows(ego: EgocentricMap, encoding: Encoding, pose: BodyPose,
                 posed: PosedSurface) -> Array:
    """:func:`decode` in one piece (``posed`` the destination's elements at ``pose``)."""
    joints = pose.joint_positions()
    chains = ego.destination_chains
    x_dst = posed.points_from_parameters(encoding.parameters)
    v = encoding.offsets
    p_dst = ego.destination_targets.positions(pose)
    # The floor chain of the destination runs from the same supporting side as the source's.
    weighted = (encoding.lam_g > 0) | (encoding.lam > 0)
    # the offsets' directions as the encoding took them (the same unit vectors)
    directions = _unit_components(v) if encoding.directions is None else encoding.directions
    tau_dst = _tau(chains, joints, directions, x_dst, p_dst, encoding.support,
                   ego.active & weighted)
    ratio = np.where(encoding.tau > TAU_EPSILON, tau_dst / np.where(encoding.tau > TAU_EPSILON,
                                                                     encoding.tau, 1.0), 1.0)
    q = x_dst + v * ratio[..., None]
    horizontal = np.einsum("...pe,...pei->...pi", encoding.lam[..., :-1], q[..., :-1, :2])
    # A target that sees no body element at all (every one excluded or facing away) keeps its
    # raw position across the floor rather than collapsing to the origin.
    seen = np.add.reduce(encoding.lam[..., :-1], axis=-1, keepdims=True) > 0
    horizontal = np.where(seen, horizontal, p_dst[..., :2])
    floor_height = encoding.height * ratio[..., -1]
    vertical = (np.einsum("...pe,...pe->...p", encoding.lam_g[..., :-1], q[..., :-1, 2])
                + encoding.lam_g[..., -1] * floor_height)
    return np.concatenate([horizontal, vertical[..., None]], axis=-1)
