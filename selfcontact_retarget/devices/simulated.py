"""The virtual performer as a live source: ``sim://BODY?seed=0&script=all&noise=realistic``.

It streams the simulated performer's trackers, fingertip markers and glove curls in real time
through the source protocol, looping its script, so the add-on can be tried without any hardware.
``BODY`` is a performer preset (``default`` when empty); ``script`` is ``contacts``, ``free``,
``all``, ``bvh:PATH`` or ``guided``; ``speed`` plays faster or slower. The performance is
generated once when the source is made (about a second), then played like a take.

``script=guided`` streams the calibration instead (:class:`CalibrationPerformerSource`): the
performer does every step of the catalogue in order, moving from one gesture to the next, and
presses the glove's ``calibrate_r`` button as each gesture begins, looping. A guided capture
session tells it which step it shows (``cue(step)``), and the performer then does that step
next, the way a person follows the instruction on the screen.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType

import numpy as np

from ..core.formats.frame import TrackerFrame
from ..core.formats.take import Take, TakeHeader
from .replay import ReplaySource
from .source_base import JOIN_TIMEOUT, BaseSource, Clock, SourceError, SourceState
from .sources import SourceSpec

log = logging.getLogger(__name__)

OPTIONS = frozenset({"seed", "script", "noise", "speed", "loop", "stale"})


class SimulatedSource(ReplaySource):
    """Streams a simulated session's performance; see the module docstring."""

    def __init__(self, spec: str, body: str = "default", seed: int = 0, script: str = "all",
                 noise: str = "realistic", speed: float = 1.0, loop: bool = True,
                 stale_after: float = 0.5) -> None:
        from ..simulation.bodies import PRESETS
        from ..simulation.session import RATE, simulate

        if body not in PRESETS:
            raise SourceError(f"{spec}: unknown performer body '{body}'; expected one of "
                              f"{sorted(PRESETS)}")
        if script == "calibration":
            raise SourceError(f"{spec}: script 'calibration' has no performance to stream; use "
                              "contacts, free, all or bvh:PATH (or 'guided' for the calibration "
                              "performed step by step)")
        try:
            session = simulate(body, seed=seed, script=script, noise=noise, calibration=False)
        except (ValueError, OSError) as exc:
            raise SourceError(f"{spec}: {exc}") from exc
        recording = session.performance
        assert recording is not None
        s = recording.streams
        header = TakeHeader(roles=s.roles, markers=s.marker_names, curls=s.curl_names,
                            splays=s.splay_names, rate=RATE,
                            metadata={"generator": "selfcontact_retarget.simulation",
                                      "body": body, "seed": seed, "script": script,
                                      "noise": noise})
        f = len(recording)
        take = Take(header, recording.times.copy(), s.poses, s.pose_valid, s.markers,
                    s.marker_valid, s.curls if s.curls.size else np.full((f, 0), np.nan),
                    s.splays if s.splays.size else np.full((f, 0), np.nan),
                    np.zeros(f, dtype=np.uint64))
        super().__init__(spec, take, speed=speed, loop=loop, stale_after=stale_after)
        self.session = session


CUE_BUTTON = "calibrate_r"
"""The glove button the virtual performer presses as each calibration gesture begins."""
PRESS_FRAMES = 3
"""Frames the button stays down."""
LEAD_FRAMES = 36
"""Frames of moving into a gesture (from the previous one) before it begins."""


@dataclass(frozen=True)
class GestureSegment:
    """Where one calibration step plays in the stream: ``lead`` the first frame of the move into
    it, ``start`` its first frame (the button press), ``end`` one past its last."""

    step: str
    lead: int
    start: int
    end: int


LAPS = 3
"""Times the calibration is read through the devices, each with its own noise: a step done
again comes from another lap, so a redo is a fresh attempt (an occluded marker is not occluded
again at the same instant)."""


@dataclass(frozen=True, eq=False)
class CalibrationScript:
    """The calibration as one stream of ``laps`` laps of ``lap_length`` frames (the same
    gestures, fresh device noise each lap): the take (with the button presses) and each step's
    segment per lap."""

    take: Take
    laps: tuple[Mapping[str, GestureSegment], ...]
    lap_length: int

    @property
    def segments(self) -> Mapping[str, GestureSegment]:
        """The steps' segments in the first lap."""
        return self.laps[0]


def calibration_script(session, noise, seed: int = 0, steps=None,
                       laps: int = LAPS) -> CalibrationScript:
    """Every calibration step of ``session``'s performer in a row (standing at ease first),
    joined by eased moves of :data:`LEAD_FRAMES`, read ``laps`` times through its devices with
    ``noise`` (a NoiseSettings); ``steps`` defaults to the whole catalogue."""
    from ..core.model.calibration_steps import CALIBRATION_STEPS
    from ..simulation.motion_calibration import calibration_clip
    from ..simulation.motions import RATE, Stage, neutral_clip, sequence
    from ..simulation.wearables import read_devices

    if laps < 1:
        raise ValueError(f"a calibration script needs at least one lap, got {laps}")
    performer = session.performer
    stage = Stage(performer)
    chosen = CALIBRATION_STEPS if steps is None else tuple(steps)
    clips = [neutral_clip(stage, 45)]
    first: dict[str, GestureSegment] = {}
    offset = len(clips[0])
    for k, step in enumerate(chosen):
        clip = calibration_clip(stage, step, phase=0.7 * k)
        start = offset + LEAD_FRAMES
        first[step.name] = GestureSegment(step.name, offset, start, start + len(clip))
        offset = start + len(clip)
        clips.append(clip)
    joined = sequence(clips, gap_frames=LEAD_FRAMES)
    n = len(joined)
    assert n == offset
    pose = stage.rig.pose(joined.local, joined.root)
    readings = []
    for lap in range(laps):
        rng = np.random.default_rng(np.random.SeedSequence([seed, 0x6A1DED, lap]))
        readings.append(read_devices(performer, session.wearables, pose.frames, joined.local,
                                     RATE, noise, rng))
    s = readings[0]
    f = n * laps
    segments = tuple(MappingProxyType({
        name: GestureSegment(name, seg.lead + lap * n, seg.start + lap * n, seg.end + lap * n)
        for name, seg in first.items()}) for lap in range(laps))
    buttons = np.zeros(f, dtype=np.uint64)
    for lap_segments in segments:
        for seg in lap_segments.values():
            buttons[seg.start:min(seg.start + PRESS_FRAMES, seg.end)] = 1

    def joined_field(name: str, fill_shape: tuple[int, ...]) -> np.ndarray:
        values = [getattr(r, name) for r in readings]
        if values[0].size == 0:
            return np.full((f, *fill_shape), np.nan)
        return np.concatenate(values)

    header = TakeHeader(roles=s.roles, markers=s.marker_names, curls=s.curl_names,
                        splays=s.splay_names, buttons=(CUE_BUTTON,), rate=RATE,
                        metadata={"generator": "selfcontact_retarget.simulation",
                                  "body": performer.name, "seed": seed,
                                  "script": "guided"})
    take = Take(header, np.arange(f) / RATE, np.concatenate([r.poses for r in readings]),
                np.concatenate([r.pose_valid for r in readings]),
                np.concatenate([r.markers for r in readings]),
                np.concatenate([r.marker_valid for r in readings]),
                joined_field("curls", (0,)), joined_field("splays", (0,)), buttons)
    return CalibrationScript(take, segments, n)


class CalibrationPerformerSource(BaseSource):
    """The virtual performer doing the calibration live (see the module docstring). Frames come
    out when their time comes on ``clock`` (``speed`` times faster than real time), every one of
    them, times continuous across loops and cues. With ``threaded`` (the default) a thread
    publishes them; without, ``poll()`` does (a caller that polls regularly, or a test that
    drives ``clock`` itself). ``session`` holds the performer and the true profile."""

    def __init__(self, spec: str, body: str = "default", seed: int = 0,
                 noise: str = "realistic", speed: float = 1.0, stale_after: float = 0.5,
                 steps=None, *, threaded: bool = True, clock: Clock = time.monotonic) -> None:
        from ..simulation.bodies import PRESETS
        from ..simulation.session import simulate
        from ..simulation.wearables import NoiseSettings

        super().__init__(spec, stale_after=stale_after, clock=clock)
        if body not in PRESETS:
            raise SourceError(f"{spec}: unknown performer body '{body}'; expected one of "
                              f"{sorted(PRESETS)}")
        if not speed > 0:
            raise SourceError(f"{spec}: speed must be > 0, got {speed}")
        self.session = simulate(body, seed=seed, script="calibration", noise=noise,
                                calibration=False)
        self.script = calibration_script(self.session, NoiseSettings.named(noise), seed, steps)
        self.speed = float(speed)
        self.threaded = threaded
        self._rate = self.script.take.header.rate
        self._pump_lock = threading.Lock()
        self._cursor = 0
        self._emitted = 0
        self._start_clock = 0.0
        self._stop_event = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def segments(self) -> Mapping[str, GestureSegment]:
        return self.script.segments

    @property
    def cursor(self) -> int:
        """The stream frame the performer plays next."""
        return self._cursor

    def cue(self, step: str) -> None:
        """Do ``step`` next. Moving into it already (its button not yet pressed), the performer
        carries on; anywhere else, it moves into it now (its press follows the move). Done
        again right after doing it, it is a fresh attempt (the next lap's)."""
        if step not in self.script.segments:
            log.info("%s: the virtual performer does not know step '%s'", self.spec, step)
            return
        script = self.script
        with self._pump_lock:
            lap = self._cursor // script.lap_length
            seg = script.laps[lap][step]
            if seg.lead <= self._cursor <= seg.start:
                return
            if seg.start < self._cursor <= seg.end + LEAD_FRAMES:
                lap = (lap + 1) % len(script.laps)
            self._cursor = script.laps[lap][step].lead

    def step_at(self, index: int) -> str | None:
        """The step whose gesture (or the move into it) plays at stream frame ``index``."""
        index %= self.script.lap_length
        for seg in self.script.segments.values():
            if seg.lead <= index < seg.end:
                return seg.step
        return None

    def _start(self) -> None:
        self._start_clock = self.clock()
        self._emitted = 0
        self._set_state(SourceState.WAITING, "the virtual performer is getting ready")
        if self.threaded:
            self._stop_event.clear()
            self._thread = threading.Thread(target=self._run, name=f"source {self.spec}",
                                            daemon=True)
            self._thread.start()

    def _stop(self) -> None:
        self._stop_event.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(JOIN_TIMEOUT)
        self._thread = None

    def _update(self) -> None:
        if not self.threaded:
            self._pump()

    def _run(self) -> None:
        while not self._stop_event.is_set():
            self._pump()
            wait = self._due(self._emitted) - self.clock()
            self._stop_event.wait(min(max(wait, 0.0), 0.05))

    def _due(self, n: int) -> float:
        return self._start_clock + n / (self._rate * self.speed)

    def _pump(self) -> None:
        """Publish every frame that is due (a late reader catches up in bursts, never skips:
        a capture session needs them all)."""
        now = self.clock()
        sent = 0
        while self._due(self._emitted) <= now and sent < 1024:
            with self._pump_lock:
                frame = self.script.take.frame(self._cursor)
                self._cursor = (self._cursor + 1) % len(self.script.take)
            self._count_received()
            self._publish(TrackerFrame(self._emitted / self._rate, frame.poses, frame.markers,
                                       frame.curls, frame.splays, frame.buttons))
            self._emitted += 1
            sent += 1


def source_from_spec(spec: SourceSpec, *, clock: Clock | None = None,
                     threaded: bool = True) -> SimulatedSource | CalibrationPerformerSource:
    """The source ``spec`` names; ``clock`` and ``threaded`` apply to ``script=guided``
    (see :class:`CalibrationPerformerSource`)."""
    unknown = set(spec.options) - OPTIONS
    if unknown:
        raise SourceError(f"{spec.text}: unknown option(s) {sorted(unknown)}; sim:// takes "
                          f"{', '.join(sorted(OPTIONS))}")
    body = spec.location.strip("/") or "default"
    seed = spec.integer("seed", 0, minimum=0)
    script = spec.option("script", "all") or "all"
    noise = spec.option("noise", "realistic") or "realistic"
    if noise not in ("realistic", "none"):
        raise SourceError(f"{spec.text}: noise must be 'realistic' or 'none', got '{noise}'")
    speed = spec.number("speed", 1.0, minimum=1e-3)
    loop = spec.flag("loop") if "loop" in spec.options else True
    stale_after = spec.number("stale", 0.5, minimum=0.01)
    if script == "guided":
        return CalibrationPerformerSource(spec.text, body, seed, noise, speed, stale_after,
                                          threaded=threaded, clock=clock or time.monotonic)
    return SimulatedSource(spec.text, body, seed, script, noise, speed, loop, stale_after)
