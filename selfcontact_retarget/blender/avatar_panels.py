"""The "Avatar" sub-panel of the Self-Contact sidebar tab: map the rig (editable per bone),
calibrate, edit points by hand, export / import the profile, show the overlay."""

from typing import ClassVar

import bpy

from . import overlay
from .avatar_ops import (
    SELFCONTACT_OT_apply_avatar_points,
    SELFCONTACT_OT_calibrate_avatar,
    SELFCONTACT_OT_detect_rig,
    SELFCONTACT_OT_edit_avatar_points,
    SELFCONTACT_OT_export_avatar_profile,
    SELFCONTACT_OT_import_avatar_profile,
    SELFCONTACT_OT_toggle_avatar_overlay,
    point_empties,
)
from .bone_map_ops import SELFCONTACT_OT_bone_map_load, SELFCONTACT_OT_bone_map_save
from .panels import SIDEBAR_CATEGORY
from .properties import has_avatar_profile, object_settings
from .rig_mapping import stored_mapping

__all__ = ["AVATAR_PANEL_CLASSES", "SELFCONTACT_PT_avatar", "SELFCONTACT_UL_rig_bone_map",
           "mapping_summary"]


def mapping_summary(obj: bpy.types.Object) -> list[str]:
    """Lines describing the stored rig mapping of ``obj``: preset, topology, what is unmapped."""
    mapping = stored_mapping(obj)
    if mapping is None:
        return ["Rig not mapped yet: Detect Rig"]
    lines = [f"Rig: {mapping.preset}"]
    if mapping.topology is not None:
        topo = mapping.topology
        lines.append(f"{topo.vertebrae} vertebrae, clavicles on {topo.clavicle_vertebra}, "
                     f"{'with' if topo.fingers else 'no'} fingers")
    lines += [f"Unmapped: {u}" for u in mapping.unmapped]
    return lines


class SELFCONTACT_UL_rig_bone_map(bpy.types.UIList):
    """Rows of canonical bone -> rig bone, the rig bone picked from the armature's bones"""

    bl_idname = "SELFCONTACT_UL_rig_bone_map"

    def draw_item(self, context, layout, data, item, icon, active_data, active_propname,
                  index=0, flt_flag=0):
        armature = context.active_object
        row = layout.row(align=True)
        row.label(text=item.canonical, icon="BONE_DATA" if item.bone else "ERROR")
        if armature is not None and armature.type == "ARMATURE":
            row.prop_search(item, "bone", armature.data, "bones", text="")
        else:
            row.prop(item, "bone", text="")


class SELFCONTACT_PT_avatar(bpy.types.Panel):
    """Map, calibrate and inspect the active armature as an avatar"""

    bl_idname = "SELFCONTACT_PT_avatar"
    bl_label = "Avatar"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = SIDEBAR_CATEGORY
    bl_parent_id = "SELFCONTACT_PT_main"
    bl_options: ClassVar[set[str]] = {"DEFAULT_CLOSED"}

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        obj = context.active_object
        return obj is not None and obj.type == "ARMATURE"

    def draw(self, context: bpy.types.Context) -> None:
        layout = self.layout
        obj = context.active_object
        settings = object_settings(obj)

        box = layout.box()
        box.label(text="Rig mapping", icon="ARMATURE_DATA")
        row = box.row(align=True)
        op = row.operator(SELFCONTACT_OT_detect_rig.bl_idname, icon="VIEWZOOM")
        op.armature_name = obj.name
        row = box.row(align=True)
        op = row.operator(SELFCONTACT_OT_bone_map_save.bl_idname, icon="FILE_TICK")
        op.armature_name = obj.name
        row.operator_menu_enum(SELFCONTACT_OT_bone_map_load.bl_idname, "preset",
                               text="Load Preset", icon="FILE_FOLDER")
        for line in mapping_summary(obj):
            box.label(text=line, icon="ERROR" if line.startswith("Unmapped") else "NONE")
        if len(settings.rig_bone_map):
            box.template_list(SELFCONTACT_UL_rig_bone_map.bl_idname, "", settings,
                              "rig_bone_map", settings, "rig_bone_map_index", rows=6)

        box = layout.box()
        box.label(text="Calibration", icon="MOD_MESHDEFORM")
        op = box.operator(SELFCONTACT_OT_calibrate_avatar.bl_idname, icon="PLAY")
        op.armature_name = obj.name
        row = box.row(align=True)
        editing = bool(point_empties(obj))
        sub = row.row(align=True)
        sub.enabled = has_avatar_profile(obj) and not editing
        op = sub.operator(SELFCONTACT_OT_edit_avatar_points.bl_idname, icon="EMPTY_DATA")
        op.armature_name = obj.name
        sub = row.row(align=True)
        sub.enabled = editing
        op = sub.operator(SELFCONTACT_OT_apply_avatar_points.bl_idname, icon="CHECKMARK")
        op.armature_name = obj.name

        row = box.row(align=True)
        sub = row.row(align=True)
        sub.enabled = has_avatar_profile(obj)
        op = sub.operator(SELFCONTACT_OT_export_avatar_profile.bl_idname, text="Export",
                          icon="EXPORT")
        op.armature_name = obj.name
        op = row.operator(SELFCONTACT_OT_import_avatar_profile.bl_idname, text="Import",
                          icon="IMPORT")
        op.armature_name = obj.name
        box.operator(SELFCONTACT_OT_toggle_avatar_overlay.bl_idname,
                     text="Hide Overlay" if overlay.is_enabled() else "Show Overlay",
                     icon="OVERLAY", depress=overlay.is_enabled())


AVATAR_PANEL_CLASSES: tuple[type, ...] = (SELFCONTACT_UL_rig_bone_map, SELFCONTACT_PT_avatar)
