"""HID gloves through hidapi, described by a small JSON report map.

``hid://VID:PID?map=PATH&hand=l`` (VID and PID in hex; left out, the map's are used).

A report map says where each value sits in the device's input report::

    {"format": "selfcontact_retarget.hid_map", "version": 1, "name": "My glove",
     "vid": "0x1915", "pid": "0xEEEE", "report_id": 1, "report_length": 32,
     "fingers": {"thumb": {"offset": 1, "type": "u16le", "scale": 0.000244140625},
                 "index": {"offset": 3, "type": "u16le", "scale": 0.000244140625}, ...},
     "splays":  {"index": {"offset": 11, "type": "i8", "scale": 0.0078125, "bias": 0.5}},
     "buttons": {"trigger": {"offset": 13, "bit": 0}, "a": {"offset": 13, "bit": 1}}}

Offsets count from the first byte hidapi's ``read()`` returns, which is the report id when the
device numbers its reports (``report_id`` set) — reports with another id are skipped. A value is
``raw * scale + bias`` clamped to [0, 1] (0 open, 1 fully curled). Types: u8, i8, u16le, u16be,
i16le, i16be, u32le, u32be, i32le, i32be, f32le, f32be.

The device object is anything with hidapi's ``open(vid, pid)``, ``read(size, timeout_ms)``
(a list of ints, empty on timeout; raises OSError when the device is gone) and ``close()``; the
default is ``hid.device()`` from the hidapi package.
"""

from __future__ import annotations

import logging
import math
import os
import struct
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any, Protocol

from ..core.formats.frame import TrackerFrame
from ..core.model.humanoid import FINGERS
from .documents import check_document_header, read_json_document
from .source_base import SourceError, SourceUnavailable, ThreadedSource
from .sources import SourceSpec

log = logging.getLogger(__name__)

MAP_FORMAT = "selfcontact_retarget.hid_map"
MAP_VERSION = 1

VALUE_TYPES: Mapping[str, struct.Struct] = MappingProxyType({
    "u8": struct.Struct("<B"), "i8": struct.Struct("<b"),
    "u16le": struct.Struct("<H"), "u16be": struct.Struct(">H"),
    "i16le": struct.Struct("<h"), "i16be": struct.Struct(">h"),
    "u32le": struct.Struct("<I"), "u32be": struct.Struct(">I"),
    "i32le": struct.Struct("<i"), "i32be": struct.Struct(">i"),
    "f32le": struct.Struct("<f"), "f32be": struct.Struct(">f"),
})


class ReportMapError(ValueError):
    """A report map that cannot be used; the message names the field."""


class HidReportError(ValueError):
    """A report that does not fit the map (too short)."""


@dataclass(frozen=True)
class ValueField:
    offset: int
    type: str
    scale: float = 1.0
    bias: float = 0.0

    def read(self, report: bytes) -> float:
        fmt = VALUE_TYPES[self.type]
        if self.offset + fmt.size > len(report):
            raise HidReportError(f"report of {len(report)} bytes is too short for a "
                                 f"{self.type} at offset {self.offset}")
        (raw,) = fmt.unpack_from(report, self.offset)
        value = raw * self.scale + self.bias
        return min(1.0, max(0.0, value)) if math.isfinite(value) else math.nan


@dataclass(frozen=True)
class ButtonField:
    offset: int
    bit: int

    def read(self, report: bytes) -> bool:
        if self.offset >= len(report):
            raise HidReportError(f"report of {len(report)} bytes has no button byte at offset "
                                 f"{self.offset}")
        return bool(report[self.offset] >> self.bit & 1)


@dataclass(frozen=True)
class ReportMap:
    """Where a glove's values sit in its input report (see the module docstring)."""

    vid: int
    pid: int
    fingers: Mapping[str, ValueField]
    splays: Mapping[str, ValueField] = field(default_factory=dict)
    buttons: Mapping[str, ButtonField] = field(default_factory=dict)
    report_id: int | None = None
    report_length: int = 64
    name: str = "HID glove"

    def __post_init__(self) -> None:
        for name in ("fingers", "splays", "buttons"):
            object.__setattr__(self, name, MappingProxyType(dict(getattr(self, name))))

    def decode(self, report: bytes | bytearray | list[int]) -> tuple[dict[str, float],
                                                                   dict[str, float],
                                                                   frozenset[str]] | None:
        """(curls, splays, buttons) by finger/button name from one report, or None when the
        report carries another report id. Raises :class:`HidReportError` for a short report."""
        data = bytes(report)
        if self.report_id is not None:
            if not data:
                raise HidReportError("empty report")
            if data[0] != self.report_id:
                return None
        curls = {f: v.read(data) for f, v in self.fingers.items()}
        splays = {f: v.read(data) for f, v in self.splays.items()}
        buttons = frozenset(b for b, spec in self.buttons.items() if spec.read(data))
        return curls, splays, buttons


def _int_field(data: Mapping[str, Any], key: str, where: str, lo: int, hi: int) -> int:
    value = data.get(key)
    if isinstance(value, str):
        try:
            value = int(value, 0)
        except ValueError:
            raise ReportMapError(f"{where}.{key}: expected an integer (or '0x..' text), got "
                                 f"{_shown(value)}") from None
    if not isinstance(value, int) or isinstance(value, bool) or not lo <= value <= hi:
        raise ReportMapError(f"{where}.{key}: expected an integer in [{lo}, {hi}], got "
                             f"{_shown(value)}")
    return value


def _number(data: Mapping[str, Any], key: str, where: str, default: float) -> float:
    value = data.get(key, default)
    try:
        number = float(value) if isinstance(value, (int, float)) and \
            not isinstance(value, bool) else math.nan
    except OverflowError:  # an integer beyond any float
        number = math.nan
    if not math.isfinite(number):
        raise ReportMapError(f"{where}.{key}: expected a finite number, got "
                             f"{_shown(value)}")
    return number


def _shown(value: Any) -> str:
    """``value`` for an error message, cut short (an integer too long to print included)."""
    try:
        text = repr(value)
    except ValueError:
        return "an integer too long to print"
    return text if len(text) <= 40 else text[:37] + "..."


def _value_fields(data: Any, where: str, length: int) -> dict[str, ValueField]:
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ReportMapError(f"{where}: expected an object finger -> field, got "
                             f"{type(data).__name__}")
    out = {}
    for finger, spec in data.items():
        here = f"{where}.{finger}"
        if finger not in FINGERS:
            raise ReportMapError(f"{here}: fingers are {list(FINGERS)}, got {finger!r}")
        if not isinstance(spec, dict):
            raise ReportMapError(f"{here}: expected an object with offset, type, scale")
        kind = spec.get("type", "u8")
        if not isinstance(kind, str) or kind not in VALUE_TYPES:
            raise ReportMapError(f"{here}.type: expected one of {list(VALUE_TYPES)}, got "
                                 f"{kind!r}")
        offset = _int_field(spec, "offset", here, 0, length - VALUE_TYPES[kind].size)
        out[finger] = ValueField(offset, kind, _number(spec, "scale", here, 1.0),
                                 _number(spec, "bias", here, 0.0))
    return out


def report_map_from_json(data: Any, source: str = "<report map>") -> ReportMap:
    """A :class:`ReportMap` from parsed JSON; raises :class:`ReportMapError` naming the field."""
    data = check_document_header(data, source, MAP_FORMAT, MAP_VERSION, "report map",
                                 ReportMapError)
    vid = _int_field(data, "vid", source, 0, 0xFFFF)
    pid = _int_field(data, "pid", source, 0, 0xFFFF)
    length = _int_field(data, "report_length", source, 1, 4096) \
        if "report_length" in data else 64
    report_id = None if data.get("report_id") is None else \
        _int_field(data, "report_id", source, 0, 255)
    fingers = _value_fields(data.get("fingers"), f"{source}: fingers", length)
    if not fingers:
        raise ReportMapError(f"{source}: fingers: the map must place at least one finger")
    splays = _value_fields(data.get("splays"), f"{source}: splays", length)
    buttons: dict[str, ButtonField] = {}
    raw_buttons = data.get("buttons") or {}
    if not isinstance(raw_buttons, dict):
        raise ReportMapError(f"{source}: buttons: expected an object name -> {{offset, bit}}")
    for name, spec in raw_buttons.items():
        here = f"{source}: buttons.{name}"
        if not isinstance(name, str) or not name.isidentifier() or not isinstance(spec, dict):
            raise ReportMapError(f"{here}: expected a simple name and an object {{offset, bit}}")
        buttons[name] = ButtonField(_int_field(spec, "offset", here, 0, length - 1),
                                    _int_field(spec, "bit", here, 0, 7))
    name = data.get("name", "HID glove")
    return ReportMap(vid, pid, fingers, splays, buttons, report_id, length, str(name))


def load_report_map(path: str | os.PathLike[str]) -> ReportMap:
    return report_map_from_json(read_json_document(path, "report map", ReportMapError),
                                str(path))


class HidDevice(Protocol):
    def open(self, vendor_id: int, product_id: int) -> None: ...

    def read(self, max_length: int, timeout_ms: int = 0) -> list[int]: ...

    def close(self) -> None: ...


def _hidapi_device() -> HidDevice:
    try:
        import hid
    except ImportError:
        raise SourceUnavailable("the 'hidapi' package is not installed (pip install hidapi)") \
            from None
    return hid.device()


class HidGloveSource(ThreadedSource):
    """A HID glove read on its own thread through a report map."""

    def __init__(self, spec: str, report_map: ReportMap, hand: str,
                 vid: int | None = None, pid: int | None = None,
                 device_factory: Callable[[], HidDevice] | None = None,
                 stale_after: float = 0.5) -> None:
        super().__init__(spec, stale_after=stale_after)
        if hand not in ("l", "r"):
            raise SourceError(f"{spec}: hand must be 'l' or 'r', got {hand!r}")
        self.report_map = report_map
        self.hand = hand
        self.vid = report_map.vid if vid is None else vid
        self.pid = report_map.pid if pid is None else pid
        self._factory = device_factory or _hidapi_device
        self._device: HidDevice | None = None

    def _connect(self) -> None:
        device = self._factory()
        try:
            device.open(self.vid, self.pid)
        except OSError as exc:
            raise OSError(f"cannot open HID device {self.vid:04x}:{self.pid:04x}: {exc}") \
                from None
        self._device = device

    def _disconnect(self) -> None:
        device, self._device = self._device, None
        if device is not None:
            device.close()

    def _read(self) -> None:
        device = self._device
        if device is None:
            raise OSError("device closed")
        reports = []
        timeout_ms = int(self.read_timeout * 1000)
        for _ in range(64):  # drain what is queued; publish only the newest
            report = device.read(self.report_map.report_length, timeout_ms)
            if not report:
                break
            timeout_ms = 0
            reports.append(report)
        if reports:
            self.process(reports)

    def process(self, reports: list[list[int]]) -> None:
        """Decode reports as read (oldest first) and publish the newest that decodes (short or
        garbled reports are counted and skipped)."""
        newest = None
        for report in reports:
            self._count_received()
            try:
                decoded = self.report_map.decode(report)
            except (HidReportError, TypeError, ValueError, OverflowError) as exc:
                self._count_malformed(str(exc))
                continue
            if decoded is not None:
                newest = decoded
        if newest is not None:
            curls, splays, buttons = newest
            h = self.hand
            self._publish(TrackerFrame(
                self.clock(),
                curls={f"{f}_{h}": v for f, v in curls.items()},
                splays={f"{f}_{h}": v for f, v in splays.items()},
                buttons=frozenset(f"{b}_{h}" for b in buttons)))


def _parse_ids(spec: SourceSpec) -> tuple[int | None, int | None]:
    if not spec.location:
        return None, None
    vid_text, sep, pid_text = spec.location.partition(":")
    try:
        vid, pid = int(vid_text, 16), int(pid_text, 16)
    except ValueError:
        raise SourceError(f"{spec.text}: expected hid://VID:PID in hex (e.g. hid://1915:eeee), "
                          f"got {spec.location!r}") from None
    if not sep or not (0 <= vid <= 0xFFFF and 0 <= pid <= 0xFFFF):
        raise SourceError(f"{spec.text}: expected hid://VID:PID with 4-digit hex ids, got "
                          f"{spec.location!r}")
    return vid, pid


def source_from_spec(spec: SourceSpec) -> HidGloveSource:
    unknown = set(spec.options) - {"map", "hand", "stale"}
    if unknown:
        raise SourceError(f"{spec.text}: unknown option(s) {sorted(unknown)}; hid:// takes map, "
                          "hand and stale")
    map_path = spec.option("map")
    if not map_path:
        raise SourceError(f"{spec.text}: hid:// needs map=PATH, a JSON report map (see "
                          "devices/hid_glove.py)")
    try:
        report_map = load_report_map(map_path)
    except ReportMapError as exc:
        raise SourceError(str(exc)) from None
    vid, pid = _parse_ids(spec)
    return HidGloveSource(spec.text, report_map, spec.choice("hand", ("l", "r")), vid, pid,
                          stale_after=spec.number("stale", 0.5, minimum=0.01))
