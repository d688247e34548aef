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

The stages: ``avatar_skeleton`` (the rig's joints, flex axes), ``avatar_rays`` (the ray cast,
capsules), ``avatar_points`` (the crude-mesh points); this module assembles the profile.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass

from ..core.formats.profiles import AvatarProfile, RigBinding
from ..core.model.body_model import BodyModel, Capsule, MissingPart
from ..core.model.humanoid import SIDES, BoneKind, finger_bone_name, side_name
from ..core.model.rig_bones import RigMapping
from ..version import __version__
from .avatar_points import _head, _palm, _sole, _torso
from .avatar_rays import RayCast, _capsules, _Rays
from .avatar_skeleton import RigRest, _Body, _canonical_joints, _skeleton

Progress = Callable[[float, str], None]
"""Called with the fraction done in [0, 1] and what is being measured."""

logger = logging.getLogger(__name__)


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


__all__ = ["AvatarCalibration", "Progress", "calibrate_avatar"]
