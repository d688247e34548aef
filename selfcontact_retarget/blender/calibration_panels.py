"""The "Calibrate Performer" sub-panel of the Self-Contact sidebar tab: the steps with their
status, the current instruction in large text, a motion's live progress, Compute Profile and
saving or loading the profile."""

import bpy

from ..calibration.session_state import StepStatus
from .calibration_ops import (
    SELFCONTACT_OT_calibration_capture,
    SELFCONTACT_OT_calibration_compute,
    SELFCONTACT_OT_calibration_load_profile,
    SELFCONTACT_OT_calibration_redo,
    SELFCONTACT_OT_calibration_save_profile,
    SELFCONTACT_OT_calibration_select,
    SELFCONTACT_OT_calibration_skip,
    SELFCONTACT_OT_calibration_start,
    SELFCONTACT_OT_calibration_stop,
    active_calibration,
)
from .panels import SIDEBAR_CATEGORY
from .properties import scene_settings

__all__ = ["CALIBRATION_PANEL_CLASSES", "SELFCONTACT_PT_calibration"]

STATUS_ICONS = {StepStatus.TODO: "CHECKBOX_DEHLT", StepStatus.CAPTURED: "CHECKBOX_HLT",
                StepStatus.OK: "CHECKMARK", StepStatus.REDO: "ERROR",
                StepStatus.SKIPPED: "FORWARD"}
REASON_WIDTH = 60
"""Characters per line of a step's reason (the sidebar is narrow)."""


def _wrapped(text: str, width: int = REASON_WIDTH) -> list[str]:
    words, lines, line = text.split(), [], ""
    for word in words:
        if line and len(line) + 1 + len(word) > width:
            lines.append(line)
            line = word
        else:
            line = f"{line} {word}" if line else word
    return [*lines, line] if line else lines


class SELFCONTACT_PT_calibration(bpy.types.Panel):
    """Calibrate the performer by touching: the steps, the instruction, capture, compute"""

    bl_idname = "SELFCONTACT_PT_calibration"
    bl_label = "Calibrate Performer"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = SIDEBAR_CATEGORY
    bl_parent_id = "SELFCONTACT_PT_main"

    def draw(self, context: bpy.types.Context) -> None:
        layout = self.layout
        settings = scene_settings(context.scene)
        cal = settings.calibration
        run = active_calibration()
        if run is None:
            layout.prop(cal, "session_dir")
            layout.prop(cal, "performer")
            layout.prop(settings, "live_source")
            layout.prop(cal, "countdown")
            layout.operator(SELFCONTACT_OT_calibration_start.bl_idname, icon="REC")
            row = layout.row()
            row.prop(settings, "user_profile_path")
            layout.operator(SELFCONTACT_OT_calibration_load_profile.bl_idname, icon="FILEBROWSER")
            return
        session = run.session
        status = getattr(session.source, "status", None)
        if status is not None:
            layout.label(text=str(status), icon="OUTLINER_DATA_SPEAKER"
                         if getattr(status, "ok", False) else "ERROR")
        box = layout.box()
        step = session.current
        if step is not None:
            box.label(text=step.name, icon="HAND")
        # The instruction in large text: a scaled column, wrapped to the sidebar.
        col = box.column()
        col.scale_y = 1.6
        for line in _wrapped(session.message, 40):
            col.label(text=line)
        progress = session.progress
        if progress is not None:
            if hasattr(box, "progress"):
                box.progress(factor=progress.fraction, type="BAR", text=progress.text)
            else:
                box.label(text=progress.text, icon="TIME")
        row = box.row()
        row.scale_y = 2.0
        row.operator(SELFCONTACT_OT_calibration_capture.bl_idname, icon="REC",
                     text="Stop Motion" if progress is not None and
                     progress.step.kind == "motion" else "Capture (Space)")
        row = box.row()
        row.operator(SELFCONTACT_OT_calibration_skip.bl_idname, icon="FORWARD")
        row.operator(SELFCONTACT_OT_calibration_stop.bl_idname, icon="PAUSE")
        row = layout.row()
        row.operator(SELFCONTACT_OT_calibration_compute.bl_idname, icon="MOD_ARMATURE")
        row.operator(SELFCONTACT_OT_calibration_save_profile.bl_idname, icon="FILE_TICK")
        layout.operator(SELFCONTACT_OT_calibration_load_profile.bl_idname, icon="FILEBROWSER")
        states = session.states
        done = sum(1 for s in states if s.status in (StepStatus.CAPTURED, StepStatus.OK))
        layout.label(text=f"{done} of {len(states)} steps captured")
        layout.prop(cal, "show_todo_only")
        steps = layout.column(align=True)
        for state in states:
            if cal.show_todo_only and state.status not in (StepStatus.TODO, StepStatus.REDO):
                continue
            row = steps.row(align=True)
            shown = step is not None and state.name == step.name
            row.label(text=f"{state.name}: {state.status.value}",
                      icon="PLAY" if shown else STATUS_ICONS[state.status])
            row.operator(SELFCONTACT_OT_calibration_select.bl_idname, text="",
                         icon="RESTRICT_SELECT_OFF").step = state.name
            if state.status is not StepStatus.TODO:
                row.operator(SELFCONTACT_OT_calibration_redo.bl_idname, text="",
                             icon="FILE_REFRESH").step = state.name
            if state.reason and state.status is StepStatus.REDO:
                for line in _wrapped(state.reason):
                    steps.label(text=f"    {line}")


CALIBRATION_PANEL_CLASSES: tuple[type[bpy.types.Panel], ...] = (SELFCONTACT_PT_calibration,)
