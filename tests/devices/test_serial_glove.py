"""The LucidGloves serial glove: the line parser, and a real pty pair with pyserial including
unplug (closing the pty) and replug (a new pty behind the same path)."""

from __future__ import annotations

import os
import time
from pathlib import Path

import pytest

from selfcontact_retarget.devices.serial_glove import (
    GloveLineError,
    GloveScale,
    SerialGloveSource,
    frame_from_sample,
    parse_glove_line,
)
from selfcontact_retarget.devices.source_base import SourceState
from selfcontact_retarget.devices.sources import open_source

from .helpers import wait_until

pytestmark = pytest.mark.skipif(not hasattr(os, "openpty"), reason="needs pseudo-terminals")


def test_alpha_line_with_splay_and_buttons() -> None:
    sample = parse_glove_line(b"A100B200C300D400E1023(AB)512(BB)10F511G400IJL(BAA)77\r\n")
    assert dict(sample.curls) == {"thumb": 100, "index": 200, "middle": 300, "ring": 400,
                                  "pinky": 1023}
    assert dict(sample.splays) == {"thumb": 512, "index": 10}
    assert sample.buttons == {"trigger", "a", "grab"}
    assert sample.joystick == (511, 400)


def test_legacy_line() -> None:
    sample = parse_glove_line("1023&0&512&256&128&511&511&0&1&0&1&0&0\n")
    assert dict(sample.curls) == {"thumb": 1023, "index": 0, "middle": 512, "ring": 256,
                                  "pinky": 128}
    assert sample.buttons == {"trigger", "b"}


@pytest.mark.parametrize("line", [b"", b"hello", b"A12x", b"FG", b"A99999999", b"1&2&3",
                                  b"\xff\xfe", b"(AB)100"])
def test_garbage_lines_raise_the_parser_error(line: bytes) -> None:
    with pytest.raises(GloveLineError):
        parse_glove_line(line)


def test_ranges_10_bit_then_12_bit_for_good() -> None:
    scale = GloveScale(None)
    low = parse_glove_line(b"A1023B0C0D0E0")
    scale.observe(low)
    assert frame_from_sample(low, "l", scale, 0.0).curls["thumb_l"] == 1.0
    high = parse_glove_line(b"A4095B2048C0D0E0")
    scale.observe(high)
    frame = frame_from_sample(high, "l", scale, 0.0)
    assert frame.curls["thumb_l"] == 1.0
    assert frame.curls["index_l"] == pytest.approx(2048 / 4095)
    scale.observe(low)
    assert frame_from_sample(low, "l", scale, 0.0).curls["thumb_l"] == pytest.approx(1023 / 4095)
    fixed = GloveScale(12)
    assert frame_from_sample(low, "r", fixed, 0.0).curls["thumb_r"] == pytest.approx(1023 / 4095)


class Pty:
    """A pseudo-terminal pair whose slave is reached through a stable symlink, so "replugging"
    (a new pair) keeps the port name, like a USB glove coming back on the same device path."""

    def __init__(self, link: Path) -> None:
        self.link = link
        self.master = -1
        self.plug()

    def plug(self) -> None:
        master, slave = os.openpty()
        if self.link.is_symlink():
            self.link.unlink()
        os.symlink(os.ttyname(slave), self.link)
        os.close(slave)
        self.master = master

    def unplug(self) -> None:
        os.close(self.master)
        self.master = -1

    def write(self, data: bytes) -> None:
        os.write(self.master, data)

    def close(self) -> None:
        if self.master >= 0:
            self.unplug()


@pytest.fixture
def pty(tmp_path):
    device = Pty(tmp_path / "ttyGLOVE")
    yield device
    device.close()


def _curl(source, channel):
    frame = source.poll()
    return None if frame is None or frame.stale else frame.curls.get(channel)


def test_stream_over_a_real_pty(pty) -> None:
    with open_source(f"serial://{pty.link}?hand=r&bits=10") as source:
        wait_until(lambda: source.status.state is SourceState.WAITING)
        pty.write(b"A0B512C1023D0E0I\n")
        wait_until(lambda: _curl(source, "index_r") is not None)
        frame = source.poll()
        assert frame.curls["index_r"] == pytest.approx(512 / 1023)
        assert frame.curls["middle_r"] == 1.0
        assert frame.buttons == {"trigger_r"}
        # garbage in between: counted, skipped, the stream goes on
        pty.write(b"\x00\xffnoise\nA5B\n" + b"x" * 600 + b"\nA1023B0C0D0E0\n")
        wait_until(lambda: _curl(source, "thumb_r") == 1.0)
        assert source.status.malformed >= 3
        # a line split across two writes is joined
        pty.write(b"A0B10")
        time.sleep(0.05)
        pty.write(b"23C0D0E0\n")
        wait_until(lambda: _curl(source, "index_r") == 1.0)


def test_unplug_marks_stale_and_replug_reconnects_within_a_second(pty) -> None:
    with open_source(f"serial://{pty.link}?hand=l") as source:
        wait_until(lambda: source.status.state is SourceState.WAITING)
        pty.write(b"A100B100C100D100E100\n")
        wait_until(lambda: _curl(source, "thumb_l") is not None)
        pty.unplug()
        wait_until(lambda: source.status.state is SourceState.DISCONNECTED)
        stale = source.poll()
        assert stale.stale and stale.curls["thumb_l"] == pytest.approx(100 / 1023)
        assert "disconnected" in source.status.text
        pty.plug()
        back = time.monotonic()
        # a glove streams continuously; keep sending until the source sees it
        def fresh():
            pty.write(b"A900B100C100D100E100\n")
            return _curl(source, "thumb_l") == pytest.approx(900 / 1023)
        wait_until(fresh, interval=0.01)
        assert time.monotonic() - back < 1.0
        assert source.status.reconnects == 1 and source.status.ok


def test_auto_detection_probes_ports_for_glove_lines(pty, tmp_path) -> None:
    silent = Pty(tmp_path / "ttySILENT")
    try:
        source = SerialGloveSource("serial://auto?hand=r", "auto", "r",
                                   list_ports=lambda: [str(tmp_path / "missing"),
                                                       str(silent.link), str(pty.link)])
        with source:
            def stream():
                pty.write(b"A1B2C3D4E5\n")
                return source.active_port
            wait_until(stream, interval=0.02)
            assert source.active_port == str(pty.link)
            wait_until(lambda: (pty.write(b"A0B0C0D0E1023\n"), _curl(source, "pinky_r"))[1])
    finally:
        silent.close()
