"""The avatar's skeleton from its rig: the armature's rest pose (:class:`RigRest`), the
canonical joints at the mapped bones' heads (the head top and fingertips found by rays), and
the flex axes of elbows, knees and fingers from the bend of the rest pose."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from ..core.conventions import UP
from ..core.geometry import transforms
from ..core.model.body_model import Skeleton
from ..core.model.humanoid import (
    FINGERS,
    SIDES,
    BoneKind,
    Topology,
    finger_bone_name,
    finger_joint_name,
    side_name,
    vertebra_joint_name,
)
from ..core.model.rig_bones import RigMapping
from .avatar_rays import RAYS_PER_RING, _perpendicular_basis, _Rays, _unit, measure_capsule

Array = NDArray[np.float64]

STRAIGHT_LIMB_DEG = 3.0
"""A limb bent less than this in its rest pose is called straight: its flex axis is the
anatomical one instead of the measured one."""

SIDEWAYS_AGREEMENT = 0.5
"""A measured flex axis whose |cos| with the anatomical axis is below this (a bend mostly
sideways) is not trusted; the anatomical axis is used."""


# ---------------------------------------------------------------------------- rig input


@dataclass(frozen=True, eq=False)
class RigRest:
    """An armature's rest pose: bone ``names`` (B,), ``heads`` and ``tails`` (B, 3) and rest
    ``matrices`` (B, 4, 4), all in armature space (Blender's ``Bone.matrix_local``: +Y along the
    bone), and ``armature_matrix`` (4, 4) the armature object's world matrix."""

    names: tuple[str, ...]
    heads: Array
    tails: Array
    matrices: Array
    armature_matrix: Array = field(default_factory=lambda: np.eye(4))

    def __post_init__(self) -> None:
        n = len(self.names)
        for label, value, shape in (("heads", self.heads, (n, 3)), ("tails", self.tails, (n, 3)),
                                    ("matrices", self.matrices, (n, 4, 4)),
                                    ("armature_matrix", self.armature_matrix, (4, 4))):
            a = np.asarray(value, dtype=np.float64)
            if a.shape != shape:
                raise ValueError(f"RigRest.{label}: expected shape {shape}, got {a.shape}")
            if not np.all(np.isfinite(a)):
                raise ValueError(f"RigRest.{label}: expected finite numbers")
            object.__setattr__(self, label, a)

    def index(self, name: str) -> int:
        try:
            return self.names.index(name)
        except ValueError:
            raise KeyError(f"the armature has no bone '{name}'") from None

    def world_head(self, name: str) -> Array:
        """World position (3,) of bone ``name``'s head."""
        return transforms.transform_points(self.armature_matrix, self.heads[self.index(name)])

    def world_tail(self, name: str) -> Array:
        return transforms.transform_points(self.armature_matrix, self.tails[self.index(name)])


# -------------------------------------------------------------------------- the skeleton


@dataclass
class _Body:
    """Working state: canonical joints (world, (3,)), directions of the body, warnings."""

    topology: Topology
    joints: dict[str, Array]
    left: Array
    forward: Array
    warnings: list[str]
    palm_normals: dict[str, Array] = field(default_factory=dict)
    failed_fingers: dict[tuple[str, str], str] = field(default_factory=dict)
    """(finger, side) -> why it could not be measured; such a finger is left out."""


def _canonical_joints(rig: RigRest, mapping: RigMapping, rays: _Rays,
                      warnings: list[str]) -> _Body:
    topo = mapping.topology
    assert topo is not None
    bm = mapping.bone_map
    head = rig.world_head
    j: dict[str, Array] = {}
    for s in SIDES:
        j[side_name("hip", s)] = head(bm[side_name("thigh", s)])
        j[side_name("knee", s)] = head(bm[side_name("shin", s)])
        j[side_name("ankle", s)] = head(bm[side_name("foot", s)])
        toe = mapping.toe_bones.get(s)
        j[side_name("toe", s)] = head(toe) if toe else rig.world_tail(bm[side_name("foot", s)])
        j[side_name("shoulder", s)] = head(bm[side_name("upperarm", s)])
        j[side_name("elbow", s)] = head(bm[side_name("forearm", s)])
        j[side_name("wrist", s)] = head(bm[side_name("hand", s)])
    j["pelvis"] = 0.5 * (j["hip_l"] + j["hip_r"])
    j["spine_root"] = head(bm["spine_01"])
    for k in range(1, topo.vertebrae):
        j[vertebra_joint_name(k)] = head(bm[f"spine_{k + 1:02d}"])
    j["skull_base"] = head(bm["head"])
    left = j["hip_l"] - j["hip_r"]
    left = _unit(left - np.dot(left, UP) * UP)
    forward = np.cross(left, UP)
    # Head top: down from well above the head onto the top of the mesh (from outside, so the
    # inside of the skull never answers).
    above = 1.0 + max(float(j["skull_base"][2] - j["pelvis"][2]), 0.0)
    top, ok = rays(j["skull_base"][None] + above * UP[None], -UP[None])
    if ok[0] and top[0, 2] > j["skull_base"][2]:
        j["head_top"] = top[0]
    else:
        j["head_top"] = rig.world_tail(bm["head"])
        warnings.append("head_top: the ray up from the skull base missed the mesh; using the "
                        "head bone's tail")
    if np.linalg.norm(j["head_top"] - j["skull_base"]) < 1e-3:
        j["head_top"] = j["skull_base"] + 0.1 * UP
    failed: dict[tuple[str, str], str] = {}
    for s in SIDES:
        if topo.fingers:
            for finger in FINGERS:
                for joint, segment in (("base", "01"), ("j1", "02"), ("j2", "03")):
                    j[finger_joint_name(finger, joint, s)] = head(
                        bm[finger_bone_name(finger, segment, s)])
                j[finger_joint_name(finger, "tip", s)] = _rig_fingertip(
                    rig, mapping, j, finger, s, rays, failed)
            j[side_name("hand_end", s)] = j[finger_joint_name("middle", "base", s)]
        else:
            hand = bm[side_name("hand", s)]
            end = rig.world_tail(hand)
            if np.linalg.norm(end - j[side_name("wrist", s)]) < 1e-3:
                end = j[side_name("wrist", s)] + 0.08 * _unit(
                    j[side_name("wrist", s)] - j[side_name("elbow", s)])
            j[side_name("hand_end", s)] = end
    return _Body(topo, j, left, forward, warnings, failed_fingers=failed)


def _rig_fingertip(rig: RigRest, mapping: RigMapping, joints: Mapping[str, Array], finger: str,
                   side: str, rays: _Rays, failed: dict[tuple[str, str], str]) -> Array:
    """The fingertip joint of one finger from the rig and rays (:func:`_fingertip`). A tip bone
    past the last phalanx (four-segment fingers) gives the rig's own fingertip: the last
    phalanx then points at its tail. A finger whose tip rays all miss is recorded in ``failed``."""
    name = finger_joint_name(finger, "tip", side)
    last = mapping.bone_map[finger_bone_name(finger, "03", side)]
    tip_bone = mapping.finger_tips.get(name)
    rig_tail = rig.world_tail(tip_bone if tip_bone else last)
    j2 = joints[finger_joint_name(finger, "j2", side)]
    direction = _unit(rig_tail - j2) if tip_bone else None
    problems: list[str] = []
    tip = _fingertip(joints[finger_joint_name(finger, "base", side)],
                     joints[finger_joint_name(finger, "j1", side)], j2, rig_tail, rays, name,
                     problems, direction)
    if problems:
        failed[(finger, side)] = problems[0]
    return tip


def _fingertip(base: Array, j1: Array, j2: Array, rig_tail: Array, rays: _Rays, name: str,
               warnings: list[str], direction: Array | None = None) -> Array:
    """The fingertip joint (3,): the last phalanx continues the finger's curl (the turn from
    the first to the second phalanx, applied once more); a ray from beyond the tip back along it
    finds where the finger ends, and the joint sits one finger radius inside that end (the
    capsule's round end then meets the skin, as on the performer's model). Rig tails are not
    trusted (glTF stores none)."""
    if direction is None:
        d1, d2 = _unit(j1 - base), _unit(j2 - j1)
        turn = transforms.rotation_between(d1, d2)
        direction = _unit(turn @ d2)
    length2 = float(np.linalg.norm(j2 - j1))
    reach = 3.0 * length2 + 0.01
    tip, ok = rays((j2 + reach * direction)[None], -direction[None])
    if ok[0]:
        along = float(np.dot(tip[0] - j2, direction))
        if along > 0.2 * length2:
            radius = measure_capsule(j1, j2, rays, (0.75,), RAYS_PER_RING)
            inset = min(radius[1] if radius is not None else 0.0, 0.5 * along)
            return tip[0] - inset * direction
    # A rig tail is used only when it is of a plausible length (glTF importers invent them).
    tail_length = float(np.linalg.norm(rig_tail - j2))
    use_tail = 0.4 * length2 < tail_length < 1.5 * length2
    fallback = rig_tail if use_tail else j2 + 0.8 * length2 * direction
    warnings.append(f"{name}: no fingertip found along the last phalanx; using "
                    f"{'the bone tail' if use_tail else 'the finger proportions'}")
    return fallback


def _hinge_axis(first: Array, second: Array, anatomical: Array, what: str,
                warnings: list[str]) -> Array:
    """Flex axis of a hinge from the rest bend of ``first`` then ``second`` (3,), oriented
    like ``anatomical`` (3,); the anatomical axis when the joint is straight or bent sideways."""
    a, b = _unit(first), _unit(second)
    bend = np.cross(a, b)
    angle = np.degrees(np.arctan2(np.linalg.norm(bend), np.dot(a, b)))
    anatomical = _unit(anatomical - np.dot(anatomical, b) * b)
    if angle < STRAIGHT_LIMB_DEG:
        warnings.append(f"{what}: straight in the rest pose ({angle:.1f} degrees); using the "
                        "anatomical flex axis")
        return anatomical
    measured = _unit(bend)
    agreement = float(np.dot(measured, anatomical))
    if abs(agreement) < SIDEWAYS_AGREEMENT:
        warnings.append(f"{what}: the rest pose bends mostly sideways; using the anatomical "
                        "flex axis")
        return anatomical
    return measured if agreement > 0 else -measured


def _palm_normal(body: _Body, side: str) -> Array:
    """Unit normal (3,) of hand ``side`` pointing out of its palm: the plane through the wrist
    and the index and pinky bases, on the side where the thumb sits (the thumb lies in front of
    the palm), confirmed by the fingers' rest curl when the thumb is ambiguous."""
    j = body.joints
    wrist = j[side_name("wrist", side)]
    index = j[finger_joint_name("index", "base", side)]
    pinky = j[finger_joint_name("pinky", "base", side)]
    normal = _unit(np.cross(index - wrist, pinky - wrist))
    thumb = j[finger_joint_name("thumb", "j2", side)] - wrist
    evidence = float(np.dot(thumb, normal))
    curl = 0.0
    for finger in ("index", "middle", "ring", "pinky"):
        base = j[finger_joint_name(finger, "base", side)]
        tip = j[finger_joint_name(finger, "tip", side)]
        curl += float(np.dot(tip - base, normal))
    if abs(evidence) < 0.005:
        evidence = curl
    return normal if evidence > 0 else -normal


def _x_axes(body: _Body) -> tuple[dict[str, Array], dict[str, Array]]:
    """The +X hint (3,) of every canonical bone, and the hinge axes by bone name."""
    j, topo, warnings = body.joints, body.topology, body.warnings
    hints: dict[str, Array] = {}
    hinges: dict[str, Array] = {}
    straight_fingers: list[str] = []
    for s in SIDES:
        upper = j[side_name("elbow", s)] - j[side_name("shoulder", s)]
        fore = j[side_name("wrist", s)] - j[side_name("elbow", s)]
        # The elbow brings the hand forward: +X x bone = forward, so +X = bone x forward.
        elbow = _hinge_axis(upper, fore, np.cross(_unit(fore), body.forward),
                            side_name("elbow", s), warnings)
        hinges[side_name("forearm", s)] = elbow
        thigh = j[side_name("knee", s)] - j[side_name("hip", s)]
        shin = j[side_name("ankle", s)] - j[side_name("knee", s)]
        # The knee takes the foot backward: +X = bone x backward.
        knee = _hinge_axis(thigh, shin, np.cross(_unit(shin), -body.forward),
                           side_name("knee", s), warnings)
        hinges[side_name("shin", s)] = knee
        # The upper arm shares the elbow's hinge (as on the performer's model), the thigh the
        # knee's, feet take the character's left. Hands and metacarpals take the fingers' curl
        # axis (Z x volar) when the rig has fingers, so their frames are anatomical whatever the
        # rest pose (palms down in a T-pose, inward in an A-pose); without fingers, the
        # character's right.
        for bone in ("upperarm", "forearm"):
            hints[side_name(bone, s)] = elbow
        hints[side_name("hand", s)] = -body.left
        for bone in ("thigh", "shin"):
            hints[side_name(bone, s)] = knee
        hints[side_name("foot", s)] = body.left
        hints[side_name("clavicle", s)] = body.forward
        if topo.fingers:
            palm = _palm_normal(body, s)
            body.palm_normals[s] = palm
            wrist = j[side_name("wrist", s)]
            hints[side_name("hand", s)] = np.cross(_unit(j[side_name("hand_end", s)] - wrist),
                                                  palm)
            bases = [j[finger_joint_name(f, "base", s)] for f in FINGERS if f != "thumb"]
            hand_size = float(np.linalg.norm(j[finger_joint_name("middle", "base", s)] - wrist))
            palm_centre = (wrist + sum(bases)) / 5.0 + 0.3 * hand_size * palm
            for finger in FINGERS:
                chain = [j[finger_joint_name(finger, n, s)] for n in ("base", "j1", "j2", "tip")]
                d01 = chain[1] - chain[0]
                # The thumb curls across the palm, toward its centre; the others toward it.
                towards = palm_centre - chain[1] if finger == "thumb" else palm
                towards = towards - np.dot(towards, _unit(d01)) * _unit(d01)
                anatomical = np.cross(_unit(d01), _unit(towards))
                # The finger's own rest curl, base -> j1 against j1 -> tip, when it has one.
                axis = _hinge_axis(d01, chain[3] - chain[1], anatomical,
                                   f"{finger} finger {s}", straight_fingers)
                for seg in ("01", "02", "03"):
                    hints[finger_bone_name(finger, seg, s)] = axis
                    hinges[finger_bone_name(finger, seg, s)] = axis
                meta = finger_bone_name(finger, "metacarpal", s)
                hints[meta] = np.cross(_unit(chain[0] - wrist), palm)
    if straight_fingers:
        warnings.append(f"{len(straight_fingers)} fingers are straight or bent sideways in the "
                        "rest pose; they flex about the axis across the palm")
    for bone in topo.bones:
        if bone.kind in (BoneKind.PELVIS, BoneKind.SPINE, BoneKind.HEAD):
            hints[bone.name] = body.left
    return hints, hinges


def _skeleton(body: _Body) -> Skeleton:
    hints, hinges = _x_axes(body)
    topo = body.topology
    for bone in topo.bones:
        head, tail = body.joints[bone.head], body.joints[bone.tail]
        d = tail - head
        if np.linalg.norm(d) < 1e-6:
            raise ValueError(f"canonical bone '{bone.name}' has zero length ({bone.head} and "
                             f"{bone.tail} coincide); expected distinct joints")
        h = hints[bone.name]
        if np.linalg.norm(np.cross(_unit(d), _unit(h))) < 0.1:
            # A hint (nearly) along the bone fixes no turn about it: a hand pointing sideways in
            # a T-pose takes the elbow's axis, a metacarpal its finger's, anything else any
            # perpendicular.
            if bone.kind == BoneKind.HAND:
                h = hinges[side_name("forearm", bone.side or "l")]
            elif bone.kind == BoneKind.METACARPAL and bone.finger is not None:
                h = hinges[finger_bone_name(bone.finger, "01", bone.side or "l")]
            if np.linalg.norm(np.cross(_unit(d), _unit(h))) < 0.1:
                h = _perpendicular_basis(d)[0]
            hints[bone.name] = h
    return Skeleton.from_joints(topo, body.joints, hints)


__all__ = ["RigRest"]
