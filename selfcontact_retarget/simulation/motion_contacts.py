"""The virtual performer's scripted self-contacts: each contact's approach, hold of about a
second and release as a :class:`~.motions.Clip`, with the frames of each hold."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from ..core.geometry import transforms as tf
from ..core.model.humanoid import finger_bone_name
from .kinematics import (
    PoseBuilder,
    UnreachableError,
    hand_rotation_aligning,
    rotation_x,
)
from .motions import (
    CURL_CLASP,
    CURL_OPEN,
    CURL_POINT,
    CURL_RELAXED,
    CURL_THUMB,
    FORWARD,
    RATE,
    UP,
    Clip,
    ContactSpec,
    Stage,
    hands_relaxed,
    palms_together,
    plant,
    side_sign,
    sway,
)
from .touch import (
    BonePoint,
    MeshTarget,
    Target,
    Toucher,
    capsule_point,
    sphere_point,
)

Array = NDArray[np.float64]




ContactSetup = Callable[[Stage, PoseBuilder, Array], tuple[tuple[str, str, Target, float], ...]]
"""Poses the performer for stand-offs (F,) (0 while holding) and returns, per contact,
(name, toucher name, target, toucher radius)."""

APPROACH = 0.06
"""Metres of stand-off along the surface normal at the start of an approach."""




def _clap(stage: Stage, b: PoseBuilder, off: Array):
    stage.stand(b, sway(b.count, phase=0.3))
    palms_together(stage, b, off, CURL_OPEN, twist=0.0)
    return (("clap", "palm_r", MeshTarget("palm_l", ("centre",), (1.0,), "clap"), 0.0),)


def _clasp(stage: Stage, b: PoseBuilder, off: Array):
    stage.stand(b, sway(b.count, phase=0.9))
    palms_together(stage, b, off, CURL_CLASP, twist=1.2)
    return (("hands_clasped", "palm_r", MeshTarget("palm_l", ("centre",), (1.0,),
                                                    "hands_clasped"), 0.0),)


def _belly(stage: Stage, b: PoseBuilder, off: Array):
    stage.stand(b, sway(b.count, phase=1.7))
    stage.arms_down(b, ("l",))
    hands_relaxed(b, ("l",))
    target = MeshTarget("torso", ("belly_lower_r", "belly_centre_lower_r",
                                  "belly_centre_upper_r"), (0.2, 0.4, 0.4), "belly")
    stage.touch(b, Toucher("r"), target, off, direction=np.array([1.0, 0.0, -0.5]),
                curl=CURL_RELAXED * 0.3)
    return (("right_hand_on_belly", "palm_r", target, 0.0),)


def _head_top(stage: Stage, b: PoseBuilder, off: Array):
    stage.stand(b, sway(b.count, phase=2.3))
    stage.arms_down(b, ("r",))
    hands_relaxed(b, ("r",))
    target = sphere_point(stage.body, "skull", np.array([0.15, 0.1, 1.0]), "head_top")
    stage.touch(b, Toucher("l"), target, off, direction=np.array([-0.3, -1.0, 0.0]),
                pole=np.array([1.0, 0.2, 0.0]), curl=CURL_RELAXED * 0.3)
    return (("left_hand_on_head", "palm_l", target, 0.0),)


def _chin(stage: Stage, b: PoseBuilder, off: Array):
    stage.stand(b, sway(b.count, phase=2.9))
    stage.arms_down(b, ("l",))
    hands_relaxed(b, ("l",))
    target = MeshTarget("jaw", ("chin",), (1.0,), "chin")
    stage.touch(b, Toucher("r", "index"), target, off, pole=np.array([-1.0, 0.0, -1.0]))
    return (("index_on_chin", "index_tip_r", target, 0.0),)


def _opposite_shoulder(stage: Stage, b: PoseBuilder, off: Array):
    stage.stand(b, sway(b.count, phase=3.1))
    stage.arms_down(b, ("l",))
    hands_relaxed(b, ("l",))
    target = _capsule_target(stage, "upperarm_l", 0.12, UP + np.array([0.3, 0.0, 0.0]),
                             "opposite_shoulder")
    stage.touch(b, Toucher("r"), target, off, direction=np.array([0.2, 1.0, -0.3]),
                pole=np.array([-0.3, -0.2, -1.0]), curl=CURL_RELAXED * 0.5)
    return (("hand_on_opposite_shoulder", "palm_r", target, 0.0),)


def _capsule_target(stage: Stage, bone: str, t: float, direction: Array,
                    label: str) -> BonePoint:
    return capsule_point(stage.body, bone, t, direction, label)


def _arms_crossed(stage: Stage, b: PoseBuilder, off: Array):
    stage.stand(b, sway(b.count, phase=3.7))
    stage.arms_down(b)
    left_target = _capsule_target(stage, "upperarm_l", 0.35, np.array([1.0, -0.6, 0.0]),
                                  "left_upper_arm")
    right_target = _capsule_target(stage, "upperarm_r", 0.75, np.array([-1.0, -0.6, 0.0]),
                                   "right_upper_arm")
    # Each hand holds the other arm: iterate the two touches until neither moves the other.
    for _ in range(14):
        stage.touch(b, Toucher("r"), left_target, off, direction=np.array([0.0, 0.3, -1.0]),
                    pole=np.array([-1.0, 0.0, -0.8]), curl=np.array([1.1, 0.66, 0.66, 0.66, 0.66]))
        stage.touch(b, Toucher("l"), right_target, off, direction=np.array([0.0, 0.3, -1.0]),
                    pole=np.array([1.0, 0.0, -0.8]), curl=np.array([1.1, 0.66, 0.66, 0.66, 0.66]))
    return (("arms_crossed_right_hand", "palm_r", left_target, 0.0),
            ("arms_crossed_left_hand", "palm_l", right_target, 0.0))


def _hips(stage: Stage, b: PoseBuilder, off: Array):
    stage.stand(b, sway(b.count, phase=4.1))
    out = []
    for side in ("l", "r"):
        target = MeshTarget("torso", (f"belly_upper_{side}", f"belly_lower_{side}",
                                      "back_lower"), (0.45, 0.35, 0.2), f"hip_{side}")
        stage.touch(b, Toucher(side), target, off, direction=np.array([0.0, -1.0, -0.6]),
                    pole=np.array([side_sign(side) * 1.0, 0.2, 0.0]), curl=CURL_RELAXED * 0.4)
        out.append((f"hands_on_hips_{side}", f"palm_{side}", target, 0.0))
    return tuple(out)


def _knee(stage: Stage, b: PoseBuilder, off: Array):
    stage.stand(b, sway(b.count, phase=4.7), bend=1.15, drop=0.2 * stage.scale,
                pelvis_pitch=0.45, twist=-0.2)
    stage.arms_down(b, ("l",))
    hands_relaxed(b, ("l",))
    target = _capsule_target(stage, "thigh_r", 0.9, FORWARD, "right_knee")
    stage.touch(b, Toucher("r"), target, off, direction=np.array([0.0, -0.3, -1.0]),
                pole=np.array([-1.0, 0.3, 0.0]), curl=CURL_RELAXED * 0.5)
    return (("hand_on_knee", "palm_r", target, 0.0),)


def _fingertips(stage: Stage, b: PoseBuilder, off: Array):
    stage.stand(b, sway(b.count, phase=5.3))
    s = stage.scale
    frames = b.frames()
    pelvis = frames[:, 0, :3, 3]
    b.set_fingers("l", CURL_POINT)
    # Left index pointing right in front of the chest; right index tip onto it.
    marker_local, axis_local = Toucher("l", "index").in_hand(stage.body, b.frames())
    right = np.broadcast_to([-1.0, 0.0, 0.0], (b.count, 3))
    rot = hand_rotation_aligning(axis_local[0], right, [0.0, 1.0, 0.0],
                                 np.broadcast_to(UP, (b.count, 3)))
    tip = pelvis + np.array([0.02, -0.32, 0.28]) * s
    wrist = tip - tf.rotate_vectors(rot, marker_local)
    b.arm_ik("l", wrist, rot, np.array([1.0, 0.3, -1.0]))
    bone = finger_bone_name("index", "03", "l")
    length = stage.performer.skeleton.lengths[stage.rig.index(bone)]
    radius = stage.body.capsule(bone).radius_tail
    target = BonePoint(bone, (0.0, 0.0, length + radius), (0.0, 0.0, 1.0), bone, "fingertip")
    stage.touch(b, Toucher("r", "index"), target, off, direction=np.array([1.0, 0.0, 0.0]),
                pole=np.array([-1.0, 0.3, -1.0]))
    return (("index_to_index", "index_tip_r", target, 0.0),)


def _thumb_palm(stage: Stage, b: PoseBuilder, off: Array):
    stage.stand(b, sway(b.count, phase=5.9))
    stage.present_hand(b, "l", palm_up=True, height=1.08)
    b.set_fingers("l", CURL_OPEN)
    target = MeshTarget("palm_l", ("centre", "thenar", "heel"), (0.6, 0.2, 0.2), "palm")
    stage.touch(b, Toucher("r", "thumb"), target, off, direction=np.array([1.0, -0.5, 0.0]),
                pole=np.array([-1.0, 0.3, -1.0]), curl=CURL_THUMB)
    return (("thumb_on_palm", "thumb_tip_r", target, 0.0),)


def _elbow_knee(stage: Stage, b: PoseBuilder, off: Array):
    """Right elbow onto the raised left knee: the left knee is lifted, the trunk bends and
    twists left until the right upper arm, hanging from its shoulder, puts the elbow's skin on
    the knee's (solved by bisection on the bend, per frame)."""
    f = b.count
    s = stage.scale
    body = stage.body
    r_elbow = body.capsule("forearm_r").radius_head
    target = _capsule_target(stage, "thigh_l", 0.93, FORWARD, "left_knee")
    upper = stage.performer.skeleton.lengths[stage.rig.index("upperarm_r")]
    drift = sway(f, phase=6.1)

    def pose(bend: Array) -> tuple[Array, Array, Array]:
        stage.stand(b, drift, bend=1.5 * bend, pelvis_pitch=0.4 * bend, twist=0.5 * bend,
                    feet=False)
        plant(stage, b, "r")
        b.set_local("thigh_l", rotation_x(np.full(f, -1.45)))
        b.set_local("shin_l", rotation_x(np.full(f, 1.7)))
        frames = b.frames()
        q, n = target.world(body, frames)
        elbow = q + (r_elbow + off)[:, None] * n
        shoulder = frames[:, stage.rig.index("upperarm_r"), :3, 3]
        return elbow, shoulder, frames

    lo, hi = np.zeros(f), np.full(f, 2.2)
    for _ in range(48):
        mid = 0.5 * (lo + hi)
        elbow, shoulder, _ = pose(mid)
        too_far = np.linalg.norm(elbow - shoulder, axis=-1) > upper
        lo = np.where(too_far, mid, lo)
        hi = np.where(too_far, hi, mid)
    elbow, shoulder, frames = pose(0.5 * (lo + hi))
    gap = np.abs(np.linalg.norm(elbow - shoulder, axis=-1) - upper)
    if np.max(gap) > 1e-5 * s:
        raise UnreachableError(f"elbow to knee: the elbow misses the knee by {np.max(gap):.4f} m")
    z_upper = tf.normalized(elbow - shoulder)
    up_perp = UP - np.sum(UP * z_upper, axis=-1, keepdims=True) * z_upper
    y_upper = -tf.normalized(up_perp)  # flexion (toward -Y) lifts the forearm
    x_upper = np.cross(y_upper, z_upper)
    upper_world = np.stack([x_upper, y_upper, z_upper], axis=-1)
    b.set_world_rotation("upperarm_r", upper_world, frames=frames)
    b.set_local("forearm_r", rotation_x(np.full(f, 2.3)))
    b.set_local("hand_r", np.eye(3))
    stage.arms_down(b, ("l",))
    hands_relaxed(b)
    return (("elbow_to_opposite_knee", "elbow_r", target, r_elbow),)


CONTACT_SCRIPTS: tuple[tuple[str, ContactSetup], ...] = (
    ("clap", _clap), ("hands_clasped", _clasp), ("right_hand_on_belly", _belly),
    ("left_hand_on_head", _head_top), ("index_on_chin", _chin),
    ("hand_on_opposite_shoulder", _opposite_shoulder), ("arms_crossed", _arms_crossed),
    ("hands_on_hips", _hips), ("hand_on_knee", _knee),
    ("elbow_to_opposite_knee", _elbow_knee), ("index_to_index", _fingertips),
    ("thumb_on_palm", _thumb_palm),
)
"""The scripted self-contacts, in performance order."""


def contact_clip(stage: Stage, name: str, setup: ContactSetup, hold: float = 1.0,
                 approach: float = 0.35) -> Clip:
    """Approach (the stand-off falls from :data:`APPROACH` to 0 as a quarter cosine, so it
    lands with some speed rather than creeping), hold, release."""
    n_a = round(approach * RATE)
    n_h = round(hold * RATE)
    u = np.arange(1, n_a + 1) / n_a
    down = APPROACH * np.cos(0.5 * np.pi * u)
    down[-1] = 0.0
    off = np.concatenate([[APPROACH], down[:-1], np.zeros(n_h + 1), down[::-1][1:],
                          [APPROACH]])
    b = stage.builder(len(off))
    contacts = setup(stage, b, off)
    start = n_a
    end = n_a + n_h
    specs = tuple(ContactSpec(c_name, toucher, target, start, end, radius)
                  for c_name, toucher, target, radius in contacts)
    return stage.finish(b, name, specs)


