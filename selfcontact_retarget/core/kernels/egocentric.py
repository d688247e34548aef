"""Compiled kernels of the egocentric step (Appendix C): the targets placed at a pose, the
encoding (raw weights, lambda, lambda_g, Eq. 2's tau) and the decoding (Eq. 1).

Loops over (frame, target, element), compiled by numba (plain Python where numba cannot be
imported: the same results, slower), calling the surface kernels (``kernels.surface``) for the
elements' points; the only implementation of these formulas: ``retarget.egocentric`` calls them
always. Their numpy reference, which the agreement tests hold them to (to rounding), is
``tests/core/reference/egocentric.py``; the scalar oracle is
``tests/core/reference_egocentric.py``. The conventions are the surface kernels'.
"""

from __future__ import annotations

import math

import numpy as np

from ..compiled import jit
from .surface import _points_of_frame, _raw_weight

_compiled = jit


# --------------------------------------------------------------------------- Eq. 2, Eq. 1


@_compiled
def _edge_vectors(joints, f, heads, tails, out):
    """Chain-graph edge vectors (N + 1, 3) of frame ``f`` of ``joints`` (F, J, 3) into
    ``out``; the last (the chains' padding) zero."""
    for n in range(heads.shape[0]):
        for k in range(3):
            out[n, k] = joints[f, tails[n], k] - joints[f, heads[n], k]
    for k in range(3):
        out[heads.shape[0], k] = 0.0


@_compiled
def _unit(vx, vy, vz):
    """(v / |v|), zero where |v| <= 1e-12 (as the reference encoding takes it)."""
    norm = math.sqrt(vx * vx + vy * vy + vz * vz)
    if norm > 1e-12:
        return vx / norm, vy / norm, vz / norm
    return 0.0, 0.0, 0.0


@_compiled
def _frame_tau(f, joints, d, closest, targets, support, mask, edge_heads, edge_tails, chains,
               floor_chains, roots, target_roots, ankles, edges, out):
    """Eq. 2 for every pair of frame ``f`` of ``joints`` (F, J, 3) into ``out`` (P, E) (0
    where ``mask`` (P, E) is False): sum_k |d . b_k| over the pair's chain (ending at its
    first padding index N, a zero edge), plus |d . (x - root)| and |d . (target - head)|.
    ``d`` (3, P, E) this frame's unit offsets, ``closest`` (P, E, 3) its element points,
    ``targets`` (P, 3), ``support`` its supporting ankle (0, 1); ``edges`` (N + 1, 3)
    scratch."""
    _edge_vectors(joints, f, edge_heads, edge_tails, edges)
    count, elements = out.shape
    floor = elements - 1
    padding = edge_heads.shape[0]
    for j in range(count):
        head = target_roots[j]
        tx = targets[j, 0] - joints[f, head, 0]
        ty = targets[j, 1] - joints[f, head, 1]
        tz = targets[j, 2] - joints[f, head, 2]
        for i in range(elements):
            if not mask[j, i]:
                out[j, i] = 0.0
                continue
            dx, dy, dz = d[0, j, i], d[1, j, i], d[2, j, i]
            along = 0.0
            if i == floor:  # the floor's chain, from the supporting ankle
                root = ankles[support]
                for k in range(floor_chains.shape[2]):
                    b = floor_chains[j, support, k]
                    if b == padding:
                        break
                    along += abs(dx * edges[b, 0] + dy * edges[b, 1] + dz * edges[b, 2])
            else:
                root = max(roots[i], 0)
                for k in range(chains.shape[2]):
                    b = chains[j, i, k]
                    if b == padding:
                        break
                    along += abs(dx * edges[b, 0] + dy * edges[b, 1] + dz * edges[b, 2])
            start = (dx * (closest[j, i, 0] - joints[f, root, 0])
                     + dy * (closest[j, i, 1] - joints[f, root, 1])
                     + dz * (closest[j, i, 2] - joints[f, root, 2]))
            end = dx * tx + dy * ty + dz * tz
            out[j, i] = along + abs(start) + abs(end)


@_compiled
def encode_rows(p, joints, points, normals, kinds, active, epsilon, behind_depth, edge_heads,
                edge_tails, chains, floor_chains, roots, target_roots, ankles, offsets, lam,
                lam_g, tau, support, directions):
    """``retarget.egocentric.encode_posed`` for F frames: targets ``p`` (F, P, 3), ``joints``
    (F, J, 3), closest ``points`` and ``normals`` (F, P, E, 3), element ``kinds`` (E,), ``active``
    (P, E), the chains' index arrays (chains.BodyChains). Writes ``offsets``
    (F, P, E, 3), ``lam``, ``lam_g``, ``tau`` (F, P, E), ``support`` (F,) and the unit offsets
    ``directions`` (3, F, P, E)."""
    frames, count, elements = lam.shape
    floor = elements - 1
    raw = np.empty((count, elements))
    mask = np.empty((count, elements), dtype=np.bool_)
    edges = np.empty((edge_heads.shape[0] + 1, 3))
    d = np.empty((3, count, elements))  # this frame's directions, contiguous
    for f in range(frames):
        z_left, z_right = joints[f, ankles[0], 2], joints[f, ankles[1], 2]
        side = 1 if z_right < z_left else 0
        support[f] = side
        for j in range(count):
            total = 0.0
            body = 0.0
            for i in range(elements):
                vx = p[f, j, 0] - points[f, j, i, 0]
                vy = p[f, j, 1] - points[f, j, i, 1]
                vz = p[f, j, 2] - points[f, j, i, 2]
                offsets[f, j, i, 0] = vx
                offsets[f, j, i, 1] = vy
                offsets[f, j, i, 2] = vz
                length = math.sqrt(vx * vx + vy * vy + vz * vz)
                vn = vx * normals[f, j, i, 0] + vy * normals[f, j, i, 1] + vz * normals[f, j, i, 2]
                # times 0 or 1 rather than skipped: an excluded pair of a NaN pose stays NaN
                w = _raw_weight(kinds[i], length, vn, epsilon, behind_depth) \
                    * (1.0 if active[j, i] else 0.0)
                raw[j, i] = w
                mask[j, i] = w > 0
                total += w
                if i < floor:
                    body += w
                if i == floor:  # the floor's offset is vertical: its direction is up
                    ux, uy, uz = 0.0, 0.0, 1.0
                elif length > 1e-12:
                    ux, uy, uz = vx / length, vy / length, vz / length
                else:
                    ux, uy, uz = 0.0, 0.0, 0.0
                d[0, j, i] = ux
                d[1, j, i] = uy
                d[2, j, i] = uz
                directions[0, f, j, i] = ux
                directions[1, f, j, i] = uy
                directions[2, f, j, i] = uz
            scale = body if body > 0 else 1.0
            for i in range(elements):
                lam_g[f, j, i] = raw[j, i] / total
                lam[f, j, i] = raw[j, i] / scale if i < floor else 0.0
        _frame_tau(f, joints, d, points[f], p[f], side, mask, edge_heads, edge_tails, chains,
                   floor_chains, roots, target_roots, ankles, edges, tau[f])


@_compiled
def target_positions(frames, lengths, bones, offsets, out):
    """targets.TargetArrays.positions for F frames: bone ``frames`` (F, B, 4, 4) and
    ``lengths`` (F, B), the targets' ``bones`` (P,) and (along, across) ``offsets`` (P, 2);
    writes ``out`` (F, P, 3)."""
    for f in range(out.shape[0]):
        _frame_targets(frames, lengths, f, bones, offsets, out[f])


@_compiled
def _frame_targets(frames, lengths, f, bones, offsets, out):
    """One frame of :func:`target_positions` into ``out`` (P, 3): the origin, plus the bone's
    +Z scaled by along, plus its +X scaled by across (in that order, as numpy sums them)."""
    for j in range(bones.shape[0]):
        b = bones[j]
        scale = lengths[f, b] * offsets[j, 0]
        side = lengths[f, b] * offsets[j, 1]
        for k in range(3):
            out[j, k] = (frames[f, b, k, 3] + scale * frames[f, b, k, 2]) \
                + side * frames[f, b, k, 0]


@_compiled
def _frame_joints(frames, lengths, f, owners, tails, out):
    """.pose.BodyPose.joint_positions of frame ``f`` into ``out`` (1, J, 3): each joint the
    head of its owning bone (``owners`` (J,)) plus ``tails`` (J,) (1 for a tail joint, else 0)
    times the bone's length along its +Z."""
    for n in range(owners.shape[0]):
        b = owners[n]
        for k in range(3):
            out[0, n, k] = frames[f, b, k, 3] + tails[n] * (lengths[f, b] * frames[f, b, k, 2])


@_compiled
def decode_pose(parameters, offsets, lam, lam_g, tau, height, support, directions,
                have_directions, rows, active, tau_epsilon, rotations, capsule_bones, capsule_heads,
                capsule_axes, capsule_lengths, capsule_radii, sphere_bones, sphere_centers,
                sphere_radii, triangles, floor_height, frames, lengths, pose_index, pose_offsets,
                edge_heads, edge_tails, chains, floor_chains, roots, target_roots, ankles, out):
    """``retarget.egocentric.decode`` for F frames: the encoding's arrays (``parameters``
    (F, P, E, 4), ``offsets`` (F, P, E, 3), ``lam``, ``lam_g``, ``tau`` (F, P, E), ``height``
    (F, P), ``support`` (F,), unit ``directions`` (3, F, P, E), read where
    ``have_directions``, else taken from the offsets); ``rows`` (P',) the encoding's targets
    to decode (none: all P, in order), P' those of ``active`` (P', E); the destination's
    posed elements (as :func:`closest_points`); its bone ``frames`` (F, B, 4, 4) and
    ``lengths`` (F, B), from which the joints and raw targets are placed here: ``pose_index``
    (J + P',) the joints' owning bones then the targets' bones, ``pose_offsets`` (J + P', 2)
    the joints' tail flags
    (first column) then the targets' (along, across); and the chains. Writes the decoded
    targets ``out`` (F, P', 3); False (nothing written) where a support is neither 0 nor 1
    or a row is out of range."""
    for f in range(support.shape[0]):
        if support[f] != 0 and support[f] != 1:
            return False
    encoded = lam.shape[1]
    for r in range(rows.shape[0]):
        if rows[r] < -encoded or rows[r] >= encoded:
            return False
    picked = rows.shape[0] > 0
    count, elements = active.shape[0], lam.shape[2]
    floor = elements - 1
    x = np.empty((count, elements, 3))
    mask = np.empty((count, elements), dtype=np.bool_)
    tau_dst = np.empty((count, elements))
    edges = np.empty((edge_heads.shape[0] + 1, 3))
    d = np.empty((3, count, elements))
    joint_count = pose_index.shape[0] - count
    owners, bones = pose_index[:joint_count], pose_index[joint_count:]
    tails, target_offsets = pose_offsets[:joint_count, 0], pose_offsets[joint_count:]
    joints = np.empty((1, joint_count, 3))
    targets = np.empty((count, 3))
    own = np.empty((1, count if picked else 0, elements, 4))  # the picked rows' parameters
    for f in range(lam.shape[0]):
        fs = f if capsule_heads.shape[0] > 1 else 0
        _frame_joints(frames, lengths, f, owners, tails, joints)
        _frame_targets(frames, lengths, f, bones, target_offsets, targets)
        named, fq = parameters, f
        if picked:
            for j in range(count):
                jj = _row(rows, j, encoded)
                for i in range(elements):
                    for k in range(4):
                        own[0, j, i, k] = parameters[f, jj, i, k]
            named, fq = own, 0
        _points_of_frame(named, fq, rotations, capsule_bones, capsule_heads, capsule_axes,
                         capsule_lengths, capsule_radii, sphere_bones, sphere_centers,
                         sphere_radii, triangles, fs, floor_height, x)
        for j in range(count):
            jj = _row(rows, j, encoded) if picked else j
            for i in range(elements):
                mask[j, i] = active[j, i] and (lam_g[f, jj, i] > 0 or lam[f, jj, i] > 0)
                if have_directions:
                    ux, uy, uz = directions[0, f, jj, i], directions[1, f, jj, i], \
                        directions[2, f, jj, i]
                elif i == floor:
                    ux, uy, uz = 0.0, 0.0, 1.0
                else:
                    ux, uy, uz = _unit(offsets[f, jj, i, 0], offsets[f, jj, i, 1],
                                       offsets[f, jj, i, 2])
                d[0, j, i] = ux
                d[1, j, i] = uy
                d[2, j, i] = uz
        _frame_tau(0, joints, d, x, targets, support[f], mask, edge_heads, edge_tails,
                   chains, floor_chains, roots, target_roots, ankles, edges, tau_dst)
        for j in range(count):
            jj = _row(rows, j, encoded) if picked else j
            hx = hy = 0.0
            vertical = 0.0
            seen = 0.0
            ratio = 1.0
            for i in range(elements):
                src = tau[f, jj, i]
                ratio = tau_dst[j, i] / src if src > tau_epsilon else 1.0
                if i == floor:
                    break
                qx = x[j, i, 0] + offsets[f, jj, i, 0] * ratio
                qy = x[j, i, 1] + offsets[f, jj, i, 1] * ratio
                qz = x[j, i, 2] + offsets[f, jj, i, 2] * ratio
                weight = lam[f, jj, i]
                hx += weight * qx
                hy += weight * qy
                seen += weight
                vertical += lam_g[f, jj, i] * qz
            if seen > 0:
                out[f, j, 0] = hx
                out[f, j, 1] = hy
            else:  # a target that sees no body element keeps its raw position across
                out[f, j, 0] = targets[j, 0]
                out[f, j, 1] = targets[j, 1]
            out[f, j, 2] = vertical + lam_g[f, jj, floor] * (height[f, jj] * ratio)
    return True




@_compiled
def _row(rows, j, count):
    """Row ``j`` of ``rows`` as a position among ``count`` (a negative one from the end)."""
    r = rows[j]
    return r + count if r < 0 else r
