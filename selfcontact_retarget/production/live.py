"""A live retargeting session: poll a source, solve the newest frame, write the pose (bpy-free).

The modal operator in ``blender/live_ops.py`` is a thin shell that calls :meth:`LiveSession.tick`
on every timer event; headless tests call it directly, frame by frame (a bpy module has no
event loop). The pose writer is injected: Blender's writes the rig's bases in one
``foreach_set``, a test's keeps them.

A tick does nothing when the source has no new frame (the same time as the last one solved), so
a timer faster than the trackers costs nothing. The raw stream can be recorded to a take as it
arrives (every frame the source publishes), and the solved poses kept for an action at the end.
"""

from __future__ import annotations

import logging
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from ..core.formats.frame import TrackerFrame
from ..core.retarget.solver import AvatarFrames, RetargetSolver

log = logging.getLogger(__name__)

Array = NDArray[np.float64]

PoseWriter = Callable[[Array, Array], None]
"""Receives the local rotations (B, 4) (w, x, y, z) and the root location (3,) of a tick."""

RATE_WINDOW = 90
"""Ticks over which the frame rate and the solve time are averaged."""


@dataclass(frozen=True)
class LiveStatus:
    """What the panel shows: the source's status line, ticks that solved a frame, the mean
    solve and write times (ms) and the frame rate (Hz) over the last ``RATE_WINDOW`` solved
    ticks, and frames recorded."""

    source: str
    frames: int
    solve_ms: float
    write_ms: float
    rate_hz: float
    recorded: int

    @property
    def text(self) -> str:
        return (f"{self.frames} frames, solve {self.solve_ms:.2f} ms, write "
                f"{self.write_ms:.2f} ms, {self.rate_hz:.1f} Hz")


class LiveSession:
    """Retargets ``source`` (a device-layer source, or None when frames are handed to
    :meth:`tick`) with ``solver`` and hands each pose to ``writer``.

    ``record_take``: a path to record the raw stream to (a new file; never overwritten);
    ``keep_result``: keep every solved pose, for :meth:`result` (an action at the end)."""

    def __init__(self, solver: RetargetSolver, source: object | None, writer: PoseWriter,
                 record_take: str | Path | None = None, keep_result: bool = False,
                 clock: Callable[[], float] = time.perf_counter) -> None:
        self.solver = solver
        self.source = source
        self.writer = writer
        self.clock = clock
        self.keep_result = keep_result
        self._record_path = None if record_take is None else Path(record_take)
        if self._record_path is not None and source is None:
            raise ValueError("recording a take needs a source to record from; got frames "
                             "handed to tick() (source None)")
        if self._record_path is not None and self._record_path.exists():
            raise FileExistsError(f"take file {self._record_path} already exists; takes are "
                                  "never overwritten, choose a new name")
        self._recorder = None
        self._last_time: float | None = None
        self._solve: deque[float] = deque(maxlen=RATE_WINDOW)
        self._write: deque[float] = deque(maxlen=RATE_WINDOW)
        self._stamps: deque[float] = deque(maxlen=RATE_WINDOW)
        self._times: list[float] = []
        self._quats: list[Array] = []
        self._roots: list[Array] = []
        self.frames = 0
        self.running = False

    def start(self) -> None:
        """Open the source (and the recorder) and forget any previous state."""
        self.solver.reset()
        if self.source is not None:
            if self._record_path is not None:
                from ..devices.recorder import Recorder

                # listening before the source opens, so its first frames are recorded too
                self._recorder = Recorder(self.source, self._record_path).start()  # type: ignore[arg-type]
            self.source.open()  # type: ignore[attr-defined]
        self.running = True

    def tick(self, frame: TrackerFrame | None = None) -> bool:
        """Solve ``frame`` (or the source's newest) and write the pose; returns whether a
        pose was written."""
        if frame is None:
            if self.source is None:
                return False
            frame = self.source.poll()  # type: ignore[attr-defined]
            if frame is None:
                return False
        if self._last_time is not None and frame.time == self._last_time:
            return False
        self._last_time = frame.time
        t0 = self.clock()
        quats, root = self.solver.step(frame)
        t1 = self.clock()
        self.writer(quats, root)
        t2 = self.clock()
        self._solve.append(t1 - t0)
        self._write.append(t2 - t1)
        self._stamps.append(t2)
        self.frames += 1
        if self.keep_result:
            self._times.append(float(frame.time))
            self._quats.append(np.array(quats))
            self._roots.append(np.array(root))
        return True

    def stop(self) -> None:
        """Stop recording and close the source (the written pose stays)."""
        if self._recorder is not None:
            written = self._recorder.stop()
            log.info("recorded %d frames to %s", written, self._record_path)
            self._recorder = None
        if self.source is not None:
            self.source.close()  # type: ignore[attr-defined]
        self.running = False

    @property
    def recorded(self) -> int:
        return 0 if self._recorder is None else self._recorder.written

    @property
    def status(self) -> LiveStatus:
        source = "no source" if self.source is None else \
            str(self.source.status)  # type: ignore[attr-defined]
        solve = 1000.0 * float(np.mean(self._solve)) if self._solve else 0.0
        write = 1000.0 * float(np.mean(self._write)) if self._write else 0.0
        rate = 0.0
        if len(self._stamps) >= 2 and self._stamps[-1] > self._stamps[0]:
            rate = (len(self._stamps) - 1) / (self._stamps[-1] - self._stamps[0])
        return LiveStatus(source, self.frames, solve, write, rate, self.recorded)

    def result(self) -> AvatarFrames:
        """The poses solved so far (kept with ``keep_result``), as a take's solve gives."""
        b = len(self.solver.bone_names)
        if not self._times:
            return AvatarFrames(self.solver.bone_names, np.zeros(0), np.zeros((0, b, 4)),
                                np.zeros((0, 3)), np.zeros(0, dtype=bool))
        return AvatarFrames(self.solver.bone_names, np.array(self._times),
                            np.stack(self._quats), np.stack(self._roots),
                            np.zeros(len(self._times), dtype=bool))
