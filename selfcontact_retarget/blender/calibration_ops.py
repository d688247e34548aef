"""Guided performer calibration in Blender: start a capture session, capture, redo, skip,
compute the profile, save and load it, and see what was measured.

The modal operator ``selfcontact.calibration_start`` is a thin shell around
:meth:`~..calibration.session.CaptureSession.tick` (timer events) and its trigger (the Capture
button, the Space key over the viewport, or a glove or controller button in the stream). Headless
(no window, no event loop) it starts the session and returns; the caller ticks
``active_calibration().session`` itself, as the tests do.

After "Compute Profile" the calibrated user body (its skeleton, capsules, skull sphere and crude
meshes, from :func:`..overlay.profile_lines`) is drawn in the viewport beside the avatar, standing
in its rest pose, so a person can see what was measured.
"""

# No `from __future__ import annotations` here: bpy reads the operator property annotations.

import logging
from collections.abc import Sequence
from pathlib import Path
from typing import ClassVar

import bpy
import numpy as np
from bpy.props import FloatProperty, StringProperty

from ..calibration.session import CaptureSession
from ..calibration.session_state import SessionSettings
from ..core.formats.profiles import ProfileError, UserProfile, load_user_profile
from ..core.model.calibration_steps import CALIBRATION_STEPS, CalibrationStep
from .overlay import OverlayLines, profile_lines
from .properties import scene_settings
from .registry import is_registered

__all__ = ["CALIBRATION_OPERATOR_CLASSES", "CalibrationRun", "active_calibration",
           "start_calibration", "user_overlay_lines"]

logger = logging.getLogger(__name__)

TRIGGER_KEY = "SPACE"
"""The key that triggers a capture while the calibration runs (over the 3D viewport)."""
BESIDE_GAP = 0.5
"""Metres between the avatars and the calibrated user body drawn beside them."""
BONE_COLOUR = (0.4, 1.0, 0.4, 0.9)


class CalibrationRun:
    """The calibration session running in Blender, and the profile it shows."""

    def __init__(self, session: CaptureSession) -> None:
        self.session = session
        self.stop_requested = False
        self.profile: UserProfile | None = None

    def stop(self) -> None:
        global _active
        self.session.close()
        if _active is self:
            _active = None


_active: CalibrationRun | None = None
_shown: dict[str, object] = {"profile": None, "handle": None, "offset": np.zeros(3)}


def active_calibration() -> CalibrationRun | None:
    """The calibration session running now, if any (one at a time)."""
    return _active


def start_calibration(session_dir: str, source_spec: object, countdown: float = 0.0,
                      performer: str = "performer",
                      steps: Sequence[CalibrationStep] = CALIBRATION_STEPS) -> CalibrationRun:
    """Start a guided calibration into ``session_dir`` from ``source_spec`` (a spec, or a
    source object already made), of ``steps`` (every step of the catalogue by default)."""
    global _active
    if _active is not None:
        raise ValueError("a calibration is already running; stop it first")
    if not session_dir:
        if not bpy.data.filepath:
            raise ValueError("no session folder: set the calibration's Session Folder (the "
                             ".blend is not saved, so there is no folder beside it)")
        session_dir = str(Path(bpy.data.filepath).parent / f"calibration_{performer}")
    if not source_spec:
        raise ValueError("no tracking source: set the scene's Live Source")
    from ..devices import SourceError

    try:
        session = CaptureSession(bpy.path.abspath(session_dir), source_spec, steps,
                                 settings=SessionSettings(countdown=countdown),
                                 performer=performer)
        session.start()
    except SourceError as error:
        raise ValueError(str(error)) from None
    _active = CalibrationRun(session)
    logger.info("calibration started in %s from %s", session.session_dir, source_spec)
    return _active


def _run_or_error() -> CalibrationRun:
    if _active is None:
        raise ValueError("no calibration is running: press Start Calibration")
    return _active


# ------------------------------------------------------------------------ the overlay


def user_overlay_lines(profile: UserProfile, offset: np.ndarray) -> tuple[OverlayLines,
                                                                           np.ndarray]:
    """The calibrated user body in its rest pose moved by ``offset`` (3,): its surface
    elements (as the avatar overlay draws them) and its bones, segments (N, 2, 3)."""
    body = profile.body
    frames = body.skeleton.rest_frames.copy()
    frames[:, :3, 3] += offset
    lines = profile_lines(profile, frames)  # only reads the body, shared by both profiles
    heads = frames[:, :3, 3]
    tails = heads + body.skeleton.lengths[:, None] * frames[:, :3, 2]
    return lines, np.stack([heads, tails], axis=1)


def beside_avatars(scene: bpy.types.Scene, profile: UserProfile) -> np.ndarray:
    """Where to stand the user body: to the right (+X) of every armature in the scene."""
    xs = [float(np.max([np.asarray(obj.matrix_world @ v.co)[0] for v in obj.data.vertices]))
          for obj in scene.objects if obj.type == "MESH" and len(obj.data.vertices)]
    xs += [float(obj.matrix_world.translation[0]) for obj in scene.objects
           if obj.type == "ARMATURE"]
    right = max(xs) if xs else 0.0
    _, bones = user_overlay_lines(profile, np.zeros(3))
    return np.array([right + BESIDE_GAP - float(bones[..., 0].min()), 0.0, 0.0])


def show_profile(scene: bpy.types.Scene, profile: UserProfile | None) -> None:
    """Draw ``profile`` beside the avatars (None: stop drawing it)."""
    _shown["profile"] = profile
    if profile is not None:
        _shown["offset"] = beside_avatars(scene, profile)
    if profile is not None and not bpy.app.background and _shown["handle"] is None:
        _shown["handle"] = bpy.types.SpaceView3D.draw_handler_add(_draw, (), "WINDOW",
                                                                  "POST_VIEW")
    elif profile is None:
        _remove_handler()


def shown_profile() -> UserProfile | None:
    profile = _shown["profile"]
    return profile if isinstance(profile, UserProfile) else None


def _remove_handler() -> None:
    handle = _shown.get("handle")
    if handle is not None:
        bpy.types.SpaceView3D.draw_handler_remove(handle, "WINDOW")
        _shown["handle"] = None


def _draw() -> None:
    from . import overlay

    profile = shown_profile()
    if profile is None or not is_registered():
        _remove_handler()
        return
    import gpu
    from gpu_extras.batch import batch_for_shader

    try:
        lines, bones = user_overlay_lines(profile, np.asarray(_shown["offset"]))
        shader = gpu.shader.from_builtin("UNIFORM_COLOR")
        gpu.state.blend_set("ALPHA")
        for segments, colour in ((lines.surfaces, overlay.SURFACE_COLOUR),
                                 (lines.meshes, overlay.MESH_COLOUR),
                                 (lines.axes, overlay.AXIS_COLOUR), (bones, BONE_COLOUR)):
            if not len(segments):
                continue
            batch = batch_for_shader(shader, "LINES",
                                     {"pos": segments.reshape(-1, 3).astype(np.float32)})
            shader.bind()
            shader.uniform_float("color", colour)
            batch.draw(shader)
        gpu.state.blend_set("NONE")
    except Exception:  # a drawing error must never take the viewport down with it
        logger.exception("calibration overlay: drawing failed; it is turned off")
        _shown["profile"] = None
        _remove_handler()


def _redraw(context: bpy.types.Context) -> None:
    for area in getattr(context.screen, "areas", ()) or ():
        if area.type in ("VIEW_3D", "PROPERTIES"):
            area.tag_redraw()


# ----------------------------------------------------------------------- operators


class SELFCONTACT_OT_calibration_start(bpy.types.Operator):
    """Start the guided calibration of the performer from the scene's tracking source"""

    bl_idname = "selfcontact.calibration_start"
    bl_label = "Start Calibration"
    bl_options: ClassVar[set[str]] = {"REGISTER"}

    session_dir: StringProperty(name="Session Folder", subtype="DIR_PATH", default="",
                                description="Empty: the scene's calibration Session Folder")
    source: StringProperty(name="Source", default="",
                           description="Source spec (sim://default?script=guided, vmc://..., "
                           "openvr://); empty: the scene's Live Source")
    countdown: FloatProperty(name="Countdown", default=-1.0, min=-1.0, max=10.0,
                             description="Seconds before recording; negative: the scene's")
    rate: FloatProperty(name="Rate", default=60.0, min=1.0, max=1000.0,
                        description="Ticks per second")

    _timer = None

    def execute(self, context: bpy.types.Context) -> set[str]:
        settings = scene_settings(context.scene)
        cal = settings.calibration
        try:
            run = start_calibration(self.session_dir or cal.session_dir,
                                    self.source or settings.live_source,
                                    cal.countdown if self.countdown < 0 else self.countdown,
                                    cal.performer)
        except (ValueError, OSError) as error:
            self.report({"ERROR"}, str(error))
            return {"CANCELLED"}
        if bpy.app.background or context.window is None:
            self.report({"INFO"}, "Calibration started (headless: tick it from Python)")
            return {"FINISHED"}
        wm = context.window_manager
        self._timer = wm.event_timer_add(1.0 / self.rate, window=context.window)
        wm.modal_handler_add(self)
        self.report({"INFO"}, f"Calibration from {run.session.source!r}: Space or a glove "
                    "button captures, Esc stops")
        return {"RUNNING_MODAL"}

    def _end(self, context: bpy.types.Context) -> None:
        if self._timer is not None:
            context.window_manager.event_timer_remove(self._timer)
            self._timer = None
        _redraw(context)

    def modal(self, context: bpy.types.Context, event: bpy.types.Event) -> set[str]:
        run = _active
        if run is None or run.stop_requested:
            if run is not None:
                run.stop()
            self._end(context)
            return {"FINISHED"}
        if event.type == "ESC" and event.value == "PRESS":
            run.stop()
            self._end(context)
            self.report({"INFO"}, "Calibration stopped; every capture is in the session folder")
            return {"FINISHED"}
        over_view = context.area is not None and context.area.type == "VIEW_3D"
        if event.type == TRIGGER_KEY and event.value == "PRESS" and over_view:
            run.session.trigger()
            return {"RUNNING_MODAL"}
        if event.type == "TIMER":
            try:
                if run.session.tick():
                    _redraw(context)
            except Exception as error:  # a tick must never leave a dangling modal handler
                logger.exception("calibration tick failed")
                run.stop()
                self._end(context)
                self.report({"ERROR"}, f"calibration stopped: {error}")
                return {"CANCELLED"}
        return {"PASS_THROUGH"}


class SELFCONTACT_OT_calibration_stop(bpy.types.Operator):
    """Stop the calibration (every capture taken stays in the session folder)"""

    bl_idname = "selfcontact.calibration_stop"
    bl_label = "Stop Calibration"
    bl_options: ClassVar[set[str]] = {"REGISTER"}

    def execute(self, context: bpy.types.Context) -> set[str]:
        run = _active
        if run is None:
            self.report({"INFO"}, "No calibration is running")
            return {"CANCELLED"}
        if bpy.app.background or context.window is None:
            run.stop()
        else:
            run.stop_requested = True  # the modal operator ends at its next event
        return {"FINISHED"}


class _StepOperator:
    """What the step operators share: the step they act on, and their errors reported."""

    step: StringProperty(name="Step", default="",
                         description="The calibration step; empty: the one shown now")

    def act(self, run: CalibrationRun, name: str) -> str:
        raise NotImplementedError

    def execute(self, context: bpy.types.Context) -> set[str]:
        try:
            run = _run_or_error()
            current = run.session.current
            name = self.step or (current.name if current is not None else "")
            if not name:
                raise ValueError("no step is shown: choose one in the list")
            message = self.act(run, name)
        except (ValueError, KeyError, RuntimeError) as error:
            self.report({"ERROR"}, str(error).strip('"'))
            return {"CANCELLED"}
        if message:
            self.report({"INFO"}, message)
        _redraw(context)
        return {"FINISHED"}


class SELFCONTACT_OT_calibration_capture(_StepOperator, bpy.types.Operator):
    """Capture the step shown now (during a motion: stop it)"""

    bl_idname = "selfcontact.calibration_capture"
    bl_label = "Capture"
    bl_options: ClassVar[set[str]] = {"REGISTER"}

    def act(self, run: CalibrationRun, name: str) -> str:
        if run.session.current is None or run.session.current.name != name:
            run.session.select(name)
        run.session.trigger()
        return ""


class SELFCONTACT_OT_calibration_select(_StepOperator, bpy.types.Operator):
    """Show this step: the next capture is of it"""

    bl_idname = "selfcontact.calibration_select"
    bl_label = "Do This Step"
    bl_options: ClassVar[set[str]] = {"REGISTER"}

    def act(self, run: CalibrationRun, name: str) -> str:
        run.session.select(name)
        return ""


class SELFCONTACT_OT_calibration_redo(_StepOperator, bpy.types.Operator):
    """Capture this step again (the earlier capture is kept aside, never lost)"""

    bl_idname = "selfcontact.calibration_redo"
    bl_label = "Redo"
    bl_options: ClassVar[set[str]] = {"REGISTER"}

    def act(self, run: CalibrationRun, name: str) -> str:
        run.session.redo(name)
        return f"Redo '{name}'"


class SELFCONTACT_OT_calibration_skip(_StepOperator, bpy.types.Operator):
    """Leave this step out (the profile lists what it could not measure)"""

    bl_idname = "selfcontact.calibration_skip"
    bl_label = "Skip"
    bl_options: ClassVar[set[str]] = {"REGISTER"}

    def act(self, run: CalibrationRun, name: str) -> str:
        run.session.skip(name)
        return f"Skipped '{name}'"


class SELFCONTACT_OT_calibration_compute(bpy.types.Operator):
    """Compute the performer's profile from every stored capture, mark each step ok or redo,
    and show the measured body beside the avatar"""

    bl_idname = "selfcontact.calibration_compute"
    bl_label = "Compute Profile"
    bl_options: ClassVar[set[str]] = {"REGISTER"}

    def execute(self, context: bpy.types.Context) -> set[str]:
        try:
            run = _run_or_error()
            wm = context.window_manager
            wm.progress_begin(0, 1)
            try:
                result = run.session.compute_profile()
            finally:
                wm.progress_end()
        except (ValueError, OSError) as error:
            self.report({"ERROR"}, str(error))
            return {"CANCELLED"}
        run.profile = result.profile
        show_profile(context.scene, result.profile)
        level = {"WARNING"} if result.failures else {"INFO"}
        self.report(level, run.session.message)
        _redraw(context)
        return {"FINISHED"}


class SELFCONTACT_OT_calibration_save_profile(bpy.types.Operator):
    """Save the computed profile and make it the scene's User Profile"""

    bl_idname = "selfcontact.calibration_save_profile"
    bl_label = "Save Profile"
    bl_options: ClassVar[set[str]] = {"REGISTER"}

    filepath: StringProperty(name="File", subtype="FILE_PATH", default="",
                             description="Empty: profile.json in the session folder")

    def execute(self, context: bpy.types.Context) -> set[str]:
        try:
            run = _run_or_error()
            path = bpy.path.abspath(self.filepath) if self.filepath else \
                str(run.session.session_dir / "profile.json")
            saved = run.session.save_profile(path)
        except (ValueError, RuntimeError, OSError) as error:
            self.report({"ERROR"}, str(error))
            return {"CANCELLED"}
        scene_settings(context.scene).user_profile_path = str(saved)
        self.report({"INFO"}, f"User profile saved to {saved}")
        return {"FINISHED"}


class SELFCONTACT_OT_calibration_load_profile(bpy.types.Operator):
    """Load a saved user profile, make it the scene's and show it beside the avatar"""

    bl_idname = "selfcontact.calibration_load_profile"
    bl_label = "Load Profile"
    bl_options: ClassVar[set[str]] = {"REGISTER"}

    filepath: StringProperty(name="File", subtype="FILE_PATH", default="",
                             description="Empty: the scene's User Profile")

    def execute(self, context: bpy.types.Context) -> set[str]:
        settings = scene_settings(context.scene)
        path = self.filepath or settings.user_profile_path
        try:
            if not path:
                raise ValueError("no file: give a user profile (.json) to load")
            profile = load_user_profile(Path(bpy.path.abspath(path)))
        except (ValueError, ProfileError, OSError) as error:
            self.report({"ERROR"}, str(error))
            return {"CANCELLED"}
        settings.user_profile_path = path
        show_profile(context.scene, profile)
        self.report({"INFO"}, f"User profile {profile.name!r} loaded")
        return {"FINISHED"}


CALIBRATION_OPERATOR_CLASSES: tuple[type[bpy.types.Operator], ...] = (
    SELFCONTACT_OT_calibration_start, SELFCONTACT_OT_calibration_stop,
    SELFCONTACT_OT_calibration_capture, SELFCONTACT_OT_calibration_select,
    SELFCONTACT_OT_calibration_redo, SELFCONTACT_OT_calibration_skip,
    SELFCONTACT_OT_calibration_compute, SELFCONTACT_OT_calibration_save_profile,
    SELFCONTACT_OT_calibration_load_profile,
)
