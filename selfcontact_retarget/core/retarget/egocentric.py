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

:func:`encode_posed` and :func:`decode` hand the per-pair work to the compiled kernels of
``kernels.egocentric`` (plain Python where numba is not installed), the only implementation of
Eq. 1 and Eq. 2: the functions here bring any batch axes to the kernels' one frame axis and back
and refuse inputs of the wrong shape. Their numpy reference is
``tests/core/reference/egocentric.py``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import NDArray

from ..conventions import DISTANCE_EPSILON
from ..geometry.transforms import broadcast_shape
from ..kernels import egocentric as kernels
from ..kernels.arrays import contiguous
from ..model.body_model import BodyModel
from ..model.humanoid import Topology
from ..model.pose import BodyPose
from ..model.surface import FACE_BEHIND_DEPTH, ClosestPoints, PosedSurface, SurfaceElements
from .chains import BodyChains
from .targets import TargetArrays, TargetSpec, available_targets, limb_of_bone

Array = NDArray[np.float64]
IntArray = NDArray[np.int64]

TAU_EPSILON = 1e-6
"""Metres. A chain extent below this has no usable scale; its ratio tau'/tau is taken as 1."""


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
    p = np.asarray(p, dtype=np.float64)
    count, elements = ego.active.shape
    batch = res.points.shape[:-3]
    if p.shape[-2:] != (count, 3) or res.points.shape[-3:] != (count, elements, 3) \
            or joints.shape[-1] != 3 or joints.shape[-2] < chains.joints_read \
            or chains.chains.shape[:2] != (count, elements):
        raise ValueError(f"expected {count} targets (..., {count}, 3) on {elements} elements "
                         f"and joints (..., J, 3) with J >= {chains.joints_read}, got targets "
                         f"of shape {p.shape}, closest points of shape {res.points.shape} and "
                         f"joints of shape {joints.shape}")
    p, joints, points, normals = (
        x if x.shape[:len(x.shape) - tail] == batch else np.broadcast_to(
            x, (*batch, *x.shape[len(x.shape) - tail:]))
        for x, tail in ((p, 2), (joints, 2), (res.points, 3), (res.normals, 3)))
    if len(batch) <= 1:
        v, lam, lam_g, tau, support, directions = _encode_compiled(ego, p, joints, points,
                                                                   normals, chains)
        return Encoding(res.parameters, v, lam, lam_g, tau, p[..., 2], support, directions)
    # more batch axes: along one frame axis, given back the batch axes
    v, lam, lam_g, tau, support, directions = _encode_compiled(
        ego, *(x.reshape(-1, *x.shape[len(batch):]) for x in (p, joints, points, normals)),
        chains)
    return Encoding(res.parameters, *(x.reshape(*batch, *x.shape[1:]) for x in (v, lam, lam_g,
                                                                               tau)),
                    p[..., 2], support.reshape(batch),
                    directions.reshape(3, *batch, *directions.shape[2:]))


def _encode_compiled(ego: EgocentricMap, p: Array, joints: Array, points: Array,
                     normals: Array, chains: BodyChains
                     ) -> tuple[Array, Array, Array, Array, IntArray, Array]:
    """The offsets, lambda, lambda_g, tau, support and unit offsets (component first) of the
    encoding by the compiled kernel, for targets ``p`` (P, 3) or (F, P, 3) and ``joints``,
    closest ``points`` and ``normals`` with the same batch axes."""
    batch = p.shape[:-2]
    lead = (*batch, *ego.active.shape)
    v, lam, lam_g, tau = np.empty((*lead, 3)), np.empty(lead), np.empty(lead), np.empty(lead)
    support, directions = np.empty(batch or (1,), dtype=np.int64), np.empty((3, *lead))
    batched = bool(batch)

    def framed(x: Array) -> Array:
        return contiguous(x if batched else x[None])

    kernels.encode_rows(
        framed(p), framed(joints), framed(points), framed(normals), ego.kinds,
        ego.active, DISTANCE_EPSILON, FACE_BEHIND_DEPTH, *chains.kernel_arguments, framed(v),
        framed(lam), framed(lam_g), framed(tau), support,
        directions if batched else directions[:, None])
    return v, lam, lam_g, tau, (support if batched else support[0]), directions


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
    if picked is not None and picked.ndim != 1:
        raise ValueError(f"expected target rows (P,), got an array of shape {picked.shape}")
    batch = encoding.lam.shape[:-2]
    if pose.frames.shape[:-3] != batch or len(batch) > 1:
        # a pose and an encoding of other batch axes: both broadcast to them all, along one
        # frame axis, given back the batch axes
        batch = broadcast_shape(batch, pose.frames.shape[:-3])
        flat = BodyPose(pose.topology, _flat(pose.frames, batch, 3),
                        _flat(np.broadcast_to(pose.lengths, pose.frames.shape[:-2]), batch, 1))
        out = _decode_compiled(ego, _flat_encoding(encoding, batch), flat,
                               ego.destination_elements.at_pose(flat), picked)
        return out.reshape(*batch, *out.shape[1:])
    return _decode_compiled(ego, encoding, pose, posed, picked)


def _flat(x: Array, batch: tuple[int, ...], tail: int) -> Array:
    """``x`` broadcast to the batch axes ``batch`` (its last ``tail`` axes its own), those
    axes flattened into one."""
    own = x.shape[x.ndim - tail:]
    return np.broadcast_to(x, (*batch, *own)).reshape(-1, *own)


def _flat_encoding(encoding: Encoding, batch: tuple[int, ...]) -> Encoding:
    """``encoding`` broadcast to the batch axes ``batch``, flattened into one frame axis."""
    directions = encoding.directions
    if directions is not None:
        directions = np.moveaxis(_flat(np.moveaxis(directions, 0, -1), batch, 3), -1, 0)
    return Encoding(_flat(encoding.parameters, batch, 3), _flat(encoding.offsets, batch, 3),
                    _flat(encoding.lam, batch, 2), _flat(encoding.lam_g, batch, 2),
                    _flat(encoding.tau, batch, 2), _flat(encoding.height, batch, 1),
                    _flat(np.asarray(encoding.support), batch, 0), directions)


def _decode_compiled(ego: EgocentricMap, encoding: Encoding, pose: BodyPose,
                     posed: PosedSurface, rows: IntArray | None = None) -> Array:
    """:func:`decode` by the compiled kernel, for an encoding and a pose with the same batch
    axes, none or one frame axis (of the encoding's targets ``rows`` where given); inputs of
    other shapes are refused with a ``ValueError`` saying what they are. The kernel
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
        raise ValueError(f"expected an encoding of {count} targets on {elements} elements, "
                         f"a support (F,) and a pose, of one batch shape: got lambda of shape "
                         f"{lead}, support of shape {support.shape}, posed elements of "
                         f"{None if arrays is None else arrays.element_count} and a pose of "
                         f"shape {frames.shape}")
    index, offsets, last_bone = ego.pose_tables(pose.topology)
    if frames.shape[-3] <= last_bone \
            or index.size - count < ego.destination_chains.joints_read:
        raise ValueError(f"expected a pose of more than {last_bone} bones, got {frames.shape}")
    batched = bool(batch)

    def framed(x: Array) -> Array:
        return contiguous(x if batched else x[None])

    out = np.empty((*batch, count, 3))
    decoded = kernels.decode_pose(
        framed(encoding.parameters), framed(encoding.offsets), framed(lam),
        framed(encoding.lam_g), framed(encoding.tau), framed(encoding.height),
        contiguous(support.reshape(-1).astype(np.int64, copy=False)),
        (contiguous(directions if batched else directions[:, None]) if have
         else _NO_DIRECTIONS), have, _ALL_ROWS if rows is None else contiguous(rows),
        ego.active, TAU_EPSILON, *arrays.elements(),
        framed(frames), framed(pose.lengths), index, offsets,
        *ego.destination_chains.kernel_arguments, out if batched else out[None])
    if not decoded:
        raise ValueError("expected each frame's supporting ankle 0 or 1 and target rows among "
                         f"the encoding's {lead[-2]}, got supports {np.unique(support)} and "
                         f"rows {rows}")
    return out
