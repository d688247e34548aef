"""A mocap clip as skeleton frames: what every clip reader gives and every consumer reads.

:class:`SkeletonClip` holds, per frame, the world rotation and position of every joint of the
source skeleton, already in the project's axes and units (Z up, metres; DESIGN section 4):
readers convert where they read (``clip_files.read_clip`` picks the reader by suffix).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

log = logging.getLogger(__name__)

Array = NDArray[np.float64]

Y_UP_TO_Z_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
"""BVH and ASF/AMC files are Y up, facing +Z; the project is Z up, facing -Y:
(x, y, z) -> (x, -z, y)."""

MIN_FRAME_TIME = 1e-4
MAX_FRAME_TIME = 1.0
"""Seconds per frame a clip may have (10,000 down to 1 frame a second)."""

MAX_JOINTS = 1000
"""Joints a clip's skeleton may have (the largest production rigs have a few hundred)."""

UNIT_SCALES = {"m": 1.0, "dm": 0.1, "in": 0.0254, "cm": 0.01, "mm": 0.001}
"""Metres per file unit of the units a clip may be written in."""

STANDING_EXTENT = 1.5
"""Metres: about how far a standing adult's joints spread vertically (ankle to skull base),
against which a file without stated units is measured."""


class ClipError(ValueError):
    """A clip file that cannot be read; the message names the file and what is wrong."""


@dataclass(frozen=True, eq=False)
class SkeletonClip:
    """F frames of a J-joint source skeleton, Z up, metres: ``names`` (J,), ``parents`` (J,)
    (-1 for the root; parents come before their children), ``rotations`` (F, J, 3, 3) each
    joint's world rotation (any frame carried rigidly by its bone), ``positions`` (F, J, 3)
    each joint's head, ``ends`` (F, J, 3) where a joint's bone ends when it has no child (an
    end site; NaN where unknown or where it has a child), ``frame_time`` seconds, ``source``
    the file (for messages) and ``units`` the file's length unit."""

    names: tuple[str, ...]
    parents: tuple[int, ...]
    rotations: Array
    positions: Array
    ends: Array
    frame_time: float
    source: str
    units: str = "m"

    def __len__(self) -> int:
        return int(self.positions.shape[0])

    @property
    def rate(self) -> float:
        return 1.0 / self.frame_time

    def first_child(self, joint: int) -> int | None:
        for k, p in enumerate(self.parents):
            if p == joint:
                return k
        return None

    def tail(self, joint: int) -> Array:
        """Where the joint's bone ends (F, 3): its first child's head, else its end site;
        :class:`ClipError` when it has neither."""
        child = self.first_child(joint)
        if child is not None:
            return self.positions[:, child]
        end = self.ends[:, joint]
        if np.all(np.isfinite(end)):
            return end
        raise ClipError(f"{self.source}: joint '{self.names[joint]}' has no child or end site "
                        "to aim at")

    def frames(self, start: int, stop: int) -> SkeletonClip:
        """Frames ``start`` to ``stop`` (exclusive)."""
        return SkeletonClip(self.names, self.parents, self.rotations[start:stop],
                            self.positions[start:stop], self.ends[start:stop], self.frame_time,
                            self.source, self.units)


def check_frame_time(frame_time: float, where: str,
                     error: type[ClipError] = ClipError) -> float:
    """``frame_time`` seconds if within :data:`MIN_FRAME_TIME`..:data:`MAX_FRAME_TIME`, else
    ``error`` naming ``where``."""
    if not (np.isfinite(frame_time) and MIN_FRAME_TIME <= frame_time <= MAX_FRAME_TIME):
        raise error(f"{where}: frame time {frame_time!r} s; expected {MIN_FRAME_TIME} to "
                        f"{MAX_FRAME_TIME} s a frame (1 to 10,000 frames a second)")
    return float(frame_time)


def check_finite(values: Array, where: str, what: str, columns: list[str] | None = None,
                 error: type[ClipError] = ClipError) -> None:
    """``error`` naming the first frame (and column) of ``values`` (F, C) that is not
    finite."""
    bad = ~np.isfinite(values)
    if bad.any():
        frame, column = np.argwhere(bad.reshape(len(values), -1))[0]
        name = f" ({columns[column]})" if columns is not None else ""
        value = float(values.reshape(len(values), -1)[frame, column])
        raise error(f"{where}: {what} of frame {frame} column {column}{name} is {value}; "
                    "expected a finite number")


def guess_units(positions: Array, where: str) -> str:
    """The unit of a clip without stated units, from its first frame's joints (J, 3) in file
    units, Y up: the one that makes their vertical spread nearest a standing body's."""
    extent = float(np.ptp(positions[:, 1])) if len(positions) else 0.0
    if not (np.isfinite(extent) and extent > 0):
        raise ClipError(f"{where}: the skeleton has no height in its first frame; cannot tell "
                        "its units")
    unit = min(UNIT_SCALES, key=lambda u: abs(np.log(extent * UNIT_SCALES[u]
                                                     / STANDING_EXTENT)))
    log.info("%s: joints spread %.4g units vertically; read as %s", where, extent, unit)
    return unit
