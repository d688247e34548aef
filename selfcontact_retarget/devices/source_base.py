"""What every tracking source is built on: the protocol, its state and status, the checks that
keep NaN and non-rigid poses out, and the base classes that poll, go stale, reconnect and run a
reader thread. Opening a source by its spec is :mod:`.sources`."""

from __future__ import annotations

import enum
import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from ..core.conventions import ORTHONORMAL_TOLERANCE
from ..core.formats.frame import MarkerPoint, RigidPose, TrackerFrame
from ..core.geometry import transforms

log = logging.getLogger(__name__)

Array = NDArray[np.float64]
Clock = Callable[[], float]

DEFAULT_STALE_AFTER = 0.5
"""Seconds without new data after which a source's frames are marked stale."""

RETRY_INTERVAL = 0.2
"""Seconds between reconnection attempts of a reader whose device went away (so a device that
comes back is picked up well within 1 s)."""

UNAVAILABLE_RETRY_INTERVAL = 0.5
"""Seconds between attempts when a source is unavailable (runtime not running, package absent)."""

MAX_TIME = 1e12
"""Seconds; a frame time beyond +-this (some 30,000 years) is garbage and is replaced by the last
good time."""

MAX_POSITION = 1e4
"""Metres; a pose or marker farther than this from the origin on any axis is garbage."""

JOIN_TIMEOUT = 2.0
"""Seconds ``close()`` waits for a reader thread to end."""


class SourceError(ValueError):
    """A spec that cannot name a source (unknown scheme, bad option); raised by
    :func:`open_source` before anything is opened, so the message can go straight to the user."""


class SourceUnavailable(Exception):  # noqa: N818 - a state, not a failure of the program
    """Raised by a reader's ``_connect`` when the device cannot be reached for a reason a retry
    soon will not fix (optional package missing, runtime not running); the source keeps trying at
    :data:`UNAVAILABLE_RETRY_INTERVAL`."""


class SourceState(enum.Enum):
    CLOSED = "closed"
    CONNECTING = "connecting"
    WAITING = "waiting for data"
    STREAMING = "streaming"
    STALE = "stale"
    DISCONNECTED = "disconnected"
    UNAVAILABLE = "unavailable"
    ENDED = "ended"


@dataclass(frozen=True)
class SourceStatus:
    """What a source is doing. ``received``: raw units read (packets, lines, reports);
    ``frames``: frames published; ``malformed``: input skipped as unparseable; ``rejected``: poses
    refused (NaN, infinite, not rigid); ``reconnects``: times data flowed again after the device
    was lost (one unplug and replug is one, however often the reader retried meanwhile);
    ``time_regressions``: times the input clock went backwards; ``age``: seconds since the last
    frame (None before the first); ``problems``: faults beside the stream itself that a person
    must see (a recording that failed), one line each."""

    spec: str
    state: SourceState
    message: str = ""
    received: int = 0
    frames: int = 0
    malformed: int = 0
    rejected: int = 0
    reconnects: int = 0
    time_regressions: int = 0
    age: float | None = None
    problems: tuple[str, ...] = ()

    @property
    def ok(self) -> bool:
        """Whether the source is delivering current data."""
        return self.state is SourceState.STREAMING

    @property
    def text(self) -> str:
        parts = [f"{self.spec}: {self.state.value}"]
        if self.message:
            parts[0] += f" ({self.message})"
        parts.append(f"{self.frames} frames")
        for name in ("malformed", "rejected", "reconnects", "time_regressions"):
            value = getattr(self, name)
            if value:
                parts.append(f"{value} {name.replace('_', ' ')}")
        if self.age is not None and self.state is not SourceState.STREAMING:
            parts.append(f"last data {self.age:.1f} s ago")
        parts.extend(self.problems)
        return ", ".join(parts)

    def __str__(self) -> str:
        return self.text


@runtime_checkable
class Source(Protocol):
    """What every tracking source provides (see the module docstring)."""

    spec: str

    def open(self) -> None: ...

    def poll(self) -> TrackerFrame | None: ...

    def close(self) -> None: ...

    @property
    def status(self) -> SourceStatus: ...

    def __enter__(self) -> Source: ...

    def __exit__(self, *exc: object) -> None: ...


# ------------------------------------------------------------------------------ sanitising


def pose_ok_mask(matrices: Array) -> NDArray[np.bool_]:
    """Which of ``matrices`` (N, 4, 4) are acceptable poses: finite, within
    :data:`MAX_POSITION` of the origin, bottom row [0, 0, 0, 1], rotation orthonormal with
    determinant +1 (tolerance as core.frame.pose_problem). (N,)."""
    m = np.asarray(matrices, dtype=np.float64)
    # Entries far beyond 1 in the rotation cannot be a rotation; screening them out first keeps
    # the determinant of garbage from overflowing. A comparison with NaN is false, so these
    # bounds also screen out every row with a NaN (or an infinity).
    with np.errstate(invalid="ignore"):
        bounded = np.all(np.abs(m[:, :3, :3]) <= 2.0, axis=(-2, -1)) & \
            np.all(np.abs(m[:, :3, 3]) <= MAX_POSITION, axis=-1) & \
            np.all(np.abs(m[:, 3] - _BOTTOM_ROW) <= 1e-9, axis=-1)
    safe = m if bounded.all() else np.where(bounded[:, None, None], m, np.eye(4))
    return bounded & transforms.is_rotation(safe[:, :3, :3], 1e3 * ORTHONORMAL_TOLERANCE)


_BOTTOM_ROW = np.array([0.0, 0.0, 0.0, 1.0])


def stale_copy(frame: TrackerFrame) -> TrackerFrame:
    """``frame`` marked stale: same time and values, every pose and marker invalid, no buttons."""
    return TrackerFrame(
        frame.time,
        {r: RigidPose(p.matrix, False) for r, p in frame.poses.items()},
        {n: MarkerPoint(m.position, False) for n, m in frame.markers.items()},
        frame.curls, frame.splays, frozenset(), stale=True,
    )


class _Counters:
    __slots__ = ("frames", "malformed", "received", "reconnects", "rejected", "time_regressions")

    def __init__(self) -> None:
        self.received = self.frames = self.malformed = self.rejected = 0
        self.reconnects = self.time_regressions = 0


FrameListener = Callable[[TrackerFrame], None]


class BaseSource:
    """Common machinery: sanitising, monotonic time, newest-frame hand-over, stale marking,
    status, listeners, and the world frame of this tracking system.

    Subclasses call :meth:`_publish` with each frame they build (from any thread) and
    :meth:`_set_state` when their device comes or goes; they override :meth:`_start` /
    :meth:`_stop` (and :meth:`_update` for sources that do their work inside ``poll``).

    ``world_from_source`` (4, 4) maps this system's poses and markers into the shared world
    (identity unless an alignment says otherwise). ``clock`` gives receipt times (seconds,
    monotonic); ``stale_after`` is how long without data before frames are marked stale."""

    def __init__(self, spec: str, *, stale_after: float = DEFAULT_STALE_AFTER,
                 clock: Clock = time.monotonic) -> None:
        self.spec = spec
        self.stale_after = float(stale_after)
        self.clock = clock
        self.world_from_source: Array = np.eye(4)
        self._lock = threading.Lock()
        self._latest: TrackerFrame | None = None
        self._latest_stale: TrackerFrame | None = None
        self._last_receipt: float | None = None
        self._last_receipt_monotonic = 0.0
        self._state = SourceState.CLOSED
        self._message = "not opened"
        self._counts = _Counters()
        self._last_good: dict[str, Array] = {}
        self._last_input_time = -math.inf
        self._time_offset = 0.0
        self._last_output_time = -math.inf
        self._listeners: list[FrameListener] = []
        self._ever_published = False
        self._lost = False
        self._problems: dict[str, str] = {}

    # ------------------------------------------------------------------------ protocol

    def open(self) -> None:
        if self._state is not SourceState.CLOSED:
            return
        self._set_state(SourceState.CONNECTING, "opening")
        try:
            self._start()
        except Exception as exc:  # a source must not raise into its caller once the spec is ok
            log.warning("%s: could not start: %s", self.spec, exc)
            self._set_state(SourceState.UNAVAILABLE, str(exc))

    def poll(self) -> TrackerFrame | None:
        try:
            self._update()
        except Exception as exc:
            log.warning("%s: update failed: %s", self.spec, exc)
            self._set_state(SourceState.DISCONNECTED, str(exc))
        with self._lock:
            frame = self._latest
            if frame is None:
                return None
            if self._is_stale_locked(self.clock()):
                if self._latest_stale is None:
                    self._latest_stale = stale_copy(frame)
                return self._latest_stale
            return frame

    def close(self) -> None:
        if self._state is SourceState.CLOSED:
            return
        try:
            self._stop()
        except Exception as exc:
            log.warning("%s: error while closing: %s", self.spec, exc)
        self._set_state(SourceState.CLOSED)

    @property
    def status(self) -> SourceStatus:
        now = self.clock()
        with self._lock:
            state, message = self._state, self._message
            age = self._age_locked(now)
            if state is SourceState.STREAMING and self._is_stale_locked(now):
                state, message = SourceState.STALE, f"no data for {age:.1f} s"
            c = self._counts
            return SourceStatus(self.spec, state, message, c.received, c.frames, c.malformed,
                                c.rejected, c.reconnects, c.time_regressions, age,
                                tuple(self._problems.values()))

    def report_problem(self, key: str, text: str | None) -> None:
        """Show ``text`` in :attr:`status` until it is replaced or cleared (``None``); ``key``
        names the problem's origin (one line per key)."""
        with self._lock:
            if text is None:
                self._problems.pop(key, None)
            else:
                self._problems[key] = text

    def __enter__(self) -> BaseSource:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"<{type(self).__name__} {self.spec} {self._state.value}>"

    # ---------------------------------------------------------------------- listeners

    def add_listener(self, listener: FrameListener) -> None:
        """Call ``listener(frame)`` with every frame published (on the publishing thread; it
        must be quick and must not raise: exceptions are logged and swallowed)."""
        self._listeners.append(listener)

    def remove_listener(self, listener: FrameListener) -> None:
        if listener in self._listeners:
            self._listeners.remove(listener)

    # --------------------------------------------------------------------- subclass API

    def _start(self) -> None:
        """Start delivering frames (open the device or spawn the reader)."""

    def _stop(self) -> None:
        """Stop delivering frames and release the device."""

    def _update(self) -> None:
        """Work done inside ``poll()`` by sources without a thread; must be quick."""

    def _set_state(self, state: SourceState, message: str = "") -> None:
        with self._lock:
            if state is self._state and message == self._message:
                return
            previous = self._state
            self._state, self._message = state, message
            # A reconnect is counted when data flows again (in _publish): a reader retrying
            # through a device that enumerates, opens and fails again is one unplug, not three.
            if state in (SourceState.DISCONNECTED, SourceState.UNAVAILABLE) and \
                    self._ever_published:
                self._lost = True
        if state is not previous:
            level = logging.INFO if state in (SourceState.STREAMING, SourceState.CLOSED,
                                              SourceState.WAITING, SourceState.CONNECTING,
                                              SourceState.ENDED) else logging.WARNING
            log.log(level, "%s: %s%s", self.spec, state.value, f" ({message})" if message else "")

    def _count_received(self, n: int = 1) -> None:
        self._counts.received += n

    def _count_malformed(self, what: str, n: int = 1) -> None:
        self._counts.malformed += n
        if self._counts.malformed <= 5 or self._counts.malformed % 1000 == 0:
            log.debug("%s: skipped malformed input (%d so far): %s", self.spec,
                      self._counts.malformed, what)

    def _age_locked(self, now: float) -> float | None:
        """Seconds since the last frame. A clock that went back since then (a wall clock set
        back, an injected clock) cannot say; the real monotonic time since it does."""
        if self._last_receipt is None:
            return None
        age = now - self._last_receipt
        if age < 0.0:
            age = time.monotonic() - self._last_receipt_monotonic
        return max(0.0, age)

    def _is_stale_locked(self, now: float) -> bool:
        if self._state in (SourceState.DISCONNECTED, SourceState.UNAVAILABLE, SourceState.ENDED,
                           SourceState.CLOSED):
            return True
        age = self._age_locked(now)
        return age is not None and age > self.stale_after

    def _publish(self, frame: TrackerFrame, receipt: float | None = None) -> TrackerFrame:
        """Sanitise ``frame`` (bad poses out, world frame applied, time made monotonic), make it
        the newest, tell listeners; returns the frame as published."""
        now = self.clock() if receipt is None else receipt
        clean = self._sanitised(frame)
        with self._lock:
            self._latest = clean
            self._latest_stale = None
            self._last_receipt = now
            self._last_receipt_monotonic = time.monotonic()
            self._counts.frames += 1
            self._ever_published = True
            if self._lost:
                self._lost = False
                self._counts.reconnects += 1
            # A late frame from a reader that outlived close() must not reopen the source.
            newly_streaming = self._state not in (SourceState.STREAMING, SourceState.CLOSED)
        if newly_streaming:
            self._set_state(SourceState.STREAMING, "")
        self._notify(clean)
        return clean

    def _notify(self, frame: TrackerFrame) -> None:
        for listener in tuple(self._listeners):
            try:
                listener(frame)
            except Exception as exc:
                log.warning("%s: frame listener failed: %s", self.spec, exc)

    def _monotonic_time(self, t: float) -> float:
        if not (math.isfinite(t) and abs(t) <= MAX_TIME):
            # A time that is no time at all: hold the last one.
            t = self._last_input_time if math.isfinite(self._last_input_time) else 0.0
        if t < self._last_input_time:
            # The input clock went back (a sender restarted, a take looped): carry on from where
            # the output stood so consumers see time only moving forward.
            self._counts.time_regressions += 1
            self._time_offset = self._last_output_time - t
        self._last_input_time = t
        out = max(t + self._time_offset, self._last_output_time)
        self._last_output_time = out
        return out

    def _sanitised(self, frame: TrackerFrame) -> TrackerFrame:
        roles = list(frame.poses)
        poses: dict[str, RigidPose] = {}
        if roles:
            stack = np.stack([frame.poses[r].matrix for r in roles])
            ok = pose_ok_mask(stack)
            world = self.world_from_source
            identity = world is None or np.array_equal(world, np.eye(4))
            if not identity:
                stack = np.where(ok[:, None, None], world @ stack, stack)
            for i, role in enumerate(roles):
                pose = frame.poses[role]
                if ok[i]:
                    matrix = stack[i]
                    if pose.valid:
                        self._last_good[role] = matrix
                    poses[role] = pose if identity else RigidPose(matrix, pose.valid)
                else:
                    if pose.valid:
                        self._counts.rejected += 1
                    poses[role] = RigidPose(self._last_good.get(role, np.eye(4)), False)
        markers: dict[str, MarkerPoint] = {}
        world = self.world_from_source
        for name, marker in frame.markers.items():
            finite = bool(np.all(np.abs(marker.position) <= MAX_POSITION))  # False for NaN
            if not finite:
                if marker.valid:
                    self._counts.rejected += 1
                markers[name] = MarkerPoint(np.zeros(3), False)
            elif world is not None and not np.array_equal(world, np.eye(4)):
                markers[name] = MarkerPoint(transforms.transform_points(world, marker.position),
                                            marker.valid)
            else:
                markers[name] = marker
        curls = {k: v for k, v in frame.curls.items() if math.isfinite(v)}
        splays = {k: v for k, v in frame.splays.items() if math.isfinite(v)}
        return TrackerFrame(self._monotonic_time(frame.time), poses, markers, curls, splays,
                            frame.buttons)


class ThreadedSource(BaseSource):
    """A source whose reads block, run on its own thread: only the newest frame is kept.

    Subclasses implement ``_connect()`` (open the device; raise :class:`SourceUnavailable` when
    it cannot be had for now, any other exception when it is absent), ``_read()`` (block at most
    about ``read_timeout`` seconds, publish what arrived; raise when the device is gone) and
    ``_disconnect()`` (release it; must not fail on a half-open device). The thread reconnects
    every :data:`RETRY_INTERVAL` seconds while the device is away."""

    read_timeout = 0.05
    retry_interval = RETRY_INTERVAL
    unavailable_retry_interval = UNAVAILABLE_RETRY_INTERVAL

    def __init__(self, spec: str, **kwargs: object) -> None:
        super().__init__(spec, **kwargs)  # type: ignore[arg-type]
        self._stop_event = threading.Event()
        self._thread: threading.Thread | None = None
        self._connected = False

    def _connect(self) -> None:
        raise NotImplementedError

    def _read(self) -> None:
        raise NotImplementedError

    def _disconnect(self) -> None:
        """Release the device (default: nothing to release)."""

    def _start(self) -> None:
        self._stop_event.clear()
        self._thread = threading.Thread(target=self._run, name=f"source {self.spec}",
                                        daemon=True)
        self._thread.start()

    def _stop(self) -> None:
        self._stop_event.set()
        thread = self._thread
        if thread is not None and thread is not threading.current_thread():
            thread.join(JOIN_TIMEOUT)
            if thread.is_alive():
                log.warning("%s: reader thread did not stop within %.1f s", self.spec,
                            JOIN_TIMEOUT)
        self._thread = None

    @property
    def stopping(self) -> bool:
        return self._stop_event.is_set()

    def _run(self) -> None:
        while not self._stop_event.is_set():
            if not self._connected:
                try:
                    self._connect()
                except SourceUnavailable as exc:
                    self._safe_disconnect()
                    self._set_state(SourceState.UNAVAILABLE, str(exc))
                    self._stop_event.wait(self.unavailable_retry_interval)
                    continue
                except Exception as exc:
                    self._safe_disconnect()
                    self._set_state(SourceState.DISCONNECTED, _describe(exc))
                    self._stop_event.wait(self.retry_interval)
                    continue
                self._connected = True
                with self._lock:
                    streaming = self._state is SourceState.STREAMING
                if not streaming:
                    self._set_state(SourceState.WAITING, "connected")
            try:
                self._read()
            except Exception as exc:
                if self._stop_event.is_set():
                    break
                log.debug("%s: read failed", self.spec, exc_info=True)
                self._connected = False
                self._safe_disconnect()
                self._set_state(SourceState.DISCONNECTED, _describe(exc))
                self._stop_event.wait(self.retry_interval)
        self._connected = False
        self._safe_disconnect()

    def _safe_disconnect(self) -> None:
        try:
            self._disconnect()
        except Exception as exc:
            log.debug("%s: error while disconnecting: %s", self.spec, exc)


def _describe(exc: BaseException) -> str:
    text = str(exc).strip()
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


