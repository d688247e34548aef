"""The guided capture session, driven by the virtual performer performing its calibration live
(``sim://default?script=guided``) on a clock the test advances, so every run sees the same
frames: the whole path from the stream to a profile within the offline error bounds, a step
redone, a motion that stops itself at enough spread, bad captures that say why and are redone,
skipping, resuming, and the trigger from a frame button, a key (code) and a countdown."""

from __future__ import annotations

import numpy as np
import pytest

from selfcontact_retarget.calibration.capture_checks import check_capture, motion_spread_deg
from selfcontact_retarget.calibration.captures import calibration_dir, load_capture
from selfcontact_retarget.calibration.session import CaptureSession
from selfcontact_retarget.calibration.session_state import Phase, SessionSettings, StepStatus
from selfcontact_retarget.calibration.terminal_guide import guide_in_terminal
from selfcontact_retarget.calibration.user import compare_profiles
from selfcontact_retarget.core.formats.profiles import load_user_profile
from selfcontact_retarget.core.model.calibration_steps import CALIBRATION_STEPS, step
from selfcontact_retarget.devices.simulated import CUE_BUTTON, source_from_spec
from selfcontact_retarget.devices.sources import parse_spec

from .test_user_accuracy import LIMITS_MM, RADIUS_LIMITS_MM

TICK = 3 / 90.0
"""Seconds of stream per tick: three frames, like a viewport ticking at 30 Hz."""


class ManualClock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def performer(spec: str = "sim://default?script=guided", steps=None):
    """The virtual performer's guided stream on a manual clock (frames made inside poll())."""
    clock = ManualClock()
    parsed = parse_spec(spec)
    if steps is None:
        source = source_from_spec(parsed, clock=clock, threaded=False)
    else:
        from selfcontact_retarget.devices.simulated import CalibrationPerformerSource

        source = CalibrationPerformerSource(spec, steps=steps, threaded=False, clock=clock)
    return source, clock


def run(session: CaptureSession, clock: ManualClock, until, limit: int = 20000) -> int:
    """Tick until ``until()`` holds; returns the ticks it took."""
    for n in range(limit):
        if until():
            return n
        clock.t += TICK
        session.tick()
    raise AssertionError(f"not reached after {limit} ticks: {session.message}")


@pytest.fixture(scope="module")
def guided(tmp_path_factory):
    """A whole guided calibration from the virtual performer, one step redone."""
    folder = tmp_path_factory.mktemp("guided")
    source, clock = performer()
    session = CaptureSession(folder, source)
    session.start()
    seen_spread: list[tuple[int, float]] = []

    def done() -> bool:
        p = session.progress
        if p is not None and p.step.name == "elbow_flex_l" and p.phase is Phase.RECORDING:
            seen_spread.append((p.frames, p.spread_deg))
        return session.complete

    run(session, clock, done)
    # The performer's first go at a palm point is redone: asked again, it does it again.
    session.redo("palm_centre_l")
    assert session.current.name == "palm_centre_l"
    assert session.state("palm_centre_l").status is StepStatus.REDO
    run(session, clock, lambda: session.state("palm_centre_l").status is StepStatus.CAPTURED)
    result = session.compute_profile()
    yield session, source, result, seen_spread
    session.close()


def test_whole_path_meets_the_offline_bounds(guided):
    session, source, result, _ = guided
    assert not result.failures, result.failures
    assert all(st.status is StepStatus.OK for st in session.states), \
        [(st.name, st.status, st.reason) for st in session.states if st.status is not
         StepStatus.OK]
    errors = compare_profiles(result.profile, source.session.profile)
    over = {j: round(errors.joints[j], 2) for j, limit in LIMITS_MM.items()
            if errors.joints[j] > limit}
    over |= {r: round(errors.radii[r], 2) for r, limit in RADIUS_LIMITS_MM.items()
             if errors.radii[r] > limit}
    assert not over, over


def test_every_step_stored_once_and_the_redone_one_kept(guided):
    session, _, _, _ = guided
    folder = calibration_dir(session.session_dir)
    stored = sorted(p.stem for p in folder.glob("*.take"))
    assert stored == sorted(s.name for s in CALIBRATION_STEPS)
    superseded = sorted(p.name for p in (folder / "superseded").glob("*.take"))
    assert superseded == ["palm_centre_l.1.take"]
    capture = load_capture(folder / "jaw_chin.take")
    assert capture.take.header.metadata["step"] == "jaw_chin"
    assert len(capture) == step("jaw_chin").min_frames
    # Only trackers that were tracked are in the header: no absent optional forearm tracker.
    assert "forearm_l" not in capture.roles and "hand_r" in capture.roles


def test_motion_stops_itself_at_enough_frames_and_spread(guided):
    session, _, _, seen = guided
    spec = step("elbow_flex_l")
    capture = load_capture(calibration_dir(session.session_dir) / "elbow_flex_l.take")
    frames = list(capture.take.frames())
    target = SessionSettings().target_frames(spec)
    assert target == 200  # a third more than the step's 150
    # It stopped at the first frame that had both, not at the end of the performer's motion
    # (which goes on into the next gesture).
    assert len(frames) == target
    assert motion_spread_deg(spec, frames) >= spec.min_spread_deg + 10.0
    # Progress was reported while it recorded, frames and spread growing.
    counts = [n for n, _ in seen]
    assert counts == sorted(counts) and counts[0] < 20 and counts[-1] >= target - 3
    spreads = [d for _, d in seen]
    assert spreads[-1] > spreads[0] and spreads[-1] >= spec.min_spread_deg


def test_profile_saves_and_loads(guided, tmp_path):
    session, _, result, _ = guided
    path = session.save_profile(tmp_path / "me" / "profile.json")
    loaded = load_user_profile(path)
    assert {m.role for m in loaded.trackers} == {m.role for m in result.profile.trackers}


HAND_STEPS = tuple(s for s in CALIBRATION_STEPS
                   if s.name in ("palms_together", "wrist_top_l", "elbow_flex_l",
                                 "elbow_inner_l", "elbow_outer_l"))


def test_bad_capture_shows_its_reason_and_is_redone(tmp_path):
    source, clock = performer(steps=HAND_STEPS)
    session = CaptureSession(tmp_path, source, steps=HAND_STEPS)
    session.start()
    run(session, clock, lambda: session.current.name == "wrist_top_l")
    # The performer does the wrong gesture: it bends its elbow and presses the button while
    # the wrist is the step shown.
    source.cue("elbow_flex_l")
    run(session, clock, lambda: session.state("wrist_top_l").status is not StepStatus.TODO)
    st = session.state("wrist_top_l")
    assert st.status is StepStatus.REDO
    assert "moved" in st.reason and "mm" in st.reason
    assert session.current.name == "wrist_top_l"  # shown again, the performer asked again
    run(session, clock, lambda: session.state("wrist_top_l").status is StepStatus.CAPTURED)
    assert session.current.name == "elbow_flex_l"
    run(session, clock, lambda: session.state("elbow_flex_l").status is StepStatus.CAPTURED)
    # The inner elbow touch is taken while the performer touches its wrist: a still touch that
    # passes the quick look, which only the fit can refuse.
    assert session.current.name == "elbow_inner_l"
    source.cue("wrist_top_l")
    run(session, clock, lambda: session.state("elbow_inner_l").status is StepStatus.CAPTURED)
    run(session, clock, lambda: session.complete)
    session.compute_profile()
    st = session.state("elbow_inner_l")
    assert st.status is StepStatus.REDO
    assert "flex axis" in st.reason and not st.reason.startswith("step '")
    assert session.state("elbow_flex_l").status is StepStatus.OK
    session.redo("elbow_inner_l")
    run(session, clock, lambda: session.state("elbow_inner_l").status is StepStatus.CAPTURED)
    session.compute_profile()
    assert session.state("elbow_inner_l").status is StepStatus.OK
    assert session.state("elbow_outer_l").status is StepStatus.OK
    session.close()


def test_skip_resume_and_code_trigger_with_countdown(tmp_path):
    steps = HAND_STEPS[:2]
    source, clock = performer(steps=steps)
    settings = SessionSettings(trigger_buttons=(), countdown=0.5)
    session = CaptureSession(tmp_path, source, steps=steps, settings=settings)
    session.start()
    # No trigger buttons: the performer's presses start nothing.
    run(session, clock, lambda: source.cursor > source.segments["palms_together"].end)
    assert session.state("palms_together").status is StepStatus.TODO
    session.select("palms_together")  # the performer is asked again, and moves into it
    lap = source.cursor // source.script.lap_length
    assert lap == 1  # just done: it does it afresh
    seg = source.script.laps[lap]["palms_together"]
    assert seg.lead <= source.cursor <= seg.lead + 3
    session.tick()
    session.trigger()  # while it moves in: the countdown leaves it time to get there
    session.tick()
    p = session.progress
    assert p is not None and p.phase is Phase.COUNTDOWN and 0.0 < p.countdown <= 0.5
    assert "get ready" in p.text
    run(session, clock, lambda: session.progress is None)
    assert session.state("palms_together").status is StepStatus.CAPTURED
    session.skip()
    assert session.state("wrist_top_l").status is StepStatus.SKIPPED
    assert session.current is None and session.complete  # nothing left to capture
    assert "compute the profile" in session.message
    with pytest.raises(KeyError, match="not a step"):
        session.select("no_such_step")
    session.close()
    # A new session on the same folder picks up what was captured.
    again = CaptureSession(tmp_path, source, steps=steps)
    assert again.state("palms_together").status is StepStatus.CAPTURED
    assert again.current.name == "wrist_top_l"
    with pytest.raises(RuntimeError, match="compute the profile first"):
        again.save_profile(tmp_path / "p.json")


def test_countdown_delays_the_first_recorded_frame(tmp_path):
    steps = HAND_STEPS[:1]
    source, clock = performer(steps=steps)
    session = CaptureSession(tmp_path, source, steps=steps,
                             settings=SessionSettings(countdown=0.25))
    session.start()
    pressed_at: list[float] = []

    def listener(frame):
        if CUE_BUTTON in frame.buttons and not pressed_at:
            pressed_at.append(frame.time)

    source.add_listener(listener)
    run(session, clock, lambda: session.state("palms_together").status is StepStatus.CAPTURED)
    capture = load_capture(calibration_dir(tmp_path) / "palms_together.take")
    assert pressed_at and abs(capture.take.times[0] - (pressed_at[0] + 0.25)) < 1.5 / 90
    session.close()


def test_quick_check_refusals():
    source, _ = performer(steps=HAND_STEPS)
    take = source.script.take
    seg = source.segments["elbow_flex_l"]
    flex = [take.frame(i) for i in range(seg.start, seg.end)]
    spec = step("elbow_flex_l")
    assert check_capture(spec, flex) is None
    assert "150" in check_capture(spec, flex[:100])
    # Held still: the elbow never turned.
    still = [flex[0]] * spec.min_frames
    assert "turned 0 degrees" in check_capture(spec, still)
    touch = step("wrist_top_l")
    seg = source.segments["wrist_top_l"]
    frames = [take.frame(i) for i in range(seg.start, seg.start + touch.min_frames)]
    assert check_capture(touch, frames) is None
    from selfcontact_retarget.core.formats.frame import MarkerPoint, TrackerFrame

    blind = [TrackerFrame(f.time, f.poses, {**f.markers, "index_tip_r": MarkerPoint(
        np.zeros(3), False)}) for f in frames]
    assert "seen in 0 of 45" in check_capture(touch, blind)


def test_settings_refuse_nonsense():
    with pytest.raises(ValueError, match="countdown"):
        SessionSettings(countdown=-1)
    with pytest.raises(ValueError, match="motion_timeout"):
        SessionSettings(motion_timeout=0)


class ListSource:
    """A source without listeners: ``poll()`` hands over the next frame of a list each call."""

    def __init__(self, frames):
        self.frames = list(frames)
        self.index = -1
        self.spec = "list://"

    def open(self):
        pass

    def close(self):
        pass

    def poll(self):
        if self.index + 1 < len(self.frames):
            self.index += 1
        return self.frames[self.index] if self.index >= 0 else None


def test_motion_waits_for_its_spread_then_stops(tmp_path):
    source, _ = performer(steps=HAND_STEPS)
    take = source.script.take
    seg = source.segments["elbow_flex_l"]
    spec = step("elbow_flex_l")
    # The elbow held still for 250 frames (already more than the frames it needs), then bent.
    still = take.frame(seg.start)
    frames = [still] * 250 + [take.frame(i) for i in range(seg.start, seg.end)]
    frames = [type(f)(k / 90.0, f.poses, f.markers, f.curls, f.splays, f.buttons)
              for k, f in enumerate(frames)]
    session = CaptureSession(tmp_path, ListSource(frames), steps=(spec,))
    session.start()
    session.trigger()
    spreads = []
    while session.state(spec.name).status is StepStatus.TODO:
        session.tick()
        if session.progress is not None:
            spreads.append(session.progress.spread_deg)
    st = session.state(spec.name)
    assert st.status is StepStatus.CAPTURED
    recorded = list(load_capture(st.path).take.frames())
    needed = spec.min_spread_deg + SessionSettings().spread_margin_deg
    # Not stopped at enough frames (it had 200 long before it turned), but as soon as it had
    # turned far enough: within the spread update interval of the first frame that had.
    assert len(recorded) > 250
    assert motion_spread_deg(spec, recorded) >= needed
    assert motion_spread_deg(spec, recorded[:-10]) < needed
    assert spreads[0] == 0.0 and max(spreads) < needed
    assert len(recorded) < len(frames)


def test_terminal_guide_captures_computes_and_saves(tmp_path):
    steps = HAND_STEPS[:3]
    source, clock = performer(steps=steps)
    session = CaptureSession(tmp_path / "s", source, steps=steps)
    said: list[str] = []

    def sleep(seconds):
        clock.t += seconds

    result = guide_in_terminal(session, tmp_path / "me.json", None, said.append,
                               sleep=sleep)
    assert result is not None
    assert not set(result.failures) & {s.name for s in steps}  # the rest were never asked for
    assert (tmp_path / "me.json").exists() and said[-1] == f"wrote {tmp_path / 'me.json'}"
    assert any(line.startswith("Press your palms together") for line in said)
    motion = [line for line in said if line.startswith("  elbow_flex_l:")]
    assert len(motion) >= 5 and "degrees" in motion[-1]
    assert "Profile computed: every captured step is ok" in said


def test_terminal_guide_quits_without_a_profile(tmp_path):
    source, clock = performer(steps=HAND_STEPS[:1])
    session = CaptureSession(tmp_path, source, steps=HAND_STEPS[:1],
                             settings=SessionSettings(trigger_buttons=()))
    said: list[str] = []
    result = guide_in_terminal(session, tmp_path / "p.json", ["x", "g nowhere", "q"],
                               said.append, sleep=lambda s: setattr(clock, "t", clock.t + s))
    assert result is None and not (tmp_path / "p.json").exists()
    assert any(line.startswith("? 'x'") for line in said)
    assert any("not a step" in line for line in said)


def test_calibrate_guided_command_refuses_a_bad_source(tmp_path, capsys):
    from selfcontact_retarget.cli import main

    code = main(["calibrate-guided", str(tmp_path), "--source", "nonsense://x", "--out",
                 str(tmp_path / "p.json")])
    assert code == 1
    assert not (tmp_path / "p.json").exists()
