"""Avatar calibration (Appendix C): rig landmarks + ray hits on the skinned mesh -> AvatarProfile.

The avatar's skeleton comes straight from its rig (the mapped bones' heads in the rest pose);
what the rig does not say is measured on the mesh with rays:

- capsule radii around every limb and finger segment: rings of rays cast outward from the bone
  axis, a robust radius per ring, a straight line fit from head to tail;
- every crude-mesh point (torso front, back and belly centre; jaw; palms; soles): one ray each,
  anchored on the skeleton (a spine point at a height between the hips and the shoulders, the
  head axis, the hand, the foot) and cast toward the surface the point lies on;
- the back-of-head sphere: a sphere fitted to a fan of rays cast from the middle of the head;
- the head top and the fingertips, which rigs place loosely (glTF stores no bone tails): rays
  along the head's up and along each last phalanx.

Flex axes of elbows, knees and fingers are measured from the bend of the rest pose and oriented
so a positive rotation about +X flexes the joint the anatomical way (contract of
``core.conventions``); a limb too straight to tell gets the anatomical axis instead.

Everything here is numpy; the ray cast is injected as ``(origins (N, 3), directions (N, 3)) ->
(hits (N, 3), hit mask (N,))`` (first surface hit along each ray, directions unit), so the
Blender side passes a BVH tree and tests pass analytic shapes.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from ..core.conventions import UP
from ..core.formats.profiles import AvatarProfile, RigBinding
from ..core.geometry import transforms
from ..core.geometry.fitting import FitError, fit_sphere
from ..core.model.body_model import (
    BELLY_CENTRE,
    TORSO,
    BodyModel,
    Capsule,
    CrudeMesh,
    MissingPart,
    Skeleton,
    Sphere,
    crude_mesh_from_world,
    palm_layout,
    sole_layout,
)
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
from ..version import __version__

Array = NDArray[np.float64]
RayCast = Callable[[Array, Array], tuple[Array, NDArray[np.bool_]]]
"""(origins (N, 3), unit directions (N, 3)) -> (first hit points (N, 3), hit mask (N,))."""
Progress = Callable[[float, str], None]
"""Called with the fraction done in [0, 1] and what is being measured."""

logger = logging.getLogger(__name__)

STRAIGHT_LIMB_DEG = 3.0
"""A limb bent less than this in its rest pose is called straight: its flex axis is the
anatomical one instead of the measured one."""

SIDEWAYS_AGREEMENT = 0.5
"""A measured flex axis whose |cos| with the anatomical axis is below this (a bend mostly
sideways) is not trusted; the anatomical axis is used."""

CAPSULE_RING_FRACTIONS = (0.15, 0.3, 0.5, 0.7, 0.85)
FINGER_RING_FRACTIONS = (0.15, 0.3, 0.5, 0.7, 0.85)
RAYS_PER_RING = 32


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


@dataclass(frozen=True, eq=False)
class AvatarCalibration:
    """The calibrated profile and what measuring it found: ``rays`` cast, ``warnings`` (a point
    whose ray missed the mesh, a straight limb given the anatomical axis)."""

    profile: AvatarProfile
    rays: int
    warnings: tuple[str, ...] = ()
    errors: tuple[str, ...] = ()
    """Parts that could not be measured and are left out of the profile (a finger whose rays
    all missed), each named with why; the rest of the profile is usable."""


class _Rays:
    """Counts rays and turns misses into per-ray fallbacks."""

    def __init__(self, cast: RayCast) -> None:
        self.cast = cast
        self.count = 0

    def __call__(self, origins: Array, directions: Array) -> tuple[Array, NDArray[np.bool_]]:
        o = np.asarray(origins, dtype=np.float64).reshape(-1, 3)
        d = transforms.normalized(np.asarray(directions, dtype=np.float64).reshape(-1, 3))
        d = np.broadcast_to(d, o.shape).copy()
        self.count += len(o)
        hits, mask = self.cast(o, d)
        hits = np.asarray(hits, dtype=np.float64).reshape(-1, 3)
        mask = np.asarray(mask, dtype=bool).reshape(-1) & np.all(np.isfinite(hits), axis=-1)
        if hits.shape != o.shape or mask.shape != (len(o),):
            raise ValueError(f"the ray cast returned hits {hits.shape} and mask {mask.shape} "
                             f"for {len(o)} rays; expected ({len(o)}, 3) and ({len(o)},)")
        return hits, mask


def _unit(v: Array) -> Array:
    return transforms.normalized(v)


def _perpendicular_basis(axis: Array) -> tuple[Array, Array]:
    """Two unit vectors (3,) perpendicular to ``axis`` and to each other."""
    a = _unit(axis)
    helper = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = _unit(np.cross(a, helper))
    return u, np.cross(a, u)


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


# ------------------------------------------------------------------------------ capsules


def _robust_mean(distances: Array) -> float | None:
    """Mean of the distances near their median (rays that escaped through a neighbouring body
    part, or hit a touching one, are dropped); None when nothing is left."""
    d = distances[np.isfinite(distances)]
    if len(d) < 3:
        return None
    # The mean distance, not a surface fit: a rig's bone need not run through the middle of
    # its limb (finger bones often lie toward the palm), and the capsule stands for the mean
    # distance from the bone to the skin. Only rays that escaped far (into the torso, the
    # other leg) are dropped.
    median = float(np.median(d))
    keep = d[d < 3.0 * median]
    return float(keep.mean()) if len(keep) else median


def measure_capsule(head: Array, tail: Array, rays: RayCast,
                    fractions: tuple[float, ...] = CAPSULE_RING_FRACTIONS,
                    per_ring: int = RAYS_PER_RING,
                    x_axis: Array | None = None) -> tuple[float, float] | None:
    """Radius at the head and at the tail (metres) of a capsule around ``head`` -> ``tail``
    (3,): rings of rays outward from the axis, a robust radius per ring, a line fit in the
    axial fraction; None when too few rays hit. ``x_axis`` (3,), the bone's +X, starts the
    rings so they turn with the bone (the same rays wherever the avatar stands)."""
    axis = tail - head
    if x_axis is None:
        u, v = _perpendicular_basis(axis)
    else:
        u = _unit(x_axis - np.dot(x_axis, _unit(axis)) * _unit(axis))
        v = np.cross(_unit(axis), u)
    angles = np.linspace(0.0, 2 * np.pi, per_ring, endpoint=False)
    dirs = np.cos(angles)[:, None] * u + np.sin(angles)[:, None] * v
    t = np.asarray(fractions)
    origins = head + t[:, None, None] * axis + np.zeros((1, per_ring, 1))
    directions = np.broadcast_to(dirs, origins.shape)
    hits, mask = rays(origins.reshape(-1, 3), directions.reshape(-1, 3))
    dist = np.where(mask, np.linalg.norm(hits - origins.reshape(-1, 3), axis=-1), np.nan)
    ring_t, ring_r = [], []
    for k, row in enumerate(dist.reshape(len(t), per_ring)):
        r = _robust_mean(row)
        if r is not None:
            ring_t.append(t[k])
            ring_r.append(r)
    if not ring_r:
        return None
    if len(ring_r) == 1:
        return ring_r[0], ring_r[0]
    slope, intercept = np.polyfit(ring_t, ring_r, 1)
    r_head, r_tail = intercept, intercept + slope
    floor = 0.25 * min(ring_r)
    return float(max(r_head, floor)), float(max(r_tail, floor))


def _capsules(skeleton: Skeleton, rays: _Rays, warnings: list[str],
              missing: list[MissingPart]) -> list[Capsule]:
    joints = skeleton.joint_positions()
    out = []
    for bone in skeleton.topology.bones:
        if bone.kind in (BoneKind.UPPER_ARM, BoneKind.FOREARM, BoneKind.THIGH, BoneKind.SHIN):
            fractions, per_ring = CAPSULE_RING_FRACTIONS, RAYS_PER_RING
        elif bone.kind == BoneKind.PHALANX:
            fractions, per_ring = FINGER_RING_FRACTIONS, RAYS_PER_RING
        else:
            continue
        radii = measure_capsule(joints[bone.head], joints[bone.tail], rays, fractions, per_ring,
                                skeleton.frame(bone.name)[:3, 0])
        if radii is None:
            missing.append(MissingPart(bone.name, "no ray from the bone axis hit the mesh (is "
                                       "the bone inside the skinned mesh?)"))
            warnings.append(f"capsule {bone.name}: no ray hit the mesh")
            continue
        out.append(Capsule(bone.name, *radii))
    return out


# -------------------------------------------------------------------------- crude meshes


@dataclass(frozen=True)
class _PointRay:
    """A surface point to find: from ``origin`` (inside the body) along ``direction`` (toward
    the surface). With ``reach`` the ray comes from outside instead, from ``origin + reach *
    direction`` back toward the origin, so inner geometry (a mouth cavity, eyes, teeth) and
    folds are never what it meets first."""

    name: str
    origin: Array
    direction: Array
    reach: float | None = None


def _cast_points(requests: list[_PointRay], rays: _Rays, warnings: list[str],
                 what: str) -> dict[str, Array]:
    origins = np.array([r.origin for r in requests])
    dirs = np.array([_unit(r.direction) for r in requests])
    reach = np.array([np.nan if r.reach is None else r.reach for r in requests])
    outside = np.isfinite(reach)
    start = np.where(outside[:, None], origins + np.nan_to_num(reach)[:, None] * dirs, origins)
    hits, mask = rays(start, np.where(outside[:, None], -dirs, dirs))
    # A ray from outside that passed the anchor went through the body without meeting the
    # surface in front of it: that is a miss too.
    along = np.einsum("ij,ij->i", hits - origins, dirs)
    mask &= ~outside | (along > -1e-4)
    if not np.all(mask):
        inner, inner_mask = rays(origins[~mask], dirs[~mask])
        hits[~mask] = inner
        mask[~mask] = inner_mask
    out = {}
    for k, r in enumerate(requests):
        if mask[k]:
            out[r.name] = hits[k]
        else:
            out[r.name] = r.origin
            warnings.append(f"{what} point {r.name}: the ray missed the mesh; placed at its "
                            "anchor (move it by hand with Edit Avatar Points)")
    return out


def _spine_point_at_height(joints: Mapping[str, Array], topo: Topology, z: float) -> Array:
    """The point (3,) of the spine polyline (spine root .. skull base) at height ``z``."""
    names = ["pelvis", "spine_root", *(vertebra_joint_name(k) for k in range(1, topo.vertebrae)),
             "skull_base"]
    pts = np.array([joints[n] for n in names])
    zs = pts[:, 2]
    order = np.argsort(zs, kind="stable")
    zs, pts = zs[order], pts[order]
    return np.array([np.interp(z, zs, pts[:, k]) for k in range(3)])


def _half_width(origin: Array, lateral: Array, rays: _Rays) -> float | None:
    hits, mask = rays(np.array([origin, origin]), np.array([lateral, -lateral]))
    if not np.all(mask):
        return None
    return float(0.5 * np.sum(np.linalg.norm(hits - origin, axis=-1)))


# Torso points: (height as a fraction from the hips to the shoulders, lateral offset as a
# fraction of the half-width toward the character's left (+) or right (-), front or back).
_TORSO_ANCHORS: Mapping[str, tuple[float, float, bool]] = {
    "clavicle_front_r": (0.93, -0.5, True), "sternum": (0.78, 0.0, True),
    "clavicle_front_l": (0.93, 0.5, True),
    "belly_upper_r": (0.55, -0.6, True), "belly_upper_l": (0.55, 0.6, True),
    "belly_lower_r": (0.15, -0.6, True), "belly_lower_l": (0.15, 0.6, True),
    "belly_centre_upper_r": (0.55 - 0.4 / 3, -0.2, True),
    "belly_centre_upper_l": (0.55 - 0.4 / 3, 0.2, True),
    "belly_centre_lower_r": (0.55 - 0.8 / 3, -0.2, True),
    "belly_centre_lower_l": (0.55 - 0.8 / 3, 0.2, True),
    "back_upper_r": (0.82, -0.45, False), "back_upper_l": (0.82, 0.45, False),
    "back_lower": (0.25, 0.0, False),
}
assert set(_TORSO_ANCHORS) == set(TORSO.point_names)
assert set(BELLY_CENTRE) <= set(_TORSO_ANCHORS)


def _torso(body: _Body, skeleton: Skeleton, rays: _Rays) -> CrudeMesh:
    j, topo = body.joints, body.topology
    hips_z = j["pelvis"][2]
    shoulders = 0.5 * (j["shoulder_l"] + j["shoulder_r"])
    shoulder_half = 0.5 * float(np.linalg.norm(j["shoulder_l"] - j["shoulder_r"]))
    requests = []
    for name, (f, lateral, front) in _TORSO_ANCHORS.items():
        z = hips_z + f * (shoulders[2] - hips_z)
        spine = _spine_point_at_height(j, topo, z)
        # Pull the anchor to the body's mid-plane (a spine drawn off-centre must not push it out).
        spine = spine - np.dot(spine - j["pelvis"], body.left) * body.left
        if f > 0.7:
            # Near the shoulders a sideways ray would run into the arm: use the shoulder span.
            half = shoulder_half
        else:
            measured = _half_width(spine, body.left, rays)
            half = measured if measured is not None else 0.6 * shoulder_half
        origin = spine + lateral * half * body.left
        direction = body.forward if front else -body.forward
        requests.append(_PointRay(name, origin, direction, 1.0))
    world = _cast_points(requests, rays, body.warnings, "torso")
    inside = _spine_point_at_height(j, topo, hips_z + 0.5 * (shoulders[2] - hips_z))
    inside = inside + 0.5 * (world["sternum"] - inside) * 0.5
    return crude_mesh_from_world(skeleton, "torso", world, ("pelvis", *topo.spine_bone_names),
                                 inside)


def _head(body: _Body, skeleton: Skeleton, rays: _Rays,
          warnings: list[str]) -> tuple[CrudeMesh, Sphere | None]:
    j = body.joints
    base, top = j["skull_base"], j["head_top"]
    hh = float(np.linalg.norm(top - base))
    fwd, left = body.forward, body.left
    # A profile of the face and neck seen from the front, from well below the skull base to
    # above it: depth = how far in front of the head axis the surface is at each height.
    heights = np.linspace(-1.0, 0.6, 33)
    axis_points = base + heights[:, None] * hh * UP
    reach = 4.0 * hh
    hits, mask = rays(axis_points + reach * fwd, np.broadcast_to(-fwd, axis_points.shape))
    depth = np.where(mask, np.einsum("ij,j->i", hits - axis_points, fwd), np.nan)
    valid = np.isfinite(depth) & (depth > 0)
    if valid.sum() < 8:
        raise ValueError("the face profile could not be measured: fewer than 8 of 33 rays "
                         "toward the head axis met the face; expected the head bone inside the "
                         "head and the face toward the character's front")
    d = np.where(valid, depth, 0.0)
    upper = heights >= -0.3
    nose = int(np.argmax(np.where(upper, d, -np.inf)))
    below = d[:nose]
    throat = float(np.min(below)) if len(below) else float(np.min(d))
    threshold = throat + 0.5 * (d[nose] - throat)
    chin = nose
    for k in range(nose, -1, -1):
        if d[k] >= threshold:
            chin = k
        else:
            break
    step = heights[1] - heights[0]
    chin_h = heights[chin] + 0.5 * step
    nose_h = heights[nose]
    lip_h = chin_h + 0.65 * (nose_h - chin_h)
    ear_h = nose_h + 0.1
    jaw_h = chin_h + 0.35 * (ear_h - chin_h)
    ear_back = -0.15 * hh * fwd  # ears sit a little behind the head axis

    def at(h: float) -> Array:
        return base + h * hh * UP

    requests = [
        _PointRay("chin", at(chin_h), fwd, reach),
        _PointRay("upper_lip", at(lip_h), fwd, reach),
        _PointRay("ear_l", at(ear_h) + ear_back, left, reach),
        _PointRay("ear_r", at(ear_h) + ear_back, -left, reach),
        _PointRay("jaw_l", at(jaw_h), _unit(left + 0.8 * fwd), reach),
        _PointRay("jaw_r", at(jaw_h), _unit(-left + 0.8 * fwd), reach),
    ]
    world = _cast_points(requests, rays, warnings, "jaw")
    jaw = crude_mesh_from_world(skeleton, "jaw", world, ("head",), base + 0.3 * hh * UP)
    # Back of the skull: a fan of rays from the middle of the head over its back half.
    centre = base + 0.5 * hh * UP
    n = 60
    k = np.arange(n) + 0.5
    z = 1.0 - 2.0 * k / n
    phi = np.pi * (1 + 5 ** 0.5) * k
    fib = np.stack([np.sqrt(1 - z * z) * np.cos(phi), np.sqrt(1 - z * z) * np.sin(phi), z], -1)
    local = fib[:, 0:1] * left + fib[:, 1:2] * (-fwd) + fib[:, 2:3] * UP
    keep = (np.einsum("ij,j->i", local, fwd) < 0.2) & (local[:, 2] > 0.0)
    fan = local[keep]
    hits, mask = rays(centre + 4.0 * hh * fan, -fan)
    sphere = None
    try:
        fit = fit_sphere(hits[mask], what="back of the skull ray hits", min_points=12)
        frame = skeleton.frame("head")
        c = transforms.transform_points(transforms.rigid_inverse(frame), fit.center)
        sphere = Sphere("skull", "head", c, fit.radius)
    except FitError as exc:
        warnings.append(f"skull sphere: {exc}")
    return jaw, sphere


def _palm(body: _Body, skeleton: Skeleton, side: str, rays: _Rays) -> CrudeMesh:
    j = body.joints
    w = j[side_name("wrist", side)]
    index = j[finger_joint_name("index", "base", side)]
    middle = j[finger_joint_name("middle", "base", side)]
    pinky = j[finger_joint_name("pinky", "base", side)]
    palm = body.palm_normals[side]
    across = index - pinky  # toward the thumb side
    anchors = {
        "centre": w + 0.55 * (middle - w),
        "heel": w + 0.15 * (middle - w),
        "thenar": w + 0.35 * (index - w) + 0.1 * across,
        "index_knuckle": w + 0.9 * (index - w),
        "pinky_knuckle": w + 0.9 * (pinky - w),
        "hypothenar": w + 0.35 * (pinky - w) - 0.1 * across,
    }
    reach = 0.6 * float(np.linalg.norm(middle - w))
    requests = [_PointRay(n, o, palm, reach) for n, o in anchors.items()]
    world = _cast_points(requests, rays, body.warnings, f"palm_{side}")
    layout = palm_layout(side)
    inside = np.mean([world[p] for p in layout.point_names], axis=0) - 0.05 * palm
    return crude_mesh_from_world(skeleton, layout.name, world, (side_name("hand", side),), inside)


def _sole(body: _Body, skeleton: Skeleton, side: str, rays: _Rays) -> CrudeMesh:
    """Sole points: rays up from below the floor onto the underside of the foot, at the heel
    and the ball (inner and outer edges, from the foot's width there) and under the toes."""
    j = body.joints
    ankle, toe = j[side_name("ankle", side)], j[side_name("toe", side)]
    along = toe - ankle
    along = _unit(along - np.dot(along, UP) * UP)
    outward = np.cross(UP, along)  # the character's left for a foot pointing forward
    if side == "r":
        outward = -outward
    length = float(np.dot(toe - ankle, along))
    heel = ankle - 0.15 * length * along
    heel[2] = 0.4 * ankle[2]
    ball = toe.copy()
    widths = {}
    for label, origin in (("heel", heel), ("ball", ball)):
        hits, mask = rays(np.array([origin, origin]), np.array([outward, -outward]))
        out = float(np.linalg.norm(hits[0] - origin)) if mask[0] else 0.2 * length
        inn = float(np.linalg.norm(hits[1] - origin)) if mask[1] else 0.2 * length
        widths[label] = (out, inn)
    # Under the toes: the furthest of a few anchors ahead of the ball that still has toe above.
    ahead = np.array([ball + f * length * along for f in (0.45, 0.35, 0.25, 0.15)])
    ahead[:, 2] = ball[2]
    up_hits, up_ok = rays(ahead - (max(float(ball[2]), 0.0) + 0.3) * UP,
                          np.broadcast_to(UP, ahead.shape))
    under = up_ok & (up_hits[:, 2] < ball[2] + 0.005)
    down = -UP

    anchors = {
        "heel_inner": heel - 0.35 * widths["heel"][1] * outward,
        "heel_outer": heel + 0.5 * widths["heel"][0] * outward,
        "ball_inner": ball - 0.6 * widths["ball"][1] * outward,
        "ball_outer": ball + 0.6 * widths["ball"][0] * outward,
    }
    if not np.any(under):
        anchors["toe"] = ball + 0.1 * length * along
    # From below the floor (or below the foot, for an avatar standing lower than the floor).
    requests = [_PointRay(n, p, down, max(float(p[2]), 0.0) + 0.3) for n, p in anchors.items()]
    world = _cast_points(requests, rays, body.warnings, f"sole_{side}")
    if np.any(under):
        world["toe"] = up_hits[int(np.argmax(under))]
    layout = sole_layout(side)
    inside = np.mean([world[p] for p in layout.point_names], axis=0) + 0.05 * UP
    return crude_mesh_from_world(skeleton, layout.name, world, (side_name("foot", side),), inside)


# ------------------------------------------------------------------------------- driver


def calibrate_avatar(rig: RigRest, mapping: RigMapping, ray_cast: RayCast, name: str = "avatar",
                     armature: str = "", source_file: str = "",
                     progress: Progress | None = None) -> AvatarCalibration:
    """Calibrate an avatar from its rig's rest pose and rays on its skinned rest mesh.

    ``mapping`` must be complete (every required bone mapped); ``ray_cast`` answers first hits
    on the mesh in world space. Raises ValueError naming what is missing otherwise."""
    if not mapping.complete:
        raise ValueError(f"cannot calibrate '{armature or name}': {mapping.unmapped_message()}")
    missing_rig = [r for r in mapping.bone_map.values() if r not in rig.names]
    if missing_rig:
        raise ValueError(f"the mapping names rig bones the armature lacks: {missing_rig}")
    report = progress or (lambda fraction, text: None)
    rays = _Rays(ray_cast)
    warnings: list[str] = []
    missing: list[MissingPart] = []
    report(0.0, "skeleton")
    body = _canonical_joints(rig, mapping, rays, warnings)
    skeleton = _skeleton(body)
    report(0.2, "capsules")
    capsules = _capsules(skeleton, rays, warnings, missing)
    capsules, errors = _leave_out_failed_fingers(body, capsules, missing)
    report(0.6, "torso")
    meshes = [_torso(body, skeleton, rays)]
    report(0.7, "head")
    jaw, skull = _head(body, skeleton, rays, warnings)
    meshes.append(jaw)
    spheres = [skull] if skull is not None else []
    if skull is None:
        missing.append(MissingPart("skull", "the back-of-head sphere could not be fitted"))
    report(0.8, "hands and feet")
    for s in SIDES:
        if body.topology.fingers:
            meshes.append(_palm(body, skeleton, s, rays))
        else:
            missing.append(MissingPart(side_name("palm", s), "the rig has no finger bones; "
                                       "the palm is placed from the finger bases"))
        meshes.append(_sole(body, skeleton, s, rays))
    model = BodyModel(skeleton, tuple(capsules), tuple(spheres), tuple(meshes), tuple(missing))
    rig_rest = {r: rig.matrices[rig.index(r)] for r in sorted(set(mapping.bone_map.values()))}
    binding = RigBinding(armature=armature, preset=mapping.preset, bone_map=dict(mapping.bone_map),
                         rig_rest=rig_rest, armature_matrix=rig.armature_matrix,
                         source_file=source_file)
    metadata = {"calibrated_with": f"selfcontact_retarget {__version__}",
                "rig_score": round(float(mapping.score), 4), "rays": rays.count,
                "warnings": len(warnings)}
    profile = AvatarProfile(model, binding, sacrum_height=float(body.joints["pelvis"][2]),
                            name=name, metadata=metadata)
    for w in warnings:
        logger.info("%s: %s", name, w)
    for e in errors:
        logger.error("%s: %s", name, e)
    report(1.0, "done")
    return AvatarCalibration(profile, rays.count, tuple(warnings), tuple(errors))


def _leave_out_failed_fingers(body: _Body, capsules: list[Capsule], missing: list[MissingPart]
                              ) -> tuple[list[Capsule], list[str]]:
    """Fingers that could not be measured (no fingertip on the mesh, or a phalanx no ray from
    its axis hit) are left out of the contacts: their capsules dropped, each named in the
    profile's missing parts and as an error."""
    failed = dict(body.failed_fingers)
    topo = body.topology
    for part in missing:
        if part.name in topo.bone_index:
            bone = topo.bone(part.name)
            if bone.kind == BoneKind.PHALANX and bone.finger is not None:
                failed.setdefault((bone.finger, bone.side or "l"),
                                  f"capsule {part.name}: {part.reason}")
    errors = []
    for (finger, side), why in sorted(failed.items()):
        missing.append(MissingPart(side_name(finger, side), f"left out: {why}"))
        errors.append(f"finger {finger} {side}: {why}; the finger is left out of the contacts "
                      "(check that its bones lie inside the mesh)")
    left_out = {finger_bone_name(f, seg, s) for f, s in failed for seg in ("01", "02", "03")}
    return [c for c in capsules if c.bone not in left_out], errors


__all__ = ["AvatarCalibration", "Progress", "RayCast", "RigRest", "calibrate_avatar",
           "measure_capsule"]
