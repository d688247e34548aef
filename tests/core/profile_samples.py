"""Sample user and avatar profiles built on the test body."""

from __future__ import annotations

import numpy as np

from selfcontact_retarget.core.formats.profiles import (
    AvatarProfile,
    CurlCalibration,
    RigBinding,
    TrackerMount,
    UserProfile,
)
from selfcontact_retarget.core.model.body_model import MissingPart
from selfcontact_retarget.core.model.humanoid import Topology
from tests.core.bodies import standing_body


def sample_user() -> UserProfile:
    body = standing_body()
    body = type(body)(body.skeleton, body.capsules, body.spheres, body.meshes,
                      (MissingPart("belly_centre_upper_r", "interpolated from the corners"),))
    mount = np.eye(4)
    mount[:3, 3] = [0.01, -0.02, 0.03]
    trackers = (
        TrackerMount("hand_l", "hand_l", mount, {"wrist_l": np.array([0.0, 0.01, -0.02])}),
        TrackerMount("upperarm_l", "upperarm_l", np.eye(4),
                     {"elbow_l": np.array([0.1 / 3, 0.2, -0.25]),
                      "shoulder_l": np.array([0.0, 0.0, 0.05])}),
    )
    curls = (CurlCalibration("index_l", 120.0, 900.0, 1.4),)
    return UserProfile(body, trackers, sacrum_height=0.95, curls=curls, name="ada",
                       metadata={"session": "2026-12-12", "seed": 3})


def sample_avatar() -> AvatarProfile:
    topology = Topology(vertebrae=3, clavicle_vertebra=3, fingers=False)
    body = standing_body(topology, height=1.3)
    bone_map = {b: f"DEF-{b}" for b in topology.bone_names}
    rest = {f"DEF-{b}": body.skeleton.frame(b) for b in topology.bone_names}
    rig = RigBinding("child_rig", "rigify", bone_map, rest, np.eye(4), "child.blend")
    return AvatarProfile(body, rig, sacrum_height=0.7, name="child")
