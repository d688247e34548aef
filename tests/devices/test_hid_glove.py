"""HID gloves through an injected device object with hidapi's read() interface."""

from __future__ import annotations

import json
import queue
import struct
import threading
import time

import pytest

from selfcontact_retarget.devices.hid_glove import (
    HidGloveSource,
    ReportMapError,
    load_report_map,
    report_map_from_json,
)
from selfcontact_retarget.devices.source_base import SourceError, SourceState
from selfcontact_retarget.devices.sources import open_source

from .helpers import wait_until

MAP = {
    "format": "selfcontact_retarget.hid_map", "version": 1, "name": "test glove",
    "vid": "0x1915", "pid": "0xEEEE", "report_id": 3, "report_length": 16,
    "fingers": {f: {"offset": 1 + 2 * i, "type": "u16le", "scale": 1 / 4095}
                for i, f in enumerate(("thumb", "index", "middle", "ring", "pinky"))},
    "splays": {"index": {"offset": 11, "type": "i8", "scale": 1 / 256, "bias": 0.5}},
    "buttons": {"trigger": {"offset": 12, "bit": 0}, "a": {"offset": 12, "bit": 3}},
}


def report(curls, splay=0, buttons=0, report_id=3) -> list[int]:
    raw = struct.pack("<B5HbB3x", report_id, *curls, splay, buttons)
    return list(raw)


class FakeHid:
    """hidapi's device interface backed by a queue; ``unplug`` makes reads fail like a
    removed device."""

    def __init__(self, bus: FakeBus) -> None:
        self.bus = bus
        self.opened: tuple[int, int] | None = None

    def open(self, vendor_id: int, product_id: int) -> None:
        if not self.bus.present.is_set():
            raise OSError("open failed")
        self.opened = (vendor_id, product_id)
        self.bus.opens.append(self.opened)

    def read(self, max_length: int, timeout_ms: int = 0) -> list[int]:
        if not self.bus.present.is_set():
            raise OSError("read error")
        try:
            data = self.bus.reports.get(timeout=timeout_ms / 1000)
        except queue.Empty:
            return []
        return data[:max_length]

    def close(self) -> None:
        self.opened = None


class FakeBus:
    def __init__(self) -> None:
        self.present = threading.Event()
        self.present.set()
        self.reports: queue.Queue[list[int]] = queue.Queue()
        self.opens: list[tuple[int, int]] = []


def make_source(bus: FakeBus) -> HidGloveSource:
    return HidGloveSource("hid://test", report_map_from_json(MAP), "l",
                          device_factory=lambda: FakeHid(bus))


def _fresh(source):
    frame = source.poll()
    return None if frame is None or frame.stale else frame


def test_reports_become_curls_splays_and_buttons() -> None:
    bus = FakeBus()
    with make_source(bus) as source:
        bus.reports.put(report([0, 4095, 2048, 100, 4000], splay=-64, buttons=0b1001))
        frame = wait_until(lambda: _fresh(source))
        assert bus.opens == [(0x1915, 0xEEEE)]
    assert frame.curls["thumb_l"] == 0.0 and frame.curls["index_l"] == 1.0
    assert frame.curls["middle_l"] == pytest.approx(2048 / 4095)
    assert frame.splays["index_l"] == pytest.approx(0.25)
    assert frame.buttons == {"trigger_l", "a_l"}


def test_other_report_ids_are_skipped_and_short_reports_counted() -> None:
    bus = FakeBus()
    with make_source(bus) as source:
        bus.reports.put(report([4095] * 5, report_id=9))
        bus.reports.put([3, 1, 2])
        bus.reports.put(report([1000] * 5))
        wait_until(lambda: _fresh(source))
        assert source.status.received == 3
        assert source.status.malformed == 1
        assert _fresh(source).curls["thumb_l"] == pytest.approx(1000 / 4095)


def test_unplug_goes_stale_and_replug_reconnects_within_a_second() -> None:
    bus = FakeBus()
    with make_source(bus) as source:
        bus.reports.put(report([10] * 5))
        wait_until(lambda: _fresh(source))
        bus.present.clear()
        wait_until(lambda: source.status.state is SourceState.DISCONNECTED)
        assert source.poll().stale and "read error" in source.status.message
        bus.present.set()
        back = time.monotonic()
        def streaming():
            bus.reports.put(report([20] * 5))
            return _fresh(source)
        wait_until(streaming, interval=0.01)
        assert time.monotonic() - back < 1.0
        assert source.status.reconnects == 1


@pytest.mark.parametrize("change, fragment", [
    ({"format": "other"}, "format"),
    ({"vid": "zz"}, "vid"),
    ({"pid": 70000}, "pid"),
    ({"fingers": {}}, "at least one finger"),
    ({"fingers": {"toe": {"offset": 1}}}, "fingers are"),
    ({"fingers": {"thumb": {"offset": 15, "type": "u16le"}}}, "offset"),
    ({"fingers": {"thumb": {"offset": 1, "type": "u24"}}}, "type"),
    ({"fingers": {"thumb": {"offset": 1, "scale": "big"}}}, "scale"),
    ({"buttons": {"trigger": {"offset": 1, "bit": 8}}}, "bit"),
])
def test_bad_report_maps_name_the_field(change, fragment, tmp_path) -> None:
    path = tmp_path / "map.json"
    path.write_text(json.dumps({**MAP, **change}))
    with pytest.raises(ReportMapError) as info:
        load_report_map(path)
    assert fragment in str(info.value)
    with pytest.raises(SourceError):
        open_source(f"hid://1915:eeee?map={path}&hand=l")


def test_spec_ids_override_the_map(tmp_path) -> None:
    path = tmp_path / "map.json"
    path.write_text(json.dumps(MAP))
    from selfcontact_retarget.devices.sources import make_source as make

    source = make(f"hid://046d:c52b?map={path}&hand=r")
    assert (source.vid, source.pid, source.hand) == (0x046D, 0xC52B, "r")
    default = make(f"hid://?map={path}&hand=l")
    assert (default.vid, default.pid) == (0x1915, 0xEEEE)
    with pytest.raises(SourceError, match="VID:PID"):
        make(f"hid://nothex?map={path}&hand=l")
