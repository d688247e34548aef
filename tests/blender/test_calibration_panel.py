"""The guided calibration in Blender: the operators headless (start from a source spec, capture,
redo, skip, compute, save and load the profile), the panel drawing every state, and the
calibrated user body laid out beside the avatar for the viewport."""

import time
from types import SimpleNamespace

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

import selfcontact_retarget  # noqa: E402
from selfcontact_retarget.blender import (  # noqa: E402
    calibration_ops,
    calibration_panels,
    registration,
)
from selfcontact_retarget.blender.properties import scene_settings  # noqa: E402
from selfcontact_retarget.calibration.session_state import StepStatus  # noqa: E402
from selfcontact_retarget.core.model.calibration_steps import CALIBRATION_STEPS  # noqa: E402
from selfcontact_retarget.devices.simulated import CalibrationPerformerSource  # noqa: E402

STEPS = tuple(s for s in CALIBRATION_STEPS
              if s.name in ("palms_together", "wrist_top_l", "elbow_flex_l"))


@pytest.fixture(scope="module", autouse=True)
def registered():
    was = registration.is_registered()
    selfcontact_retarget.register()
    yield
    if calibration_ops.active_calibration() is not None:
        calibration_ops.active_calibration().stop()
    calibration_ops.show_profile(bpy.context.scene, None)
    if not was:
        selfcontact_retarget.unregister()


class FakeLayout:
    """Stands in for a UILayout: records labels, operators and progress the panel draws."""

    def __init__(self, log):
        self.log = log
        self.scale_y = 1.0

    def box(self):
        return FakeLayout(self.log)

    def row(self, align=False):
        return FakeLayout(self.log)

    def column(self, align=False):
        return FakeLayout(self.log)

    def label(self, text="", icon="NONE"):
        self.log.append(("label", text))

    def operator(self, idname, text="", icon="NONE"):
        props = SimpleNamespace()
        self.log.append(("operator", idname, props))
        return props

    def prop(self, *args, **kwargs):
        self.log.append(("prop", args[1]))

    def progress(self, factor=0.0, type="BAR", text=""):
        self.log.append(("progress", factor, text))


@pytest.fixture(autouse=True)
def scene_kept():
    """Put back the scene settings these tests change (other modules share the scene)."""
    settings = scene_settings(bpy.context.scene)
    kept = (settings.user_profile_path, settings.live_source, settings.calibration.session_dir)
    yield
    settings.user_profile_path, settings.live_source, settings.calibration.session_dir = kept


def draw_panel():
    log = []
    panel = SimpleNamespace(layout=FakeLayout(log))
    calibration_panels.SELFCONTACT_PT_calibration.draw(panel, SimpleNamespace(
        scene=bpy.context.scene))
    return log


class ManualClock:
    t = 0.0

    def __call__(self):
        return self.t


def tick_until(run, clock, until, limit=5000):
    for _ in range(limit):
        if until():
            return
        clock.t += 3 / 90
        run.session.tick()
    raise AssertionError(run.session.message)


def test_start_from_the_scene_source_headless(tmp_path):
    settings = scene_settings(bpy.context.scene)
    settings.live_source = "sim://default?script=guided&speed=4"
    settings.calibration.session_dir = str(tmp_path / "session")
    before = draw_panel()
    assert any(e[0] == "operator" and e[1] == "selfcontact.calibration_start" for e in before)
    assert ("prop", "session_dir") in before
    assert bpy.ops.selfcontact.calibration_start() == {"FINISHED"}
    run = calibration_ops.active_calibration()
    assert run is not None and run.session.current.name == "palms_together"
    # The virtual performer streams on its own thread, in real time (four times faster here).
    deadline = time.monotonic() + 20.0
    while run.session.source.status.frames < 30 and time.monotonic() < deadline:
        run.session.tick()
        time.sleep(0.02)
    run.session.tick()
    assert run.session.source.status.ok, run.session.source.status.text
    labels = [e[1] for e in draw_panel() if e[0] == "label"]
    assert any("streaming" in text for text in labels)
    with pytest.raises(RuntimeError):
        bpy.ops.selfcontact.calibration_start()  # one at a time, reported as an error
    assert bpy.ops.selfcontact.calibration_stop() == {"FINISHED"}
    assert calibration_ops.active_calibration() is None
    settings.live_source = "nonsense://"
    with pytest.raises(RuntimeError, match="nonsense"):
        bpy.ops.selfcontact.calibration_start()


def test_panel_steps_capture_redo_compute_save_load(tmp_path):
    clock = ManualClock()
    source = CalibrationPerformerSource("sim://default?script=guided", steps=STEPS,
                                        threaded=False, clock=clock)
    run = calibration_ops.start_calibration(str(tmp_path), source, steps=STEPS)
    log = draw_panel()
    labels = [e[1] for e in log if e[0] == "label"]
    assert "palms_together" in labels
    assert any("Press your palms together" in text for text in labels)
    assert "palms_together: to do" in labels
    tick_until(run, clock, lambda: run.session.current.name == "elbow_flex_l"
               and run.session.progress is not None and run.session.progress.frames > 30)
    log = draw_panel()
    progress = [e for e in log if e[0] == "progress"]
    assert progress and 0.0 < progress[0][1] < 1.0 and "degrees" in progress[0][2]
    assert any(e[0] == "operator" and e[1] == "selfcontact.calibration_capture" for e in log)
    tick_until(run, clock, lambda: run.session.complete)
    # Redo from the list's button: the step is shown again and captured again.
    assert bpy.ops.selfcontact.calibration_redo(step="wrist_top_l") == {"FINISHED"}
    assert run.session.state("wrist_top_l").status is StepStatus.REDO
    assert "wrist_top_l: redo" in [e[1] for e in draw_panel() if e[0] == "label"]
    tick_until(run, clock, lambda: run.session.complete)
    assert bpy.ops.selfcontact.calibration_compute() == {"FINISHED"}
    states = {s.name: s.status for s in run.session.states}
    assert set(states.values()) == {StepStatus.OK}, states
    assert calibration_ops.shown_profile() is run.profile
    path = tmp_path / "anna.json"
    assert bpy.ops.selfcontact.calibration_save_profile(filepath=str(path)) == {"FINISHED"}
    assert path.exists()
    assert scene_settings(bpy.context.scene).user_profile_path == str(path)
    assert bpy.ops.selfcontact.calibration_skip(step="elbow_flex_l") == {"FINISHED"}
    assert run.session.state("elbow_flex_l").status is StepStatus.SKIPPED
    assert bpy.ops.selfcontact.calibration_stop() == {"FINISHED"}
    calibration_ops.show_profile(bpy.context.scene, None)
    assert bpy.ops.selfcontact.calibration_load_profile(filepath=str(path)) == {"FINISHED"}
    shown = calibration_ops.shown_profile()
    assert shown is not None and shown.name == "performer"
    with pytest.raises(RuntimeError, match="no calibration is running"):
        bpy.ops.selfcontact.calibration_capture()


def test_user_body_drawn_beside_the_avatars():
    source = CalibrationPerformerSource("sim://default?script=guided", steps=STEPS[:1],
                                        threaded=False, clock=ManualClock())
    profile = source.session.profile
    scene = bpy.context.scene
    offset = calibration_ops.beside_avatars(scene, profile)
    lines, bones = calibration_ops.user_overlay_lines(profile, offset)
    rest = profile.body.skeleton.rest_frames[:, :3, 3]
    # Every bone drawn from its joint, moved beside everything in the scene.
    assert np.allclose(bones[:, 0], rest + offset)
    right = max([float(np.max([(o.matrix_world @ v.co)[0] for v in o.data.vertices]))
                 for o in scene.objects if o.type == "MESH" and len(o.data.vertices)] + [0.0])
    assert bones[..., 0].min() >= right + calibration_ops.BESIDE_GAP - 1e-6
    assert len(lines.surfaces) and len(lines.meshes)
    # The torso mesh points drawn are the profile's, moved by the offset.
    assert np.all(np.isfinite(lines.meshes))
