"""Reads an armature's constraints for ``core/control_rigs.py``: a bake or a live session on
an armature whose mapped deform bones are driven by constraints (a Rigify control rig) is
refused with the reason, since keys on those bones would not move its mesh."""

from __future__ import annotations

from collections.abc import Mapping

import bpy

from ..core.control_rigs import (
    BoneConstraint,
    control_rig_kind,
    driven_mapped_bones,
    refusal,
)

__all__ = ["armature_constraints", "check_keys_move_the_mesh"]


def armature_constraints(armature: bpy.types.Object) -> list[BoneConstraint]:
    """Every pose bone constraint of ``armature``: its type, target bone, influence, and
    whether it is on."""
    out = []
    for pose_bone in armature.pose.bones:
        for c in pose_bone.constraints:
            out.append(BoneConstraint(pose_bone.name, c.type, getattr(c, "subtarget", "") or "",
                                      float(c.influence), not c.mute))
    return out


def check_keys_move_the_mesh(armature: bpy.types.Object, bone_map: Mapping[str, str]) -> None:
    """ControlRigError (a ValueError) when constraints drive bones of ``bone_map``."""
    constraints = armature_constraints(armature)
    driven = driven_mapped_bones(bone_map, constraints)
    if driven:
        kind = control_rig_kind(b.name for b in armature.data.bones)
        raise refusal(armature.name, driven, kind, constraints)
