"""One world frame for several tracking systems, from paired points.

Two systems (say SteamVR trackers and a VMC optical rig) each see the same physical point: a
tracker strapped to a marker, or a controller tip held on a glove marker. Moving it slowly for a
few seconds gives pairs (world point, the same point in the other system's frame); a rigid fit
(Kabsch, no scale: both systems measure metres) gives ``world_from_system`` and the fit residual.

An :class:`Alignment` holds one :class:`SystemAlignment` per aligned source, keyed by the
source's spec (or just its scheme, "vmc", to match any spec of that scheme); it is saved as JSON
beside the session and applied to sources with :meth:`Alignment.apply` (or
``open_sources(specs, alignment=path)``)::

    {"format": "selfcontact_retarget.alignment", "version": 1,
     "systems": [{"system": "vmc://127.0.0.1:39539", "world_from_system": [[...4x4...]],
                  "rms": 0.0021, "max_error": 0.0049, "samples": 240}]}
"""

from __future__ import annotations

import logging
import math
import os
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..core.formats.frame import TrackerFrame
from ..core.geometry import transforms
from .documents import check_document_header, read_json_document, write_json_document

log = logging.getLogger(__name__)

Array = NDArray[np.float64]

ALIGNMENT_FORMAT = "selfcontact_retarget.alignment"
ALIGNMENT_VERSION = 1
MIN_PAIRS = 3
MIN_SPREAD = 0.02
"""Metres: the sampled points must spread at least this far across two directions (RMS about
their centroid), or the rotation is not determined."""


class AlignmentError(ValueError):
    """Pairs that cannot give an alignment, or an alignment file that cannot be used."""


@dataclass(frozen=True, eq=False)
class SystemAlignment:
    """``world_from_system`` (4, 4) for the source ``system`` names, with the fit's ``rms`` and
    ``max_error`` residuals (metres) over ``samples`` pairs."""

    system: str
    world_from_system: Array
    rms: float = 0.0
    max_error: float = 0.0
    samples: int = 0

    def __post_init__(self) -> None:
        m = np.asarray(self.world_from_system, dtype=np.float64)
        if m.shape != (4, 4) or not np.all(np.isfinite(m)) or \
                not transforms.is_rotation(m[:3, :3], 1e-6) or \
                not np.allclose(m[3], [0, 0, 0, 1]):
            raise AlignmentError(f"alignment of {self.system!r}: world_from_system must be a "
                                 f"finite rigid (4, 4) transform")
        object.__setattr__(self, "world_from_system", m)

    def to_json(self) -> dict[str, Any]:
        return {"system": self.system, "world_from_system": self.world_from_system.tolist(),
                "rms": self.rms, "max_error": self.max_error, "samples": self.samples}


def fit_rigid_transform(world_points: ArrayLike, system_points: ArrayLike
                        ) -> tuple[Array, float, float]:
    """The rigid transform (4, 4) T minimising sum |world_i - T system_i|^2 over pairs of points
    (N, 3) and (N, 3), with its RMS and largest residual (metres). Raises
    :class:`AlignmentError` for fewer than 3 pairs, non-finite values or points that do not
    spread across a plane (rotation undetermined)."""
    a = np.asarray(world_points, dtype=np.float64)
    b = np.asarray(system_points, dtype=np.float64)
    if a.ndim != 2 or a.shape[1:] != (3,) or a.shape != b.shape:
        raise AlignmentError(f"alignment needs two (N, 3) point arrays of the same shape, got "
                             f"{a.shape} and {b.shape}")
    if len(a) < MIN_PAIRS:
        raise AlignmentError(f"alignment needs at least {MIN_PAIRS} point pairs, got {len(a)}")
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
        raise AlignmentError("alignment points contain NaN or infinite values")
    ca, cb = a.mean(axis=0), b.mean(axis=0)
    da, db = a - ca, b - cb
    spread = np.linalg.svd(db, compute_uv=False) / math.sqrt(len(b))
    if spread[1] < MIN_SPREAD:
        raise AlignmentError(f"alignment points are (nearly) collinear: they spread "
                             f"{spread[0] * 1000:.1f} mm and {spread[1] * 1000:.1f} mm; move the "
                             f"point across at least {MIN_SPREAD * 1000:.0f} mm in two directions")
    u, _, vt = np.linalg.svd(db.T @ da)
    d = np.sign(np.linalg.det(vt.T @ u.T)) or 1.0
    rotation = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    translation = ca - rotation @ cb
    transform = transforms.rigid_from_rotation_translation(rotation, translation)
    residuals = np.linalg.norm(a - transforms.transform_points(transform, b), axis=-1)
    return transform, float(np.sqrt(np.mean(residuals ** 2))), float(residuals.max())


def align_system(system: str, world_points: ArrayLike,
                 system_points: ArrayLike) -> SystemAlignment:
    """Fit ``world_from_system`` for the source ``system`` from point pairs (N, 3), (N, 3)."""
    transform, rms, worst = fit_rigid_transform(world_points, system_points)
    log.info("aligned %s: rms %.2f mm, max %.2f mm over %d pairs", system, rms * 1000,
             worst * 1000, len(np.asarray(world_points)))
    return SystemAlignment(system, transform, rms, worst, len(np.asarray(world_points)))


@dataclass(frozen=True)
class PointRef:
    """A point in a frame: the pose ``name``'s origin moved by ``offset`` (3,) in that tracker's
    frame, or the marker ``name`` (offset ignored)."""

    name: str
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def locate(self, frame: TrackerFrame | None) -> Array | None:
        """The point (3,) in ``frame``, or None when it is not seen (absent, invalid, stale)."""
        if frame is None or frame.stale:
            return None
        pose = frame.poses.get(self.name)
        if pose is not None:
            if not pose.valid:
                return None
            return transforms.transform_points(pose.matrix, np.asarray(self.offset, float))
        marker = frame.markers.get(self.name)
        if marker is not None and marker.valid:
            return marker.position.copy()
        return None


@dataclass
class PairedPointCapture:
    """Collects pairs as frames come: call :meth:`add` with the reference system's frame (world)
    and the other system's frame (its own axes, no alignment applied). A pair is kept only when
    the point moved at least ``min_step`` metres since the last kept pair, so holding still does
    not weigh one spot; at most ``max_samples`` are kept."""

    reference: PointRef
    other: PointRef
    min_step: float = 0.01
    max_samples: int = 2000
    world_points: list[Array] = field(default_factory=list)
    system_points: list[Array] = field(default_factory=list)

    def add(self, reference_frame: TrackerFrame | None,
            other_frame: TrackerFrame | None) -> bool:
        a = self.reference.locate(reference_frame)
        b = self.other.locate(other_frame)
        if a is None or b is None or len(self.world_points) >= self.max_samples:
            return False
        if self.world_points and np.linalg.norm(a - self.world_points[-1]) < self.min_step:
            return False
        self.world_points.append(a)
        self.system_points.append(b)
        return True

    def __len__(self) -> int:
        return len(self.world_points)

    def fit(self, system: str) -> SystemAlignment:
        if not self.world_points:
            raise AlignmentError(f"no point pairs were captured for {system!r}: the point must "
                                 f"be seen by both systems ({self.reference.name!r} and "
                                 f"{self.other.name!r})")
        return align_system(system, np.array(self.world_points), np.array(self.system_points))


def capture_alignment(reference_source: Any, other_source: Any, reference: PointRef,
                      other: PointRef, seconds: float = 5.0, interval: float = 1.0 / 60.0,
                      clock: Callable[[], float] = time.monotonic,
                      progress: Callable[[int, float], None] | None = None) -> SystemAlignment:
    """Poll two open sources for ``seconds`` (while the user moves the shared point slowly) and
    fit the other's alignment. The other source's own alignment is set aside during capture and
    replaced by the result."""
    saved = getattr(other_source, "world_from_source", None)
    if saved is not None:
        other_source.world_from_source = np.eye(4)
    capture = PairedPointCapture(reference, other)
    start = clock()
    try:
        while (elapsed := clock() - start) < seconds:
            capture.add(reference_source.poll(), other_source.poll())
            if progress is not None:
                progress(len(capture), elapsed)
            time.sleep(interval)
        result = capture.fit(other_source.spec)
    except Exception:
        if saved is not None:
            other_source.world_from_source = saved
        raise
    if saved is not None:
        other_source.world_from_source = result.world_from_system
    return result


@dataclass(frozen=True)
class Alignment:
    """Alignments of several systems into the shared world."""

    systems: tuple[SystemAlignment, ...] = ()

    def for_spec(self, spec: str) -> SystemAlignment | None:
        """The alignment for a source spec: an exact match, else one keyed by its scheme."""
        for entry in self.systems:
            if entry.system == spec:
                return entry
        scheme = spec.partition("://")[0]
        for entry in self.systems:
            if entry.system.rstrip(":/") == scheme:
                return entry
        return None

    def with_system(self, entry: SystemAlignment) -> Alignment:
        """A copy with ``entry`` added (replacing one for the same system)."""
        kept = tuple(e for e in self.systems if e.system != entry.system)
        return Alignment((*kept, entry))

    def apply(self, sources: Iterable[Any]) -> list[str]:
        """Set each source's ``world_from_source`` from its entry; returns the specs aligned.
        A merged source's parts are aligned individually."""
        aligned = []
        for source in sources:
            parts: Sequence[Any] = getattr(source, "sources", None) or (source,)
            for part in parts:
                entry = self.for_spec(part.spec)
                if entry is not None and hasattr(part, "world_from_source"):
                    part.world_from_source = entry.world_from_system.copy()
                    aligned.append(part.spec)
        return aligned

    def to_json(self) -> dict[str, Any]:
        return {"format": ALIGNMENT_FORMAT, "version": ALIGNMENT_VERSION,
                "systems": [e.to_json() for e in self.systems]}


def alignment_from_json(data: Any, source: str = "<alignment>") -> Alignment:
    data = check_document_header(data, source, ALIGNMENT_FORMAT, ALIGNMENT_VERSION, "alignment",
                                 AlignmentError)
    systems = data.get("systems")
    if not isinstance(systems, list):
        raise AlignmentError(f"{source}: \"systems\" must be a list")
    out = []
    for i, entry in enumerate(systems):
        where = f"{source}: systems[{i}]"
        if not isinstance(entry, dict) or not isinstance(entry.get("system"), str):
            raise AlignmentError(f"{where}: expected an object with a \"system\" string")
        try:
            matrix = np.array(entry.get("world_from_system"), dtype=np.float64)
            numbers = [float(entry.get(k, 0.0)) for k in ("rms", "max_error")]
            samples = int(entry.get("samples", 0))
        except (TypeError, ValueError, OverflowError):
            raise AlignmentError(f"{where}: world_from_system must be a 4x4 list of numbers and "
                                 f"rms, max_error, samples numbers") from None
        try:
            out.append(SystemAlignment(entry["system"], matrix, *numbers, samples))
        except AlignmentError as exc:
            raise AlignmentError(f"{where}: {exc}") from None
    return Alignment(tuple(out))


def save_alignment(alignment: Alignment, path: str | os.PathLike[str]) -> None:
    """Write ``alignment`` as JSON (atomically)."""
    write_json_document(alignment.to_json(), path)


def load_alignment(path: str | os.PathLike[str]) -> Alignment:
    return alignment_from_json(read_json_document(path, "alignment", AlignmentError), str(path))
