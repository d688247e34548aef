"""Fixtures for the reconstruction and solver tests: a performer with tracker mounts built from
the test body, tracker frames made from a known true pose, and a few avatars.

The trackers sit at known random offsets on their bones, so a true pose gives exact tracker
frames and a profile whose mounts are exact (as the simulation's true profile is).
"""

from __future__ import annotations

import numpy as np

from selfcontact_retarget.core.formats.frame import (
    FINGERTIP_MARKERS,
    MOUNT_JOINTS,
    STANDARD_ROLES,
    TRACKER_BONES,
    TRACKER_ROLES,
)
from selfcontact_retarget.core.formats.profiles import (
    AvatarProfile,
    RigBinding,
    TrackerMount,
    UserProfile,
)
from selfcontact_retarget.core.geometry import transforms as tf
from selfcontact_retarget.core.model.body_model import BodyModel, Skeleton
from selfcontact_retarget.core.model.humanoid import Topology
from selfcontact_retarget.core.model.pose import BodyPose
from selfcontact_retarget.core.retarget.reconstruction import TrackerArrays
from tests.core.bodies import standing_body, standing_joints, x_hint


def hinge_body(topology: Topology | None = None, height: float = 1.75) -> BodyModel:
    """The test body with hinge-consistent elbows and knees: the upper and lower limb bones
    share their +X (the normal of the plane of the three joints), as a calibrated flex axis
    is, so that two-bone IK with a shared hinge reproduces its limbs' frames exactly."""
    topology = topology or Topology()
    body = standing_body(topology, height)
    joints = standing_joints(topology, height)
    hints = {b.name: x_hint(b.kind, b.side) for b in topology.bones}
    for s in ("l", "r"):
        for upper, middle, lower, root, end, sign in (
                (f"upperarm_{s}", f"elbow_{s}", f"forearm_{s}", f"shoulder_{s}", f"wrist_{s}",
                 hints[f"forearm_{s}"]),
                (f"thigh_{s}", f"knee_{s}", f"shin_{s}", f"hip_{s}", f"ankle_{s}",
                 hints[f"shin_{s}"])):
            normal = np.cross(joints[middle] - joints[root], joints[end] - joints[middle])
            normal = normal / np.linalg.norm(normal)
            if np.dot(normal, sign) < 0:
                normal = -normal
            hints[upper] = hints[lower] = normal
    skeleton = Skeleton.from_joints(topology, joints, hints)
    return BodyModel(skeleton, body.capsules, body.spheres, body.meshes)


def tracker_offsets(rng: np.random.Generator, roles=STANDARD_ROLES) -> dict[str, np.ndarray]:
    """tracker-in-bone rigid offsets (4, 4): a few centimetres off the bone, turned."""
    out = {}
    for role in roles:
        rot = tf.axis_angle_matrix(rng.normal(size=3), rng.uniform(0, np.pi))
        out[role] = tf.rigid_from_rotation_translation(rot, rng.normal(scale=0.04, size=3))
    return out


def performer(rng: np.random.Generator, height: float = 1.75,
              roles=STANDARD_ROLES) -> tuple[UserProfile, dict[str, np.ndarray]]:
    """A user profile on the test body with exact mounts, and the mounts' offsets."""
    body = hinge_body(height=height)
    offsets = tracker_offsets(rng, roles)
    rest_joints = body.skeleton.joint_positions()
    mounts = []
    for role in roles:
        bone = TRACKER_BONES[role]
        tracker_world = body.skeleton.frame(bone) @ offsets[role]
        inv = tf.rigid_inverse(tracker_world)
        joints = {j: tf.transform_points(inv, rest_joints[j]) for j in MOUNT_JOINTS[role]}
        mounts.append(TrackerMount(role, bone, tf.rigid_inverse(offsets[role]), joints))
    sacrum = float(body.skeleton.frame("pelvis")[2, 3])
    return UserProfile(body, tuple(mounts), sacrum_height=sacrum), offsets


def avatar(height: float, vertebrae: int = 12, clavicle: int = 5) -> AvatarProfile:
    body = hinge_body(Topology(vertebrae=vertebrae, clavicle_vertebra=clavicle), height)
    return avatar_profile(body)


def avatar_profile(body: BodyModel) -> AvatarProfile:
    sacrum = float(body.skeleton.frame("pelvis")[2, 3])
    rig = RigBinding("armature", "simulated", {b: b for b in body.topology.bone_names})
    return AvatarProfile(body, rig, sacrum_height=sacrum)


def tracker_arrays(pose: BodyPose, offsets: dict[str, np.ndarray], times=None,
                   markers: bool = True) -> TrackerArrays:
    """Exact tracker frames (and fingertip markers) of a batch pose (F, ...)."""
    f = pose.frames.shape[0]
    poses = np.broadcast_to(np.eye(4), (f, len(TRACKER_ROLES), 4, 4)).copy()
    valid = np.zeros((f, len(TRACKER_ROLES)), dtype=bool)
    for role, offset in offsets.items():
        r = TRACKER_ROLES.index(role)
        poses[:, r] = pose.bone_frame(TRACKER_BONES[role]) @ offset
        valid[:, r] = True
    tips = np.zeros((f, len(FINGERTIP_MARKERS), 3))
    if markers:
        # a marker sits at the very end of the fingertip: the tip joint plus the finger radius
        # along the last phalanx (as the simulated gloves and the calibration have it)
        body = standing_body(height=1.0)
        for m, name in enumerate(FINGERTIP_MARKERS):
            bone = name.replace("_tip_", "_03_")
            radius = body.capsule(bone).radius_tail
            tips[:, m] = pose.joint(name) + radius * pose.bone_frame(bone)[:, :3, 2]
    mvalid = np.full((f, len(FINGERTIP_MARKERS)), markers)
    times = np.arange(f) / 90.0 if times is None else times
    return TrackerArrays(np.asarray(times, dtype=np.float64), poses, valid, tips, mvalid,
                         np.full((f, 10), np.nan))
