"""True bodies of the virtual performer: a parametric standing human and its presets.

A :class:`PerformerParameters` (height, limb proportions, radii, belly depth, head size) builds a
:class:`Performer`: the true :class:`~..core.body_model.BodyModel` in the project's own format
(canonical skeleton, limb and finger capsules, skull sphere, torso / jaw / palm / sole crude
meshes) plus the standing sacrum height. Everything later (tracker streams, calibration gestures,
ground-truth contacts) is computed from this body, so what a calibration recovers can be compared
with it exactly.

The rest pose stands at the origin facing -Y, feet flat on the floor, arms hanging slightly away
from the body with straight elbows and the palms forward (so the fingers' flexion axes, the
character's right, curl them toward the palm as the conventions require). Both sides are mirror
images through the plane x = 0.

Geometry the calibration relies on, built in exactly: each palm is planar, at the wrist radius on
the palm side of the wrist, and the extended fingers lie along it with their axes one finger
radius above it; the wrist, elbow, knee and ankle radii are the limb capsules' radii there
(shared by the two capsules that meet at a joint).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType

import numpy as np
from numpy.typing import NDArray

from ..core.geometry import transforms as tf
from ..core.model.body_model import (
    BELLY_CENTRE,
    BELLY_CORNERS,
    BodyModel,
    Capsule,
    CrudeMesh,
    Skeleton,
    Sphere,
    belly_centre_from_corners,
    crude_mesh_from_world,
)
from ..core.model.humanoid import (
    FINGERS,
    SIDES,
    USER_TOPOLOGY,
    BoneKind,
    Topology,
    finger_joint_name,
    side_name,
    vertebra_joint_name,
)

Array = NDArray[np.float64]

MIRROR = np.diag([-1.0, 1.0, 1.0])
"""The world mirror through x = 0 that takes the right side of the body onto the left."""


@dataclass(frozen=True)
class PerformerParameters:
    """What makes one performer's body. Lengths in metres, the rest dimensionless factors
    relative to an average adult of the same height."""

    name: str = "default"
    height: float = 1.75
    head_ratio: float = 1.0
    """Head size relative to an adult head scaled to this height (a child's is larger)."""
    arm_ratio: float = 1.0
    """Upper-arm and forearm length factor."""
    leg_ratio: float = 1.0
    """Thigh and shin length factor (the trunk takes up the difference in height)."""
    hand_ratio: float = 1.0
    shoulder_ratio: float = 1.0
    """Shoulder and hip width factor."""
    hip_ratio: float = 1.0
    """Hip width factor on top of ``shoulder_ratio`` (legs set apart as far)."""
    girth: float = 1.0
    """Limb radius factor."""
    finger_radius: float = 0.0085
    """Radius of the middle finger; the others scale from it."""
    belly_depth: float = 0.0
    """How far the belly bulges forward of an average belly, metres."""
    chest_depth: float = 0.11
    """Distance from the spine axis to the sternum, metres at 1.75 m."""

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            if f.name in ("name", "belly_depth"):
                continue
            value = getattr(self, f.name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"performer parameter {f.name} must be a positive number, "
                                 f"got {value!r}")
        if not 0.9 <= self.height <= 2.4:
            raise ValueError(f"performer height must be within 0.9..2.4 m, got {self.height}")
        if not -0.05 <= self.belly_depth <= 0.3:
            raise ValueError(f"belly depth must be within -0.05..0.3 m, got {self.belly_depth}")


PRESETS: Mapping[str, PerformerParameters] = MappingProxyType({
    "default": PerformerParameters("default"),
    "child": PerformerParameters("child", height=1.30, head_ratio=1.28, arm_ratio=0.96,
                                 leg_ratio=0.94, hand_ratio=0.95, shoulder_ratio=0.95,
                                 girth=0.85, finger_radius=0.0068, chest_depth=0.10),
    "heavy": PerformerParameters("heavy", height=1.65, arm_ratio=0.97, leg_ratio=0.95,
                                 shoulder_ratio=1.12, girth=1.35, finger_radius=0.0095,
                                 belly_depth=0.10, chest_depth=0.14),
    "tall": PerformerParameters("tall", height=2.0, arm_ratio=1.08, leg_ratio=1.02,
                                hand_ratio=1.05, girth=0.95, finger_radius=0.0088),
})
"""The named performers: a 1.75 m adult, a 1.30 m child with a large head, a short heavy adult
with a deep belly and a 2.0 m adult with long arms."""

# Hand geometry of the right hand in its own frame at 1.75 m (x: character's right = the thumb
# side for a palm-forward right hand, y: the back of the hand, z: toward the fingers).
_FINGER_BASES = {"thumb": (0.030, 0.0, 0.038), "index": (0.029, 0.0, 0.094),
                 "middle": (0.008, 0.0, 0.097), "ring": (-0.012, 0.0, 0.092),
                 "pinky": (-0.030, 0.0, 0.084)}
# Extended, every finger lies along the palm plane (the thumb too, as when the palms are
# pressed together), its axis one finger radius above it.
_FINGER_DIRECTIONS = {"thumb": (0.62, 0.0, 0.78), "index": (0.06, 0.0, 1.0),
                      "middle": (0.0, 0.0, 1.0), "ring": (-0.05, 0.0, 1.0),
                      "pinky": (-0.10, 0.0, 1.0)}
_PHALANGES = {"thumb": (0.036, 0.030, 0.024), "index": (0.043, 0.025, 0.019),
              "middle": (0.047, 0.029, 0.020), "ring": (0.044, 0.028, 0.019),
              "pinky": (0.034, 0.020, 0.017)}
_FINGER_RADIUS = {"thumb": 1.12, "index": 1.0, "middle": 1.0, "ring": 0.95, "pinky": 0.85}
_PALM_POINTS = {"centre": (0.0, 0.052), "heel": (0.0, 0.012), "thenar": (0.027, 0.030),
                "index_knuckle": (0.029, 0.088), "pinky_knuckle": (-0.030, 0.080),
                "hypothenar": (-0.029, 0.030)}
HAND_LENGTH = 0.097
"""Wrist to the hand bone's end (the middle finger's base) at 1.75 m."""


@dataclass(frozen=True, eq=False)
class Performer:
    """A true body: its parameters, the body model and the standing sacrum height (metres).

    ``palm_depth`` (per side) is the distance from the wrist to the palm plane along the hand's
    -Y; ``finger_radii`` maps a finger name to its capsule radius (both hands alike)."""

    parameters: PerformerParameters
    body: BodyModel
    sacrum_height: float
    palm_depth: float
    finger_radii: Mapping[str, float]

    @property
    def skeleton(self) -> Skeleton:
        return self.body.skeleton

    @property
    def topology(self) -> Topology:
        return self.body.topology

    @property
    def name(self) -> str:
        return self.parameters.name


def performer_body(preset: str | PerformerParameters = "default") -> Performer:
    """The true body of a preset name (see :data:`PRESETS`) or of explicit parameters."""
    if isinstance(preset, str):
        try:
            params = PRESETS[preset]
        except KeyError:
            raise ValueError(f"unknown performer body '{preset}'; expected one of "
                             f"{sorted(PRESETS)}") from None
    else:
        params = preset
    return _build(params)


# --------------------------------------------------------------------------- construction


def _build(p: PerformerParameters) -> Performer:
    topology = USER_TOPOLOGY
    s = p.height / 1.75
    hs = s * p.head_ratio
    sw = s * p.shoulder_ratio
    hand = s * p.hand_ratio
    g = p.girth * s
    radii = {f: p.finger_radius * _FINGER_RADIUS[f] * p.hand_ratio for f in FINGERS}

    r_shoulder, r_elbow, r_wrist = 0.050 * g, 0.039 * g, 0.027 * g
    r_hip, r_knee, r_ankle = 0.085 * g, 0.056 * g, 0.036 * g

    joints: dict[str, Array] = {}
    x_hints: dict[str, Array] = {}
    # Legs from the floor up, trunk from the hips up, head from the top down.
    ankle_z = 0.075 * s
    shin = 0.245 * p.height * p.leg_ratio
    thigh = 0.245 * p.height * p.leg_ratio
    hip_z = ankle_z + shin + thigh
    head_height = 0.185 * hs
    skull_base_z = p.height - head_height
    pelvis = np.array([0.0, 0.0, hip_z])
    joints["pelvis"] = pelvis
    joints["spine_root"] = pelvis + np.array([0.0, 0.05, 0.10]) * s
    skull_base = np.array([0.0, 0.015 * s, skull_base_z])
    # A gentle S-shaped spine: lumbar lordosis, thoracic kyphosis.
    root = joints["spine_root"]
    n = topology.vertebrae
    for k in range(1, n):
        t = k / n
        point = root + t * (skull_base - root)
        point = point + np.array([0.0, 0.018 * s * np.sin(2 * np.pi * t), 0.0])
        joints[vertebra_joint_name(k)] = point
    joints["skull_base"] = skull_base
    joints["head_top"] = skull_base + np.array([0.0, 0.0, head_height])
    shoulder_z = skull_base_z - 0.135 * s
    arm_down = tf.normalized(np.array([-np.sin(np.radians(9.0)), 0.0,
                                       -np.cos(np.radians(9.0))]))
    upper_arm = 0.186 * p.height * p.arm_ratio
    forearm = 0.150 * p.height * p.arm_ratio
    right: dict[str, Array] = {}
    right["shoulder"] = np.array([-0.185 * sw, 0.02 * s, shoulder_z])
    right["elbow"] = right["shoulder"] + upper_arm * arm_down
    right["wrist"] = right["elbow"] + forearm * arm_down
    hw = sw * p.hip_ratio
    right["hip"] = np.array([-0.088 * hw, 0.0, hip_z])
    right["knee"] = np.array([-0.095 * hw, -0.01 * s, ankle_z + shin])
    right["ankle"] = np.array([-0.100 * hw, 0.02 * s, ankle_z])
    right["toe"] = np.array([-0.108 * hw, -0.13 * s, 0.022 * s])
    # The right hand: its frame at rest (z along the forearm, x the character's right).
    hand_rot = tf.rotation_from_axes_zx(arm_down, np.array([-1.0, 0.0, 0.0]))
    wrist = right["wrist"]
    right["hand_end"] = wrist + hand_rot @ np.array([0.0, 0.0, HAND_LENGTH * hand])
    palm_depth = r_wrist
    finger_dirs: dict[str, Array] = {}
    for finger in FINGERS:
        bx, by, bz = _FINGER_BASES[finger]
        base_local = np.array([bx, by, bz]) * hand
        base_local[1] = -palm_depth + radii[finger] + by * hand
        direction = tf.normalized(np.array(_FINGER_DIRECTIONS[finger]))
        finger_dirs[finger] = hand_rot @ direction
        point = wrist + hand_rot @ base_local
        right[f"{finger}_base"] = point
        for name, length in zip(("j1", "j2", "tip"), _PHALANGES[finger], strict=True):
            point = point + length * hand * finger_dirs[finger]
            right[f"{finger}_{name}"] = point
    for name, pos in right.items():
        joints[f"{name}_r"] = pos
        joints[f"{name}_l"] = MIRROR @ pos

    palm_normal_r = hand_rot @ np.array([0.0, -1.0, 0.0])
    for bone in topology.bones:
        x_hints[bone.name] = _x_hint(bone.kind, bone.side, bone.finger, joints, bone.head,
                                     bone.tail, palm_normal_r, finger_dirs)
    skeleton = Skeleton.from_joints(topology, joints, x_hints)

    capsules = []
    for side in SIDES:
        capsules += [Capsule(side_name("upperarm", side), r_shoulder, r_elbow),
                     Capsule(side_name("forearm", side), r_elbow, r_wrist),
                     Capsule(side_name("thigh", side), r_hip, r_knee),
                     Capsule(side_name("shin", side), r_knee, r_ankle)]
        for finger in FINGERS:
            for seg in ("01", "02", "03"):
                capsules.append(Capsule(f"{finger}_{seg}_{side}", radii[finger],
                                        radii[finger]))
    skull_center_world = skull_base + np.array([0.0, 0.0, head_height - 0.095 * hs])
    spheres = (Sphere("skull", "head", _in_frame(skeleton, "head", skull_center_world),
                      0.095 * hs),)
    meshes = _meshes(skeleton, joints, p, s, hs, hand, palm_depth, hand_rot)
    body = BodyModel(skeleton, tuple(capsules), spheres, meshes)
    return Performer(p, body, float(hip_z), float(palm_depth), MappingProxyType(radii))


def _x_hint(kind: BoneKind, side: str | None, finger: str | None, joints: Mapping[str, Array],
            head: str, tail: str, palm_normal_r: Array,
            finger_dirs: Mapping[str, Array]) -> Array:
    """Each bone's +X hint at rest, per the conventions (upper arms and forearms: the character's
    right, legs and trunk: the character's left, clavicles: forward, hands, metacarpals and
    fingers: so that +X curls toward the palm)."""
    if kind == BoneKind.CLAVICLE:
        return np.array([0.0, -1.0, 0.0])
    if kind == BoneKind.PHALANX and finger is not None and side is not None:
        z = tf.normalized(joints[tail] - joints[head])
        toward_palm = palm_normal_r if side == "r" else MIRROR @ palm_normal_r
        if finger == "thumb":
            # The thumb curls across the palm, toward the little finger.
            across = finger_dirs["pinky"] - finger_dirs["thumb"]
            across = across if side == "r" else MIRROR @ across
            toward_palm = tf.normalized(toward_palm + tf.normalized(across))
        x = np.cross(z, toward_palm)
        return x  # the same rule on both sides: +X curls toward the palm
    if kind in (BoneKind.HAND, BoneKind.METACARPAL) and side is not None:
        # Anatomical, whatever the rest pose: +X = Z x volar, the fingers' own curl axis.
        z = tf.normalized(joints[tail] - joints[head])
        return np.cross(z, palm_normal_r if side == "r" else MIRROR @ palm_normal_r)
    if kind in (BoneKind.UPPER_ARM, BoneKind.FOREARM):
        return np.array([-1.0, 0.0, 0.0])
    return np.array([1.0, 0.0, 0.0])


def _in_frame(skeleton: Skeleton, bone: str, world: Array) -> Array:
    frame = skeleton.frame(bone)
    return frame[:3, :3].T @ (np.asarray(world) - frame[:3, 3])


def _meshes(skeleton: Skeleton, joints: Mapping[str, Array], p: PerformerParameters, s: float,
            hs: float, hand: float, palm_depth: float, hand_rot: Array) -> tuple[CrudeMesh, ...]:
    topology = skeleton.topology
    trunk_bones = ("pelvis", *topology.spine_bone_names)
    shoulder = joints["shoulder_l"]
    pelvis = joints["pelvis"]
    chest = p.chest_depth * s
    sw = s * p.shoulder_ratio
    girth = p.girth
    spine_y = 0.03 * s
    torso: dict[str, Array] = {}
    z_clav = shoulder[2] - 0.035 * s
    z_sternum = shoulder[2] - 0.15 * s
    z_belly_up = pelvis[2] + 0.20 * s
    z_belly_low = pelvis[2] + 0.06 * s
    belly_front = 0.10 * s * girth ** 0.5 + 0.5 * p.belly_depth
    for side, x in (("l", 1.0), ("r", -1.0)):
        torso[f"clavicle_front_{side}"] = np.array([0.075 * sw * x, spine_y - 0.8 * chest,
                                                    z_clav])
        torso[f"belly_upper_{side}"] = np.array([0.105 * sw * x * girth ** 0.5,
                                                 spine_y - belly_front, z_belly_up])
        torso[f"belly_lower_{side}"] = np.array([0.10 * sw * x * girth ** 0.5,
                                                 spine_y - 0.9 * belly_front, z_belly_low])
        torso[f"back_upper_{side}"] = np.array([0.085 * sw * x, spine_y + 0.09 * s,
                                                shoulder[2] - 0.12 * s])
    torso["sternum"] = np.array([0.0, spine_y - chest, z_sternum])
    torso["back_lower"] = np.array([0.0, spine_y + 0.085 * s * girth ** 0.5,
                                    pelvis[2] + 0.14 * s])
    corners = np.array([torso[c] for c in BELLY_CORNERS])
    centre = belly_centre_from_corners(corners)
    bulge = np.array([0.0, -(0.015 * s + p.belly_depth), 0.0])
    for name, point in zip(BELLY_CENTRE, centre, strict=True):
        torso[name] = point + bulge
    spine_mid = np.array([0.0, spine_y, 0.5 * (z_belly_low + z_sternum)])
    meshes = [crude_mesh_from_world(skeleton, "torso", torso, trunk_bones, spine_mid)]

    sb = joints["skull_base"]
    jaw = {"ear_r": sb + np.array([-0.074, -0.005, 0.035]) * hs,
           "ear_l": sb + np.array([0.074, -0.005, 0.035]) * hs,
           "jaw_r": sb + np.array([-0.055, -0.065, -0.030]) * hs,
           "jaw_l": sb + np.array([0.055, -0.065, -0.030]) * hs,
           "chin": sb + np.array([0.0, -0.105, -0.055]) * hs,
           "upper_lip": sb + np.array([0.0, -0.115, 0.005]) * hs}
    meshes.append(crude_mesh_from_world(skeleton, "jaw", jaw, ("head",),
                                        sb + np.array([0.0, -0.04, 0.02]) * hs))

    for side in SIDES:
        mirror = np.eye(3) if side == "r" else MIRROR
        wrist = joints[f"wrist_{side}"]
        palm = {}
        for name, (x, z) in _PALM_POINTS.items():
            local = np.array([x * hand, -palm_depth, z * hand])
            palm[name] = mirror @ (joints["wrist_r"] + hand_rot @ local)
        inside = wrist + mirror @ hand_rot @ np.array([0.0, 0.02, 0.05 * hand])
        meshes.append(crude_mesh_from_world(skeleton, f"palm_{side}", palm,
                                            (f"hand_{side}",), inside))
        ankle, toe = joints[f"ankle_{side}"], joints[f"toe_{side}"]
        inner = 1.0 if side == "r" else -1.0  # the inner edge is toward x = 0
        half_heel, half_ball = 0.028 * s * girth ** 0.3, 0.042 * s * girth ** 0.3
        sole = {
            "heel_inner": np.array([ankle[0] + inner * half_heel, ankle[1] + 0.045 * s, 0.0]),
            "heel_outer": np.array([ankle[0] - inner * half_heel, ankle[1] + 0.045 * s, 0.0]),
            "ball_inner": np.array([toe[0] + inner * half_ball, toe[1], 0.0]),
            "ball_outer": np.array([toe[0] - inner * half_ball, toe[1], 0.0]),
            "toe": np.array([toe[0] + inner * 0.01 * s, toe[1] - 0.06 * s, 0.0]),
        }
        meshes.append(crude_mesh_from_world(skeleton, f"sole_{side}", sole,
                                            (f"foot_{side}",), ankle))
    return tuple(meshes)


def mesh_point_world_rest(performer: Performer, mesh: str, point: str) -> Array:
    """Rest-pose world position (3,) of a crude-mesh point."""
    m = performer.body.mesh(mesh).point(point)
    frame = performer.skeleton.frame(m.bone)
    return frame[:3, :3] @ m.position + frame[:3, 3]


def finger_joint_names(side: str) -> tuple[str, ...]:
    """The hand's finger joints (base, j1, j2, tip per finger) in ``MOUNT_JOINTS`` order."""
    return tuple(finger_joint_name(f, j, side) for f in FINGERS for j in ("base", "j1", "j2",
                                                                          "tip"))
