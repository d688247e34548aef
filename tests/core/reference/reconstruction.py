"""The numpy reference of the reconstruction's kernels (``core/kernels/reconstruction.py`` and
the IK kernels it calls): :func:`reconstruct` in whole-array numpy over F frames, step by step
as Appendix D reads (the held poses, the pelvis, the bent and joined spine, the limbs, the
fingers from markers, curls or held), which the agreement tests hold the kernels to (to 1e-9,
and 1e-7 where the spine's bend amplifies rounding). The rig, the hold state and the tracker
arrays are the production module's; the IK is the IK reference's.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from selfcontact_retarget.core.geometry import transforms as tf
from selfcontact_retarget.core.model.humanoid import SIDES
from selfcontact_retarget.core.model.pose import BodyPose
from selfcontact_retarget.core.retarget.ik import FINGER_FLEXION_CAP
from selfcontact_retarget.core.retarget.reconstruction import (
    MARKER_FADE_TIME,
    HoldState,
    TrackerArrays,
    UserPose,
    UserRig,
    _report,
)
from tests.core.reference.ik import (
    bent_spine,
    cross3,
    finger_tips_from_flexion,
    rotation_between,
    rotation_from_axes_zx,
    solve_fingers,
    solve_spine_bend,
)

Array = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


def usable_poses(poses: Array, valid: BoolArray) -> BoolArray:
    """``reconstruction.usable_poses`` in numpy (see its docstring)."""
    finite = np.all(np.isfinite(poses), axis=(-2, -1))
    safe = np.where(finite[..., None, None], poses, np.eye(4))
    bottom = np.all(np.abs(safe[..., 3, :] - np.array([0.0, 0.0, 0.0, 1.0])) < 1e-9, axis=-1)
    rot = safe[..., :3, :3]
    gram = np.swapaxes(rot, -1, -2) @ rot
    ortho = np.max(np.abs(gram - np.eye(3)), axis=(-2, -1)) < 1e-3
    return valid & finite & bottom & ortho & (np.linalg.det(rot) > 0)


def _forward_fill(values: Array, good: BoolArray, initial: Array, has_initial: BoolArray
                  ) -> tuple[Array, BoolArray]:
    """Along axis 0 (frames): each bad entry takes the last good one before it, or ``initial``
    (per channel) where ``has_initial``. Returns the filled values and whether each is known.
    ``values`` (F, K, ...), ``good`` (F, K)."""
    f = len(good)
    if f == 1:
        # one frame: a bad entry is the initial one or stays as it is (the general path's
        # answer, without its running maximum and gathers)
        use_initial = ~good & has_initial
        shape = use_initial.shape + (1,) * (values.ndim - 2)
        return np.where(use_initial.reshape(shape), initial, values), good | has_initial
    index = np.where(good, np.arange(f)[:, None], -1)
    index = np.maximum.accumulate(index, axis=0)
    known = index >= 0
    cols = np.arange(good.shape[1])[None, :]
    filled = values[np.maximum(index, 0), cols]
    init = np.broadcast_to(initial, filled.shape)
    use_initial = ~known & has_initial[None, :]
    shape = use_initial.shape + (1,) * (values.ndim - 2)
    filled = np.where(use_initial.reshape(shape), init, filled)
    return filled, known | has_initial[None, :]


def reconstruct(rig: UserRig, data: TrackerArrays, state: HoldState | None = None) -> UserPose:
    """``reconstruction.reconstruct`` in numpy (see its docstring)."""
    state = HoldState.empty() if state is None else state
    f = len(data)
    topo = rig.topology
    lay = rig.layout
    usable = usable_poses(data.poses, data.pose_valid)
    _report(state, lay.mounted_roles, usable[:, rig.mounted], "tracker", data.times)
    poses, known = _forward_fill(data.poses, usable, state.poses, state.has_pose)
    poses = _fallback_from_rest(rig, poses, known)
    seen = np.flatnonzero(usable.any(axis=0))
    if seen.size:
        lastgood = np.maximum.accumulate(np.where(usable, np.arange(f)[:, None], -1), axis=0)[-1]
        state.poses[seen] = data.poses[lastgood[seen], seen]
        state.has_pose[seen] = True

    bone_from_tracker = poses @ rig.bone_in_tracker  # (F, R, 4, 4)
    # every calibrated tracker-local joint in the world at once (F, K, 3)
    carriers = poses[:, lay.joint_roles]
    tracked = (np.einsum("...ij,...j->...i", carriers[..., :3, :3], lay.joint_local)
               + carriers[..., :3, 3])

    def tracker_bone(role: str) -> Array:
        return bone_from_tracker[:, rig.role(role)]

    def joint(role: str, name: str) -> Array | None:
        """The joint as the role's tracker sees it (F, 3), None where it was not calibrated."""
        column = lay.joint_column.get((role, name))
        return None if column is None else tracked[:, column]

    def joint_or(role: str, name: str, fallback: Array) -> Array:
        seen_joint = joint(role, name)
        return fallback if seen_joint is None else seen_joint

    b = len(topo.bones)
    rot = np.zeros((f, b, 3, 3))
    org = np.zeros((f, b, 3))
    lengths = np.broadcast_to(rig.lengths, (f, b)).copy()

    # --- pelvis: the root tracker averaged with the hips the thigh trackers see
    root = tracker_bone("root")
    thigh_hips = {s: joint_or(f"thigh_{s}", f"hip_{s}", tracker_bone(f"thigh_{s}")[:, :3, 3])
                  for s in SIDES}
    hip_mid = 0.5 * (thigh_hips["l"] + thigh_hips["r"])
    root_mid = tf.transform_points(root, 0.5 * (lay.rest_hips[0] + lay.rest_hips[1]))
    shift = 0.5 * (hip_mid - root_mid)
    lateral = tf.normalized(root[:, :3, 0] + tf.normalized(thigh_hips["l"] - thigh_hips["r"]))
    pelvis_rot = rotation_from_axes_zx(root[:, :3, 2], lateral)
    pelvis_org = root[:, :3, 3] + shift
    head_frame = tracker_bone("hmd")
    skull = joint_or("hmd", "skull_base", head_frame[:, :3, 3])

    # --- spine: the rest spine bent uniformly so that it ends at the skull base
    ip = rig.index("pelvis")
    spine = lay.spine
    rot[:, ip], org[:, ip] = pelvis_rot, pelvis_org
    shoulders = {s: joint_or(f"upperarm_{s}", f"shoulder_{s}",
                             tracker_bone(f"upperarm_{s}")[:, :3, 3]) for s in SIDES}
    delta = pelvis_rot @ rig.rest[ip, :3, :3].T
    spine_root = pelvis_org + rig.lengths[ip] * pelvis_rot[:, :, 2]
    bend = solve_spine_bend(delta, spine_root, lay.spine_rest, lay.spine_lengths,
                            skull, tf.normalized(shoulders["l"] - shoulders["r"]),
                            rig.rest_shoulder_line, topo.clavicle_vertebra)
    spine_rot, joints = bent_spine(delta, spine_root, lay.spine_rest, lay.spine_lengths, bend)
    spine_rot, joints = join_spine(spine_rot, joints, skull)
    rot[:, spine], org[:, spine] = spine_rot, joints[:, :-1]
    steps = joints[:, 1:] - joints[:, :-1]
    # np.linalg.norm's sum in its order, without its set-up
    lengths[:, spine] = np.sqrt(steps[..., 0] * steps[..., 0] + steps[..., 1] * steps[..., 1]
                                + steps[..., 2] * steps[..., 2])
    ih = rig.index("head")
    rot[:, ih], org[:, ih] = head_frame[:, :3, :3], skull

    # --- clavicles, arms, hands, legs and feet: every bone whose +X comes from a tracker or
    # the spine placed in one call, then the lower bones whose +X their upper bone carries
    clav_vertebra = spine[topo.clavicle_vertebra - 1]
    clav_root = joints[:, topo.clavicle_vertebra]
    first: list[tuple[int, Array, Array, Array]] = []  # (bone, head, tail, +X hint)
    second: list[tuple[int, int, Array, Array]] = []   # (bone, upper bone, head, tail)
    effectors: list[tuple[int, Array, Array]] = []     # (bone, rotation, head)
    for s in SIDES:
        ic = rig.index(f"clavicle_{s}")
        first.append((ic, clav_root, shoulders[s],
                      tf.rotate_vectors(rot[:, clav_vertebra], rig.rest_relative[ic, :3, 0])))
    hips = pelvis_org[:, None] + tf.rotate_vectors(pelvis_rot[:, None], lay.rest_hips)
    limbs = [(s, ("upperarm", "forearm", "hand"), ("elbow", "wrist"), shoulders[s])
             for s in SIDES]
    limbs += [(s, ("thigh", "shin", "foot"), ("knee", "ankle"), hips[:, k])
              for k, s in enumerate(SIDES)]
    for side, bones, joint_names, anchor in limbs:
        # One limb from its anchor joint (F, 3). ``bones`` (anchored, intermediate, effector)
        # are also the roles of their trackers; ``joint_names`` are (middle, effector). The
        # middle joint is the mean of its estimates from the anchored bone's tracker and, when
        # one is worn, the intermediate bone's; the effector comes from its own tracker alone
        # (Appendix D); the two bones are rescaled to join, keeping their local right (no
        # twist).
        upper, lower, end = (f"{name}_{side}" for name in bones)
        middle, tip_name = (f"{j}_{side}" for j in joint_names)
        anchored, effector = tracker_bone(upper), tracker_bone(end)
        tip = joint_or(end, tip_name, effector[:, :3, 3])
        iu, il, ie = rig.index(upper), rig.index(lower), rig.index(end)
        mid = joint(upper, middle)
        if mid is None:
            mid = anchored[:, :3, 3] + rig.lengths[iu] * anchored[:, :3, 2]
        first.append((iu, anchor, mid, anchored[:, :3, 0]))
        if rig.mounted[rig.role(lower)]:
            intermediate = tracker_bone(lower)
            mid = np.mean([mid, joint_or(lower, middle, intermediate[:, :3, 3])], axis=0)
            first[-1] = (iu, anchor, mid, anchored[:, :3, 0])
            first.append((il, mid, tip, intermediate[:, :3, 0]))
        else:
            second.append((il, iu, mid, tip))
        effectors.append((ie, effector[:, :3, :3], tip))
    _place(rot, org, lengths, *_stacked(first))
    if second:
        lower_bones = np.array([x[0] for x in second], dtype=np.int64)
        upper_bones = np.array([x[1] for x in second], dtype=np.int64)
        # the hinge: the lower bone's rest +X carried by the anchored bone (no twist of its own)
        hints = tf.rotate_vectors(rot[:, upper_bones], rig.rest_relative[lower_bones, :3, 0])
        _place(rot, org, lengths, lower_bones, np.stack([x[2] for x in second], axis=1),
               np.stack([x[3] for x in second], axis=1), hints)
    ends = np.array([x[0] for x in effectors], dtype=np.int64)
    rot[:, ends] = np.stack([x[1] for x in effectors], axis=1)
    org[:, ends] = np.stack([x[2] for x in effectors], axis=1)

    _fingers(rig, data, state, rot, org)
    frames = tf.rigid_from_rotation_translation(rot, org)
    return UserPose(BodyPose(topo, frames, lengths), bend)


def _stacked(bones: list[tuple[int, Array, Array, Array]]
             ) -> tuple[NDArray[np.int64], Array, Array, Array]:
    """(bone, head, tail, hint) rows -> bone indices (K,) and heads, tails, hints (F, K, 3)."""
    return (np.array([x[0] for x in bones], dtype=np.int64),
            *(np.stack([x[k] for x in bones], axis=1) for k in (1, 2, 3)))


def _place(rot: Array, org: Array, lengths: Array, bones: NDArray[np.int64], head: Array,
           tail: Array, x_hint: Array) -> None:
    """Bones ``bones`` (K,) from ``head`` to ``tail`` (F, K, 3), +X from ``x_hint``
    (F, K, 3), rescaled to join."""
    axis = tail - head
    length = np.sqrt(axis[..., 0] * axis[..., 0] + axis[..., 1] * axis[..., 1]
                     + axis[..., 2] * axis[..., 2])
    ok = length > 1e-9
    if not ok.all():
        # A zero-length bone (coincident joints) keeps its rest length along the hint's normal.
        axis = np.where(ok[..., None], axis, cross3(x_hint, np.array([0.0, 0.0, 1.0])) + 1e-9)
    rot[:, bones] = rotation_from_axes_zx(axis, x_hint)
    org[:, bones] = head
    lengths[:, bones] = np.where(ok, length, lengths[:, bones])


def join_spine(rotations: Array, joints: Array, end: Array) -> tuple[Array, Array]:
    """``reconstruction.join_spine`` in numpy (see its docstring)."""
    start = joints[:, 0]
    reach = joints[:, -1] - start
    chord = end - start
    scale = np.linalg.norm(chord, axis=-1) / np.maximum(np.linalg.norm(reach, axis=-1), 1e-12)
    align = rotation_between(reach, chord)
    moved = start[:, None] + scale[:, None, None] * np.einsum("fij,fkj->fki", align,
                                                              joints - start[:, None])
    return align[:, None] @ rotations, moved


def _fallback_from_rest(rig: UserRig, poses: Array, known: BoolArray) -> Array:
    """Roles never seen yet: placed by the rest pose relative to the root tracker (or the rest
    pose itself where the root was never seen either), so the body holds its shape. Only worn
    roles are filled: nothing reads the others."""
    if known[:, rig.mounted].all():
        return poses
    lay = rig.layout
    root = rig.role("root")
    out = poses.copy()
    # world-from-tracker of the root as its rest placement would have it
    root_tracker = np.where(known[:, root, None, None], poses[:, root], lay.rest_trackers[root])
    move = root_tracker @ lay.rest_root_inverse
    for r in np.flatnonzero(rig.mounted):
        missing = ~known[:, r]
        if missing.any():
            out[missing, r] = move[missing] @ lay.rest_trackers[r]
    return out


# -------------------------------------------------------------------------------- fingers


def _fingers(rig: UserRig, data: TrackerArrays, state: HoldState, rot: Array,
             org: Array) -> None:
    """Metacarpals rigid in the hand; phalanges from markers, curls or held, by Eq. 3.

    A lost marker's target is its last position in the hand frame, blended toward the curl
    estimate (the calibrated finger's tip at the curl's flexion) where the finger has a curl
    reading (current or held), by :func:`marker_fade_weight` of the time since it was seen.

    Both hands at once: their ten fingers (left then right, the order of the glove channels
    and markers) are stacked on one axis, each finger carrying its own hand's frame, and every
    finger is solved on its own, so this is the same work as one hand after the other."""
    f = len(data)
    fingers = rig.stacked_fingers
    hand_rot, wrist = rot[:, fingers.hands], org[:, fingers.hands]  # (F, 10, 3, 3), (F, 10, 3)
    meta = fingers.metacarpals
    meta_rot = hand_rot @ fingers.meta_rest_rot
    meta_org = wrist + np.einsum("fkij,kj->fki", hand_rot, fingers.meta_rest_offset)
    rot[:, meta], org[:, meta] = meta_rot, meta_org
    bases = meta_org + fingers.meta_lengths * meta_rot[..., 2]
    chains = fingers.chains
    # extended tips, then curls where the glove gives them, then markers where seen
    cols = fingers.channels
    readings = data.curls[:, cols]
    curl_ok = np.isfinite(readings) & rig.has_curl[cols]
    held_curls, curl_known = _forward_fill(readings, curl_ok, state.curls[cols],
                                           np.isfinite(state.curls[cols]))
    if curl_ok.any():
        last_curl = np.maximum.accumulate(np.where(curl_ok, np.arange(f)[:, None], -1),
                                          axis=0)[-1]
        read = np.flatnonzero(last_curl >= 0)
        state.curls[cols[read]] = readings[last_curl[read], read]
    hand_frame = tf.rigid_from_rotation_translation(hand_rot, wrist)
    world = data.markers[:, cols]
    seen = data.marker_valid[:, cols] & np.all(np.isfinite(world), axis=-1)
    local = tf.transform_points(tf.rigid_inverse(hand_frame),
                                np.where(seen[..., None], world, 0.0))
    held, marker_known = _forward_fill(local, seen, state.markers_local[cols],
                                       state.has_marker[cols])
    # when each marker was last seen (this call's frames, else the state's), for the fade
    last_seen = np.maximum.accumulate(np.where(seen, np.arange(f)[:, None], -1), axis=0)
    earlier_times = state.marker_times[cols]  # (a copy) before this call's frames update them
    if seen.any():
        got = np.flatnonzero(last_seen[-1] >= 0)
        state.markers_local[cols[got]] = local[last_seen[-1, got], got]
        state.marker_times[cols[got]] = data.times[last_seen[-1, got]]
        state.has_marker[cols[got]] = True
    marker_tips = tf.transform_points(hand_frame, held)
    if marker_known.all() and not curl_known.any():
        # Every finger has its marker and none a curl: the curl tips would weigh nothing
        # (the fade is 0 without a curl) and stand in for no lost marker.
        tips = marker_tips
    else:
        span = np.where(rig.curl_span[cols] != 0, rig.curl_span[cols], 1.0)
        t = np.clip((held_curls - rig.curl_open[cols]) / span, 0.0, 1.0)
        flex = np.where(curl_known, t * rig.curl_fist[cols], 0.0)
        flex = np.minimum(np.nan_to_num(flex), FINGER_FLEXION_CAP)
        _, curl_tips = finger_tips_from_flexion(chains, meta_rot, bases, flex, flex)
        seen_time = np.where(last_seen >= 0, data.times[np.maximum(last_seen, 0)],
                             earlier_times)
        # Seen this frame: elapsed is 0 and the weight exactly 0, so the marker is used as is.
        fade = np.where(curl_known, marker_fade_weight(data.times[:, None] - seen_time), 0.0)
        marker_tips = marker_tips + fade[..., None] * (curl_tips - marker_tips)
        tips = np.where(marker_known[..., None], marker_tips, curl_tips)
    phalanx_rot, _ = solve_fingers(chains, meta_rot, bases, tips)
    ids = fingers.phalanges  # (10, 3)
    rot[:, ids.reshape(-1)] = phalanx_rot.reshape(f, -1, 3, 3)
    org[:, ids[:, 0]] = bases
    org[:, ids[:, 1]] = bases + rig.lengths[ids[:, 0]][:, None] * phalanx_rot[:, :, 0, :, 2]
    org[:, ids[:, 2]] = (org[:, ids[:, 1]]
                         + rig.lengths[ids[:, 1]][:, None] * phalanx_rot[:, :, 1, :, 2])


def marker_fade_weight(elapsed: Array) -> Array:
    """``reconstruction.marker_fade_weight`` in numpy (see its docstring)."""
    elapsed = np.asarray(elapsed, dtype=np.float64)
    ok = np.isfinite(elapsed) & (elapsed > 0)
    return np.where(ok, -np.expm1(-np.where(ok, elapsed, 0.0) / MARKER_FADE_TIME), 0.0)
