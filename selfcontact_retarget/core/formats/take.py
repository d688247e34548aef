"""Take files: append-only, flushed as written, crash-tolerant, read whole as numpy arrays.

Layout (little endian)::

    b"SCRTAKE\\0"  u32 format version  u32 header length  header JSON (UTF-8)  u32 header CRC32
    record*        fixed size, set by the header

Each record holds a sync word, the time, every role's valid flag and 3 x 4 world matrix (rows
0..2 of the 4 x 4, so poses round-trip exactly), every marker's valid flag and position, every
curl and splay value (NaN when the glove gave none), the button bitmask, and a CRC32 of the
record. Because records have a fixed size, a crash mid-write leaves only a partial last record:
the reader keeps every complete record before it and says what it dropped, never raising for it.
"""

from __future__ import annotations

import json
import logging
import os
import struct
import zlib
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any, BinaryIO

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .files import parse_json
from .frame import MarkerPoint, RigidPose, TrackerFrame

log = logging.getLogger(__name__)

MAGIC = b"SCRTAKE\0"
FORMAT_NAME = "selfcontact_retarget.take"
FORMAT_VERSION = 1
SYNC_WORD = 0x5343_5254
MAX_BUTTONS = 64
_PREAMBLE = struct.Struct("<8sII")


class TakeError(ValueError):
    """A take file that cannot be read at all (not a take, unreadable header)."""


@dataclass(frozen=True, eq=False)
class TakeHeader:
    """What a take holds: channel names, nominal rate (Hz) and free-form JSON metadata."""

    roles: tuple[str, ...]
    markers: tuple[str, ...] = ()
    curls: tuple[str, ...] = ()
    splays: tuple[str, ...] = ()
    buttons: tuple[str, ...] = ()
    rate: float = 90.0
    metadata: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name in ("roles", "markers", "curls", "splays", "buttons"):
            values = tuple(getattr(self, name))
            if len(set(values)) != len(values):
                raise ValueError(f"take header {name} must be unique, got {list(values)}")
            if not all(isinstance(v, str) and v for v in values):
                raise ValueError(f"take header {name} must be non-empty strings, got "
                                 f"{list(values)}")
            object.__setattr__(self, name, values)
        if len(self.buttons) > MAX_BUTTONS:
            raise ValueError(f"a take holds at most {MAX_BUTTONS} buttons, got "
                             f"{len(self.buttons)}")
        if not (np.isfinite(self.rate) and self.rate > 0):
            raise ValueError(f"take rate must be a positive number of Hz, got {self.rate}")
        object.__setattr__(self, "rate", float(self.rate))
        object.__setattr__(self, "metadata", MappingProxyType(dict(self.metadata)))

    def to_json(self) -> dict[str, Any]:
        return {
            "format": FORMAT_NAME, "version": FORMAT_VERSION,
            "roles": list(self.roles), "markers": list(self.markers),
            "curls": list(self.curls), "splays": list(self.splays),
            "buttons": list(self.buttons), "rate": self.rate,
            "units": {"length": "m", "time": "s"}, "metadata": dict(self.metadata),
        }

    @staticmethod
    def from_json(data: Any) -> TakeHeader:
        if not isinstance(data, dict) or data.get("format") != FORMAT_NAME:
            raise TakeError(f"take header must be a '{FORMAT_NAME}' object")
        if data.get("version") != FORMAT_VERSION:
            raise TakeError(f"take format version {data.get('version')!r} is not supported "
                            f"(this version reads {FORMAT_VERSION})")
        try:
            return TakeHeader(
                roles=tuple(data["roles"]), markers=tuple(data["markers"]),
                curls=tuple(data["curls"]), splays=tuple(data["splays"]),
                buttons=tuple(data["buttons"]), rate=float(data["rate"]),
                metadata=dict(data.get("metadata", {})),
            )
        except (KeyError, TypeError, ValueError, OverflowError) as exc:
            raise TakeError(f"take header is malformed: {exc}") from exc

    def record_dtype(self) -> np.dtype:
        """The numpy dtype of one record, CRC included."""
        return np.dtype([
            ("sync", "<u4"),
            ("time", "<f8"),
            ("pose_valid", "u1", (len(self.roles),)),
            ("poses", "<f8", (len(self.roles), 3, 4)),
            ("marker_valid", "u1", (len(self.markers),)),
            ("markers", "<f8", (len(self.markers), 3)),
            ("curls", "<f8", (len(self.curls),)),
            ("splays", "<f8", (len(self.splays),)),
            ("buttons", "<u8"),
            ("crc", "<u4"),
        ])


@dataclass(frozen=True, eq=False)
class Take:
    """A whole take as arrays; F frames, R roles, M markers, C curls, S splays.

    ``times`` (F,), ``poses`` (F, R, 4, 4), ``pose_valid`` (F, R), ``markers`` (F, M, 3),
    ``marker_valid`` (F, M), ``curls`` (F, C), ``splays`` (F, S), ``buttons`` (F,) bitmasks over
    ``header.buttons``. ``problems`` says what the reader dropped (a truncated or corrupt
    record); empty for a clean file."""

    header: TakeHeader
    times: NDArray[np.float64]
    poses: NDArray[np.float64]
    pose_valid: NDArray[np.bool_]
    markers: NDArray[np.float64]
    marker_valid: NDArray[np.bool_]
    curls: NDArray[np.float64]
    splays: NDArray[np.float64]
    buttons: NDArray[np.uint64]
    problems: tuple[str, ...] = ()

    def __len__(self) -> int:
        return len(self.times)

    @property
    def truncated(self) -> bool:
        return bool(self.problems)

    @property
    def duration(self) -> float:
        return float(self.times[-1] - self.times[0]) if len(self.times) > 1 else 0.0

    def frame(self, index: int) -> TrackerFrame:
        """Frame ``index`` as a TrackerFrame (NaN curls and splays are left out)."""
        h = self.header
        poses = {role: RigidPose(self.poses[index, r], bool(self.pose_valid[index, r]))
                 for r, role in enumerate(h.roles)}
        markers = {name: MarkerPoint(self.markers[index, m], bool(self.marker_valid[index, m]))
                   for m, name in enumerate(h.markers)}
        curls = {c: float(v) for c, v in zip(h.curls, self.curls[index], strict=True)
                 if np.isfinite(v)}
        splays = {s: float(v) for s, v in zip(h.splays, self.splays[index], strict=True)
                  if np.isfinite(v)}
        mask = int(self.buttons[index])
        buttons = frozenset(b for k, b in enumerate(h.buttons) if mask >> k & 1)
        return TrackerFrame(float(self.times[index]), poses, markers, curls, splays, buttons)

    def frames(self) -> Iterator[TrackerFrame]:
        for i in range(len(self)):
            yield self.frame(i)

    def role_index(self, role: str) -> int:
        try:
            return self.header.roles.index(role)
        except ValueError:
            raise KeyError(f"the take has no role '{role}'; it has {list(self.header.roles)}") \
                from None


def _record_crc(raw: bytes) -> int:
    return zlib.crc32(raw) & 0xFFFF_FFFF


class TakeWriter:
    """Appends frames to a new take file, flushing after every record.

    The file must not exist (takes are never overwritten). Channels a frame carries that the
    header does not name are dropped and reported once in the log; channels the header names
    that a frame lacks are written as invalid (or NaN)."""

    def __init__(self, path: str | os.PathLike[str], header: TakeHeader,
                 fsync_every: int = 0) -> None:
        self.path = Path(path)
        self.header = header
        self._dtype = header.record_dtype()
        self._fsync_every = fsync_every
        self._count = 0
        self._unknown: set[str] = set()
        self._last_matrices = np.tile(np.eye(4)[:3], (len(header.roles), 1, 1))
        self._roles = {r: i for i, r in enumerate(header.roles)}
        self._button_bits = {b: k for k, b in enumerate(header.buttons)}
        try:
            self._file: BinaryIO | None = open(self.path, "xb")  # noqa: SIM115
        except FileExistsError:
            raise FileExistsError(f"take file {self.path} already exists; takes are never "
                                  "overwritten, choose a new name") from None
        text = json.dumps(header.to_json(), sort_keys=True).encode("utf-8")
        self._file.write(_PREAMBLE.pack(MAGIC, FORMAT_VERSION, len(text)))
        self._file.write(text)
        self._file.write(struct.pack("<I", _record_crc(text)))
        self._file.flush()

    @property
    def frame_count(self) -> int:
        return self._count

    def append(self, frame: TrackerFrame) -> None:
        """Write one frame and flush it to the operating system."""
        if self._file is None:
            raise ValueError(f"take writer for {self.path} is closed")
        record = np.zeros((), dtype=self._dtype)
        record["sync"] = SYNC_WORD
        record["time"] = frame.time
        self._fill_poses(record, frame)
        self._fill_markers(record, frame)
        self._fill_values(record, "curls", self.header.curls, frame.curls)
        self._fill_values(record, "splays", self.header.splays, frame.splays)
        mask = 0
        for button in frame.buttons:
            bit = self._button_bits.get(button)
            if bit is None:
                self._report_unknown(f"button '{button}'")
            else:
                mask |= 1 << bit
        record["buttons"] = mask
        raw = record.tobytes()
        record["crc"] = _record_crc(raw[: -4])
        self._file.write(record.tobytes())
        self._file.flush()
        self._count += 1
        if self._fsync_every and self._count % self._fsync_every == 0:
            os.fsync(self._file.fileno())

    def _fill_poses(self, record: np.ndarray, frame: TrackerFrame) -> None:
        for role, pose in frame.poses.items():
            r = self._roles.get(role)
            if r is None:
                self._report_unknown(f"role '{role}'")
                continue
            if pose.valid:
                self._last_matrices[r] = pose.matrix[:3]
            record["pose_valid"][r] = pose.valid
        record["poses"] = self._last_matrices

    def _fill_markers(self, record: np.ndarray, frame: TrackerFrame) -> None:
        for m, name in enumerate(self.header.markers):
            marker = frame.markers.get(name)
            if marker is not None:
                record["markers"][m] = marker.position
                record["marker_valid"][m] = marker.valid
        for name in frame.markers.keys() - set(self.header.markers):
            self._report_unknown(f"marker '{name}'")

    def _fill_values(self, record: np.ndarray, field_name: str, names: tuple[str, ...],
                     values: Mapping[str, float]) -> None:
        record[field_name] = [values.get(n, np.nan) for n in names]
        for name in values.keys() - set(names):
            self._report_unknown(f"{field_name[:-1]} '{name}'")

    def _report_unknown(self, what: str) -> None:
        if what not in self._unknown:
            self._unknown.add(what)
            log.warning("take %s: %s is not in the header; it is not recorded", self.path, what)

    def close(self) -> None:
        """Flush, sync and close the file; it is closed even when the flush fails (a full
        disk), which then raises after closing."""
        file, self._file = self._file, None
        if file is None:
            return
        try:
            file.flush()
            os.fsync(file.fileno())
        finally:
            file.close()

    def __enter__(self) -> TakeWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def write_take(path: str | os.PathLike[str], header: TakeHeader,
               frames: Iterable[TrackerFrame]) -> int:
    """Write ``frames`` to a new take file; returns the number written."""
    with TakeWriter(path, header) as writer:
        for frame in frames:
            writer.append(frame)
        return writer.frame_count


def write_take_arrays(path: str | os.PathLike[str], header: TakeHeader, times: ArrayLike,
                      poses: ArrayLike, pose_valid: ArrayLike | None = None,
                      markers: ArrayLike | None = None, marker_valid: ArrayLike | None = None,
                      curls: ArrayLike | None = None, splays: ArrayLike | None = None,
                      buttons: ArrayLike | None = None) -> int:
    """Write a whole take from arrays in one go (the bulk twin of :class:`TakeWriter`, for
    generated data); returns the number of records. The file must not exist.

    ``times`` (F,), ``poses`` (F, R, 4, 4) in ``header.roles`` order, ``pose_valid`` (F, R),
    ``markers`` (F, M, 3), ``marker_valid`` (F, M), ``curls`` (F, C), ``splays`` (F, S),
    ``buttons`` (F,) bitmasks; left out: valid, absent (NaN values) or no buttons. The bytes are
    those :class:`TakeWriter` writes for the same frames, given the same held matrices."""
    t = np.asarray(times, dtype=np.float64)
    n = len(t)
    h = header
    r, m, c, s = len(h.roles), len(h.markers), len(h.curls), len(h.splays)

    def shaped(value: ArrayLike | None, shape: tuple[int, ...], fill: float,
               name: str) -> np.ndarray:
        if value is None:
            return np.full(shape, fill)
        a = np.asarray(value)
        if a.shape != shape:
            raise ValueError(f"take arrays: {name} must be {shape}, got {a.shape}")
        return a

    p = shaped(poses, (n, r, 4, 4), 0.0, "poses")
    records = np.zeros(n, dtype=h.record_dtype())
    records["sync"] = SYNC_WORD
    records["time"] = t
    records["poses"] = p[:, :, :3, :]
    records["pose_valid"] = shaped(pose_valid, (n, r), 1, "pose_valid").astype(bool)
    records["markers"] = shaped(markers, (n, m, 3), 0.0, "markers")
    records["marker_valid"] = shaped(marker_valid, (n, m), 1, "marker_valid").astype(bool)
    records["curls"] = shaped(curls, (n, c), np.nan, "curls")
    records["splays"] = shaped(splays, (n, s), np.nan, "splays")
    records["buttons"] = shaped(buttons, (n,), 0, "buttons").astype(np.uint64)
    raw = bytearray(records.tobytes())
    size = records.dtype.itemsize
    crc_at = size - 4
    for i in range(n):
        start = i * size
        crc = _record_crc(bytes(raw[start: start + crc_at]))
        raw[start + crc_at: start + size] = struct.pack("<I", crc)
    text = json.dumps(h.to_json(), sort_keys=True).encode("utf-8")
    try:
        f = open(path, "xb")  # noqa: SIM115
    except FileExistsError:
        raise FileExistsError(f"take file {path} already exists; takes are never overwritten, "
                              "choose a new name") from None
    with f:
        f.write(_PREAMBLE.pack(MAGIC, FORMAT_VERSION, len(text)))
        f.write(text)
        f.write(struct.pack("<I", _record_crc(text)))
        f.write(bytes(raw))
        f.flush()
        os.fsync(f.fileno())
    return n


def read_take_header(path: str | os.PathLike[str]) -> TakeHeader:
    """Only the header of a take file."""
    with open(path, "rb") as f:
        head = f.read(_PREAMBLE.size)
        header, _ = _parse_header(head + f.read(_header_length(head, path) + 4), path)
    return header


def _header_length(head: bytes, path: str | os.PathLike[str]) -> int:
    if len(head) < _PREAMBLE.size or head[:8] != MAGIC:
        raise TakeError(f"{path} is not a take file (expected it to start with {MAGIC!r})")
    _, version, length = _PREAMBLE.unpack(head)
    if version != FORMAT_VERSION:
        raise TakeError(f"{path}: take format version {version} is not supported (this version "
                        f"reads {FORMAT_VERSION})")
    return int(length)


def _parse_header(data: bytes, path: str | os.PathLike[str]) -> tuple[TakeHeader, int]:
    length = _header_length(data[: _PREAMBLE.size], path)
    start = _PREAMBLE.size
    end = start + length
    if len(data) < end + 4:
        raise TakeError(f"{path}: the file ends inside the take header (expected {end + 4} "
                        f"bytes of header, found {len(data)})")
    text = data[start:end]
    (crc,) = struct.unpack("<I", data[end: end + 4])
    if crc != _record_crc(text):
        raise TakeError(f"{path}: the take header is corrupt (CRC mismatch)")
    try:
        decoded = text.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise TakeError(f"{path}: the take header is not UTF-8 text: {exc}") from None
    # through files.parse_json: deep nesting and numbers beyond any float give a TakeError
    document = parse_json(decoded, f"{path}: the take header", TakeError)
    try:
        header = TakeHeader.from_json(document)
    except TakeError as exc:
        raise TakeError(f"{path}: {exc}") from None
    return header, end + 4


def read_take(path: str | os.PathLike[str]) -> Take:
    """Read a whole take into arrays. Raises :class:`TakeError` only when the file is not a take
    or its header is unreadable; a truncated or corrupt record is dropped and listed in
    ``Take.problems``."""
    data = Path(path).read_bytes()
    header, start = _parse_header(data, path)
    dtype = header.record_dtype()
    body = memoryview(data)[start:]
    complete = len(body) // dtype.itemsize
    problems: list[str] = []
    leftover = len(body) - complete * dtype.itemsize
    if leftover:
        problems.append(f"the last record is truncated ({leftover} of {dtype.itemsize} bytes); "
                        f"it was dropped, {complete} complete records kept")
    records = np.frombuffer(body[: complete * dtype.itemsize], dtype=dtype)
    good = _intact_records(records, dtype, problems)
    records = records[good]
    return Take(
        header=header,
        times=records["time"].astype(np.float64),
        poses=_square(records["poses"]),
        pose_valid=records["pose_valid"].astype(bool),
        markers=records["markers"].astype(np.float64),
        marker_valid=records["marker_valid"].astype(bool),
        curls=records["curls"].astype(np.float64),
        splays=records["splays"].astype(np.float64),
        buttons=records["buttons"].astype(np.uint64),
        problems=tuple(problems),
    )


def _intact_records(records: np.ndarray, dtype: np.dtype,
                    problems: list[str]) -> NDArray[np.bool_]:
    good = records["sync"] == SYNC_WORD
    raw = records.tobytes()
    size = dtype.itemsize
    crcs = records["crc"]
    for i in np.flatnonzero(good):
        if _record_crc(raw[i * size: (i + 1) * size - 4]) != crcs[i]:
            good[i] = False
    bad = np.flatnonzero(~good)
    if bad.size:
        problems.append(f"{bad.size} corrupt record(s) dropped (first at record {bad[0]})")
    return good


def _square(rows: NDArray[np.float64]) -> NDArray[np.float64]:
    out = np.zeros((*rows.shape[:-2], 4, 4))
    out[..., :3, :] = rows
    out[..., 3, 3] = 1.0
    return out
