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

import numpy as np

from ..core.formats.frame import TrackerFrame
from ..core.formats.take import Take, TakeError, read_take
from .source_base import SourceError, SourceState, ThreadedSource
from .sources import SourceSpec

log = logging.getLogger(__name__)

MAX_CATCH_UP = 256
"""Frames a late reader sends at once to catch up with the clock."""

MIN_WRAP_GAP = 1e-3
"""Seconds (take time) at least between a looping take's last frame and its first again, so a
take of one instant or an absurd header rate cannot make a lap take no time."""

MIN_WAIT = 1e-3
"""Seconds the reader waits at least between batches: frames falling due faster than that go
out at most :data:`MAX_CATCH_UP` a batch (the older ones skipped), never in a busy loop."""


class ReplaySource(ThreadedSource):
    """Plays ``take`` (already read) in real time on its own thread.

    The take's times must never go back (repeated times play together); the position in the
    take is computed from the clock, so however late the reader or degenerate the take, one
    batch is bounded by :data:`MAX_CATCH_UP` frames and the thread stops on ``close()``."""

    def __init__(self, spec: str, take: Take, speed: float = 1.0, loop: bool = False,
                 stale_after: float = 0.5) -> None:
        super().__init__(spec, stale_after=stale_after)
        if not speed > 0:
            raise SourceError(f"{spec}: speed must be > 0, got {speed}")
        if len(take) == 0:
            raise SourceError(f"{spec}: the take has no frames")
        times = np.asarray(take.times, dtype=np.float64)
        if not np.all(np.isfinite(times)):
            bad = int(np.flatnonzero(~np.isfinite(times))[0])
            raise SourceError(f"{spec}: frame {bad} has no time ({times[bad]}); replay needs "
                              "finite frame times")
        back = np.flatnonzero(np.diff(times) < 0)
        if back.size:
            i = int(back[0]) + 1
            raise SourceError(f"{spec}: the take's times go back at frame {i} ({times[i]!r} s "
                              f"after {times[i - 1]!r} s); replay needs times that never "
                              "decrease")
        self.take = take
        self.speed = float(speed)
        self.loop = loop
        self._offsets = times - times[0]
        self._period = float(self._offsets[-1]) + max(1.0 / take.header.rate, MIN_WRAP_GAP)
        self._next = 0  # play-order number of the next frame: lap * len(take) + index
        self._start_clock = 0.0
        self._ended = False

    @property
    def position(self) -> tuple[int, int]:
        """(lap, index of the next frame)."""
        lap, index = divmod(self._next, len(self.take))
        return lap, index

    def _connect(self) -> None:
        self._start_clock = self.clock()
        self._ended = False
        self._next = 0

    def _due(self, number: int) -> float:
        """Clock time at which frame ``number`` (in play order) is due."""
        lap, index = divmod(number, len(self.take))
        return self._start_clock + (float(self._offsets[index]) + lap * self._period) \
            / self.speed

    def _due_count(self, now: float) -> int:
        """How many frames (in play order) are due at clock time ``now``."""
        n = len(self.take)
        elapsed = (now - self._start_clock) * self.speed
        if not elapsed >= 0.0:
            return 0
        lap = int(elapsed // self._period) if self.loop else 0
        within = elapsed - lap * self._period
        count = lap * n + int(np.searchsorted(self._offsets, within, side="right"))
        return count if self.loop else min(count, n)

    def _read(self) -> None:
        if self._ended:
            self._stop_event.wait(self.read_timeout)
            return
        n = len(self.take)
        due = max(self._due_count(self.clock()), self._next)
        # Every due frame goes out in order, so a recorder copies the take whole; after a long
        # stall only the last MAX_CATCH_UP are sent rather than a flood.
        for number in range(max(self._next, due - MAX_CATCH_UP), due):
            lap, index = divmod(number, n)
            frame = self.take.frame(index)
            if lap:
                frame = TrackerFrame(frame.time + lap * self._period, frame.poses,
                                     frame.markers, frame.curls, frame.splays, frame.buttons)
            self._count_received()
            self._publish(frame)
        self._next = due
        if not self.loop and self._next >= n:
            self._ended = True
            self._set_state(SourceState.ENDED, f"{n} frames played")
            return
        wait = self._due(self._next) - self.clock()
        self._stop_event.wait(min(max(wait, MIN_WAIT), self.read_timeout))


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
