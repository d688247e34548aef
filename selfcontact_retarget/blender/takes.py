"""Takes on an armature's NLA stack: the newest plays, the earlier ones wait muted.

Every bake (a take file, a clip, a recorded live session) becomes one NLA track at the top of
the armature's stack holding one strip of its new action; the earlier takes' tracks are muted,
and an action the armature was playing (the walk a glTF character arrived with) is pushed down
onto a muted track of its own, never deleted or changed. A take's strip extrapolates *Nothing*,
so outside its frames it shows nothing rather than holding its last pose over the timeline; the
scene's frame range grows to hold it unless the scene's *Keep Frame Range* is set. One take
plays at a time: muting the playing take from the list plays the one before it.

A take's action carries :data:`TAKE_PROPERTY` (the take's name), which is how its track is told
apart from tracks the animator made. The panel's list of takes runs the operators below, each
taking its armature and take by name, so they work headless as well as from a button.
"""

# No `from __future__ import annotations` here: bpy reads the operator property annotations.

import logging
import math
from typing import ClassVar

import bpy
from bpy.props import BoolProperty, StringProperty

__all__ = ["TAKE_OPERATOR_CLASSES", "TAKE_PROPERTY", "add_take_track", "grow_frame_range",
           "is_take_track", "push_down_active_action", "take_tracks"]

logger = logging.getLogger(__name__)

TAKE_PROPERTY = "selfcontact_take"
"""The custom property on a take's action: the take's name."""


def is_take_track(track: bpy.types.NlaTrack) -> bool:
    """Whether ``track`` holds a take (a strip of an action marked with :data:`TAKE_PROPERTY`)."""
    return any(s.action is not None and TAKE_PROPERTY in s.action for s in track.strips)


def take_tracks(armature: bpy.types.Object) -> list[bpy.types.NlaTrack]:
    """The armature's take tracks, bottom to top (the last one is the newest)."""
    anim = armature.animation_data
    return [] if anim is None else [t for t in anim.nla_tracks if is_take_track(t)]


def push_down_active_action(armature: bpy.types.Object) -> str | None:
    """Move the action ``armature`` is playing onto a new muted NLA track (a strip over its own
    frame range, in its slot) so that a take above it plays; returns its name, or None when it
    plays none. The action itself is not changed."""
    anim = armature.animation_data
    if anim is None or anim.action is None:
        return None
    action, slot = anim.action, getattr(anim, "action_slot", None)
    track = anim.nla_tracks.new()
    track.name = f"{action.name} (was active)"
    strip = track.strips.new(action.name, math.floor(action.frame_range[0]), action)
    if slot is not None:
        strip.action_slot = slot
    track.mute = True
    anim.action = None
    logger.info("%s: its action %r moved to the muted NLA track %r", armature.name,
                action.name, track.name)
    return action.name


def add_take_track(armature: bpy.types.Object, action: bpy.types.Action,
                   slot: "bpy.types.ActionSlot", name: str, frame_start: int
                   ) -> tuple[bpy.types.NlaTrack, bpy.types.NlaStrip]:
    """Put ``action`` (in ``slot``) on a new track at the top of ``armature``'s NLA stack, a
    strip named ``name`` from ``frame_start`` that extrapolates nothing; mute the earlier takes
    and mark ``action`` as a take. Returns (track, strip)."""
    anim = armature.animation_data or armature.animation_data_create()
    for track in take_tracks(armature):
        track.mute = True
        track.is_solo = False
    action[TAKE_PROPERTY] = name
    track = anim.nla_tracks.new()
    track.name = name
    strip = track.strips.new(name, int(frame_start), action)
    strip.action_slot = slot
    strip.extrapolation = "NOTHING"
    strip.blend_type = "REPLACE"
    return track, strip


def grow_frame_range(scene: bpy.types.Scene, first: float, last: float) -> None:
    """Widen the scene's frame range to hold frames ``first`` to ``last`` (never narrower)."""
    scene.frame_start = min(scene.frame_start, math.floor(first))
    scene.frame_end = max(scene.frame_end, math.ceil(last))


def keeps_frame_range(scene: bpy.types.Scene) -> bool:
    """The scene's *Keep Frame Range* setting (False where the extension is not registered)."""
    settings = getattr(scene, "selfcontact", None)
    return bool(getattr(settings, "keep_frame_range", False))


def _take_track(armature_name: str, take: str) -> tuple[bpy.types.Object, bpy.types.NlaTrack]:
    from .avatar_ops import find_armature

    armature = find_armature(armature_name)
    for track in take_tracks(armature):
        if track.name == take:
            return armature, track
    names = [t.name for t in take_tracks(armature)]
    raise ValueError(f"{armature.name!r} has no take named {take!r}; its takes: "
                     f"{', '.join(names) or 'none'}")


class _TakeOperator:
    """What the take operators share: the armature and the take by name, one error line."""

    armature_name: StringProperty(name="Armature", default="",
                                  description="The armature whose take this is")
    take: StringProperty(name="Take", default="", description="The take's NLA track")

    def execute(self, context: bpy.types.Context) -> set[str]:
        try:
            armature, track = _take_track(self.armature_name, self.take)
            message = self.apply(context, armature, track)
        except ValueError as error:
            self.report({"ERROR"}, str(error))
            return {"CANCELLED"}
        self.report({"INFO"}, message)
        return {"FINISHED"}



class SELFCONTACT_OT_take_play(_TakeOperator, bpy.types.Operator):
    """Play this take: unmute it, mute the other takes, and frame the scene on it"""

    bl_idname = "selfcontact.take_play"
    bl_label = "Play Take"
    bl_options: ClassVar[set[str]] = {"REGISTER", "UNDO"}

    def apply(self, context, armature, track) -> str:
        for other in take_tracks(armature):
            other.mute = other != track
            other.is_solo = False
        strip = track.strips[0]
        scene = context.scene
        if not keeps_frame_range(scene):
            scene.frame_start = math.floor(strip.frame_start)
            scene.frame_end = math.ceil(strip.frame_end)
        scene.frame_set(math.floor(strip.frame_start))
        return f"{armature.name}: playing {track.name!r}"


class SELFCONTACT_OT_take_mute(_TakeOperator, bpy.types.Operator):
    """Mute this take (the take before it plays instead), or unmute it (it plays, the other
    takes are muted)"""

    bl_idname = "selfcontact.take_mute"
    bl_label = "Mute Take"
    bl_options: ClassVar[set[str]] = {"REGISTER", "UNDO"}

    def apply(self, context, armature, track) -> str:
        takes = take_tracks(armature)
        if track.mute:
            for other in takes:
                other.mute = other != track
            return f"{armature.name}: playing {track.name!r}"
        track.mute = True
        track.is_solo = False
        below = takes[:takes.index(track)]
        if below and all(t.mute for t in takes):
            below[-1].mute = False
            return f"{armature.name}: {track.name!r} muted; playing {below[-1].name!r}"
        return f"{armature.name}: {track.name!r} muted"


class SELFCONTACT_OT_take_solo(_TakeOperator, bpy.types.Operator):
    """Solo this take (every other NLA track is left out while it is soloed); again to unsolo"""

    bl_idname = "selfcontact.take_solo"
    bl_label = "Solo Take"
    bl_options: ClassVar[set[str]] = {"REGISTER", "UNDO"}

    def apply(self, context, armature, track) -> str:
        track.is_solo = not track.is_solo
        if track.is_solo:
            track.mute = False
        return f"{armature.name}: {track.name!r} {'soloed' if track.is_solo else 'unsoloed'}"


class SELFCONTACT_OT_take_rename(_TakeOperator, bpy.types.Operator):
    """Rename a take: its NLA track, its strip and the name it carries on its action"""

    bl_idname = "selfcontact.take_rename"
    bl_label = "Rename Take"
    bl_options: ClassVar[set[str]] = {"REGISTER", "UNDO"}

    new_name: StringProperty(name="New Name", default="")

    def invoke(self, context, event):
        self.new_name = self.new_name or self.take
        return context.window_manager.invoke_props_dialog(self)

    def apply(self, context, armature, track) -> str:
        name = self.new_name.strip()
        if not name:
            raise ValueError("new_name is empty; expected the take's new name")
        if any(t.name == name for t in armature.animation_data.nla_tracks if t != track):
            raise ValueError(f"{armature.name!r} already has an NLA track named {name!r}")
        old = track.name
        track.name = name
        for strip in track.strips:
            strip.name = name
            if strip.action is not None and TAKE_PROPERTY in strip.action:
                strip.action[TAKE_PROPERTY] = name
        return f"{armature.name}: take {old!r} renamed {track.name!r}"


class SELFCONTACT_OT_take_delete(_TakeOperator, bpy.types.Operator):
    """Delete a take: its NLA track, and its action when nothing else uses it"""

    bl_idname = "selfcontact.take_delete"
    bl_label = "Delete Take"
    bl_options: ClassVar[set[str]] = {"REGISTER", "UNDO"}

    keep_action: BoolProperty(name="Keep Action", default=False,
                              description="Keep the take's action (with a fake user)")

    def invoke(self, context, event):
        return context.window_manager.invoke_confirm(self, event)

    def apply(self, context, armature, track) -> str:
        actions = [s.action for s in track.strips if s.action is not None]
        name = track.name
        armature.animation_data.nla_tracks.remove(track)
        for action in actions:
            if self.keep_action:
                action.use_fake_user = True
            elif action.users == 0 and TAKE_PROPERTY in action:
                bpy.data.actions.remove(action)
        return f"{armature.name}: take {name!r} deleted"


class SELFCONTACT_UL_takes(bpy.types.UIList):
    """An armature's takes, newest on top: play, mute, solo, rename, delete"""

    bl_idname = "SELFCONTACT_UL_takes"

    def draw_item(self, context, layout, data, item, icon, active_data, active_property,
                  index=0, flt_flag=0):
        armature = context.active_object
        row = layout.row(align=True)
        playing = not item.mute or item.is_solo
        row.label(text=item.name, icon="PLAY" if playing else "NLA")
        for cls, icon_name, text in ((SELFCONTACT_OT_take_play, "PLAY", ""),
                                     (SELFCONTACT_OT_take_mute, "HIDE_ON" if item.mute
                                      else "HIDE_OFF", ""),
                                     (SELFCONTACT_OT_take_solo, "SOLO_ON" if item.is_solo
                                      else "SOLO_OFF", ""),
                                     (SELFCONTACT_OT_take_rename, "GREASEPENCIL", ""),
                                     (SELFCONTACT_OT_take_delete, "TRASH", "")):
            op = row.operator(cls.bl_idname, text=text, icon=icon_name, emboss=False)
            op.armature_name = armature.name
            op.take = item.name

    def filter_items(self, context, data, propname):
        tracks = getattr(data, propname)
        flags = [self.bitflag_filter_item if is_take_track(t) else 0 for t in tracks]
        n = len(tracks)
        return flags, [n - 1 - k for k in range(n)]  # newest (top of the stack) first


def draw_takes(layout: bpy.types.UILayout, context: bpy.types.Context) -> None:
    """The active armature's list of takes (or a line saying it has none)."""
    obj = context.active_object
    if obj is None or obj.type != "ARMATURE":
        return
    anim = obj.animation_data
    if anim is None or not take_tracks(obj):
        layout.label(text="No takes baked yet", icon="NLA")
        return
    settings = getattr(obj, "selfcontact", None)
    if settings is not None:
        layout.template_list(SELFCONTACT_UL_takes.bl_idname, "", anim, "nla_tracks", settings,
                             "take_index", rows=3)


TAKE_OPERATOR_CLASSES: tuple[type, ...] = (SELFCONTACT_OT_take_play, SELFCONTACT_OT_take_mute,
                                           SELFCONTACT_OT_take_solo,
                                           SELFCONTACT_OT_take_rename,
                                           SELFCONTACT_OT_take_delete, SELFCONTACT_UL_takes)
