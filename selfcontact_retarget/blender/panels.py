"""The "Self-Contact" tab of the 3D viewport sidebar."""

import bpy

from ..production.warmup import WARMUP
from ..version import __version__
from .avatar_ops import SELFCONTACT_OT_clear_avatar_profile
from .kernel_wait import kernel_status_line
from .properties import has_avatar_profile

__all__ = ["PANEL_CLASSES", "SELFCONTACT_PT_main", "avatar_profile_status"]

SIDEBAR_CATEGORY = "Self-Contact"


def avatar_profile_status(obj: bpy.types.Object | None) -> str:
    """One line telling whether ``obj`` (the active object, or None) carries an avatar profile."""
    if obj is None:
        return "No active object: select an armature"
    if obj.type != "ARMATURE":
        return f"{obj.name} is not an armature: select an armature"
    if has_avatar_profile(obj):
        return f"{obj.name}: avatar profile attached"
    return f"{obj.name}: no avatar profile"


class SELFCONTACT_PT_main(bpy.types.Panel):
    """Version of the add-on and the avatar profile state of the active armature"""

    bl_idname = "SELFCONTACT_PT_main"
    bl_label = "Self-Contact"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = SIDEBAR_CATEGORY

    def draw(self, context: bpy.types.Context) -> None:
        layout = self.layout
        layout.label(text=f"selfcontact_retarget {__version__}")
        layout.label(text=kernel_status_line(),
                     icon="CHECKMARK" if WARMUP.status.ready else "TIME")
        obj = context.active_object
        box = layout.box()
        box.label(text=avatar_profile_status(obj), icon="ARMATURE_DATA")
        if obj is not None and obj.type == "ARMATURE" and has_avatar_profile(obj):
            op = box.operator(SELFCONTACT_OT_clear_avatar_profile.bl_idname, icon="X")
            op.armature_name = obj.name


PANEL_CLASSES: tuple[type[bpy.types.Panel], ...] = (SELFCONTACT_PT_main,)
