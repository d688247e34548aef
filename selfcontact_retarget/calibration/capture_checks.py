"""Checks of one calibration capture before it is stored: its header, the trackers and
markers it needs, and the angular spread of a motion step."""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np
from numpy.typing import NDArray

from ..core.formats.frame import FINGER_CHANNELS, FINGERTIP_MARKERS, TRACKER_ROLES, TrackerFrame
from ..core.formats.take import TakeHeader
from ..core.geometry import transforms
from ..core.geometry.fitting import rotation_spread_deg
from ..core.model.calibration_steps import CalibrationStep
from .session_state import (
    MOTION_PAIRS,
)
from .user_steps import STILL_TOUCH_MM, usable_minimum

Array = NDArray[np.float64]

# ----------------------------------------------------------------- capture helpers


def capture_header(frames: Sequence[TrackerFrame], rate: float,
                   metadata: dict[str, object] | None = None) -> TakeHeader:
    """The take header of a capture: every role, marker and glove channel the frames carry
    (roles that were never valid are left out, so a calibration does not take an absent
    optional tracker for a lost one), in the project's canonical order."""
    roles: set[str] = set()
    markers: set[str] = set()
    curls: set[str] = set()
    splays: set[str] = set()
    buttons: set[str] = set()
    for frame in frames:
        roles.update(r for r, p in frame.poses.items() if p.valid)
        markers.update(frame.markers)
        curls.update(frame.curls)
        splays.update(frame.splays)
        buttons.update(frame.buttons)

    def ordered(found: set[str], canonical: Iterable[str]) -> tuple[str, ...]:
        canon = list(canonical)
        return tuple(sorted(found, key=lambda n: (canon.index(n) if n in canon else len(canon),
                                                  n)))

    return TakeHeader(roles=ordered(roles, TRACKER_ROLES),
                      markers=ordered(markers, FINGERTIP_MARKERS),
                      curls=ordered(curls, FINGER_CHANNELS), splays=ordered(splays,
                                                                             FINGER_CHANNELS),
                      buttons=tuple(sorted(buttons))[:64], rate=rate,
                      metadata=dict(metadata or {}))


def _poses(frames: Sequence[TrackerFrame], role: str) -> Array:
    """World frames (F, 4, 4) of ``role``; NaN where it was absent or invalid."""
    out = np.full((len(frames), 4, 4), np.nan)
    for i, frame in enumerate(frames):
        m = frame.valid_pose(role)
        if m is not None:
            out[i] = m
    return out


def _marker(frames: Sequence[TrackerFrame], name: str) -> Array:
    out = np.full((len(frames), 3), np.nan)
    for i, frame in enumerate(frames):
        mk = frame.markers.get(name)
        if mk is not None and mk.valid:
            out[i] = mk.position
    return out


def motion_pair(step: CalibrationStep) -> tuple[str, str] | None:
    """(still tracker, turning tracker) of a motion step, None for other steps."""
    if step.kind != "motion" or step.side is None:
        return None
    base = step.name[: -len(step.side) - 1]
    pair = MOTION_PAIRS.get(base)
    if pair is None:
        return None
    still, turning = pair
    return (still if still == "root" else f"{still}_{step.side}", f"{turning}_{step.side}")


def motion_spread_deg(step: CalibrationStep, frames: Sequence[TrackerFrame]) -> float:
    """The largest turn (degrees) between two of ``frames`` of the step's turning tracker
    relative to its still one (0 when either is never tracked or the step is no motion)."""
    pair = motion_pair(step)
    if pair is None:
        return 0.0
    still, turning = _poses(frames, pair[0]), _poses(frames, pair[1])
    good = np.all(np.isfinite(still.reshape(len(frames), -1)), axis=1) & \
        np.all(np.isfinite(turning.reshape(len(frames), -1)), axis=1)
    if good.sum() < 2:
        return 0.0
    relative = np.swapaxes(still[good, :3, :3], -1, -2) @ turning[good, :3, :3]
    return rotation_spread_deg(relative)


def check_capture(step: CalibrationStep, frames: Sequence[TrackerFrame],
                  spread_deg: float | None = None) -> str | None:
    """A quick look at a fresh capture before any fit: why it must be redone (too few frames,
    the step's tracker or toucher not tracked, a toucher that wandered, a motion that turned
    too little), or None when it looks usable. The fits say the rest when the profile is
    computed."""
    n = len(frames)
    if n < step.min_frames:
        return f"{n} frames; it needs at least {step.min_frames}"
    need = usable_minimum(step)
    frame_poses = _poses(frames, step.frame_role)
    tracked = np.all(np.isfinite(frame_poses.reshape(n, -1)), axis=1)
    if tracked.sum() < need:
        return (f"tracker '{step.frame_role}' was tracked in {int(tracked.sum())} of {n} "
                f"frames; it needs at least {need}")
    if step.kind == "motion":
        spread = motion_spread_deg(step, frames) if spread_deg is None else spread_deg
        if spread < step.min_spread_deg:
            return (f"the joint turned {spread:.0f} degrees; it needs at least "
                    f"{step.min_spread_deg:.0f} (move it through its whole range)")
        return None
    if step.kind != "touch" or step.toucher is None:
        return None
    if step.toucher.startswith("palm_"):
        # The palm's centre rides the hand tracker: the tracker stands in for it here.
        world = _poses(frames, f"hand_{step.toucher[-1]}")[:, :3, 3]
        what = f"tracker 'hand_{step.toucher[-1]}'"
    else:
        world = _marker(frames, step.toucher)
        what = f"marker '{step.toucher}'"
    local = transforms.transform_points(transforms.rigid_inverse(
        np.where(tracked[:, None, None], frame_poses, np.eye(4))), world)
    good = tracked & np.all(np.isfinite(local), axis=1)
    if good.sum() < need:
        return (f"the toucher ({what}) was seen in {int(good.sum())} of {n} frames; it needs "
                f"at least {need}")
    pts = local[good]
    rms = 1000.0 * float(np.sqrt(np.mean(np.sum((pts - pts.mean(0)) ** 2, axis=1))))
    if rms > STILL_TOUCH_MM:
        return (f"the toucher moved {rms:.0f} mm (RMS) during the touch; hold it still "
                f"(within {STILL_TOUCH_MM:.0f} mm)")
    return None


