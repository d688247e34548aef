"""Sources by name: a spec string opens any tracking device, several merge into one stream.

The protocol they all speak is defined in :mod:`.source_base`. A source is opened, polled and
closed::

    with open_source("vmc://127.0.0.1:39539") as source:
        frame = source.poll()          # newest TrackerFrame, or None before the first one
        print(source.status)           # "vmc://127.0.0.1:39539: streaming, 1204 frames, ..."

- ``open()`` starts it (a blocking reader gets its own thread); opening twice is harmless.
- ``poll()`` never blocks: it returns the newest frame (the same one again when nothing new came).
  When the device has gone quiet for ``stale_after`` seconds or is disconnected, the last frame is
  returned marked stale (``frame.stale``, every pose and marker invalid, no buttons held).
- ``close()`` stops the reader thread (joined with a timeout) and releases the device.
- ``status`` is a :class:`SourceStatus`: a state a program can test and counters and a message a
  person can read.

Faults never raise into the caller: a reader that loses its device says so in ``status`` and
reconnects on its own; malformed input is counted and skipped; poses that are NaN, infinite or not
rigid are replaced by the last good pose marked invalid; time going backwards (a sender restarted)
is folded into a running offset so frame times stay monotonic.

Specs are URLs: ``scheme://location?key=value&...``. Each scheme maps to a module of this package
that provides ``source_from_spec(spec: SourceSpec) -> Source``; the module is imported only when a
spec names it, so a missing optional dependency affects only its own scheme.
"""

from __future__ import annotations

import importlib
import logging
import math
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType
from urllib.parse import parse_qsl, unquote, urlsplit

import numpy as np
from numpy.typing import NDArray

from ..core.formats.frame import MarkerPoint, RigidPose, TrackerFrame
from .source_base import (
    BaseSource,
    Clock,
    Source,
    SourceError,
    SourceState,
    SourceStatus,
)

__all__ = [
    "BaseSource", "MergedSource", "Source", "SourceError", "SourceSpec", "SourceState",
    "SourceStatus", "make_source", "merge_frames", "open_source", "open_sources", "parse_spec",
    "register_scheme",
]

log = logging.getLogger(__name__)

Array = NDArray[np.float64]

# ------------------------------------------------------------------------------------ specs


@dataclass(frozen=True)
class SourceSpec:
    """A parsed source spec: ``scheme://location?options``. ``location`` is host:port, a path or
    a name, percent-decoded; ``options`` the query parameters (last one wins)."""

    text: str
    scheme: str
    location: str
    options: Mapping[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "options", MappingProxyType(dict(self.options)))

    def option(self, name: str, default: str | None = None) -> str | None:
        return self.options.get(name, default)

    def number(self, name: str, default: float, minimum: float | None = None,
               maximum: float | None = None) -> float:
        """Option ``name`` as a finite float (``default`` when absent)."""
        raw = self.options.get(name)
        if raw is None:
            return default
        try:
            value = float(raw)
        except ValueError:
            raise SourceError(f"{self.text}: option '{name}' must be a number, got {raw!r}") \
                from None
        if not math.isfinite(value) or (minimum is not None and value < minimum) or \
                (maximum is not None and value > maximum):
            bounds = f"in [{minimum}, {maximum}]" if maximum is not None else f">= {minimum}"
            raise SourceError(f"{self.text}: option '{name}' must be a finite number {bounds}, "
                              f"got {raw!r}")
        return value

    def integer(self, name: str, default: int, minimum: int | None = None,
                maximum: int | None = None) -> int:
        raw = self.options.get(name)
        if raw is None:
            return default
        try:
            value = int(raw, 0)
        except ValueError:
            raise SourceError(f"{self.text}: option '{name}' must be an integer, got {raw!r}") \
                from None
        if (minimum is not None and value < minimum) or (maximum is not None and value > maximum):
            raise SourceError(f"{self.text}: option '{name}' must be in [{minimum}, {maximum}], "
                              f"got {value}")
        return value

    def flag(self, name: str, default: bool = False) -> bool:
        raw = self.options.get(name)
        if raw is None:
            return default
        lowered = raw.strip().lower()
        if lowered in ("1", "true", "yes", "on"):
            return True
        if lowered in ("0", "false", "no", "off"):
            return False
        raise SourceError(f"{self.text}: option '{name}' must be 1/0 (true/false), got {raw!r}")

    def choice(self, name: str, choices: Sequence[str], default: str | None = None) -> str:
        raw = self.options.get(name, default)
        if raw is None:
            raise SourceError(f"{self.text}: option '{name}' is required, one of "
                              f"{list(choices)}")
        if raw not in choices:
            raise SourceError(f"{self.text}: option '{name}' must be one of {list(choices)}, "
                              f"got {raw!r}")
        return raw

    def host_port(self, default_host: str, default_port: int) -> tuple[str, int]:
        """``location`` as (host, port); either part may be omitted."""
        location = self.location
        if not location:
            return default_host, default_port
        host, sep, port_text = location.rpartition(":")
        if not sep:
            host, port_text = location, ""
        host = host.strip("[]") or default_host
        if not port_text:
            return host, default_port
        try:
            port = int(port_text)
        except ValueError:
            raise SourceError(f"{self.text}: expected host:port, got port {port_text!r}") \
                from None
        if not 0 <= port <= 65535:
            raise SourceError(f"{self.text}: port must be in [0, 65535], got {port}")
        return host, port


def parse_spec(text: str) -> SourceSpec:
    """Parse ``scheme://location?key=value&...``; raises :class:`SourceError` naming what is
    wrong."""
    if not isinstance(text, str):
        raise SourceError(f"a source spec is a string like 'vmc://127.0.0.1:39539', got "
                          f"{type(text).__name__}")
    stripped = text.strip()
    scheme, sep, _ = stripped.partition("://")
    if not sep or not scheme:
        raise SourceError(f"a source spec looks like 'scheme://location?options' (schemes: "
                          f"{', '.join(sorted(SCHEMES))}), got {text!r}")
    try:
        parts = urlsplit(stripped)
        query = parse_qsl(parts.query, keep_blank_values=True, strict_parsing=False)
    except ValueError as exc:
        raise SourceError(f"source spec {text!r} is not a valid URL: {exc}") from None
    location = unquote(parts.netloc + parts.path)
    return SourceSpec(stripped, scheme.lower(), location, dict(query))


# ------------------------------------------------------------------------- scheme registry

SCHEMES: dict[str, str] = {
    "sim": "simulated",
    "replay": "replay",
    "openvr": "openvr_source",
    "vmc": "vmc",
    "serial": "serial_glove",
    "hid": "hid_glove",
}
"""Scheme -> module of this package that provides ``source_from_spec(spec) -> Source``."""


def register_scheme(scheme: str, module: str) -> None:
    """Add (or replace) a scheme. ``module`` is a module of this package (``"vmc"``) or an
    absolute module name; it must provide ``source_from_spec``."""
    SCHEMES[scheme.lower()] = module


def _factory(spec: SourceSpec) -> Callable[[SourceSpec], Source]:
    module_name = SCHEMES.get(spec.scheme)
    if module_name is None:
        raise SourceError(f"unknown source scheme '{spec.scheme}://' in {spec.text!r}; known: "
                          f"{', '.join(s + '://' for s in sorted(SCHEMES))}")
    try:
        if "." in module_name:
            module = importlib.import_module(module_name)
        else:
            module = importlib.import_module(f".{module_name}", __package__)
    except ImportError as exc:
        raise SourceError(f"the '{spec.scheme}://' source cannot be loaded (module "
                          f"'{module_name}': {exc})") from exc
    factory = getattr(module, "source_from_spec", None)
    if factory is None:
        raise SourceError(f"the '{spec.scheme}://' source module '{module_name}' has no "
                          "source_from_spec(spec) function")
    return factory


def make_source(spec: str | SourceSpec) -> Source:
    """The source ``spec`` names, not yet opened."""
    parsed = spec if isinstance(spec, SourceSpec) else parse_spec(spec)
    return _factory(parsed)(parsed)


def open_source(spec: str | SourceSpec) -> Source:
    """The source ``spec`` names, opened. Bad specs raise :class:`SourceError`; a device that is
    absent does not raise (its ``status`` says so and it keeps trying)."""
    source = make_source(spec)
    source.open()
    return source


def open_sources(specs: Iterable[str | SourceSpec | Source],
                 alignment: object | None = None) -> MergedSource:
    """Several sources merged into one TrackerFrame stream, opened. Items may be specs or
    sources already made. ``alignment`` (a :class:`~.alignment.Alignment`, or a path to one) puts
    each source's poses into the shared world frame."""
    sources: list[Source] = []
    try:
        for item in specs:
            sources.append(item if isinstance(item, Source) else make_source(item))
    except Exception:
        for s in sources:
            s.close()
        raise
    if alignment is not None:
        from .alignment import Alignment, load_alignment

        aligned = alignment if isinstance(alignment, Alignment) else load_alignment(alignment)
        aligned.apply(sources)
    merged = MergedSource(sources)
    merged.open()
    return merged


# ----------------------------------------------------------------------------- merging


class MergedSource(BaseSource):
    """Several sources as one stream. Each role, marker and channel comes from the source with
    the newest valid data for it; the frame time is the newest of the parts (sources share the
    receipt clock). Closing it closes the parts."""

    def __init__(self, sources: Sequence[Source], *, clock: Clock = time.monotonic) -> None:
        super().__init__("merged(" + ", ".join(s.spec for s in sources) + ")", clock=clock)
        self.sources: tuple[Source, ...] = tuple(sources)
        self._parts: list[TrackerFrame | None] = [None] * len(self.sources)
        self._merged: TrackerFrame | None = None

    def _start(self) -> None:
        for source in self.sources:
            source.open()

    def _stop(self) -> None:
        for source in self.sources:
            try:
                source.close()
            except Exception as exc:
                log.warning("%s: error while closing: %s", source.spec, exc)

    def poll(self) -> TrackerFrame | None:
        changed = False
        for i, source in enumerate(self.sources):
            try:
                frame = source.poll()
            except Exception as exc:  # a foreign source may not follow the no-raise rule
                log.warning("%s: poll failed: %s", source.spec, exc)
                frame = None
            if frame is not self._parts[i]:
                self._parts[i] = frame
                changed = True
        if changed:
            self._merged = merge_frames([p for p in self._parts if p is not None])
            if self._merged is not None:
                with self._lock:
                    self._counts.frames += 1
                self._notify(self._merged)
        return self._merged

    @property
    def status(self) -> SourceStatus:
        parts = [s.status for s in self.sources]
        order = [SourceState.STREAMING, SourceState.WAITING, SourceState.CONNECTING,
                 SourceState.STALE, SourceState.ENDED, SourceState.DISCONNECTED,
                 SourceState.UNAVAILABLE, SourceState.CLOSED]
        worst = max((p.state for p in parts), key=order.index, default=self._state)
        if self._state is SourceState.CLOSED:
            worst = SourceState.CLOSED
        ages = [p.age for p in parts if p.age is not None]
        with self._lock:
            own = tuple(self._problems.values())
        return SourceStatus(
            self.spec, worst, "; ".join(p.text for p in parts),
            sum(p.received for p in parts), self._counts.frames,
            sum(p.malformed for p in parts), sum(p.rejected for p in parts),
            sum(p.reconnects for p in parts), sum(p.time_regressions for p in parts),
            min(ages) if ages else None,
            own + tuple(problem for p in parts for problem in p.problems),
        )


def merge_frames(frames: Sequence[TrackerFrame]) -> TrackerFrame | None:
    """One frame from several: per role/marker the newest valid entry (else the newest), curls
    and splays from the newest frame that has them, buttons united. Stale only if all are."""
    if not frames:
        return None
    ordered = sorted(frames, key=lambda f: f.time)
    poses: dict[str, RigidPose] = {}
    markers: dict[str, MarkerPoint] = {}
    curls: dict[str, float] = {}
    splays: dict[str, float] = {}
    buttons: set[str] = set()
    for frame in ordered:  # oldest first, so newer entries overwrite
        for role, pose in frame.poses.items():
            if pose.valid or role not in poses or not poses[role].valid:
                poses[role] = pose
        for name, marker in frame.markers.items():
            if marker.valid or name not in markers or not markers[name].valid:
                markers[name] = marker
        curls.update(frame.curls)
        splays.update(frame.splays)
        buttons |= frame.buttons
    return TrackerFrame(ordered[-1].time, poses, markers, curls, splays, frozenset(buttons),
                        stale=all(f.stale for f in frames))
