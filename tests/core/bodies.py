"""A small, plausible standing body for tests of the model and the file formats.

The virtual performer (``selfcontact_retarget.simulation``) builds the real parametric bodies; this
one only needs every kind of element and believable frames, and must not depend on it.
"""

from __future__ import annotations

import numpy as np

from selfcontact_retarget.core.model.body_model import (
    MESH_LAYOUTS,
    BodyModel,
    Capsule,
    CrudeMesh,
    MeshPoint,
    Skeleton,
    Sphere,
    oriented_outward,
)
from selfcontact_retarget.core.model.humanoid import (
    FINGERS,
    SIDES,
    BoneKind,
    Topology,
    finger_joint_name,
    vertebra_joint_name,
)

ARM_RIGHT = np.array([-1.0, 0.0, 0.0])  # the elbow hinge: positive rotation brings the hand forward
LEG_LEFT = np.array([1.0, 0.0, 0.0])  # the knee hinge: positive rotation takes the foot back


def standing_joints(topology: Topology, height: float = 1.75) -> dict[str, np.ndarray]:
    """World joint positions (3,) of an A-posed body of ``height`` metres facing -Y."""
    s = height / 1.75
    j: dict[str, np.ndarray] = {}
    j["pelvis"] = np.array([0.0, 0.0, 0.95]) * s
    j["spine_root"] = j["pelvis"] + np.array([0.0, 0.05, 0.10]) * s
    skull = np.array([0.0, 0.02, 1.55]) * s
    for k in range(1, topology.vertebrae):
        t = k / topology.vertebrae
        j[vertebra_joint_name(k)] = j["spine_root"] + t * (skull - j["spine_root"])
    j["skull_base"] = skull
    j["head_top"] = skull + np.array([0.0, -0.02, 0.20]) * s
    for side in SIDES:
        x = 1.0 if side == "l" else -1.0
        j[f"shoulder_{side}"] = np.array([0.19 * x, 0.02, 1.42]) * s
        j[f"elbow_{side}"] = np.array([0.30 * x, 0.04, 1.15]) * s
        j[f"wrist_{side}"] = np.array([0.40 * x, 0.0, 0.90]) * s
        j[f"hand_end_{side}"] = j[f"wrist_{side}"] + np.array([0.03 * x, -0.01, -0.09]) * s
        for f_index, finger in enumerate(FINGERS):
            spread = (f_index - 2) * 0.02 * s
            base = j[f"wrist_{side}"] + np.array([0.03 * x, -spread, -0.09 * s])
            if finger == "thumb":
                base = j[f"wrist_{side}"] + np.array([0.01 * x, -0.035, -0.04]) * s
            step = np.array([0.01 * x, 0.0, -0.03]) * s
            for k, name in enumerate(("base", "j1", "j2", "tip")):
                j[finger_joint_name(finger, name, side)] = base + k * step
        j[f"hip_{side}"] = np.array([0.09 * x, 0.0, 0.95]) * s
        j[f"knee_{side}"] = np.array([0.10 * x, -0.01, 0.50]) * s
        j[f"ankle_{side}"] = np.array([0.10 * x, 0.02, 0.08]) * s
        j[f"toe_{side}"] = np.array([0.11 * x, -0.14, 0.02]) * s
    return j


def x_hint(kind: BoneKind, side: str | None) -> np.ndarray:
    if kind in (BoneKind.UPPER_ARM, BoneKind.FOREARM, BoneKind.HAND, BoneKind.METACARPAL,
                BoneKind.PHALANX, BoneKind.CLAVICLE):
        return ARM_RIGHT if kind != BoneKind.CLAVICLE else np.array([0.0, -1.0, 0.0])
    return LEG_LEFT


def standing_body(topology: Topology | None = None, height: float = 1.75) -> BodyModel:
    """A complete body model (every capsule, the skull sphere, every crude mesh)."""
    topology = topology or Topology()
    joints = standing_joints(topology, height)
    skeleton = Skeleton.from_joints(topology, joints, {b.name: x_hint(b.kind, b.side)
                                                       for b in topology.bones})
    capsules = [Capsule(b.name, 0.05, 0.04) for b in topology.bones
                if b.kind in (BoneKind.UPPER_ARM, BoneKind.FOREARM, BoneKind.THIGH,
                              BoneKind.SHIN)]
    capsules += [Capsule(b.name, 0.009, 0.008) for b in topology.bones
                 if b.kind == BoneKind.PHALANX]
    spheres = [Sphere("skull", "head", np.array([0.0, 0.02, 0.1]), 0.09)]
    meshes = [_mesh(name, skeleton, joints) for name in MESH_LAYOUTS
              if topology.fingers or not name.startswith("palm")]
    return BodyModel(skeleton, tuple(capsules), tuple(spheres), tuple(meshes))


def _mesh(name: str, skeleton: Skeleton, joints: dict[str, np.ndarray]) -> CrudeMesh:
    layout = MESH_LAYOUTS[name]
    rng = np.random.default_rng(len(name))
    topology = skeleton.topology
    if name == "torso":
        bone, centre, size = topology.spine_bone_names[len(topology.spine_bone_names) // 2], \
            joints["spine_root"] + np.array([0, -0.05, 0.2]), 0.15
    elif name == "jaw":
        bone, centre, size = "head", joints["skull_base"] + np.array([0, -0.08, 0.0]), 0.06
    elif name.startswith("palm"):
        side = name[-1]
        bone, centre, size = f"hand_{side}", joints[f"hand_end_{side}"], 0.04
    else:
        side = name[-1]
        bone, centre, size = f"foot_{side}", joints[f"ankle_{side}"] - [0, 0.05, 0.06], 0.05
    world = centre + rng.normal(scale=size, size=(len(layout.point_names), 3))
    frame = skeleton.frame(bone)
    local = (world - frame[:3, 3]) @ frame[:3, :3]
    points = tuple(MeshPoint(p, bone, local[i]) for i, p in enumerate(layout.point_names))
    triangles = oriented_outward(world, layout.triangles, centre)
    return CrudeMesh(name, points, triangles)



def palm_outward_normal(body: BodyModel, side: str) -> np.ndarray:
    """Unit volar direction (3,) of hand ``side`` at rest: from the hand bone's axis to the
    palm mesh's centre point, which lies on the skin of the palm."""
    skeleton = body.skeleton
    hand = skeleton.frame(f"hand_{side}")
    centre = body.mesh(f"palm_{side}").point("centre")
    bone_frame = skeleton.frame(centre.bone)
    world = bone_frame[:3, :3] @ centre.position + bone_frame[:3, 3]
    offset = world - hand[:3, 3]
    offset -= (offset @ hand[:3, 2]) * hand[:3, 2]
    return offset / np.linalg.norm(offset)
