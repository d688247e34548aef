"""What a guided calibration session shows and is set up with: each step's status, the
session's phase and settings, and the progress of the capture under way."""

from __future__ import annotations

import enum
import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from ..core.formats.frame import TrackerFrame
from ..core.model.calibration_steps import CalibrationStep

log = logging.getLogger(__name__)

Array = NDArray[np.float64]

DEFAULT_TRIGGER_BUTTONS: tuple[str, ...] = ("calibrate_l", "calibrate_r", "a_l", "a_r")
"""Glove and controller buttons that start (or, during a motion, stop) a capture: the gloves'
calibrate button and the controllers' A button."""

MOTION_PAIRS: dict[str, tuple[str, str]] = {
    "elbow_flex": ("upperarm", "hand"),
    "knee_flex": ("thigh", "foot"),
    "shoulder_swing": ("root", "upperarm"),
    "hip_swing": ("root", "thigh"),
}
"""Per motion step (name without side): the tracker held still and the tracker that turns
relative to it; their relative rotation's spread is what the fits need (the same measure
:mod:`.user` refuses a motion by)."""

SPREAD_EVERY = 10
"""Frames between two updates of a motion's angular spread while it records."""

QUEUE_FRAMES = 16384
"""Frames the session holds between two ticks (three minutes at 90 Hz); older ones are dropped
when nothing ticks it for longer."""


class StepStatus(enum.Enum):
    TODO = "to do"
    CAPTURED = "captured"
    OK = "ok"
    REDO = "redo"
    SKIPPED = "skipped"


class Phase(enum.Enum):
    IDLE = "idle"
    COUNTDOWN = "countdown"
    RECORDING = "recording"


@dataclass(frozen=True)
class SessionSettings:
    """How captures start and end. ``trigger_buttons``: frame buttons that start a capture
    (pressed, not held); ``countdown``: seconds between the trigger and the first recorded frame
    (time for a performer who pressed a button to get into position); ``motion_timeout``:
    seconds a motion may record before it stops without enough spread; ``spread_margin_deg``:
    degrees a motion turns beyond its step's minimum before it stops, and
    ``motion_frames_factor``: how many times its step's ``min_frames`` it records at least (the
    fits trim outliers in a second pass, so a motion that only just reaches the minimum can
    fall short of it after, and a swing's centre of rotation comes out centimetres better from
    a third more frames)."""

    trigger_buttons: tuple[str, ...] = DEFAULT_TRIGGER_BUTTONS
    countdown: float = 0.0
    motion_timeout: float = 30.0
    spread_margin_deg: float = 10.0
    motion_frames_factor: float = 4.0 / 3.0

    def __post_init__(self) -> None:
        if not (np.isfinite(self.countdown) and self.countdown >= 0):
            raise ValueError(f"countdown must be >= 0 seconds, got {self.countdown}")
        if not (np.isfinite(self.motion_timeout) and self.motion_timeout > 0):
            raise ValueError(f"motion_timeout must be > 0 seconds, got {self.motion_timeout}")
        if not (np.isfinite(self.spread_margin_deg) and self.spread_margin_deg >= 0):
            raise ValueError(f"spread_margin_deg must be >= 0, got {self.spread_margin_deg}")
        if not (np.isfinite(self.motion_frames_factor) and self.motion_frames_factor >= 1):
            raise ValueError(f"motion_frames_factor must be >= 1, got "
                             f"{self.motion_frames_factor}")

    def target_frames(self, step: CalibrationStep) -> int:
        """The frames a capture of ``step`` records (a motion: at least this many)."""
        if step.kind != "motion":
            return step.min_frames
        return int(np.ceil(step.min_frames * self.motion_frames_factor - 1e-9))
        object.__setattr__(self, "trigger_buttons", tuple(self.trigger_buttons))


@dataclass(frozen=True)
class StepState:
    """Where one step stands: its status, why (for redo, the fit's or the check's reason), the
    stored capture and how many frames it holds."""

    step: CalibrationStep
    status: StepStatus = StepStatus.TODO
    reason: str = ""
    path: Path | None = None
    frames: int = 0

    @property
    def name(self) -> str:
        return self.step.name


@dataclass(frozen=True)
class CaptureProgress:
    """A capture under way: frames recorded against the frames it needs, and for a motion the
    angular spread so far against the spread it needs (degrees); ``countdown`` the seconds left
    before recording starts."""

    step: CalibrationStep
    phase: Phase
    frames: int
    min_frames: int
    spread_deg: float = 0.0
    min_spread_deg: float = 0.0
    countdown: float = 0.0

    @property
    def fraction(self) -> float:
        """How far the capture is, 0..1 (the lagging one of frames and spread)."""
        if self.phase is Phase.COUNTDOWN:
            return 0.0
        done = min(1.0, self.frames / max(1, self.min_frames))
        if self.min_spread_deg > 0:
            done = min(done, self.spread_deg / self.min_spread_deg)
        return max(0.0, done)

    @property
    def text(self) -> str:
        if self.phase is Phase.COUNTDOWN:
            return f"{self.step.name}: get ready, recording in {self.countdown:.1f} s"
        parts = [f"{self.step.name}: {self.frames}/{self.min_frames} frames"]
        if self.min_spread_deg > 0:
            parts.append(f"{self.spread_deg:.0f}/{self.min_spread_deg:.0f} degrees")
        return ", ".join(parts)


@dataclass
class _Recording:
    step: CalibrationStep
    started_at: float | None  # frame time recording starts (None: the next frame)
    frames: list[TrackerFrame] = field(default_factory=list)
    spread_deg: float = 0.0
    needed_spread: float = 0.0


