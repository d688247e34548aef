"""The *Trackers* panel: the devices a source sees, their roles, the role map, the alignment.

The animator opens a source (``openvr://``, ``vmc://...``), sees every device it hears with its
kind and role, gives each a role from the list or by *Detect* ("move the tracker you want as
the left hand": ``devices.roles.MovedDevicePick``), saves the role map, and captures the
alignment of a second system by moving one point both see (``devices.alignment``), its RMS and
largest residual shown. The logic is bpy-free in ``devices/``; here are the operators (each
takes its targets by name, so it runs headless too: a detection or a capture then polls for
its ``seconds`` inline, where Blender's window would run it modally) and the panel.
"""

# No `from __future__ import annotations` here: bpy reads the operator property annotations.

import logging
import time
from pathlib import Path
from typing import Any, ClassVar

import bpy
import numpy as np
from bpy.props import EnumProperty, FloatProperty, StringProperty

from ..devices.alignment import (
    Alignment,
    AlignmentError,
    PairedPointCapture,
    PointRef,
    load_alignment,
    save_alignment,
)
from ..devices.roles import (
    MovedDevicePick,
    RoleMap,
    RoleMapError,
    apply_role_map,
    load_role_map,
    save_role_map,
    seen_devices,
)
from .properties import ROLE_ITEMS, scene_settings

__all__ = ["TRACKER_CLASSES", "adopt_source", "close_sources", "open_trackers"]

logger = logging.getLogger(__name__)

_SOURCES: dict[str, Any] = {}
"""The sources the panel opened, by spec."""
_ROLES: list[RoleMap] = [RoleMap({})]
"""The role map being edited (one, replaced on every change)."""


def open_trackers() -> dict[str, Any]:
    """The sources the panel has open, by spec."""
    return _SOURCES


def adopt_source(source: Any) -> None:
    """Keep an open ``source`` (anything with ``spec``, ``poll`` and ``close``) for the panel;
    it takes the role map being edited."""
    _SOURCES[source.spec] = source
    apply_role_map(source, _ROLES[0])


def close_sources() -> None:
    for source in _SOURCES.values():
        try:
            source.close()
        except Exception as error:  # closing must not stop the others from closing
            logger.warning("closing %s: %s", getattr(source, "spec", source), error)
    _SOURCES.clear()


def _refresh(scene: bpy.types.Scene) -> int:
    """Poll the open sources and list their devices on the scene; returns how many."""
    for source in _SOURCES.values():
        source.poll()
    rows = scene_settings(scene).trackers
    rows.clear()
    for device in (d for s in _SOURCES.values() for d in seen_devices(s)):
        row = rows.add()
        row.source, row.kind, row.serial = device.source, device.kind, device.serial
        row.role = _ROLES[0].roles.get(device.serial) or device.role or "NONE"
        row.position = device.position
    return len(rows)


def _assign(serial: str, role: str | None) -> RoleMap:
    _ROLES[0] = _ROLES[0].with_role(serial, role)
    for source in _SOURCES.values():
        apply_role_map(source, _ROLES[0])
    return _ROLES[0]


def _positions() -> dict[str, tuple[float, float, float]]:
    for source in _SOURCES.values():
        source.poll()
    return {d.serial: d.position for s in _SOURCES.values() for d in seen_devices(s)}


def _redraw(context: bpy.types.Context) -> None:
    for area in getattr(context.screen, "areas", ()):
        area.tag_redraw()


class SELFCONTACT_OT_trackers_open(bpy.types.Operator):
    """Open a tracking source and list the devices it sees"""

    bl_idname = "selfcontact.trackers_open"
    bl_label = "Open Source"
    bl_options: ClassVar[set[str]] = {"REGISTER"}

    source: StringProperty(name="Source", default="",
                           description="openvr://, vmc://127.0.0.1:39539, ...; empty: the "
                           "scene's Trackers Source")

    def execute(self, context):
        from ..devices import SourceError
        from ..devices.sources import open_source

        spec = self.source or scene_settings(context.scene).trackers_source
        try:
            if spec not in _SOURCES:
                adopt_source(open_source(spec))
        except (SourceError, ValueError, OSError) as error:
            self.report({"ERROR"}, str(error))
            return {"CANCELLED"}
        count = _refresh(context.scene)
        self.report({"INFO"}, f"{spec}: {count} devices seen so far")
        return {"FINISHED"}


class SELFCONTACT_OT_trackers_refresh(bpy.types.Operator):
    """List again the devices the open sources see"""

    bl_idname = "selfcontact.trackers_refresh"
    bl_label = "Refresh"

    def execute(self, context):
        count = _refresh(context.scene)
        self.report({"INFO"}, f"{count} devices")
        return {"FINISHED"}


class SELFCONTACT_OT_trackers_close(bpy.types.Operator):
    """Close the sources the Trackers panel opened"""

    bl_idname = "selfcontact.trackers_close"
    bl_label = "Close Sources"

    def execute(self, context):
        close_sources()
        scene_settings(context.scene).trackers.clear()
        return {"FINISHED"}


class SELFCONTACT_OT_tracker_assign(bpy.types.Operator):
    """Give a device a role (the device that had the role gives it up)"""

    bl_idname = "selfcontact.tracker_assign"
    bl_label = "Assign Role"
    bl_options: ClassVar[set[str]] = {"REGISTER"}

    serial: StringProperty(name="Serial", default="")
    role: EnumProperty(name="Role", items=ROLE_ITEMS, default="NONE")

    def execute(self, context):
        if not self.serial:
            self.report({"ERROR"}, "serial is empty; expected a device's serial number")
            return {"CANCELLED"}
        _assign(self.serial, None if self.role == "NONE" else self.role)
        _refresh(context.scene)
        self.report({"INFO"}, f"{self.serial}: {self.role}")
        return {"FINISHED"}


class SELFCONTACT_OT_tracker_detect(bpy.types.Operator):
    """Move the tracker you want for this role: the one that moves gets it"""

    bl_idname = "selfcontact.tracker_detect"
    bl_label = "Detect by Moving"
    bl_options: ClassVar[set[str]] = {"REGISTER"}

    role: EnumProperty(name="Role", items=ROLE_ITEMS[1:], default="hand_l")
    seconds: FloatProperty(name="Seconds", default=15.0, min=1.0, max=120.0,
                           description="How long to wait for a device to move")

    _timer = None
    _pick = None
    _deadline = 0.0

    def _found(self, context, serial: str) -> set[str]:
        _assign(serial, self.role)
        _refresh(context.scene)
        self.report({"INFO"}, f"{serial} moved: it is now {self.role}")
        return {"FINISHED"}

    def _missed(self) -> set[str]:
        self.report({"ERROR"}, f"no device moved clearly more than the others within "
                    f"{self.seconds:.0f} s; move only the {self.role} tracker, at least "
                    f"{MovedDevicePick().threshold * 100:.0f} cm")
        return {"CANCELLED"}

    def execute(self, context):
        if not _SOURCES:
            self.report({"ERROR"}, "no source is open: open one in the Trackers panel first")
            return {"CANCELLED"}
        self._pick = MovedDevicePick()
        self._deadline = time.monotonic() + self.seconds
        if bpy.app.background or context.window is None:
            while time.monotonic() < self._deadline:
                serial = self._pick.add(_positions())
                if serial is not None:
                    return self._found(context, serial)
                time.sleep(1.0 / 60.0)
            return self._missed()
        wm = context.window_manager
        self._timer = wm.event_timer_add(1.0 / 30.0, window=context.window)
        wm.modal_handler_add(self)
        context.workspace.status_text_set(f"Move the tracker you want as {self.role} "
                                          "(Esc cancels)")
        return {"RUNNING_MODAL"}

    def _end(self, context) -> None:
        context.window_manager.event_timer_remove(self._timer)
        context.workspace.status_text_set(None)
        _redraw(context)

    def modal(self, context, event):
        if event.type == "ESC":
            self._end(context)
            return {"CANCELLED"}
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        serial = self._pick.add(_positions())
        if serial is not None:
            self._end(context)
            return self._found(context, serial)
        if time.monotonic() > self._deadline:
            self._end(context)
            return self._missed()
        return {"PASS_THROUGH"}


class SELFCONTACT_OT_trackers_save_roles(bpy.types.Operator):
    """Save the role map (serial number -> role) to a JSON file"""

    bl_idname = "selfcontact.trackers_save_roles"
    bl_label = "Save Role Map"

    filepath: StringProperty(name="Role Map", subtype="FILE_PATH", default="",
                             description="Empty: the scene's Role Map")

    def execute(self, context):
        path = self.filepath or scene_settings(context.scene).role_map_path
        if not path:
            self.report({"ERROR"}, "no file: set the Role Map path")
            return {"CANCELLED"}
        try:
            save_role_map(_ROLES[0], bpy.path.abspath(path))
        except (RoleMapError, OSError) as error:
            self.report({"ERROR"}, str(error))
            return {"CANCELLED"}
        self.report({"INFO"}, f"saved {len(_ROLES[0].roles)} roles to {path}")
        return {"FINISHED"}


class SELFCONTACT_OT_trackers_load_roles(bpy.types.Operator):
    """Load a role map and give it to the open sources"""

    bl_idname = "selfcontact.trackers_load_roles"
    bl_label = "Load Role Map"

    filepath: StringProperty(name="Role Map", subtype="FILE_PATH", default="")

    def execute(self, context):
        path = self.filepath or scene_settings(context.scene).role_map_path
        try:
            _ROLES[0] = load_role_map(bpy.path.abspath(path))
        except (RoleMapError, OSError) as error:
            self.report({"ERROR"}, str(error))
            return {"CANCELLED"}
        for source in _SOURCES.values():
            apply_role_map(source, _ROLES[0])
        _refresh(context.scene)
        return {"FINISHED"}


class SELFCONTACT_OT_trackers_align(bpy.types.Operator):
    """Align a second tracking system to the first: move one point both see, slowly, in
    two directions, until the capture ends; the fit's residual is shown"""

    bl_idname = "selfcontact.trackers_align"
    bl_label = "Capture Alignment"
    bl_options: ClassVar[set[str]] = {"REGISTER"}

    reference_source: StringProperty(name="Reference", default="",
                                     description="The open source whose frame is the world")
    other_source: StringProperty(name="Other", default="",
                                 description="The open source to align to it")
    reference_point: StringProperty(name="Reference Point", default="hand_r",
                                    description="The pose or marker the reference sees")
    other_point: StringProperty(name="Other Point", default="hand_r",
                                description="The same point as the other system names it")
    seconds: FloatProperty(name="Seconds", default=8.0, min=1.0, max=120.0)
    filepath: StringProperty(name="Alignment", subtype="FILE_PATH", default="",
                             description="The alignment file to add it to; empty: the "
                             "scene's Alignment")

    _timer = None
    _capture = None
    _deadline = 0.0

    def _sources(self) -> tuple[Any, Any]:
        for spec in (self.reference_source, self.other_source):
            if spec not in _SOURCES:
                raise ValueError(f"{spec!r} is not open; open sources: "
                                 f"{', '.join(_SOURCES) or 'none'}")
        return _SOURCES[self.reference_source], _SOURCES[self.other_source]

    def _sample(self) -> None:
        reference, other = self._sources()
        self._capture.add(reference.poll(), other.poll())

    def _finish(self, context) -> set[str]:
        settings = scene_settings(context.scene)
        try:
            result = self._capture.fit(self.other_source)
            path = bpy.path.abspath(self.filepath or settings.alignment_path)
            if path:
                existing = load_alignment(path) if Path(path).is_file() else Alignment()
                save_alignment(existing.with_system(result), path)
        except (AlignmentError, OSError) as error:
            self.report({"ERROR"}, str(error))
            return {"CANCELLED"}
        settings.alignment_rms_mm = 1000.0 * result.rms
        settings.alignment_max_mm = 1000.0 * result.max_error
        settings.alignment_samples = result.samples
        other = _SOURCES[self.other_source]
        if hasattr(other, "world_from_source"):
            other.world_from_source = result.world_from_system
        self.report({"INFO"}, f"{self.other_source} aligned: RMS {1000 * result.rms:.1f} mm, "
                    f"largest {1000 * result.max_error:.1f} mm over {result.samples} points")
        return {"FINISHED"}

    def execute(self, context):
        try:
            _reference, other = self._sources()
        except ValueError as error:
            self.report({"ERROR"}, str(error))
            return {"CANCELLED"}
        if hasattr(other, "world_from_source"):  # captured in the other system's own axes
            other.world_from_source = np.eye(4)
        self._capture = PairedPointCapture(PointRef(self.reference_point),
                                           PointRef(self.other_point))
        self._deadline = time.monotonic() + self.seconds
        if bpy.app.background or context.window is None:
            while time.monotonic() < self._deadline:
                self._sample()
                time.sleep(1.0 / 60.0)
            return self._finish(context)
        wm = context.window_manager
        self._timer = wm.event_timer_add(1.0 / 60.0, window=context.window)
        wm.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        if event.type == "ESC":
            context.window_manager.event_timer_remove(self._timer)
            context.workspace.status_text_set(None)
            return {"CANCELLED"}
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        self._sample()
        left = self._deadline - time.monotonic()
        context.workspace.status_text_set(f"Aligning {self.other_source}: {len(self._capture)} "
                                          f"points, {max(left, 0):.0f} s left (Esc cancels)")
        if left > 0:
            return {"PASS_THROUGH"}
        context.window_manager.event_timer_remove(self._timer)
        context.workspace.status_text_set(None)
        _redraw(context)
        return self._finish(context)


class SELFCONTACT_UL_trackers(bpy.types.UIList):
    """The devices the open sources see, with their roles"""

    bl_idname = "SELFCONTACT_UL_trackers"

    def draw_item(self, context, layout, data, item, icon, active_data, active_property,
                  index=0, flt_flag=0):
        row = layout.row(align=True)
        row.label(text=f"{item.serial} ({item.kind})")
        op = row.operator_menu_enum(SELFCONTACT_OT_tracker_assign.bl_idname, "role",
                                    text=item.role if item.role != "NONE" else "No Role")
        op.serial = item.serial


class SELFCONTACT_PT_trackers(bpy.types.Panel):
    """The devices a source sees, their roles, the role map and the alignment"""

    bl_idname = "SELFCONTACT_PT_trackers"
    bl_label = "Trackers"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "Self-Contact"
    bl_parent_id = "SELFCONTACT_PT_main"
    bl_options: ClassVar[set[str]] = {"DEFAULT_CLOSED"}

    def draw(self, context):
        layout = self.layout
        settings = scene_settings(context.scene)
        row = layout.row(align=True)
        row.prop(settings, "trackers_source", text="")
        row.operator(SELFCONTACT_OT_trackers_open.bl_idname, text="", icon="PLUS")
        if _SOURCES:
            layout.label(text="Open: " + ", ".join(_SOURCES), icon="LINKED")
            row = layout.row(align=True)
            row.operator(SELFCONTACT_OT_trackers_refresh.bl_idname, icon="FILE_REFRESH")
            row.operator(SELFCONTACT_OT_trackers_close.bl_idname, icon="X")
        layout.template_list(SELFCONTACT_UL_trackers.bl_idname, "", settings, "trackers",
                             settings, "trackers_index", rows=4)
        layout.operator_menu_enum(SELFCONTACT_OT_tracker_detect.bl_idname, "role",
                                  text="Detect by Moving", icon="ORIENTATION_GIMBAL")
        layout.prop(settings, "role_map_path")
        row = layout.row(align=True)
        row.operator(SELFCONTACT_OT_trackers_save_roles.bl_idname, icon="FILE_TICK")
        row.operator(SELFCONTACT_OT_trackers_load_roles.bl_idname, icon="FILEBROWSER")
        box = layout.box()
        box.label(text="Alignment of a second system", icon="ORIENTATION_VIEW")
        box.prop(settings, "alignment_path")
        if len(_SOURCES) >= 2:
            specs = list(_SOURCES)
            op = box.operator(SELFCONTACT_OT_trackers_align.bl_idname, icon="REC")
            op.reference_source, op.other_source = specs[0], specs[1]
        else:
            box.label(text="Open two sources to align them")
        if settings.alignment_samples:
            box.label(text=f"Residual: RMS {settings.alignment_rms_mm:.1f} mm, largest "
                      f"{settings.alignment_max_mm:.1f} mm ({settings.alignment_samples} "
                      "points)")


TRACKER_CLASSES: tuple[type, ...] = (
    SELFCONTACT_OT_trackers_open, SELFCONTACT_OT_trackers_refresh,
    SELFCONTACT_OT_trackers_close, SELFCONTACT_OT_tracker_assign,
    SELFCONTACT_OT_tracker_detect, SELFCONTACT_OT_trackers_save_roles,
    SELFCONTACT_OT_trackers_load_roles, SELFCONTACT_OT_trackers_align,
    SELFCONTACT_UL_trackers, SELFCONTACT_PT_trackers)
