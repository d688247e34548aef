"""Operators on avatars (armatures). Each takes its target armature by name, so it runs
headless (``bpy.ops.selfcontact.<verb>(armature_name=...)``) as well as from a panel button."""

# No `from __future__ import annotations` here: bpy reads the operator property annotations.

import logging
from typing import ClassVar

import bpy
from bpy.props import StringProperty

from .properties import object_settings

__all__ = ["OPERATOR_CLASSES", "SELFCONTACT_OT_clear_avatar_profile", "find_armature"]

logger = logging.getLogger(__name__)


def find_armature(name: str) -> bpy.types.Object:
    """The armature object called ``name``; ValueError naming what was found otherwise."""
    if not name:
        raise ValueError("armature_name is empty; expected the name of an armature object")
    obj = bpy.data.objects.get(name)
    if obj is None:
        raise ValueError(f"no object named {name!r}; expected the name of an armature object")
    if obj.type != "ARMATURE":
        raise ValueError(f"object {name!r} is a {obj.type.lower()}, expected an armature")
    return obj


class SELFCONTACT_OT_clear_avatar_profile(bpy.types.Operator):
    """Detach the avatar profile stored on an armature"""

    bl_idname = "selfcontact.clear_avatar_profile"
    bl_label = "Clear Avatar Profile"
    bl_options: ClassVar[set[str]] = {"REGISTER", "UNDO"}

    armature_name: StringProperty(
        name="Armature",
        description="Name of the armature object whose avatar profile is cleared",
        default="",
    )

    def execute(self, context: bpy.types.Context) -> set[str]:
        try:
            armature = find_armature(self.armature_name)
        except ValueError as error:
            self.report({"ERROR"}, str(error))
            return {"CANCELLED"}
        settings = object_settings(armature)
        had_profile = bool(settings.avatar_profile_json)
        settings.avatar_profile_json = ""
        if had_profile:
            logger.info("cleared the avatar profile of %r", armature.name)
            self.report({"INFO"}, f"Cleared the avatar profile of {armature.name!r}")
        else:
            logger.info("%r had no avatar profile to clear", armature.name)
            self.report({"INFO"}, f"{armature.name!r} had no avatar profile")
        return {"FINISHED"}


OPERATOR_CLASSES: tuple[type[bpy.types.Operator], ...] = (SELFCONTACT_OT_clear_avatar_profile,)
