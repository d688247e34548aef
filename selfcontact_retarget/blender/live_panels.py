"""The "Live and Bake" sub-panel of the Self-Contact sidebar tab."""

import bpy

from .bake import SELFCONTACT_OT_bake_take
from .clip_ops import SELFCONTACT_OT_retarget_action
from .live_ops import SELFCONTACT_OT_live, SELFCONTACT_OT_live_stop, active_run
from .panels import SIDEBAR_CATEGORY
from .properties import scene_settings
from .takes import draw_takes

__all__ = ["LIVE_PANEL_CLASSES", "SELFCONTACT_PT_live"]


class SELFCONTACT_PT_live(bpy.types.Panel):
    """Start and stop live puppeteering, see the source and the solve time, bake takes"""

    bl_idname = "SELFCONTACT_PT_live"
    bl_label = "Live and Bake"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = SIDEBAR_CATEGORY
    bl_parent_id = "SELFCONTACT_PT_main"

    def draw(self, context: bpy.types.Context) -> None:
        layout = self.layout
        settings = scene_settings(context.scene)
        layout.prop(settings, "user_profile_path")
        run = active_run()
        box = layout.box()
        if run is None:
            box.prop(settings, "live_source")
            box.prop(settings, "live_record_take")
            box.prop(settings, "live_record_action")
            box.operator(SELFCONTACT_OT_live.bl_idname, icon="PLAY")
        else:
            status = run.status
            box.label(text=f"Live on {run.armature_name}", icon="ARMATURE_DATA")
            box.label(text=status.source)
            box.label(text=f"Solve {status.solve_ms:.2f} ms, write {status.write_ms:.2f} ms")
            box.label(text=f"{status.rate_hz:.1f} frames/s, {status.frames} frames")
            if status.recorded:
                box.label(text=f"Recorded {status.recorded} frames")
            row = box.row()
            row.operator(SELFCONTACT_OT_live_stop.bl_idname, icon="PAUSE")
            row.operator(SELFCONTACT_OT_live_stop.bl_idname, text="Cancel",
                         icon="X").cancel = True
        layout.prop(settings, "skin_keep_out")
        layout.operator(SELFCONTACT_OT_bake_take.bl_idname, icon="ACTION")
        layout.prop(settings, "keep_frame_range")
        draw_takes(layout, context)
        layout.operator(SELFCONTACT_OT_retarget_action.bl_idname, icon="ARMATURE_DATA")


LIVE_PANEL_CLASSES: tuple[type[bpy.types.Panel], ...] = (SELFCONTACT_PT_live,)
