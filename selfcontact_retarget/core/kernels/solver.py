"""Compiled kernels for the solver's avatar stage: the raw pose, forward kinematics, the limbs
placed from their fitted frames (two bones, hands, feet, fingers), the targets kept out of the
solid elements, and the performer's smoothed nearness.

A live frame runs each of these stages as a few dozen numpy operations on arrays of a handful
of elements, where numpy's set-up per call costs far more than the arithmetic. Each kernel here
runs one stage as one call, frame by frame, calling the loops of ``kernels.ik`` and
``kernels.surface`` for the steps those already do. They are the only implementation of
these stages (plain Python where numba is not installed: the same results, slower); the
solver's modules (``retarget.avatar_rig``, ``solid``, ``nearness``, ``limb_stages``,
``solver``) call them always, and their numpy reference, which the agreement tests hold them
to (to rounding), is ``tests/core/reference/solver.py``.

Kernels take contiguous float64 arrays (int64 indices) with a leading frame axis and write
into arrays their callers allocate. They are cached on disk by :func:`.compiled.jit`, keyed on
the sources of every kernel module, so an edit to a loop they call compiles them afresh.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from ..compiled import jit, running_compiled
from . import ik as ik_kernels
from . import surface as surface_kernels

Array = NDArray[np.float64]


def compiled() -> bool:
    """Whether these kernels run compiled now (``core.compiled.use_kernels``; False without
    numba)."""
    return running_compiled()


_jit = jit


_matmul33 = ik_kernels._matmul33
_solve_two_bone = ik_kernels.solve_two_bone_kernel
_finger_rotations = ik_kernels.finger_rotations_kernel
_rigid_fit = ik_kernels.rigid_fit_kernel
_bent_spine = ik_kernels.bent_spine_kernel
_closest_points = surface_kernels.closest_points
_shell_penetration = surface_kernels.shell_penetration


# ------------------------------------------------------------------------- forward


@_jit
def forward_kernel(rot: Array, root: Array, parents: NDArray[np.int64], offsets: Array,
                   frames: Array) -> None:
    """``avatar_rig.AvatarRig.forward``: world frames (F, B, 4, 4) into ``frames`` from world
    rotations ``rot`` (F, B, 3, 3) and the root's head ``root`` (F, 3); each bone's head at its
    rest offset ``offsets`` (B, 3) in its parent's frame (``parents`` (B,), every parent before
    its children, the root its own)."""
    for f in range(rot.shape[0]):
        for b in range(rot.shape[1]):
            fr = frames[f, b]
            for i in range(3):
                for j in range(3):
                    fr[i, j] = rot[f, b, i, j]
                fr[3, i] = 0.0
            fr[3, 3] = 1.0
            if b == 0:
                for i in range(3):
                    fr[i, 3] = root[f, i]
                continue
            p = parents[b]
            r = rot[f, p]
            o0, o1, o2 = offsets[b, 0], offsets[b, 1], offsets[b, 2]
            for i in range(3):
                fr[i, 3] = frames[f, p, i, 3] + (r[i, 0] * o0 + r[i, 1] * o1 + r[i, 2] * o2)


# ------------------------------------------------------------------------ raw pose


@_jit
def raw_pose_kernel(user_frames: Array, copied: NDArray[np.int64],
                    copied_from: NDArray[np.int64], user_pelvis: int, pelvis: int,
                    pelvis_from_user: Array, scale: float, pelvis_rest: Array,
                    pelvis_length: float, spine: NDArray[np.int64], spine_rest: Array,
                    spine_lengths: Array, spine_bend: Array, clavicles: NDArray[np.int64],
                    user_rest_relative: Array, avatar_rest_rot: Array,
                    parents: NDArray[np.int64], offsets: Array, rot: Array, root: Array,
                    frames: Array) -> None:
    """``solver.RetargetSolver._raw_pose``: the performer's ``user_frames`` (F, B_u, 4, 4) on
    the avatar, world rotations (F, B, 3, 3) into ``rot``, the root (F, 3) into ``root`` and
    the frames (F, B, 4, 4) into ``frames``. ``clavicles`` (2, 4) rows of (performer's
    clavicle, its parent, avatar's clavicle, its parent); ``spine_lengths`` (1, N)."""
    n_frames = user_frames.shape[0]
    n = spine.shape[0]
    delta = np.empty((n_frames, 3, 3))
    spine_root = np.empty((n_frames, 3))
    scratch = np.empty((3, 3))
    local = np.empty((3, 3))
    for f in range(n_frames):
        for k in range(copied.shape[0]):
            for i in range(3):
                for j in range(3):
                    rot[f, copied[k], i, j] = user_frames[f, copied_from[k], i, j]
        for i in range(3):
            for j in range(3):
                rot[f, pelvis, i, j] = (user_frames[f, user_pelvis, i, 0] * pelvis_from_user[0, j]
                                        + user_frames[f, user_pelvis, i, 1]
                                        * pelvis_from_user[1, j]
                                        + user_frames[f, user_pelvis, i, 2]
                                        * pelvis_from_user[2, j])
        pr = rot[f, pelvis]
        for i in range(3):
            root[f, i] = user_frames[f, user_pelvis, i, 3] * scale
            for j in range(3):
                # pelvis_rot @ rest.T
                delta[f, i, j] = (pr[i, 0] * pelvis_rest[j, 0] + pr[i, 1] * pelvis_rest[j, 1]
                                  + pr[i, 2] * pelvis_rest[j, 2])
            spine_root[f, i] = root[f, i] + pelvis_length * pr[i, 2]
    world = np.empty((n_frames, n, 3, 3))
    joints = np.empty((n_frames, n + 1, 3))
    _bent_spine(delta, spine_root, spine_rest, spine_lengths, spine_bend, world, joints)
    for f in range(n_frames):
        for k in range(n):
            for i in range(3):
                for j in range(3):
                    rot[f, spine[k], i, j] = world[f, k, i, j]
        for c in range(clavicles.shape[0]):
            user_c, user_parent = clavicles[c, 0], clavicles[c, 1]
            avatar_c, avatar_parent = clavicles[c, 2], clavicles[c, 3]
            # (rest_relative.T @ parent.T) @ clavicle
            up = user_frames[f, user_parent]
            rr = user_rest_relative[user_c]
            for i in range(3):
                for j in range(3):
                    scratch[i, j] = (rr[0, i] * up[j, 0] + rr[1, i] * up[j, 1]
                                     + rr[2, i] * up[j, 2])
            uc = user_frames[f, user_c]
            for i in range(3):
                for j in range(3):
                    local[i, j] = (scratch[i, 0] * uc[0, j] + scratch[i, 1] * uc[1, j]
                                   + scratch[i, 2] * uc[2, j])
            _matmul33(rot[f, avatar_parent], avatar_rest_rot[avatar_c], scratch)
            _matmul33(scratch, local, rot[f, avatar_c])
    forward_kernel(rot, root, parents, offsets, frames)


# --------------------------------------------------------------------------- limbs


@_jit
def fit_limbs_kernel(pose_frames: Array, decoded: Array, upper: NDArray[np.int64],
                     frame_targets: NDArray[np.int64], frame_local: Array, frame_rot: Array,
                     frame_org: Array, root: Array) -> None:
    """The first step of ``solver.RetargetSolver._solve_limbs`` for L limbs: each effector's
    frame fitted to its three decoded targets (``decoded`` (F, P, 3), ``frame_targets``
    (L, 3), their points ``frame_local`` (L, 3, 3) in the effector's frame), rotations
    (F, L, 3, 3) into ``frame_rot`` and origins (F, L, 3) into ``frame_org``; each limb's root
    (F, L, 3), its upper bone's head in ``pose_frames`` (F, B, 4, 4), into ``root``."""
    n_frames, n_limbs = frame_org.shape[0], frame_org.shape[1]
    k_count = frame_targets.shape[1]
    local = np.empty((n_frames * n_limbs, k_count, 3))
    world = np.empty((n_frames * n_limbs, k_count, 3))
    for f in range(n_frames):
        for limb in range(n_limbs):
            row = f * n_limbs + limb
            for k in range(k_count):
                for i in range(3):
                    local[row, k, i] = frame_local[limb, k, i]
                    world[row, k, i] = decoded[f, frame_targets[limb, k], i]
            for i in range(3):
                root[f, limb, i] = pose_frames[f, upper[limb], i, 3]
    _rigid_fit(local, world, frame_rot.reshape(n_frames * n_limbs, 3, 3),
               frame_org.reshape(n_frames * n_limbs, 3))


@_jit
def any_below(values: Array, columns: NDArray[np.int64], bound: float) -> bool:
    """Whether any of ``values[:, columns]`` ((F, P) and (K,)) is below ``bound``."""
    for f in range(values.shape[0]):
        for k in range(columns.shape[0]):
            if values[f, columns[k]] < bound:
                return True
    return False


@_jit
def place_limbs_kernel(pose_frames: Array, decoded: Array, near: Array, user_frames: Array,
                       upper: NDArray[np.int64], lower: NDArray[np.int64],
                       effector: NDArray[np.int64], children: NDArray[np.int64],
                       pole_targets: NDArray[np.int64], user_upper: NDArray[np.int64],
                       l1: Array, l2: Array, frame_rot: Array, frame_org: Array, root: Array,
                       rot: Array, fingers: bool, metacarpals: NDArray[np.int64],
                       phalanges: NDArray[np.int64], tip_targets: NDArray[np.int64],
                       rest_local: Array, lengths: Array, measure: Array, yaw_sign: Array,
                       limits: Array, eq3: Array, through_pole: Array, on_target_sq: float,
                       contact_far: float, parents: NDArray[np.int64], offsets: Array,
                       placed: Array, meta: Array, bases: Array, tips: Array,
                       off: NDArray[np.bool_]) -> None:
    """The rest of ``solver.RetargetSolver._solve_limbs`` for L limbs, writing world
    rotations into ``rot`` (F, B, 3, 3): two-bone IK of each limb from its ``root``
    (F, L, 3) to its effector's fitted origin ``frame_org`` (F, L, 3), the swivel from its
    pole target and the performer's hinge (the X axis of ``user_frames`` (F, B_u, 4, 4) of
    ``user_upper`` (L,)); the effector turned to ``frame_rot`` (F, L, 3, 3), its ``children``
    (L, C, -1 padded) with it; then, with ``fingers``, one hand's fingers onto their tip
    targets from the pose so placed (its frames (F, B, 4, 4) into ``placed``; the metacarpals'
    rotations (F, 5, 3, 3), the finger bases (F, 5, 3) and the tips reached into ``meta``,
    ``bases``, ``tips``; ``off`` (F,) the frames where a tip whose performer's tip is nearer
    than ``contact_far`` misses its target by more than sqrt(``on_target_sq``)."""
    n_frames, n_limbs = root.shape[0], root.shape[1]
    rows = n_frames * n_limbs
    upper_rot = np.empty((rows, 3, 3))
    pole = np.empty((rows, 3))
    reference = np.empty((rows, 3))
    out_upper = np.empty((rows, 3, 3))
    out_lower = np.empty((rows, 3, 3))
    middle = np.empty((rows, 3))
    reached = np.empty((rows, 3))
    for f in range(n_frames):
        for limb in range(n_limbs):
            row = f * n_limbs + limb
            for i in range(3):
                pole[row, i] = decoded[f, pole_targets[limb], i]
                reference[row, i] = user_frames[f, user_upper[limb], i, 0]
                for j in range(3):
                    upper_rot[row, i, j] = rot[f, upper[limb], i, j]
    _solve_two_bone(root.reshape(rows, 3), upper_rot, l1, l2, frame_org.reshape(rows, 3), pole,
                    reference, out_upper, out_lower, middle, reached)
    previous = np.empty((3, 3))
    turn = np.empty((3, 3))
    scratch = np.empty((3, 3))
    for f in range(n_frames):
        for limb in range(n_limbs):
            row = f * n_limbs + limb
            for i in range(3):
                for j in range(3):
                    rot[f, upper[limb], i, j] = out_upper[row, i, j]
                    rot[f, lower[limb], i, j] = out_lower[row, i, j]
            e = effector[limb]
            for i in range(3):
                for j in range(3):
                    previous[i, j] = rot[f, e, i, j]
                    rot[f, e, i, j] = frame_rot[f, limb, i, j]
            # the children keep their orientation relative to the effector
            fr = frame_rot[f, limb]
            for i in range(3):
                for j in range(3):
                    turn[i, j] = (fr[i, 0] * previous[j, 0] + fr[i, 1] * previous[j, 1]
                                  + fr[i, 2] * previous[j, 2])
            for c in range(children.shape[1]):
                child = children[limb, c]
                if child < 0:
                    continue
                for i in range(3):
                    for j in range(3):
                        scratch[i, j] = rot[f, child, i, j]
                _matmul33(turn, scratch, rot[f, child])
    if not fingers:
        return
    root_heads = np.empty((n_frames, 3))
    for f in range(n_frames):
        for i in range(3):
            root_heads[f, i] = pose_frames[f, 0, i, 3]
    forward_kernel(rot, root_heads, parents, offsets, placed)
    n_fingers = metacarpals.shape[0]
    targets = np.empty((n_frames, n_fingers, 3))
    phal = np.empty((n_frames, n_fingers, 3, 3, 3))
    for f in range(n_frames):
        for k in range(n_fingers):
            for i in range(3):
                bases[f, k, i] = placed[f, phalanges[k, 0], i, 3]
                targets[f, k, i] = decoded[f, tip_targets[k], i]
                for j in range(3):
                    meta[f, k, i, j] = rot[f, metacarpals[k], i, j]
    _finger_rotations(rest_local, lengths, measure, yaw_sign, limits, eq3, through_pole, meta,
                      bases, targets, phal, tips)
    for f in range(n_frames):
        missed = False
        for k in range(n_fingers):
            d0 = tips[f, k, 0] - targets[f, k, 0]
            d1 = tips[f, k, 1] - targets[f, k, 1]
            d2 = tips[f, k, 2] - targets[f, k, 2]
            if d0 * d0 + d1 * d1 + d2 * d2 > on_target_sq \
                    and near[f, tip_targets[k]] < contact_far:
                missed = True
            for s in range(3):
                for i in range(3):
                    for j in range(3):
                        rot[f, phalanges[k, s], i, j] = phal[f, k, s, i, j]
        off[f] = missed


# ------------------------------------------------------------------ solid elements


@_jit
def _deepest(distances: Array, points: Array, touching: NDArray[np.bool_], amount: Array,
             surface: Array) -> None:
    """``solid.penetration``'s first part: each target's deepest penetration (F, P) into
    the elements it may touch (``touching`` (P, E)) from their signed ``distances`` (F, P, E)
    and closest ``points`` (F, P, E, 3), and the surface point (F, P, 3) there: np.argmax's
    first largest depth, or its first NaN, which is then the amount (np.maximum's)."""
    for f in range(distances.shape[0]):
        for j in range(distances.shape[1]):
            best = -1.0
            deepest = 0
            for e in range(distances.shape[2]):
                depth = 0.0
                if touching[j, e]:
                    d = -distances[f, j, e]
                    depth = d if (d != d or d > 0.0) else 0.0
                if depth != depth:
                    best = depth
                    deepest = e
                    break
                if depth > best:
                    best = depth
                    deepest = e
            amount[f, j] = best
            for i in range(3):
                surface[f, j, i] = points[f, j, deepest, i]


@_jit
def penetration_kernel(distances: Array, points: Array, touching: NDArray[np.bool_],
                       p: Array, has_shell: bool, triangles: Array,
                       closed_index: NDArray[np.int64], faces: NDArray[np.int64],
                       face_columns: NDArray[np.int64], torso_active: NDArray[np.bool_],
                       amount: Array, surface: Array) -> None:
    """``solid.penetration``: the deepest penetration (F, P) into ``amount`` and the surface
    point (F, P, 3) into ``surface`` of targets ``p`` (F, P, 3), from their closest points on
    the solid elements (``distances`` (F, P, E), ``points`` (F, P, E, 3), ``touching``
    (P, E)) and, with ``has_shell``, the torso closed over its open loops: its triangles
    (T + K, 3) as ``closed_index`` into the flattened vertices of the posed ``triangles``
    (F, T_all, 3, 3), the mesh's own ``faces`` (T,) among them, ``face_columns`` (T,) the
    faces' positions among the E elements (empty: not queried, the shell takes their
    closest points itself), ``torso_active`` (P,) the targets that may touch the torso."""
    _deepest(distances, points, touching, amount, surface)
    if not has_shell:
        return
    n_frames, count = amount.shape
    n_closed, n_faces = closed_index.shape[0], faces.shape[0]
    closed = np.empty((n_frames, n_closed, 3, 3))
    own = np.empty((n_frames, n_faces, 3, 3))
    for f in range(n_frames):
        ft = f if triangles.shape[0] > 1 else 0
        for t in range(n_closed):
            for v in range(3):
                flat = closed_index[t, v]
                for i in range(3):
                    closed[f, t, v, i] = triangles[ft, flat // 3, flat % 3, i]
        for t in range(n_faces):
            for v in range(3):
                for i in range(3):
                    own[f, t, v, i] = triangles[ft, faces[t], v, i]
    given = face_columns.shape[0] > 0
    if given:
        face_distances = np.empty((n_frames, count, n_faces))
        face_points = np.empty((n_frames, count, n_faces, 3))
        for f in range(n_frames):
            for j in range(count):
                for t in range(n_faces):
                    face_distances[f, j, t] = distances[f, j, face_columns[t]]
                    for i in range(3):
                        face_points[f, j, t, i] = points[f, j, face_columns[t], i]
    else:
        face_distances = np.zeros((1, 1, 1))
        face_points = np.zeros((1, 1, 1, 3))
    inside = np.empty((n_frames, count))
    nearest = np.empty((n_frames, count, 3))
    _shell_penetration(p, closed, own, given, face_distances, face_points, inside, nearest)
    for f in range(n_frames):
        for j in range(count):
            depth = inside[f, j] if torso_active[j] else 0.0
            if depth > amount[f, j]:
                amount[f, j] = depth
                for i in range(3):
                    surface[f, j, i] = nearest[f, j, i]


@_jit
def pushed_out_kernel(p: Array, allowed: Array, rotations: Array,
                      capsule_bones: NDArray[np.int64], capsule_heads: Array,
                      capsule_axes: Array, capsule_lengths: Array, capsule_radii: Array,
                      sphere_bones: NDArray[np.int64], sphere_centers: Array,
                      sphere_radii: Array, triangles: Array, floor_height: float,
                      touching: NDArray[np.bool_], has_shell: bool,
                      closed_index: NDArray[np.int64], faces: NDArray[np.int64],
                      torso_active: NDArray[np.bool_], out: Array) -> None:
    """``solid.pushed_out`` of targets ``p`` (F, P, 3) allowed to sink ``allowed`` (F, P)
    into the destination's capsules, spheres, floor and closed torso (posed as the
    ``kernels.closest_points`` arguments give them, no triangle queried: ``triangles``
    (F, T_all, 3, 3) serve the shell only); the moved targets (F, P, 3) into ``out``."""
    n_frames, count = p.shape[0], p.shape[1]
    elements = capsule_bones.shape[0] + sphere_bones.shape[0] + 1
    points = np.empty((n_frames, count, elements, 3))
    distances = np.empty((n_frames, count, elements))
    unused = np.empty((1, 1, 1, 4))
    none = np.empty((triangles.shape[0], 0, 3, 3))
    _closest_points(p, rotations, capsule_bones, capsule_heads, capsule_axes, capsule_lengths,
                    capsule_radii, sphere_bones, sphere_centers, sphere_radii, none,
                    floor_height, False, points, distances, unused, unused[..., :3])
    amount = np.empty((n_frames, count))
    surface = np.empty((n_frames, count, 3))
    penetration_kernel(distances, points, touching, p, has_shell, triangles, closed_index,
                       faces, np.empty(0, dtype=np.int64), torso_active, amount, surface)
    for f in range(n_frames):
        for j in range(count):
            excess = amount[f, j] - allowed[f, j]
            share = 0.0
            if excess > 0:
                share = excess / (amount[f, j] if amount[f, j] > 0 else 1.0)
            for i in range(3):
                out[f, j, i] = p[f, j, i] + share * (surface[f, j, i] - p[f, j, i])


# ------------------------------------------------------------------------ nearness


@_jit
def nearness_kernel(distances: Array, touchable: NDArray[np.bool_], times: Array,
                    has_previous: bool, previous: Array, previous_time: float, smoothing: float,
                    far: float, out: Array) -> None:
    """``nearness.nearness`` for one block of frames: each target's nearness
    (F, P) to the nearest element it may touch (``touchable`` (P, E)) from its signed
    ``distances`` (F, P, E), capped at ``far`` (a NaN or inf too), through the one-pole filter
    of time constant ``smoothing`` over ``times`` (F,), continuing from ``previous`` (P,) at
    ``previous_time`` where ``has_previous``; into ``out`` (F, P), whose last row is the
    filter's next state. At most one block of frames (the matrix of the recurrence's
    weights, as the numpy code takes it)."""
    n_frames, count = distances.shape[0], distances.shape[1]
    x = np.empty((n_frames, count))
    for f in range(n_frames):
        for j in range(count):
            best = np.inf
            for e in range(distances.shape[2]):
                if touchable[j, e]:
                    d = abs(distances[f, j, e])
                    if d != d or d < best:
                        best = d
                        if d != d:
                            break
            x[f, j] = min(best, far) if math.isfinite(best) else far
    decay = np.empty(n_frames)
    gain = np.empty(n_frames)
    since = np.empty(n_frames)
    last = previous_time
    for f in range(n_frames):
        decay[f] = max(times[f] - last, 0.0) / smoothing
        last = times[f]
        gain[f] = 1.0 - math.exp(-decay[f])
        since[f] = 0.0 if f == 0 else since[f - 1] + decay[f]
    if not has_previous:
        gain[0] = 1.0
    acc = np.empty(count)
    for t in range(n_frames):
        for j in range(count):
            acc[j] = 0.0
        for s in range(t + 1):
            weight = math.exp(-max(since[t] - since[s], 0.0)) * gain[s]
            for j in range(count):
                acc[j] += weight * x[s, j]
        carried = math.exp(-(decay[0] + since[t])) if has_previous else 0.0
        for j in range(count):
            out[t, j] = acc[j] + carried * previous[j] if has_previous else acc[j]


# ------------------------------------------------------------------ fingers again


@_jit
def _contact_weight(distance: float, far: float, span: float) -> float:
    """``arm_contacts.contact_weight`` of one distance (``span`` = far - near; a NaN stays
    NaN, as np.clip leaves it)."""
    x = (far - distance) / span
    if x < 0.0:
        x = 0.0
    elif x > 1.0:
        x = 1.0
    return x * x * (3.0 - 2.0 * x)


@_jit
def _nearest_of(distances: Array, f: int, rows: NDArray[np.int64], columns: NDArray[np.int64]
                ) -> float:
    """np.min of |distances[f][rows][:, columns]| (the -1 columns left out; inf if none, the
    first NaN if any)."""
    best = np.inf
    for r in range(rows.shape[0]):
        for c in range(columns.shape[0]):
            if columns[c] < 0:
                continue
            d = abs(distances[f, rows[r], columns[c]])
            if d != d:
                return d
            if d < best:
                best = d
    return best


@_jit
def fingertips_again_kernel(distances: Array, tips: NDArray[np.int64],
                            other_arm: NDArray[np.int64], resting: NDArray[np.int64],
                            elbow: NDArray[np.int64], fingers: NDArray[np.int64], far: float,
                            span: float, touch: Array, held: Array, under: Array) -> None:
    """``solver.RetargetSolver._fingertips_again`` from the performer's signed ``distances``
    (F, P, E): for each of the first hand's ``tips`` (5,), the contact weights (F, 5) of its
    nearness to the ``other_arm`` elements (A,) into ``touch``, of the other arm's ``resting``
    targets (R,) to that finger's elements (``fingers`` (5, K), -1 padded) into ``held``, and
    of the other ``elbow`` (1,) to them into ``under`` (``far``, ``span``: the contact
    weight's)."""
    tip = np.empty(1, dtype=np.int64)
    for f in range(distances.shape[0]):
        for k in range(tips.shape[0]):
            tip[0] = tips[k]
            touch[f, k] = _contact_weight(_nearest_of(distances, f, tip, other_arm), far, span)
            held[f, k] = _contact_weight(_nearest_of(distances, f, resting, fingers[k]), far,
                                         span)
            under[f, k] = _contact_weight(_nearest_of(distances, f, elbow, fingers[k]), far,
                                          span)
