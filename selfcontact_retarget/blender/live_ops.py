"""Live puppeteering in the viewport: ``selfcontact.live`` and ``selfcontact.live_stop``.

The modal operator is a thin shell around :class:`~..production.live.LiveSession`: on every
timer event it calls ``tick()``, which polls the source, solves the newest frame and writes the
armature's pose through one ``foreach_set("matrix_basis", ...)`` and one view-layer update
(:class:`ArmaturePoseWriter`). Esc cancels and puts back the pose the armature had when the
session started; Stop keeps the pose and, if asked, bakes what was solved into a new action.
The raw stream can be recorded to a take at the same time.

:func:`start_live` does what the operator's start does, so headless code and tests drive a
session with ``run.session.tick()`` and end it with ``run.cancel()`` or ``run.finish()``.
"""

# No `from __future__ import annotations` here: bpy reads the operator property annotations.

import logging
import time
from typing import ClassVar

import bpy
import numpy as np
from bpy.props import BoolProperty, FloatProperty, StringProperty

from ..core.formats.profiles import AvatarProfile, ProfileError, UserProfile, load_user_profile
from ..production.live import LiveSession, LiveStatus
from ..production.rig_pose import RigPoseMap
from ..production.solving import build_solver
from .bake import BakeResult, bake_frames, rig_pose_map
from .control_rig import ControlRigPoseWriter, check_keys_move_the_mesh, control_rig_solver
from .kernel_wait import WaitsForKernels
from .properties import scene_settings

__all__ = ["LIVE_OPERATOR_CLASSES", "ArmaturePoseWriter", "LiveRun", "SELFCONTACT_OT_live",
           "SELFCONTACT_OT_live_stop", "active_run", "start_live"]

logger = logging.getLogger(__name__)


def _bases(armature: bpy.types.Object) -> np.ndarray:
    bones = armature.pose.bones
    flat = np.empty(len(bones) * 16, dtype=np.float32)
    bones.foreach_get("matrix_basis", flat)
    return flat.reshape(-1, 4, 4).transpose(0, 2, 1).astype(np.float64)


class ArmaturePoseWriter:
    """Writes solved poses onto ``armature``: every pose bone's basis in one ``foreach_set``
    (bones the avatar profile does not map keep the basis they had at the start), then one
    update.

    What does not change during a session is made once here: each mapped bone's chain of
    constant matrices (:class:`~..production.rig_pose.BasisChains`, the rest offsets and the
    unmapped bones' bases folded in) and the float32 buffer of every basis, whose unmapped
    rows stay as they were; a tick fills the mapped rows only."""

    def __init__(self, armature: bpy.types.Object, pose_map: RigPoseMap) -> None:
        self.armature = armature
        self.pose_map = pose_map
        self.start_bases = _bases(armature)
        self.chains = pose_map.basis_chains(self.start_bases)
        # Blender's matrices are column-major: each (4, 4) row of the buffer is a transpose
        self._buffer = np.ascontiguousarray(self.start_bases.transpose(0, 2, 1),
                                            dtype=np.float32)
        self._flat = self._buffer.reshape(-1)

    def __call__(self, local_quats: np.ndarray, root: np.ndarray) -> None:
        bases = self.chains.mapped_bases(local_quats, root)
        self._buffer[self.pose_map.mapped] = bases.transpose(0, 2, 1)
        self.armature.pose.bones.foreach_set("matrix_basis", self._flat)
        self.armature.update_tag()
        bpy.context.view_layer.update()

    def restore(self) -> None:
        """Put back the bases the armature had when this writer was made."""
        self.armature.pose.bones.foreach_set(
            "matrix_basis", self.start_bases.transpose(0, 2, 1).astype(np.float32).ravel())
        self.armature.update_tag()
        bpy.context.view_layer.update()


class LiveRun:
    """One live session on one armature: the session, its writer, and how it ends."""

    def __init__(self, armature: bpy.types.Object, profile: AvatarProfile, user: UserProfile,
                 source_spec: str, record_take: str = "", record_action: bool = False,
                 skin: bool = False) -> None:
        from ..devices import open_source

        self.armature_name = armature.name
        self.profile = profile
        self.source_spec = source_spec
        self.record_action = record_action
        control = control_rig_solver(armature, profile)  # a control rig: its controls move
        self.writer: ArmaturePoseWriter | ControlRigPoseWriter = (
            ArmaturePoseWriter(armature, rig_pose_map(armature, profile)) if control is None
            else ControlRigPoseWriter(armature, control))
        source = open_source(source_spec) if source_spec else None
        self.session = LiveSession(build_solver(user, profile, skin=skin), source, self.writer,
                                   record_take=record_take or None, keep_result=record_action)
        self.stop_requested = False
        self.started = time.perf_counter()

    @property
    def status(self) -> LiveStatus:
        return self.session.status

    def cancel(self) -> None:
        """End the session and put back the starting pose (nothing is baked)."""
        global _active
        self.session.stop()
        self.writer.restore()
        if _active is self:
            _active = None
        logger.info("live session on %r cancelled; starting pose restored", self.armature_name)

    def finish(self, take_name: str = "live") -> BakeResult | None:
        """End the session keeping the current pose; with ``record_action``, bake the solved
        poses into a new action (returned)."""
        global _active
        self.session.stop()
        if _active is self:
            _active = None
        result = None
        solved = self.session.result()
        if self.record_action and len(solved.times):
            armature = bpy.data.objects[self.armature_name]
            result = bake_frames(armature, self.profile, solved, take_name)
        logger.info("live session on %r stopped after %d frames", self.armature_name,
                    self.session.frames)
        return result


_active: LiveRun | None = None


def active_run() -> LiveRun | None:
    """The live session running now, if any (one at a time)."""
    return _active


def start_live(armature: bpy.types.Object, user: UserProfile, source_spec: str,
               record_take: str = "", record_action: bool = False, skin: bool = False
               ) -> LiveRun:
    """Start a live session on ``armature`` (which must carry an avatar profile); ``skin``
    keeps the hands and forearms out of its skin too (``RetargetSolver``'s keep-out)."""
    from .avatar_ops import stored_avatar_profile

    global _active
    if _active is not None:
        raise ValueError(f"a live session is already running on {_active.armature_name!r}; "
                         "stop it first")
    profile = stored_avatar_profile(armature)
    if profile is None:
        raise ValueError(f"{armature.name!r} has no avatar profile; calibrate it first")
    check_keys_move_the_mesh(armature, profile.rig.bone_map)
    run = LiveRun(armature, profile, user, source_spec, record_take, record_action, skin)
    run.session.start()
    _active = run
    return run


class SELFCONTACT_OT_live(WaitsForKernels, bpy.types.Operator):
    """Puppeteer the armature live from a tracking source (Esc cancels and restores the pose)"""

    bl_idname = "selfcontact.live"
    bl_label = "Start Live"
    bl_options: ClassVar[set[str]] = {"REGISTER"}

    armature_name: StringProperty(name="Armature", default="",
                                  description="The calibrated armature; empty: the active one")
    source: StringProperty(name="Source", default="",
                           description="Source spec (sim://default, replay://PATH, "
                           "vmc://127.0.0.1:39539, ...); empty: the scene's")
    user_profile_path: StringProperty(name="User Profile", subtype="FILE_PATH", default="",
                                      description="Empty: the scene's User Profile")
    record_take: StringProperty(name="Record Take", subtype="FILE_PATH", default="",
                                description="Record the raw stream to this new take file")
    record_action: BoolProperty(name="Record Action", default=False,
                                description="Bake the live result into a new action on stop")
    rate: FloatProperty(name="Rate", default=90.0, min=1.0, max=1000.0,
                        description="Ticks per second")
    skin_keep_out: BoolProperty(
        name="Keep Out of Skin", default=False,
        description="Also keep the hands and forearms out of the avatar's skin (not on a "
        "Rigify rig); off: the scene's Keep Out of Skin")

    _timer = None

    def execute(self, context: bpy.types.Context) -> set[str]:
        return self.run_when_ready(context, self._start)

    def _start(self, context: bpy.types.Context) -> set[str]:
        from .avatar_ops import find_armature

        settings = scene_settings(context.scene)
        try:
            if self.armature_name:
                armature = find_armature(self.armature_name)
            else:
                armature = context.active_object
                if armature is None or armature.type != "ARMATURE":
                    raise ValueError("select a calibrated armature or give armature_name")
            user_path = self.user_profile_path or settings.user_profile_path
            if not user_path:
                raise ValueError("no user profile: set the scene's User Profile")
            user = load_user_profile(bpy.path.abspath(user_path))
            spec = self.source or settings.live_source
            record = self.record_take or settings.live_record_take
            run = start_live(armature, user, spec, bpy.path.abspath(record) if record else "",
                             self.record_action or settings.live_record_action,
                             self.skin_keep_out or settings.skin_keep_out)
        except (ValueError, ProfileError, OSError) as error:
            self.report({"ERROR"}, str(error))
            return {"CANCELLED"}
        if bpy.app.background or context.window is None:
            # No event loop without a window: the caller ticks run.session itself.
            self.report({"INFO"}, f"Live session started on {run.armature_name!r} "
                        "(headless: tick it from Python)")
            return {"FINISHED"}
        wm = context.window_manager
        self._timer = wm.event_timer_add(1.0 / self.rate, window=context.window)
        if not self._modal_running:  # modal already while it waited for the kernels
            wm.modal_handler_add(self)
        self.report({"INFO"}, f"Live on {run.armature_name!r} from {spec} (Esc cancels)")
        return {"RUNNING_MODAL"}

    def _end(self, context: bpy.types.Context) -> None:
        if self._timer is not None:
            context.window_manager.event_timer_remove(self._timer)
            self._timer = None
        for area in getattr(context.screen, "areas", ()):
            area.tag_redraw()

    def modal(self, context: bpy.types.Context, event: bpy.types.Event) -> set[str]:
        waited = self.wait_modal(context, event)
        if waited is not None:
            return waited
        run = _active
        if run is None:
            self._end(context)
            return {"CANCELLED"}
        if event.type == "ESC" and event.value == "PRESS":
            run.cancel()
            self._end(context)
            self.report({"INFO"}, "Live session cancelled; the starting pose is back")
            return {"CANCELLED"}
        if run.stop_requested:
            try:
                baked = run.finish()
            except (ValueError, RuntimeError) as error:
                self.report({"ERROR"}, f"could not bake the live result: {error}")
                baked = None
            self._end(context)
            if baked is not None:
                self.report({"INFO"}, f"Live result baked into {baked.action!r}")
            return {"FINISHED"}
        if event.type == "TIMER":
            try:
                if run.session.tick():
                    for area in context.screen.areas:
                        if area.type in ("VIEW_3D", "PROPERTIES"):
                            area.tag_redraw()
            except Exception as error:  # a tick must never leave a dangling modal handler
                logger.exception("live tick failed")
                run.cancel()
                self._end(context)
                self.report({"ERROR"}, f"live session stopped: {error}")
                return {"CANCELLED"}
        return {"PASS_THROUGH"}


class SELFCONTACT_OT_live_stop(bpy.types.Operator):
    """Stop the live session, keeping the current pose (and baking it if Record Action is on)"""

    bl_idname = "selfcontact.live_stop"
    bl_label = "Stop Live"
    bl_options: ClassVar[set[str]] = {"REGISTER"}

    cancel: BoolProperty(name="Cancel", default=False,
                         description="Restore the starting pose instead of keeping the current")

    def execute(self, context: bpy.types.Context) -> set[str]:
        run = _active
        if run is None:
            self.report({"INFO"}, "No live session is running")
            return {"CANCELLED"}
        if self.cancel:
            run.cancel()
            return {"FINISHED"}
        if bpy.app.background or context.window is None:
            baked = run.finish()
            if baked is not None:
                self.report({"INFO"}, f"Live result baked into {baked.action!r}")
            return {"FINISHED"}
        run.stop_requested = True  # the modal operator ends at its next event
        return {"FINISHED"}


LIVE_OPERATOR_CLASSES: tuple[type[bpy.types.Operator], ...] = (SELFCONTACT_OT_live,
                                                               SELFCONTACT_OT_live_stop)
