"""Raw calibration captures, stored before anything is computed (Appendix B).

Every calibration step is a named capture: the tracker poses, fingertip markers and glove curls
recorded while the performer holds a touch or moves a joint. A capture is written to
``SESSION/calibration/<step>.take`` (a take file, ``metadata["step"] = <step>``) the moment it is
taken, frame by frame, so a crash or a bad computation never loses it. Computing the profile is a
separate, repeatable pass over whatever captures the folder holds, in any order they were taken.

Redoing a step keeps the earlier capture: it is moved to ``calibration/superseded/`` with a
numbered name before the new one is written.
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from ..core.formats.frame import TrackerFrame
from ..core.formats.take import Take, TakeError, TakeHeader, TakeWriter, read_take
from ..core.geometry import transforms

log = logging.getLogger(__name__)

Array = NDArray[np.float64]

CALIBRATION_FOLDER = "calibration"
SUPERSEDED_FOLDER = "superseded"
TAKE_SUFFIX = ".take"


class CaptureError(ValueError):
    """A capture that cannot be read or used; the message names the step (``step``, when
    known)."""

    def __init__(self, message: str, step: str | None = None) -> None:
        super().__init__(message)
        self.step = step


@dataclass(frozen=True, eq=False)
class Capture:
    """One stored calibration capture: its step name, the take and the file it came from.

    Accessors return arrays over the capture's F frames, NaN where the tracker or marker was not
    valid, so fits can refuse NaN samples with a message naming the step."""

    step: str
    take: Take
    path: Path | None = None

    def __len__(self) -> int:
        return len(self.take)

    @property
    def roles(self) -> tuple[str, ...]:
        return self.take.header.roles

    @property
    def markers(self) -> tuple[str, ...]:
        return self.take.header.markers

    def has_role(self, role: str) -> bool:
        return role in self.take.header.roles

    def world_from_tracker(self, role: str) -> Array:
        """World-from-tracker frames (F, 4, 4) of ``role``; NaN in frames where it was
        invalid. ``CaptureError`` if the capture has no such role."""
        if role not in self.take.header.roles:
            raise CaptureError(f"capture '{self.step}' has no tracker '{role}' (it recorded "
                               f"{list(self.take.header.roles)}); redo it with that tracker on",
                               self.step)
        r = self.take.header.roles.index(role)
        frames = self.take.poses[:, r].copy()
        frames[~self.take.pose_valid[:, r]] = np.nan
        return frames

    def marker_world(self, marker: str) -> Array:
        """World positions (F, 3) of ``marker``; NaN where it was not seen."""
        if marker not in self.take.header.markers:
            raise CaptureError(f"capture '{self.step}' has no marker '{marker}' (it recorded "
                               f"{list(self.take.header.markers)}); redo it wearing that "
                               "glove", self.step)
        m = self.take.header.markers.index(marker)
        points = self.take.markers[:, m].copy()
        points[~self.take.marker_valid[:, m]] = np.nan
        return points

    def points_in_tracker(self, role: str, world_points: Array) -> Array:
        """``world_points`` (F, 3) expressed in the frame of tracker ``role`` at each frame."""
        inverse = transforms.rigid_inverse(self.world_from_tracker(role))
        return transforms.transform_points(inverse, world_points)

    def marker_in_tracker(self, marker: str, role: str) -> Array:
        """Positions (F, 3) of ``marker`` in the frame of tracker ``role``, per frame."""
        return self.points_in_tracker(role, self.marker_world(marker))

    def tracker_in_tracker(self, role: str, reference: str) -> Array:
        """Frames (F, 4, 4) of tracker ``role`` in the frame of tracker ``reference``."""
        inverse = transforms.rigid_inverse(self.world_from_tracker(reference))
        return inverse @ self.world_from_tracker(role)

    def curl_values(self, channel: str) -> Array:
        """Raw curl readings (F,) of glove ``channel``; NaN where the glove gave none."""
        if channel not in self.take.header.curls:
            raise CaptureError(f"capture '{self.step}' has no glove channel '{channel}' (it "
                               f"recorded {list(self.take.header.curls)})", self.step)
        return self.take.curls[:, self.take.header.curls.index(channel)].copy()


# ------------------------------------------------------------------------------- storing


def calibration_dir(session_dir: str | os.PathLike[str]) -> Path:
    """The folder of a session that holds its captures."""
    return Path(session_dir) / CALIBRATION_FOLDER


def capture_path(session_dir: str | os.PathLike[str], step: str) -> Path:
    """Where the capture of ``step`` is stored."""
    _check_step_name(step)
    return calibration_dir(session_dir) / f"{step}{TAKE_SUFFIX}"


def _check_step_name(step: str) -> None:
    if not step or not all(c.isalnum() or c == "_" for c in step):
        raise CaptureError(f"a calibration step name is letters, digits and '_', got {step!r}")


def _set_aside(path: Path) -> Path | None:
    """Move an existing capture to the superseded folder under a numbered name; returns where
    it went (None when there was nothing to move)."""
    if not path.exists():
        return None
    folder = path.parent / SUPERSEDED_FOLDER
    folder.mkdir(exist_ok=True)
    k = 1
    while (folder / f"{path.stem}.{k}{TAKE_SUFFIX}").exists():
        k += 1
    target = folder / f"{path.stem}.{k}{TAKE_SUFFIX}"
    os.replace(path, target)
    log.info("earlier capture of '%s' kept as %s", path.stem, target)
    return target


def _capture_header(step: str, header: TakeHeader) -> TakeHeader:
    metadata = dict(header.metadata)
    metadata["step"] = step
    metadata.setdefault("captured_at", time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()))
    return TakeHeader(roles=header.roles, markers=header.markers, curls=header.curls,
                      splays=header.splays, buttons=header.buttons, rate=header.rate,
                      metadata=metadata)


def open_capture(session_dir: str | os.PathLike[str], step: str,
                 header: TakeHeader) -> TakeWriter:
    """A writer for a live capture of ``step``: each appended frame is on disk at once. An
    earlier capture of the same step is moved aside first (never overwritten). Use it as a
    context manager and close it when the capture ends."""
    path = capture_path(session_dir, step)
    path.parent.mkdir(parents=True, exist_ok=True)
    _set_aside(path)
    return TakeWriter(path, _capture_header(step, header))


def store_capture(session_dir: str | os.PathLike[str], step: str, header: TakeHeader,
                  frames: Iterable[TrackerFrame]) -> Path:
    """Write a whole capture of ``step`` (frames already recorded); returns its path."""
    with open_capture(session_dir, step, header) as writer:
        for frame in frames:
            writer.append(frame)
        count = writer.frame_count
        path = writer.path
    log.info("stored capture '%s' (%d frames) in %s", step, count, path)
    return path


# ------------------------------------------------------------------------------- loading


def load_capture(path: str | os.PathLike[str]) -> Capture:
    """Read one capture file; its step is ``metadata["step"]`` (the file name when absent).
    ``CaptureError`` if it is not a readable take or its step disagrees with its name."""
    p = Path(path)
    try:
        take = read_take(p)
    except (TakeError, OSError) as exc:
        raise CaptureError(f"capture '{p.stem}' in {p} cannot be read: {exc}; redo the step") \
            from exc
    step = str(take.header.metadata.get("step", p.stem))
    if step != p.stem:
        raise CaptureError(f"capture file {p} says it holds step '{step}', but its name says "
                           f"'{p.stem}'; rename the file to {step}{TAKE_SUFFIX} or redo the "
                           "step")
    for problem in take.problems:
        log.warning("capture '%s': %s", step, problem)
    return Capture(step, take, p)


@dataclass(frozen=True)
class LoadedCaptures:
    """The captures a session folder holds, by step, and the files that could not be read
    (file name -> why)."""

    captures: Mapping[str, Capture]
    unreadable: Mapping[str, str]

    def __contains__(self, step: object) -> bool:
        return step in self.captures

    def get(self, step: str) -> Capture | None:
        return self.captures.get(step)


def load_session_captures(session_dir: str | os.PathLike[str]) -> LoadedCaptures:
    """Every capture in ``SESSION/calibration/``, whatever order they were taken in. Files that
    cannot be read are listed, not raised, so the other steps still compute."""
    folder = calibration_dir(session_dir)
    if not folder.is_dir():
        raise CaptureError(f"{session_dir} has no '{CALIBRATION_FOLDER}' folder of captures; "
                           "expected SESSION/calibration/<step>.take files")
    captures: dict[str, Capture] = {}
    unreadable: dict[str, str] = {}
    for path in sorted(folder.glob(f"*{TAKE_SUFFIX}")):
        try:
            capture = load_capture(path)
        except CaptureError as exc:
            unreadable[path.name] = str(exc)
            continue
        captures[capture.step] = capture
    return LoadedCaptures(captures, unreadable)


def captures_from_takes(takes: Mapping[str, Take]) -> LoadedCaptures:
    """In-memory captures (step -> take), for callers that never wrote files."""
    return LoadedCaptures({step: Capture(step, take) for step, take in takes.items()}, {})
