"""Compiled kernels for :func:`reconstruction.reconstruct`: a whole call (F frames) in a
handful of compiled calls, from the tracker arrays, the hold state and the rig's index and
offset arrays.

A live frame's reconstruction would be a hundred tiny numpy operations, each costing more in
set-up than in arithmetic; these kernels are its only implementation, frame by frame (the
numpy reference the tests hold them to, to 1e-9 and to 1e-7 where the spine's finite
differences amplify rounding, is ``tests/core/reference/reconstruction.py``).
``reconstruction`` runs them in order: :func:`trunk_kernel` (the held poses and the trunk),
the spine's three kernels of ``ik_spine``, :func:`body_kernel` (every bone but the fingers),
:func:`finger_holds_kernel`, the finger kernels of ``ik_fingers`` (with
:func:`finger_targets_kernel` where curls count) and :func:`phalanges_kernel`. The IK kernels
are called between them rather than from inside one kernel: each is compiled once for every
caller, and a kernel calling them would compile them again into itself (the first run's
compilation took three times as long that way).

Which joints a profile calibrated and which optional trackers it wears are worked out once,
into the index arrays of :class:`reconstruction.KernelLayout` (-1 where a joint is not
calibrated): the kernels read them rather than branching on names.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from ..compiled import jit
from .ik import usable_poses_kernel
from .ik_fingers import FINGER_FLEXION_CAP
from .linalg import _unit3 as _unit
from .linalg import frame_zx33 as _frame_zx

_jit = jit

Array = NDArray[np.float64]

MARKER_FADE_TIME: float = 0.25
"""Seconds: the time constant with which a lost fingertip marker's held target fades to the
glove's curl estimate (the weight on the curl is ``1 - exp(-elapsed / MARKER_FADE_TIME)``,
``elapsed`` the time since the marker was last seen). Short occlusions (a fingertip passing
behind the palm, tens of milliseconds) barely move the finger, so it does not twitch toward a
curl estimate that disagrees with the markers by a few millimetres; a marker lost for good
hands the finger to the glove within about a second (98 % after 4 time constants), before the
frozen finger looks dead. The fade is a closed form in the frames' times, not a per-frame
filter, so a live step and a whole take agree exactly whatever the frame rate or chunking."""

_FLOAT_MAX = float(np.finfo(np.float64).max)  # np.nan_to_num's stand-in for an infinity

# Slots of the ``roles`` and ``bones`` index arrays the kernel reads.
ROLE_ROOT, ROLE_HMD, ROLE_THIGH_L, ROLE_THIGH_R, ROLE_UPPERARM_L, ROLE_UPPERARM_R = range(6)
BONE_PELVIS, BONE_HEAD, BONE_CLAVICLE_L, BONE_CLAVICLE_R, BONE_CLAVICLE_VERTEBRA = range(5)
# Columns of the ``trunk_joints`` (joint table rows, -1: not calibrated).
JOINT_HIP_L, JOINT_HIP_R, JOINT_SKULL, JOINT_SHOULDER_L, JOINT_SHOULDER_R = range(5)
# Columns of ``limbs`` (4, 6): the arms (left, right) then the legs (left, right).
LIMB_UPPER_ROLE, LIMB_LOWER_ROLE, LIMB_END_ROLE, LIMB_UPPER, LIMB_LOWER, LIMB_END = range(6)
# Columns of ``limb_joints`` (4, 3): the middle joint seen by the upper and by the lower
# tracker, the effector joint seen by its own.
LIMB_MIDDLE_FROM_UPPER, LIMB_MIDDLE_FROM_LOWER, LIMB_TIP = range(3)


# ----------------------------------------------------------------------------- helpers


@_jit
def _matmul44(a: Array, b: Array, out: Array) -> None:
    """out = a @ b for 4 x 4 matrices (out must not alias a or b)."""
    for i in range(4):
        for j in range(4):
            out[i, j] = (a[i, 0] * b[0, j] + a[i, 1] * b[1, j] + a[i, 2] * b[2, j]
                         + a[i, 3] * b[3, j])


@_jit
def _copy44(a: Array, out: Array) -> None:
    for i in range(4):
        for j in range(4):
            out[i, j] = a[i, j]


@_jit
def _apply(frame: Array, v0: float, v1: float, v2: float, out: Array) -> None:
    """out = R v + t of a 4 x 4 rigid ``frame`` (``transforms.transform_points``)."""
    for i in range(3):
        out[i] = (frame[i, 0] * v0 + frame[i, 1] * v1 + frame[i, 2] * v2) + frame[i, 3]


@_jit
def _rotate(frame: Array, v0: float, v1: float, v2: float, out: Array) -> None:
    """out = R v of the rotation in ``frame``'s upper-left 3 x 3 (``rotate_vectors``)."""
    for i in range(3):
        out[i] = frame[i, 0] * v0 + frame[i, 1] * v1 + frame[i, 2] * v2


@_jit
def _place(frame: Array, lengths: Array, b: int, head: Array, tail: Array, hint: Array,
           axis: Array, x: Array) -> None:
    """``reconstruction._place`` of one bone: from ``head`` to ``tail`` (3,), +X from
    ``hint``, its length set where the joints are apart (a zero-length bone keeps its rest
    length along the hint's normal). ``frame`` (4, 4) is the bone's, ``lengths`` (B,) the
    frame's; ``axis`` and ``x`` are scratch."""
    for i in range(3):
        axis[i] = tail[i] - head[i]
    length = math.sqrt(axis[0] * axis[0] + axis[1] * axis[1] + axis[2] * axis[2])
    ok = length > 1e-9
    if not ok:
        # cross3(hint, (0, 0, 1)) + 1e-9, its products written as numpy forms them
        axis[0] = (hint[1] * 1.0 - hint[2] * 0.0) + 1e-9
        axis[1] = (hint[2] * 0.0 - hint[0] * 1.0) + 1e-9
        axis[2] = (hint[0] * 0.0 - hint[1] * 0.0) + 1e-9
    _frame_zx(axis, hint, x, frame)
    for i in range(3):
        frame[i, 3] = head[i]
    if ok:
        lengths[b] = length


@_jit
def _set_rotation(frame: Array, rotation: Array) -> None:
    """The upper-left 3 x 3 of ``frame`` from the first three rows and columns of
    ``rotation`` (3 x 3 or 4 x 4)."""
    for i in range(3):
        for j in range(3):
            frame[i, j] = rotation[i, j]


@_jit
def _set_origin(frame: Array, v: Array) -> None:
    for i in range(3):
        frame[i, 3] = v[i]


@_jit
def _joint(poses: Array, joint_roles: NDArray[np.int64], joint_local: Array, column: int,
           fallback: Array, out: Array) -> None:
    """The calibrated joint ``column`` as its tracker ``poses`` (R, 4, 4) sees it, else
    ``fallback`` (``reconstruction``'s ``joint_or``) into ``out`` (3,)."""
    if column < 0:
        for i in range(3):
            out[i] = fallback[i]
    else:
        local = joint_local[column]
        _apply(poses[joint_roles[column]], local[0], local[1], local[2], out)


@_jit
def _tracker_origin(bones: Array, r: int, out: Array) -> None:
    """The translation (3,) of the bone frame ``bones[r]`` (4, 4) into ``out``."""
    for i in range(3):
        out[i] = bones[r, i, 3]


# --------------------------------------------------------------------------- the poses


@_jit
def _held_poses(poses: Array, pose_valid: NDArray[np.bool_], held: Array,
                has_pose: NDArray[np.bool_], mounted: NDArray[np.bool_], rest_trackers: Array,
                rest_root_inverse: Array, root: int, usable: NDArray[np.bool_],
                filled: Array) -> int:
    """``reconstruction``'s hold of the tracker poses: ``usable`` (F, R) as
    ``usable_poses``; ``filled`` (F, R, 4, 4) each role's last usable pose (this call's,
    else the ``held`` one), else (worn roles) the rest pose relative to the root; ``held``
    (R, 4, 4) and ``has_pose`` (R,) updated. Returns how many worn roles' poses were not
    usable (so that the caller logs only then)."""
    f_count, r_count = pose_valid.shape
    usable_poses_kernel(poses.reshape((f_count * r_count, 4, 4)),
                        pose_valid.reshape(f_count * r_count), usable.reshape(f_count * r_count))
    known = np.empty((f_count, r_count), dtype=np.bool_)
    bad = 0
    for r in range(r_count):
        last = -1
        for f in range(f_count):
            if usable[f, r]:
                last = f
            elif mounted[r]:
                bad += 1
            if last >= 0:
                _copy44(poses[last, r], filled[f, r])
            elif has_pose[r]:
                _copy44(held[r], filled[f, r])
            else:
                _copy44(poses[f, r], filled[f, r])
            known[f, r] = last >= 0 or has_pose[r]
        if last >= 0:
            _copy44(poses[last, r], held[r])
            has_pose[r] = True
    move = np.empty((4, 4))
    for f in range(f_count):
        missing = False
        for r in range(r_count):
            if mounted[r] and not known[f, r]:
                missing = True
        if not missing:
            continue
        root_tracker = filled[f, root] if known[f, root] else rest_trackers[root]
        _matmul44(root_tracker, rest_root_inverse, move)
        for r in range(r_count):
            if mounted[r] and not known[f, r]:
                _matmul44(move, rest_trackers[r], filled[f, r])
    return bad


# ---------------------------------------------------------------------------- the body


@_jit
def _trunk(filled: Array, bones: Array, roles: NDArray[np.int64],
           bone_ids: NDArray[np.int64], trunk_joints: NDArray[np.int64],
           joint_roles: NDArray[np.int64], joint_local: Array, rest: Array,
           rest_lengths: Array, rest_hips: Array, pelvis_rot: Array, pelvis_org: Array,
           skull: Array, shoulders: Array, delta: Array, spine_root: Array,
           line: Array) -> None:
    """Per frame: the pelvis (``pelvis_rot`` (F, 3, 3), ``pelvis_org`` (F, 3)), the skull
    base (F, 3), the shoulders (F, 2, 3), and the spine solver's pelvis turn ``delta``
    (F, 3, 3), root (F, 3) and measured shoulder line (F, 3)."""
    hip_l, hip_r, mid, frame_scratch = np.empty(3), np.empty(3), np.empty(3), np.empty((4, 4))
    fallback, lateral, z, x = np.empty(3), np.empty(3), np.empty(3), np.empty(3)
    rest_mid = 0.5 * (rest_hips[0] + rest_hips[1])
    ip = bone_ids[BONE_PELVIS]
    for f in range(filled.shape[0]):
        poses, frames = filled[f], bones[f]
        root = frames[roles[ROLE_ROOT]]
        _tracker_origin(frames, roles[ROLE_THIGH_L], fallback)
        _joint(poses, joint_roles, joint_local, trunk_joints[JOINT_HIP_L], fallback, hip_l)
        _tracker_origin(frames, roles[ROLE_THIGH_R], fallback)
        _joint(poses, joint_roles, joint_local, trunk_joints[JOINT_HIP_R], fallback, hip_r)
        _apply(root, rest_mid[0], rest_mid[1], rest_mid[2], mid)
        for i in range(3):
            lateral[i] = hip_l[i] - hip_r[i]
        _unit(lateral)
        for i in range(3):
            lateral[i] = root[i, 0] + lateral[i]
            z[i] = root[i, 2]
        _unit(lateral)
        _frame_zx(z, lateral, x, frame_scratch)
        for i in range(3):
            for j in range(3):
                pelvis_rot[f, i, j] = frame_scratch[i, j]
            shift = 0.5 * (0.5 * (hip_l[i] + hip_r[i]) - mid[i])
            pelvis_org[f, i] = root[i, 3] + shift
        _tracker_origin(frames, roles[ROLE_HMD], fallback)
        _joint(poses, joint_roles, joint_local, trunk_joints[JOINT_SKULL], fallback, skull[f])
        for s in range(2):
            _tracker_origin(frames, roles[ROLE_UPPERARM_L + s], fallback)
            _joint(poses, joint_roles, joint_local, trunk_joints[JOINT_SHOULDER_L + s],
                   fallback, shoulders[f, s])
        for i in range(3):
            for j in range(3):
                delta[f, i, j] = (pelvis_rot[f, i, 0] * rest[ip, j, 0]
                                  + pelvis_rot[f, i, 1] * rest[ip, j, 1]
                                  + pelvis_rot[f, i, 2] * rest[ip, j, 2])
            spine_root[f, i] = pelvis_org[f, i] + rest_lengths[ip] * pelvis_rot[f, i, 2]
            line[f, i] = shoulders[f, 0, i] - shoulders[f, 1, i]
        _unit(line[f])


@_jit
def _limbs(poses: Array, frames: Array, mounted: NDArray[np.bool_], limbs: NDArray[np.int64],
           limb_joints: NDArray[np.int64], joint_roles: NDArray[np.int64], joint_local: Array,
           rest_relative: Array, rest_lengths: Array, anchors: Array, out_frames: Array,
           out_lengths: Array) -> None:
    """One frame's arms and legs (tracker ``poses`` and their bone ``frames`` (R, 4, 4))
    from their ``anchors`` (4, 3) (shoulders, hips) into ``out_frames`` (B, 4, 4) and
    ``out_lengths`` (B,): the upper bone to the middle joint (the mean of its estimates where
    a lower tracker is worn), the lower bone to the effector, the effector's rotation from its
    tracker."""
    tip, mid, other, fallback = np.empty(3), np.empty(3), np.empty(3), np.empty(3)
    hint, axis, x = np.empty(3), np.empty(3), np.empty(3)
    for k in range(limbs.shape[0]):
        upper_role, lower_role, end_role = (limbs[k, LIMB_UPPER_ROLE], limbs[k, LIMB_LOWER_ROLE],
                                            limbs[k, LIMB_END_ROLE])
        iu, il, ie = limbs[k, LIMB_UPPER], limbs[k, LIMB_LOWER], limbs[k, LIMB_END]
        anchored, effector = frames[upper_role], frames[end_role]
        _tracker_origin(frames, end_role, fallback)
        _joint(poses, joint_roles, joint_local, limb_joints[k, LIMB_TIP], fallback, tip)
        for i in range(3):
            fallback[i] = anchored[i, 3] + rest_lengths[iu] * anchored[i, 2]
        _joint(poses, joint_roles, joint_local, limb_joints[k, LIMB_MIDDLE_FROM_UPPER],
               fallback, mid)
        for i in range(3):
            hint[i] = anchored[i, 0]
        if mounted[lower_role]:
            intermediate = frames[lower_role]
            _tracker_origin(frames, lower_role, fallback)
            _joint(poses, joint_roles, joint_local, limb_joints[k, LIMB_MIDDLE_FROM_LOWER],
                   fallback, other)
            for i in range(3):
                mid[i] = (mid[i] + other[i]) / 2.0
            _place(out_frames[iu], out_lengths, iu, anchors[k], mid, hint, axis, x)
            for i in range(3):
                hint[i] = intermediate[i, 0]
            _place(out_frames[il], out_lengths, il, mid, tip, hint, axis, x)
        else:
            _place(out_frames[iu], out_lengths, iu, anchors[k], mid, hint, axis, x)
            # the hinge: the lower bone's rest +X carried by the upper bone (no twist)
            _rotate(out_frames[iu], rest_relative[il, 0, 0], rest_relative[il, 1, 0],
                    rest_relative[il, 2, 0], hint)
            _place(out_frames[il], out_lengths, il, mid, tip, hint, axis, x)
        _set_rotation(out_frames[ie], effector)
        _set_origin(out_frames[ie], tip)


@_jit
def _body(filled: Array, bones: Array, mounted: NDArray[np.bool_], hmd_role: int,
          bone_ids: NDArray[np.int64], clavicle_vertebra: int, limbs: NDArray[np.int64],
          limb_joints: NDArray[np.int64],
          joint_roles: NDArray[np.int64], joint_local: Array, rest_relative: Array,
          rest_lengths: Array, rest_hips: Array, spine: NDArray[np.int64], pelvis_rot: Array,
          pelvis_org: Array, skull: Array, shoulders: Array, spine_rot: Array,
          spine_joints: Array, out_frames: Array, out_lengths: Array) -> None:
    """Per frame, every bone but the hand's fingers: pelvis, joined spine, head, clavicles,
    limbs, into ``out_frames`` (F, B, 4, 4) and ``out_lengths`` (F, B)."""
    hint, axis, x, head = np.empty(3), np.empty(3), np.empty(3), np.empty(3)
    anchors = np.empty((4, 3))
    ip, ih = bone_ids[BONE_PELVIS], bone_ids[BONE_HEAD]
    for f in range(filled.shape[0]):
        frames, lengths = out_frames[f], out_lengths[f]
        _set_rotation(frames[ip], pelvis_rot[f])
        _set_origin(frames[ip], pelvis_org[f])
        for k in range(spine.shape[0]):
            b = spine[k]
            _set_rotation(frames[b], spine_rot[f, k])
            _set_origin(frames[b], spine_joints[f, k])
            s0 = spine_joints[f, k + 1, 0] - spine_joints[f, k, 0]
            s1 = spine_joints[f, k + 1, 1] - spine_joints[f, k, 1]
            s2 = spine_joints[f, k + 1, 2] - spine_joints[f, k, 2]
            lengths[b] = math.sqrt(s0 * s0 + s1 * s1 + s2 * s2)
        _set_rotation(frames[ih], bones[f, hmd_role])
        _set_origin(frames[ih], skull[f])
        vertebra = frames[bone_ids[BONE_CLAVICLE_VERTEBRA]]
        for i in range(3):
            head[i] = spine_joints[f, clavicle_vertebra, i]
        for s in range(2):
            ic = bone_ids[BONE_CLAVICLE_L + s]
            _rotate(vertebra, rest_relative[ic, 0, 0], rest_relative[ic, 1, 0],
                    rest_relative[ic, 2, 0], hint)
            _place(frames[ic], lengths, ic, head, shoulders[f, s], hint, axis, x)
        for s in range(2):
            for i in range(3):
                anchors[s, i] = shoulders[f, s, i]
            _rotate(frames[ip], rest_hips[s, 0], rest_hips[s, 1], rest_hips[s, 2], hint)
            for i in range(3):
                anchors[2 + s, i] = pelvis_org[f, i] + hint[i]
        _limbs(filled[f], bones[f], mounted, limbs, limb_joints, joint_roles, joint_local,
               rest_relative, rest_lengths, anchors, frames, lengths)


# ------------------------------------------------------------------------------ fingers


@_jit
def _finger_holds(times: Array, markers: Array, marker_valid: NDArray[np.bool_], curls: Array,
                  held_markers: Array, has_marker: NDArray[np.bool_], marker_times: Array,
                  held_curls: Array, hands: NDArray[np.int64], channels: NDArray[np.int64],
                  has_curl: NDArray[np.bool_], out_frames: Array, curl_value: Array,
                  curl_known: NDArray[np.bool_], marker_tips: Array,
                  marker_known: NDArray[np.bool_], seen_time: Array) -> None:
    """``reconstruction._fingers``' holds, finger by finger over the frames: each finger's
    curl reading (the last good one, else the held one) ``curl_value`` (F, 10) and whether it
    is known; its marker held in the hand frame, back in the world ``marker_tips``
    (F, 10, 3), whether known, and when it was last seen ``seen_time`` (F, 10); the state's
    held curls and markers updated."""
    local, last_local, held = np.empty(3), np.empty(3), np.empty(3)
    for k in range(hands.shape[0]):
        c = channels[k]
        initial_curl = held_curls[c]
        has_initial_curl = math.isfinite(initial_curl)
        earlier = marker_times[c]
        last_curl = -1
        last_seen = -1
        for f in range(times.shape[0]):
            reading = curls[f, c]
            if math.isfinite(reading) and has_curl[c]:
                last_curl = f
            if last_curl >= 0:
                curl_value[f, k] = curls[last_curl, c]
            elif has_initial_curl:
                curl_value[f, k] = initial_curl
            else:
                curl_value[f, k] = reading
            curl_known[f, k] = last_curl >= 0 or has_initial_curl
            hand = out_frames[f, hands[k]]
            p0, p1, p2 = markers[f, c, 0], markers[f, c, 1], markers[f, c, 2]
            seen = (marker_valid[f, c] and math.isfinite(p0) and math.isfinite(p1)
                    and math.isfinite(p2))
            if not seen:
                p0 = p1 = p2 = 0.0
            for i in range(3):
                # the inverse hand frame applied: R^T p + (-(R^T t))
                back = -(hand[0, i] * hand[0, 3] + hand[1, i] * hand[1, 3]
                         + hand[2, i] * hand[2, 3])
                local[i] = (hand[0, i] * p0 + hand[1, i] * p1 + hand[2, i] * p2) + back
            if seen:
                last_seen = f
                for i in range(3):
                    last_local[i] = local[i]
            if last_seen >= 0:
                source = last_local
            elif has_marker[c]:
                source = held_markers[c]
            else:
                source = local
            for i in range(3):
                held[i] = source[i]
            marker_known[f, k] = last_seen >= 0 or has_marker[c]
            _apply(hand, held[0], held[1], held[2], marker_tips[f, k])
            seen_time[f, k] = times[last_seen] if last_seen >= 0 else earlier
        if last_curl >= 0:
            held_curls[c] = curls[last_curl, c]
        if last_seen >= 0:
            for i in range(3):
                held_markers[c, i] = last_local[i]
            marker_times[c] = times[last_seen]
            has_marker[c] = True


@_jit
def _fade_weight(elapsed: float) -> float:
    """``reconstruction.marker_fade_weight`` of one time."""
    if math.isfinite(elapsed) and elapsed > 0:
        return -math.expm1(-elapsed / MARKER_FADE_TIME)
    return 0.0


@_jit
def fade_weight_kernel(elapsed: Array, out: Array) -> None:
    """:func:`_fade_weight` of (N,) times into ``out`` (N,)."""
    for n in range(elapsed.shape[0]):
        out[n] = _fade_weight(elapsed[n])


@_jit
def _curl_flexion(value: float, known: bool, open_value: float, span: float,
                  fist: float) -> float:
    """A finger's flexion from its (held) curl reading: 0 where unknown; clipped to
    [0, 1] of the calibrated span, NaN as 0, at most ``FINGER_FLEXION_CAP``."""
    if not known:
        return 0.0
    t = (value - open_value) / (span if span != 0 else 1.0)
    if t == t:  # np.clip keeps a NaN
        t = min(max(t, 0.0), 1.0)
    flex = t * fist
    if flex != flex:
        flex = 0.0
    elif flex == math.inf:
        flex = _FLOAT_MAX
    elif flex == -math.inf:
        flex = -_FLOAT_MAX
    return min(flex, FINGER_FLEXION_CAP)


@_jit
def finger_holds_kernel(times: Array, markers: Array, marker_valid: NDArray[np.bool_],
                        curls: Array, held_markers: Array, has_marker: NDArray[np.bool_],
                        marker_times: Array, held_curls: Array, hands: NDArray[np.int64],
                        metacarpals: NDArray[np.int64], channels: NDArray[np.int64],
                        meta_rest_rot: Array, meta_rest_offset: Array, meta_lengths: Array,
                        curl_open: Array, curl_span: Array, curl_fist: Array,
                        has_curl: NDArray[np.bool_], out_frames: Array, meta_rot: Array,
                        bases: Array, flex: Array, curl_known: NDArray[np.bool_],
                        marker_tips: Array, marker_known: NDArray[np.bool_],
                        seen_time: Array) -> bool:
    """``reconstruction._fingers`` up to the tips: the metacarpals placed rigid in their hands
    (already in ``out_frames`` (F, B, 4, 4)), their rotations ``meta_rot`` (F, 10, 3, 3) and
    the fingers' ``bases`` (F, 10, 3); the curls' flexion ``flex`` (F, 10) and the held
    markers (see :func:`_finger_holds`), the state updated. Returns whether the curls' tips
    are needed (some marker unknown or some curl known: every finger has its marker and none
    a curl, the curl tips would weigh nothing and stand in for no lost marker)."""
    f_count, n = times.shape[0], hands.shape[0]
    origin = np.empty(3)
    for f in range(f_count):
        for k in range(n):
            hand = out_frames[f, hands[k]]
            meta = out_frames[f, metacarpals[k]]
            for i in range(3):
                for j in range(3):
                    meta_rot[f, k, i, j] = (hand[i, 0] * meta_rest_rot[k, 0, j]
                                            + hand[i, 1] * meta_rest_rot[k, 1, j]
                                            + hand[i, 2] * meta_rest_rot[k, 2, j])
                    meta[i, j] = meta_rot[f, k, i, j]
            offset = meta_rest_offset[k]
            _apply(hand, offset[0], offset[1], offset[2], origin)
            for i in range(3):
                meta[i, 3] = origin[i]
                bases[f, k, i] = origin[i] + meta_lengths[k] * meta_rot[f, k, i, 2]
    curl_value = np.empty((f_count, n))
    _finger_holds(times, markers, marker_valid, curls, held_markers, has_marker, marker_times,
                  held_curls, hands, channels, has_curl, out_frames, curl_value, curl_known,
                  marker_tips, marker_known, seen_time)
    every_marker, any_curl = True, False
    for f in range(f_count):
        for k in range(n):
            every_marker = every_marker and marker_known[f, k]
            any_curl = any_curl or curl_known[f, k]
            c = channels[k]
            flex[f, k] = _curl_flexion(curl_value[f, k], curl_known[f, k], curl_open[c],
                                       curl_span[c], curl_fist[c])
    return not (every_marker and not any_curl)


@_jit
def finger_targets_kernel(times: Array, seen_time: Array, curl_known: NDArray[np.bool_],
                          marker_known: NDArray[np.bool_], marker_tips: Array,
                          curl_tips: Array, tips: Array) -> None:
    """The fingertip targets (F, 10, 3) into ``tips``: a known marker's held tip faded toward
    the curl's tip by the time since it was seen (where the curl is known), else the curl's
    tip."""
    for f in range(times.shape[0]):
        for k in range(seen_time.shape[1]):
            fade = _fade_weight(times[f] - seen_time[f, k]) if curl_known[f, k] else 0.0
            for i in range(3):
                if marker_known[f, k]:
                    tips[f, k, i] = marker_tips[f, k, i] + fade * (
                        curl_tips[f, k, i] - marker_tips[f, k, i])
                else:
                    tips[f, k, i] = curl_tips[f, k, i]


@_jit
def phalanges_kernel(phalanges: NDArray[np.int64], rest_lengths: Array, bases: Array,
                     rots: Array, out_frames: Array) -> None:
    """The phalanges (10, 3) placed into ``out_frames`` (F, B, 4, 4): rotations ``rots``
    (F, 10, 3, 3, 3), each head at the previous one's tail from the finger's base (F, 10, 3)."""
    for f in range(bases.shape[0]):
        for k in range(phalanges.shape[0]):
            p0, p1, p2 = phalanges[k, 0], phalanges[k, 1], phalanges[k, 2]
            for j in range(3):
                _set_rotation(out_frames[f, phalanges[k, j]], rots[f, k, j])
            for i in range(3):
                out_frames[f, p0, i, 3] = bases[f, k, i]
                out_frames[f, p1, i, 3] = bases[f, k, i] + rest_lengths[p0] * rots[f, k, 0, i, 2]
                out_frames[f, p2, i, 3] = (out_frames[f, p1, i, 3]
                                           + rest_lengths[p1] * rots[f, k, 1, i, 2])


# ------------------------------------------------------------------------- the trunk


@_jit
def trunk_kernel(poses: Array, pose_valid: NDArray[np.bool_], held_poses: Array,
                 has_pose: NDArray[np.bool_], mounted: NDArray[np.bool_], rest_trackers: Array,
                 rest_root_inverse: Array, bone_in_tracker: Array, roles: NDArray[np.int64],
                 bone_ids: NDArray[np.int64], trunk_joints: NDArray[np.int64],
                 joint_roles: NDArray[np.int64], joint_local: Array, rest: Array,
                 rest_lengths: Array, rest_hips: Array, usable: NDArray[np.bool_],
                 filled: Array, bones: Array, pelvis_rot: Array, pelvis_org: Array,
                 skull: Array, shoulders: Array, delta: Array, spine_root: Array,
                 line: Array) -> int:
    """The tracker poses held (``usable`` (F, R), ``filled`` (F, R, 4, 4), the state's
    ``held_poses`` and ``has_pose`` updated), their bones' frames ``bones`` (F, R, 4, 4) and
    the trunk as :func:`_trunk` gives it. Returns how many worn roles' poses were not
    usable."""
    bad = _held_poses(poses, pose_valid, held_poses, has_pose, mounted, rest_trackers,
                      rest_root_inverse, roles[ROLE_ROOT], usable, filled)
    for f in range(filled.shape[0]):
        for r in range(filled.shape[1]):
            if mounted[r]:
                _matmul44(filled[f, r], bone_in_tracker[r], bones[f, r])
    _trunk(filled, bones, roles, bone_ids, trunk_joints, joint_roles, joint_local, rest,
           rest_lengths, rest_hips, pelvis_rot, pelvis_org, skull, shoulders, delta,
           spine_root, line)
    return bad


@_jit
def body_kernel(filled: Array, bones: Array, mounted: NDArray[np.bool_],
                roles: NDArray[np.int64], bone_ids: NDArray[np.int64], clavicle_vertebra: int,
                limbs: NDArray[np.int64], limb_joints: NDArray[np.int64],
                joint_roles: NDArray[np.int64], joint_local: Array, rest_relative: Array,
                rest_lengths: Array, rest_hips: Array, spine: NDArray[np.int64],
                pelvis_rot: Array, pelvis_org: Array, skull: Array, shoulders: Array,
                spine_rot: Array, spine_joints: Array, out_frames: Array,
                out_lengths: Array) -> None:
    """Every bone but the fingers' into ``out_frames`` (F, B, 4, 4) and ``out_lengths``
    (F, B) (see :func:`_body`); the others left as the reference leaves a bone it does not
    place (a zero rotation at the origin, the rest length)."""
    for f in range(out_frames.shape[0]):
        for b in range(rest_lengths.shape[0]):
            out_lengths[f, b] = rest_lengths[b]
            for i in range(4):
                for j in range(4):
                    out_frames[f, b, i, j] = 0.0
            out_frames[f, b, 3, 3] = 1.0
    _body(filled, bones, mounted, roles[ROLE_HMD], bone_ids, clavicle_vertebra, limbs,
          limb_joints, joint_roles, joint_local, rest_relative, rest_lengths, rest_hips, spine,
          pelvis_rot, pelvis_org, skull, shoulders, spine_rot, spine_joints, out_frames,
          out_lengths)
