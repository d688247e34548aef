"""Replay of a take file in real time: ``replay://PATH?speed=1.0&loop=1``.

Frames come out when their time comes (take time divided by ``speed`` after ``open()``), each
with its own time from the take; listeners get every one of them, ``poll()`` the newest. A
looping replay continues the clock across the wrap (one nominal frame interval after the last
frame), so times only move forward. Without ``loop`` the source ends after the last frame:
``status`` says "ended" and ``poll()`` keeps returning the last frame, marked stale.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

from ..core.formats.frame import TrackerFrame
from ..core.formats.take import Take, TakeError, read_take
from .sources import SourceError, SourceSpec, SourceState, ThreadedSource

log = logging.getLogger(__name__)

MAX_CATCH_UP = 256
"""Frames a late reader sends at once to catch up with the clock."""


class ReplaySource(ThreadedSource):
    """Plays ``take`` (already read) in real time on its own thread."""

    def __init__(self, spec: str, take: Take, speed: float = 1.0, loop: bool = False,
                 stale_after: float = 0.5) -> None:
        super().__init__(spec, stale_after=stale_after)
        if not speed > 0:
            raise SourceError(f"{spec}: speed must be > 0, got {speed}")
        if len(take) == 0:
            raise SourceError(f"{spec}: the take has no frames")
        self.take = take
        self.speed = float(speed)
        self.loop = loop
        self._index = 0
        self._lap = 0
        self._start_clock = 0.0
        times = take.times
        self._t0 = float(times[0])
        self._period = float(times[-1] - times[0]) + 1.0 / take.header.rate
        self._ended = False

    @property
    def position(self) -> tuple[int, int]:
        """(lap, index of the next frame)."""
        return self._lap, self._index

    def _connect(self) -> None:
        self._start_clock = self.clock()
        self._ended = False
        self._index = 0
        self._lap = 0

    def _due(self, index: int, lap: int) -> float:
        take_time = float(self.take.times[index]) - self._t0 + lap * self._period
        return self._start_clock + take_time / self.speed

    def _read(self) -> None:
        if self._ended:
            self._stop_event.wait(self.read_timeout)
            return
        now = self.clock()
        due: list[tuple[int, int]] = []
        while self._due(self._index, self._lap) <= now:
            due.append((self._index, self._lap))
            self._index += 1
            if self._index >= len(self.take):
                if not self.loop:
                    break
                self._index = 0
                self._lap += 1
        # Every due frame goes out in order, so a recorder copies the take whole; after a long
        # stall only the last MAX_CATCH_UP are sent rather than a flood.
        for index, lap in due[-MAX_CATCH_UP:]:
            frame = self.take.frame(index)
            if lap:
                frame = TrackerFrame(frame.time + lap * self._period, frame.poses,
                                     frame.markers, frame.curls, frame.splays, frame.buttons)
            self._count_received()
            self._publish(frame)
        if self._index >= len(self.take) and not self.loop:
            self._ended = True
            self._set_state(SourceState.ENDED, f"{len(self.take)} frames played")
            return
        wait = self._due(self._index, self._lap) - self.clock()
        self._stop_event.wait(min(max(wait, 0.0), self.read_timeout))


def open_take(path: str | os.PathLike[str], spec: str) -> Take:
    try:
        take = read_take(path)
    except FileNotFoundError:
        raise SourceError(f"{spec}: no take file at {path}") from None
    except (TakeError, OSError) as exc:
        raise SourceError(f"{spec}: {exc}") from None
    if take.problems:
        log.warning("%s: %s", path, "; ".join(take.problems))
    return take


def source_from_spec(spec: SourceSpec) -> ReplaySource:
    unknown = set(spec.options) - {"speed", "loop", "stale"}
    if unknown:
        raise SourceError(f"{spec.text}: unknown option(s) {sorted(unknown)}; replay:// takes "
                          "speed and loop")
    speed = spec.number("speed", 1.0, minimum=1e-3)
    loop = spec.flag("loop")
    stale_after = spec.number("stale", 0.5, minimum=0.01)
    if not spec.location:
        raise SourceError(f"{spec.text}: expected replay://PATH to a .take file")
    path = Path(spec.location).expanduser()
    return ReplaySource(spec.text, open_take(path, spec.text), speed=speed, loop=loop,
                        stale_after=stale_after)
