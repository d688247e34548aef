"""Record any source to a take file while it streams.

::

    source = make_source("vmc://127.0.0.1:39539")      # made, not opened yet
    with Recorder(source, "session.take"), source:     # listening before the first frame
        ...  # poll and retarget as usual; every frame the source publishes is written

The recorder must listen before the source opens: a source opened first (``open_source``)
publishes its first frames before anyone records them (the recorder logs how many it missed).
The recorder listens to the source's frames (every frame a reader publishes, not only the ones
polled; a merged source publishes at the poll rate) and hands them to a writer thread through a
bounded queue, so a slow disk never holds up the reader and memory never grows: if the queue is
full the frame is counted in :attr:`Recorder.dropped`. Stale repeats are not written. The take
file is flushed after every record (core/take.py), so a crash keeps everything before it.

A write that fails (a full disk) stops the recording, never the source: every frame written
before it stays in the file (a partial last record is dropped by the reader), the file is closed,
:attr:`Recorder.error` says why and the source's ``status`` lists "recording ... failed" until
the source is recorded again.
"""

from __future__ import annotations

import logging
import os
import queue
import threading
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from ..core.formats.frame import FINGER_CHANNELS, FINGERTIP_MARKERS, TRACKER_ROLES, TrackerFrame
from ..core.formats.take import TakeHeader, TakeWriter
from .serial_glove import BUTTON_KEYS
from .source_base import JOIN_TIMEOUT, BaseSource

log = logging.getLogger(__name__)

QUEUE_FRAMES = 8192
"""Frames the writer may fall behind by before frames are dropped (about 90 s at 90 Hz)."""

DEVICE_BUTTONS: tuple[str, ...] = tuple(
    f"{name}_{side}" for side in ("l", "r")
    for name in (*BUTTON_KEYS.values(), "system", "grip", "touchpad"))
"""Button names the default take header reserves (glove buttons per side, plus common
controller buttons)."""


def default_header(rate: float = 90.0, metadata: Mapping[str, Any] | None = None) -> TakeHeader:
    """A take header with every tracker role, fingertip marker, finger curl and splay channel
    and the device buttons: what any source of this package can deliver."""
    return TakeHeader(roles=TRACKER_ROLES, markers=FINGERTIP_MARKERS, curls=FINGER_CHANNELS,
                      splays=FINGER_CHANNELS, buttons=DEVICE_BUTTONS, rate=rate,
                      metadata=dict(metadata or {}))


class Recorder:
    """Writes every frame ``source`` publishes to a new take at ``path`` until stopped."""

    def __init__(self, source: BaseSource, path: str | os.PathLike[str],
                 header: TakeHeader | None = None) -> None:
        if not hasattr(source, "add_listener"):
            raise TypeError(f"cannot record {source!r}: it does not publish frames to listeners")
        self.source = source
        self.path = Path(path)
        if self.path.exists():
            raise FileExistsError(f"take file {self.path} already exists; takes are never "
                                  "overwritten, choose a new name")
        self.header = header or default_header(metadata={"source": source.spec})
        self.dropped = 0
        self.written = 0
        self.error: str | None = None
        self.failed_frames = 0
        """Frames published after a write failed, which were not written."""
        self._queue: queue.Queue[TrackerFrame | None] = queue.Queue(QUEUE_FRAMES)
        self._thread: threading.Thread | None = None
        self._writer: TakeWriter | None = None

    def start(self) -> Recorder:
        if self._thread is not None:
            return self
        self._writer = TakeWriter(self.path, self.header)
        self._thread = threading.Thread(target=self._run, name=f"recorder {self.path.name}",
                                        daemon=True)
        self._thread.start()
        self.source.add_listener(self._on_frame)
        self._report(None)
        missed = self.source.status.frames
        if missed:
            log.warning("recording %s: %d frame(s) went out before the recorder listened; make "
                        "the Recorder before opening the source", self.path, missed)
        log.info("recording %s to %s", self.source.spec, self.path)
        return self

    def stop(self) -> int:
        """Stop recording, write what is queued, close the file; returns frames written."""
        if self._thread is None:
            return self.written
        self.source.remove_listener(self._on_frame)
        self._queue.put(None)
        self._thread.join(max(JOIN_TIMEOUT, 10.0))
        if self._thread.is_alive():
            log.warning("recorder for %s did not finish writing in time", self.path)
        self._thread = None
        if self.dropped:
            log.warning("recording %s: %d frame(s) dropped because the disk fell behind",
                        self.path, self.dropped)
        if self.failed_frames:
            log.warning("recording %s: %d frame(s) after the failure were not written",
                        self.path, self.failed_frames)
        return self.written

    @property
    def failed(self) -> bool:
        """Whether a write failed (see :attr:`error`)."""
        return self.error is not None

    def _report(self, text: str | None) -> None:
        report = getattr(self.source, "report_problem", None)
        if report is not None:
            report("recording", text)

    def _fail(self, exc: Exception) -> None:
        if self.error is None:
            self.error = str(exc)
            log.error("recording %s stopped: %s", self.path, exc)
            self._report(f"recording {self.path} failed after {self.written} frame(s): {exc}")

    def _on_frame(self, frame: TrackerFrame) -> None:
        if frame.stale:
            return
        if self.error is not None:
            self.failed_frames += 1
            return
        try:
            self._queue.put_nowait(frame)
        except queue.Full:
            self.dropped += 1

    def _run(self) -> None:
        writer = self._writer
        assert writer is not None
        try:
            while True:
                frame = self._queue.get()
                if frame is None:
                    break
                if self.error is not None:
                    self.failed_frames += 1
                    continue
                try:
                    writer.append(frame)
                    self.written += 1
                except (OSError, ValueError) as exc:
                    self._fail(exc)
        finally:
            try:
                writer.close()  # closes the file even when its last flush fails
            except OSError as exc:
                self._fail(exc)

    def __enter__(self) -> Recorder:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
