"""The numpy reference of the egocentric kernels (``core/kernels/egocentric.py``): the targets
placed at a pose, the encoding (raw weights, lambda, lambda_g and Eq. 2's tau) and the decoding
(Eq. 1), in whole-array numpy over any batch axes, in the same order of operations as the
kernels, which the agreement tests hold them to (to rounding). The scalar oracle of both is
``tests/core/reference_egocentric.py``."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from selfcontact_retarget.core.model.pose import BodyPose
from selfcontact_retarget.core.model.surface import PosedSurface
from selfcontact_retarget.core.retarget.chains import BodyChains
from selfcontact_retarget.core.retarget.egocentric import (
    TAU_EPSILON,
    EgocentricMap,
    Encoding,
    encoding_of_targets,
)
from selfcontact_retarget.core.retarget.targets import TargetArrays
from tests.core.reference import surface as reference_surface

Array = NDArray[np.float64]
IntArray = NDArray[np.int64]


def positions(targets: TargetArrays, pose: BodyPose) -> Array:
    """:meth:`TargetArrays.positions`: world target positions (..., P, 3) at ``pose``."""
    f = pose.frames[..., targets.bones, :, :]
    length = pose.lengths[..., targets.bones]
    scale = length[..., None] * targets.offsets[:, 0:1]
    side = length[..., None] * targets.offsets[:, 1:2]
    return f[..., :3, 3] + scale * f[..., :3, 2] + side * f[..., :3, 0]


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
    """:func:`egocentric.encode`: the targets (default: the source's own at ``pose``)
    encoded on the source body at ``pose``."""
    posed = reference_surface.at_pose(ego.source_elements, pose)
    p = positions(ego.source_targets, pose) if targets is None else targets
    return encode_posed(ego, posed, p, pose.joint_positions(), ego.source_chains)


def encode_posed(ego: EgocentricMap, posed: PosedSurface, p: Array, joints: Array,
                 chains: BodyChains) -> Encoding:
    """:func:`egocentric.encode_posed` (the closest points by the reference too)."""
    res = reference_surface.closest(posed, p)
    f = p.shape[0]
    if p.ndim == 3 and joints.ndim == 3 and res.points.shape[0] == f > FRAME_BLOCK:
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


FRAME_BLOCK = 16
"""Frames per block of a many-frame encoding or decoding (measured: about the fastest)."""


def _blocks(frames: int) -> list[slice]:
    return [slice(start, start + FRAME_BLOCK) for start in range(0, frames, FRAME_BLOCK)]


def _encode_rows(ego: EgocentricMap, p: Array, joints: Array, chains: BodyChains,
                 points: Array, normals: Array
                 ) -> tuple[Array, Array, Array, Array, IntArray, Array]:
    """:func:`encode_posed`'s offsets, lambda, lambda_g, tau, support and unit offsets
    (component first) from the closest ``points`` and ``normals`` (..., P, E, 3)."""
    v = np.empty(points.shape)
    for k in range(3):  # component by component: p - x without an inner loop of 3 per pair
        np.subtract(p[..., :, None, k], points[..., k], out=v[..., k])
    raw = reference_surface.raw_weights(ego.kinds, v, normals) * ego.active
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
           posed: PosedSurface | None = None, rows: IntArray | None = None) -> Array:
    """:func:`egocentric.decode` (the destination's elements posed by the reference too)."""
    posed = reference_surface.at_pose(ego.destination_elements, pose)
    if rows is not None:
        encoding = encoding_of_targets(encoding, rows)
    f = encoding.lam.shape[0]
    if encoding.lam.ndim == 3 and pose.frames.ndim == 4 and pose.frames.shape[0] == f \
            and encoding.support.shape == (f,) and f > FRAME_BLOCK:
        # many frames: in blocks (see encode_posed)
        return np.concatenate([_decode_rows(ego, encoding_of_frames(encoding, rows), pose[rows],
                                            posed.of_frames(rows)) for rows in _blocks(f)])
    return _decode_rows(ego, encoding, pose, posed)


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
    x_dst = reference_surface.points_from_parameters(posed, encoding.parameters)
    v = encoding.offsets
    p_dst = positions(ego.destination_targets, pose)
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
