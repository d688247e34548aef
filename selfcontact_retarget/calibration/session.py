"""A guided calibration session: frames from a live source, one step at a time, every capture
stored the moment it is taken (Appendix B, in front of a performer).

The session knows every step of :data:`~..core.calibration_steps.CALIBRATION_STEPS`, shows them
in that order (the one that avoids flipping the hands over and over) and moves to the next step
still to do after each capture, but any step can be selected, redone or skipped at any time::

    session = CaptureSession("~/calib/anna", "sim://default?script=guided")
    session.start()
    while not session.complete:
        session.tick()            # drains the source; starts, records and stops captures
        ...                       # the panel shows session.current.instruction, .progress
    result = session.compute_profile()

A capture starts from :meth:`CaptureSession.trigger` (the panel button, a key) or from a glove or
controller button in the stream (:attr:`SessionSettings.trigger_buttons`), after an optional
countdown. A touch or hold records a short window (the step's ``min_frames``) and stops; a motion
records until it has both enough frames (a third more than its step's minimum) and enough angular
spread (its minimum and a margin), reporting both while it records, and stops by itself, or gives
up after :attr:`SessionSettings.motion_timeout` seconds and says what it
lacked. Every capture is written as ``SESSION/calibration/<step>.take`` as soon as it ends (an
earlier capture of the same step goes to ``calibration/superseded/``, never lost), quickly
checked, and the profile is computed from the stored files by :func:`..calibration.user.
calibrate_session`, whose per-step verdicts become the steps' statuses (ok, or redo with the
reason).

A source that can follow instructions (the virtual performer streaming its calibration script)
has a ``cue(step_name)`` method: the session calls it whenever the step shown changes, the way a
person reads the instruction. Frames are taken from the source's listener hook when it has one
(every frame, none skipped between ticks), else from ``poll()``.

Nothing here imports bpy: the Blender operator is a thin shell that calls :meth:`tick`.
"""

from __future__ import annotations

import collections
import logging
import os
import threading
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ..core.formats.frame import TrackerFrame
from ..core.formats.profiles import UserProfile, load_user_profile, save_profile
from ..core.model.calibration_steps import CALIBRATION_STEPS, CalibrationStep
from .capture_checks import (
    capture_header,
    check_capture,
    motion_spread_deg,
)
from .captures import (
    CaptureError,
    calibration_dir,
    capture_path,
    load_session_captures,
    store_capture,
)
from .session_state import (
    QUEUE_FRAMES,
    SPREAD_EVERY,
    CaptureProgress,
    Phase,
    SessionSettings,
    StepState,
    StepStatus,
    _Recording,
)
from .user import calibrate_session
from .user_steps import UserCalibration

log = logging.getLogger(__name__)


class CaptureSession:
    """A guided calibration into ``session_dir`` from ``source`` (a spec for
    :func:`..devices.open_source`, or a source object; a spec is opened and closed by the
    session, an object is only opened if needed and left open). See the module docstring.

    Captures already in the folder count as captured, so a session can be resumed."""

    def __init__(self, session_dir: str | os.PathLike[str], source: object,
                 steps: Sequence[CalibrationStep] = CALIBRATION_STEPS,
                 settings: SessionSettings | None = None, performer: str = "performer") -> None:
        self.session_dir = Path(session_dir).expanduser()
        self.settings = settings or SessionSettings()
        self.performer = performer
        if not steps:
            raise ValueError("a calibration session needs at least one step")
        names = [s.name for s in steps]
        if len(set(names)) != len(names):
            raise ValueError(f"calibration steps must be unique, got {names}")
        self.steps: tuple[CalibrationStep, ...] = tuple(steps)
        self._states: dict[str, StepState] = {s.name: StepState(s) for s in self.steps}
        self._spec = source if isinstance(source, str) else None
        self._source = None if isinstance(source, str) else source
        self._owns_source = isinstance(source, str)
        self._queue: collections.deque[TrackerFrame] = collections.deque(maxlen=QUEUE_FRAMES)
        self._queue_lock = threading.Lock()
        self._listening = False
        self._last_time = -np.inf
        self._last_buttons: frozenset[str] = frozenset()
        self._current: str | None = self.steps[0].name
        self._recording: _Recording | None = None
        self._pending_trigger = False
        self._frame_dt: list[float] = []
        self.message = "not started"
        self.calibration: UserCalibration | None = None
        self.started = False
        self._resume()

    # -------------------------------------------------------------------- source

    @property
    def source(self) -> object | None:
        return self._source

    def start(self) -> None:
        """Open the source (a spec is opened here) and start listening; shows the first step
        still to do."""
        if self.started:
            return
        if self._source is None:
            from ..devices import open_source

            assert self._spec is not None
            self._source = open_source(self._spec)
        else:
            self._source.open()
        add = getattr(self._source, "add_listener", None)
        if callable(add):
            add(self._on_frame)
            self._listening = True
        self.started = True
        current = self._current
        if current is None or self._states[current].status not in (StepStatus.TODO,
                                                                   StepStatus.REDO):
            current = self._next_todo(None)
        self._show(current, cue=True)
        self.message = self._instruction_line()

    def close(self) -> None:
        """Stop listening (a capture under way is dropped, nothing stored for it) and close a
        source the session opened."""
        if self._recording is not None:
            log.info("capture of '%s' dropped: the session closed", self._recording.step.name)
            self._recording = None
        if self._source is not None:
            remove = getattr(self._source, "remove_listener", None)
            if self._listening and callable(remove):
                remove(self._on_frame)
            self._listening = False
            if self._owns_source:
                self._source.close()
                self._source = None
        self.started = False

    def __enter__(self) -> CaptureSession:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _on_frame(self, frame: TrackerFrame) -> None:
        # Called on the source's thread: only hand the frame over.
        with self._queue_lock:
            self._queue.append(frame)

    def _new_frames(self) -> list[TrackerFrame]:
        assert self._source is not None
        if self._listening:
            self._source.poll()  # a source that works inside poll() publishes here
            with self._queue_lock:
                frames = list(self._queue)
                self._queue.clear()
        else:
            frame = self._source.poll()
            frames = [] if frame is None else [frame]
        out = []
        for frame in frames:
            if frame.time <= self._last_time:
                continue  # poll() hands the same newest frame over again
            if np.isfinite(self._last_time):
                self._frame_dt.append(frame.time - self._last_time)
                del self._frame_dt[:-200]
            self._last_time = frame.time
            out.append(frame)
        return out

    # ------------------------------------------------------------------- steps

    def _state(self, name: str | None) -> StepState:
        if name is None or name not in self._states:
            raise KeyError(f"'{name}' is not a step of this session; expected one of "
                           f"{list(self._states)[:4]}... ({len(self._states)} steps)")
        return self._states[name]

    def state(self, name: str) -> StepState:
        """Where step ``name`` stands; KeyError for a name the session does not have."""
        return self._state(name)

    @property
    def states(self) -> tuple[StepState, ...]:
        """Every step, in the order shown."""
        return tuple(self._states[s.name] for s in self.steps)

    @property
    def current(self) -> CalibrationStep | None:
        """The step shown now (the next capture is of this step); None when every step is
        captured or skipped."""
        return None if self._current is None else self._states[self._current].step

    @property
    def complete(self) -> bool:
        """Whether nothing is left to capture: every step captured or skipped, none waiting to
        be redone (optional steps may also be left to do)."""
        return all(st.status in (StepStatus.CAPTURED, StepStatus.OK, StepStatus.SKIPPED) or
                   (st.step.optional and st.status is StepStatus.TODO)
                   for st in self._states.values())

    @property
    def recording(self) -> bool:
        return self._recording is not None

    @property
    def progress(self) -> CaptureProgress | None:
        """The capture under way (counting down or recording), None when idle."""
        rec = self._recording
        if rec is None:
            return None
        step = rec.step
        if rec.started_at is not None and not rec.frames:
            left = self.settings.countdown if np.isnan(rec.started_at) else \
                max(0.0, rec.started_at - self._last_time)
            return CaptureProgress(step, Phase.COUNTDOWN, 0, self.settings.target_frames(step),
                                   0.0, rec.needed_spread, left)
        return CaptureProgress(step, Phase.RECORDING, len(rec.frames),
                               self.settings.target_frames(step),
                               rec.spread_deg, rec.needed_spread)

    def select(self, name: str) -> None:
        """Show step ``name``: the next capture is of it. Not while a capture is under way."""
        self._state(name)
        if self._recording is not None:
            raise RuntimeError(f"a capture of '{self._recording.step.name}' is under way; "
                               "cancel it or let it finish before choosing another step")
        self._show(name, cue=True)

    def redo(self, name: str) -> None:
        """Mark step ``name`` to be captured again and show it; its stored capture stays until
        the new one replaces it (then it is kept in ``calibration/superseded/``)."""
        self.select(name)
        st = self._states[name]
        reason = st.reason if st.status is StepStatus.REDO else "marked to redo"
        self._states[name] = StepState(st.step, StepStatus.REDO, reason, st.path, st.frames)
        self.message = self._instruction_line()

    def skip(self, name: str | None = None) -> None:
        """Leave step ``name`` (default: the current one) out and show the next step to do. A
        skipped step keeps any capture it had on disk (the computation still uses it) but is
        not asked for again; the profile lists what it could not measure without it."""
        name = self._current if name is None else name
        if name is None:
            return
        st = self._state(name)
        if self._recording is not None and self._recording.step.name == name:
            self.cancel()
        self._states[name] = StepState(st.step, StepStatus.SKIPPED, "skipped", st.path,
                                       st.frames)
        if self._current == name:
            self._show(self._next_todo(name))
        self.message = self._instruction_line()

    def _next_todo(self, after: str | None) -> str | None:
        """The first step to do (or redo) after ``after`` in the order shown, wrapping
        around; None when there is none."""
        names = [s.name for s in self.steps]
        start = 0 if after is None else names.index(after) + 1
        for name in names[start:] + names[:start]:
            if self._states[name].status in (StepStatus.TODO, StepStatus.REDO):
                return name
        return None

    def _show(self, name: str | None, cue: bool = False) -> None:
        """Show step ``name``; a source that follows instructions is told when it changes (or
        with ``cue``, again: after a capture to redo)."""
        changed = name != self._current
        self._current = name
        tell = getattr(self._source, "cue", None)
        if name is not None and callable(tell) and self.started and (changed or cue):
            tell(name)
        self.message = self._instruction_line()

    def _instruction_line(self) -> str:
        step = self.current
        if step is None:
            return ("Every step is captured or skipped: compute the profile" if self.complete
                    else "No step left to capture: redo the steps you need")
        return step.instruction

    # ---------------------------------------------------------------- captures

    def trigger(self) -> None:
        """Start a capture of the current step (the panel button, a key); during a motion,
        stop it. A trigger while a touch or hold records is ignored."""
        self._pending_trigger = True

    def cancel(self) -> None:
        """Drop the capture under way; nothing is stored and the step keeps what it had."""
        if self._recording is not None:
            log.info("capture of '%s' cancelled", self._recording.step.name)
            self._recording = None
        self._pending_trigger = False
        self.message = self._instruction_line()

    def tick(self) -> bool:
        """Take the frames that came since the last tick and act on them: start a capture on a
        trigger, record, stop a capture that has what it needs and store it. Returns whether
        anything the panel shows changed. Never blocks."""
        if not self.started:
            raise RuntimeError("start() the session before ticking it")
        frames = self._new_frames()
        changed = False
        if self._pending_trigger:
            self._pending_trigger = False
            # The countdown runs from the newest frame seen (from the first to come, if none).
            seen = self._last_time if np.isfinite(self._last_time) else None
            changed |= self._on_trigger(frames[0].time if frames else seen)
        for frame in frames:
            pressed = frame.buttons & set(self.settings.trigger_buttons)
            if pressed - self._last_buttons and not frame.stale:
                changed |= self._on_trigger(frame.time)
            self._last_buttons = frozenset(pressed)
            if self._recording is not None:
                changed |= self._record(frame)
        if frames and self._recording is not None:
            changed = True
        return changed

    def _on_trigger(self, time: float | None) -> bool:
        rec = self._recording
        if rec is not None:
            if rec.step.kind == "motion" and rec.frames:
                self._finish("stopped by the trigger")
                return True
            return False
        if self._current is None:
            self.message = "No step to capture: select one to redo"
            return True
        step = self._states[self._current].step
        start = None if self.settings.countdown <= 0 else \
            (np.nan if time is None else time + self.settings.countdown)
        needed = step.min_spread_deg + (self.settings.spread_margin_deg
                                        if step.kind == "motion" else 0.0)
        self._recording = _Recording(step, start, needed_spread=needed)
        self.message = f"Capturing '{step.name}': {step.instruction}"
        log.info("capture of '%s' started", step.name)
        return True

    def _record(self, frame: TrackerFrame) -> bool:
        rec = self._recording
        assert rec is not None
        if rec.started_at is not None and np.isnan(rec.started_at):
            rec.started_at = frame.time + self.settings.countdown
        if rec.started_at is not None and frame.time < rec.started_at:
            return False  # still counting down
        if frame.stale:
            return False  # the device went quiet: such frames carry nothing
        rec.frames.append(frame)
        step = rec.step
        n = len(rec.frames)
        target = self.settings.target_frames(step)
        if step.kind != "motion":
            if n >= target:
                self._finish()
            return True
        if n % SPREAD_EVERY == 0 or n >= target:
            rec.spread_deg = motion_spread_deg(step, rec.frames)
        if n >= target and rec.spread_deg >= rec.needed_spread:
            self._finish()
        elif frame.time - rec.frames[0].time >= self.settings.motion_timeout:
            self._finish(f"stopped after {self.settings.motion_timeout:.0f} s")
        return True

    def _rate(self) -> float:
        if not self._frame_dt:
            return 90.0
        dt = float(np.median(self._frame_dt))
        return float(np.clip(round(1.0 / dt, 3), 1.0, 10000.0)) if dt > 0 else 90.0

    def _finish(self, why: str = "") -> None:
        rec = self._recording
        assert rec is not None
        self._recording = None
        step = rec.step
        header = capture_header(rec.frames, self._rate(), {"performer": self.performer})
        path = store_capture(self.session_dir, step.name, header, rec.frames)
        problem = check_capture(step, rec.frames, rec.spread_deg)
        if problem is None:
            status, reason = StepStatus.CAPTURED, ""
        else:
            status, reason = StepStatus.REDO, problem + (f" ({why})" if why else "")
        self._states[step.name] = StepState(step, status, reason, path, len(rec.frames))
        self.calibration = None  # a profile computed before this capture is out of date
        log.info("capture of '%s': %d frames stored in %s%s", step.name, len(rec.frames), path,
                 f"; {reason}" if reason else "")
        if status is StepStatus.REDO:
            self._show(step.name, cue=True)
            self.message = f"'{step.name}' must be redone: {reason}"
            return
        self._show(self._next_todo(step.name))
        self.message = f"'{step.name}' captured. " + self._instruction_line()

    # ------------------------------------------------------------- the profile

    def compute_profile(self) -> UserCalibration:
        """Compute the profile from every capture stored in the folder (:func:`..calibration.
        user.calibrate_session`) and set each step's status from its verdict: ok, or redo with
        the reason. Steps not captured stay to do (or skipped)."""
        result = calibrate_session(self.session_dir, self.performer)
        for spec in self.steps:
            st = self._states[spec.name]
            verdict = result.steps.get(spec.name, "")
            stored = capture_path(self.session_dir, spec.name).exists()
            if not stored:
                continue  # to do or skipped: nothing to judge
            if verdict == "ok":
                self._states[spec.name] = StepState(spec, StepStatus.OK, "", st.path, st.frames)
            elif verdict.endswith(": not used") or not verdict:
                self._states[spec.name] = StepState(spec, StepStatus.CAPTURED,
                                                    "not used by the computation", st.path,
                                                    st.frames)
            elif st.status is not StepStatus.SKIPPED:
                self._states[spec.name] = StepState(spec, StepStatus.REDO,
                                                    _reason(spec.name, verdict), st.path,
                                                    st.frames)
        self.calibration = result
        bad = [st.name for st in self.states if st.status is StepStatus.REDO]
        self.message = (f"Profile computed: {len(bad)} step(s) to redo ({', '.join(bad[:4])}"
                        f"{', ...' if len(bad) > 4 else ''})" if bad else
                        "Profile computed: every captured step is ok")
        if bad and self._current is None:
            self._show(bad[0])
        return result

    def save_profile(self, path: str | os.PathLike[str]) -> Path:
        """Write the computed profile (JSON); RuntimeError before :meth:`compute_profile`."""
        if self.calibration is None:
            raise RuntimeError("no profile to save: compute the profile first (it is out of "
                               "date after every new capture)")
        target = Path(path).expanduser()
        target.parent.mkdir(parents=True, exist_ok=True)
        save_profile(self.calibration.profile, target)
        log.info("user profile saved to %s", target)
        return target

    # ------------------------------------------------------------------ resume

    def _resume(self) -> None:
        if not calibration_dir(self.session_dir).is_dir():
            return
        try:
            loaded = load_session_captures(self.session_dir)
        except CaptureError:
            return
        for name, capture in loaded.captures.items():
            if name in self._states:
                st = self._states[name]
                self._states[name] = StepState(st.step, StepStatus.CAPTURED, "", capture.path,
                                               len(capture))
        for file_name, why in loaded.unreadable.items():
            name = file_name.split(".")[0]
            if name in self._states:
                st = self._states[name]
                self._states[name] = StepState(st.step, StepStatus.REDO, why, None, 0)
        if loaded.captures:
            log.info("resumed %d captures from %s", len(loaded.captures), self.session_dir)
        self._current = self._next_todo(None)


def _reason(name: str, verdict: str) -> str:
    """The fit's message without the step's own name in front (the panel shows it on the
    step)."""
    prefix = f"step '{name}': "
    return verdict[len(prefix):] if verdict.startswith(prefix) else verdict


def load_profile(path: str | os.PathLike[str]) -> UserProfile:
    """A saved user profile (a clear ProfileError naming the field for a bad file)."""
    return load_user_profile(Path(path).expanduser())
