"""The armature as the skin needs it (:class:`..calibration.skin_rig.RigDescription`): every
bone's rest, basis and length, its active constraints (influences as evaluated, drivers
included) and, for a B-bone, its settings and handle bones as Blender's Armature modifier
takes them."""

from __future__ import annotations

import logging

import bpy
import numpy as np

from ..calibration.avatar_skin import motions_of, sample_poses
from ..calibration.skin_rig import ConstraintInfo, RigDescription, RigSamples
from ..core.formats.profiles import AvatarProfile
from ..core.geometry.bbones import HANDLE_TYPES, BBone
from ..core.model.skin_rig import NO_VOLUME, VOLUME_XZ

logger = logging.getLogger(__name__)

__all__ = ["RIG_SAMPLES", "rig_description", "rig_samples"]

RIG_SAMPLES = 3
"""Poses a control rig is sampled at to see which of its bones keep to which canonical bone."""

SAMPLE_SCALE = 0.5
"""The sample poses turn each bone up to this share of its kind's sample angle."""

_VOLUMES = {"NO_VOLUME": NO_VOLUME, "VOLUME_XZX": VOLUME_XZ}


def _matrices(bones: bpy.types.bpy_prop_collection, prop: str) -> np.ndarray:
    flat = np.empty(len(bones) * 16, dtype=np.float32)
    bones.foreach_get(prop, flat)
    # foreach_get writes each matrix column by column (Blender's storage order)
    return flat.reshape(-1, 4, 4).transpose(0, 2, 1).astype(np.float64)


def _world_pair(c: bpy.types.Constraint) -> bool:
    return c.owner_space == "WORLD" and c.target_space == "WORLD"


def _supported(c: bpy.types.Constraint) -> bool:
    """Whether :class:`..core.model.skin_rig.SkinRig` reproduces ``c`` with its options."""
    shape = not getattr(c, "use_bbone_shape", False)
    if c.type == "COPY_TRANSFORMS":
        return _world_pair(c) and c.mix_mode == "REPLACE" and shape \
            and not c.remove_target_shear
    if c.type == "COPY_LOCATION":
        return _world_pair(c) and c.use_x and c.use_y and c.use_z and shape \
            and not (c.invert_x or c.invert_y or c.invert_z or c.use_offset)
    if c.type == "DAMPED_TRACK":
        return c.track_axis == "TRACK_Y" and shape
    if c.type == "STRETCH_TO":
        return c.keep_axis == "SWING_Y" and c.volume in _VOLUMES and shape \
            and not (c.use_bulge_min or c.use_bulge_max)
    return False


_ADDING = frozenset({"BEFORE_FULL", "AFTER_FULL", "BEFORE", "AFTER", "BEFORE_SPLIT",
                     "AFTER_SPLIT"})


def _adds_nothing(armature: bpy.types.Object, c: bpy.types.Constraint) -> bool:
    """Whether ``c`` adds its target's local transform to its owner's, and that transform is
    the identity (a control nothing moves: its basis at rest, no constraint of its own), as
    Rigify's face mechanism adds its unkeyed tweak controls."""
    if c.type != "COPY_TRANSFORMS" or c.owner_space != "LOCAL" or c.mix_mode not in _ADDING \
            or c.target_space not in ("LOCAL", "LOCAL_OWNER_ORIENT"):
        return False
    target = getattr(c, "target", None)
    if target is None or target.name != armature.name or not c.subtarget:
        return False
    bone = armature.pose.bones.get(c.subtarget)
    return bone is not None and not any(not k.mute for k in bone.constraints) and np.allclose(
        np.array(bone.matrix_basis), np.eye(4), atol=1e-9)


def _constraint(armature: bpy.types.Object, c: bpy.types.Constraint) -> ConstraintInfo:
    if c.type == "ARMATURE":
        own = [t for t in c.targets if t.target is not None and t.target.name == armature.name
               and t.subtarget]
        supported = len(own) == len(c.targets) and not (
            c.use_deform_preserve_volume or c.use_bone_envelopes or c.use_current_location)
        return ConstraintInfo(c.type, own[0].subtarget if own else "", float(c.influence),
                              supported=supported and bool(own),
                              targets=tuple(t.subtarget for t in own),
                              weights=tuple(float(t.weight) for t in own))
    if _adds_nothing(armature, c):
        return ConstraintInfo("ADDS_NOTHING", c.subtarget)
    target = getattr(c, "target", None)
    own = target is not None and target.name == armature.name \
        and bool(getattr(c, "subtarget", ""))
    return ConstraintInfo(
        c.type, c.subtarget if own else "", float(c.influence),
        float(getattr(c, "head_tail", 0.0)), own and _supported(c),
        float(getattr(c, "rest_length", 0.0)), _VOLUMES.get(getattr(c, "volume", ""), NO_VOLUME),
        float(getattr(c, "bulge", 1.0)))


def _handles(pose_bone: bpy.types.PoseBone) -> tuple[bpy.types.PoseBone | None,
                                                      bpy.types.PoseBone | None]:
    """A B-bone's start and end handle bones as Blender picks them: an automatic start handle
    is the parent the bone is connected to, an automatic end handle the connected child."""
    bone, pose = pose_bone.bone, pose_bone.id_data.pose.bones
    if bone.bbone_handle_type_start == "AUTO":
        start = pose_bone.parent if bone.use_connect else None
    else:
        custom = bone.bbone_custom_handle_start
        start = pose[custom.name] if custom else None
    if bone.bbone_handle_type_end == "AUTO":
        end = pose_bone.child
    else:
        custom = bone.bbone_custom_handle_end
        end = pose[custom.name] if custom else None
    return start, end


def _bbone(pb: bpy.types.PoseBone, start: bpy.types.PoseBone | None,
           end: bpy.types.PoseBone | None) -> BBone:
    b = pb.bone
    roll_in, rest_roll_in = b.bbone_rollin + pb.bbone_rollin, b.bbone_rollin
    if b.use_endroll_as_inroll and start is not None:
        roll_in += start.bone.bbone_rollout + start.bbone_rollout
        rest_roll_in += start.bone.bbone_rollout
    return BBone(
        int(b.bbone_segments), float(b.length),
        (HANDLE_TYPES[b.bbone_handle_type_start], HANDLE_TYPES[b.bbone_handle_type_end]),
        (bool(start and start.bone.bbone_segments > 1), bool(end and end.bone.bbone_segments > 1)),
        (float(start.bone.length) if start else 1.0, float(end.bone.length) if end else 1.0),
        ease=(b.bbone_easein + pb.bbone_easein, b.bbone_easeout + pb.bbone_easeout),
        rest_ease=(b.bbone_easein, b.bbone_easeout),
        roll=(roll_in, b.bbone_rollout + pb.bbone_rollout),
        rest_roll=(rest_roll_in, b.bbone_rollout),
        curve=(b.bbone_curveinx + pb.bbone_curveinx, b.bbone_curveinz + pb.bbone_curveinz,
               b.bbone_curveoutx + pb.bbone_curveoutx, b.bbone_curveoutz + pb.bbone_curveoutz),
        rest_curve=(b.bbone_curveinx, b.bbone_curveinz, b.bbone_curveoutx, b.bbone_curveoutz),
        scale_in=tuple(float(x) * float(y) for x, y in zip(b.bbone_scalein, pb.bbone_scalein,
                                                             strict=True)),
        scale_out=tuple(float(x) * float(y) for x, y in zip(b.bbone_scaleout, pb.bbone_scaleout,
                                                              strict=True)),
        rest_scale_in=tuple(float(x) for x in b.bbone_scalein),
        rest_scale_out=tuple(float(x) for x in b.bbone_scaleout),
        scale_easing=bool(b.use_scale_easing))


def rig_description(armature: bpy.types.Object) -> RigDescription:
    """``armature`` as it stands (its bases, and drivers applied to influences and B-bone
    settings): see :class:`RigDescription`."""
    evaluated = armature.evaluated_get(bpy.context.evaluated_depsgraph_get())
    bones = armature.data.bones
    names = tuple(b.name for b in bones)
    index = {n: i for i, n in enumerate(names)}
    parents = np.array([index[b.parent.name] if b.parent else -1 for b in bones],
                       dtype=np.int64)
    constraints, bbones, handles = [], [], []
    curved = []
    for name in names:
        pb = evaluated.pose.bones[name]
        constraints.append(tuple(_constraint(armature, c) for c in pb.constraints
                                 if not c.mute and c.is_valid))
        if pb.bone.bbone_segments > 1 and pb.bone.use_deform:
            start, end = _handles(pb)
            bbones.append(_bbone(pb, start, end))
            handles.append((index[start.name] if start else -1, index[end.name] if end else -1))
            if pb.bone.bbone_mapping_mode != "STRAIGHT":
                curved.append(name)
        else:
            bbones.append(None)
            handles.append((-1, -1))
    if curved:
        logger.info("%s: B-bones %s map vertices along the curve; the skin maps them straight",
                    armature.name, ", ".join(curved[:6]))
    matrix_world = np.array([list(row) for row in armature.matrix_world], dtype=np.float64)
    return RigDescription(names, parents, _matrices(bones, "matrix_local"),
                          np.array([b.length for b in bones], dtype=np.float64),
                          _matrices(armature.pose.bones, "matrix_basis"), tuple(constraints),
                          tuple(bbones), tuple(handles), matrix_world)



def rig_samples(armature: bpy.types.Object, profile: AvatarProfile,
                count: int = RIG_SAMPLES) -> RigSamples | None:
    """``armature`` posed as the retarget poses it at ``count`` seeded sample poses, when it
    is a control rig (its controls keyed from the canonical pose); None for a rig whose mapped
    bones take the keys themselves (its bones' motions follow from the hierarchy)."""
    from .control_rig import ControlRigPoseWriter, control_rig_solver

    solver = control_rig_solver(armature, profile)
    if solver is None:
        return None
    skeleton = profile.body.skeleton
    quats, roots, frames = sample_poses(skeleton, count, seed=1, scale=SAMPLE_SCALE,
                                        root_motion=True)
    writer = ControlRigPoseWriter(armature, solver)
    rest_quats = np.zeros(quats.shape[1:])
    rest_quats[:, 0] = 1.0
    poses = []
    try:
        for q, root in [(rest_quats, skeleton.rest_frames[0, :3, 3]),
                        *zip(quats, roots, strict=True)]:
            writer(q, root)
            evaluated = armature.evaluated_get(bpy.context.evaluated_depsgraph_get())
            poses.append(_matrices(evaluated.pose.bones, "matrix"))
    finally:
        writer.restore()
    return RigSamples(motions_of(skeleton, frames), np.array(poses[1:]), poses[0])
