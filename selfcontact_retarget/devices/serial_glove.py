"""LucidGloves / OpenGloves flex-sensor gloves over a serial port (pyserial).

``serial:///dev/ttyUSB0?baud=115200&hand=r&bits=auto`` or ``serial://auto?hand=l`` (probe the
USB serial ports for one that speaks the protocol).

The glove sends one line per sample, newline terminated, in either encoding:

- alpha (OpenGloves): ``A<thumb>B<index>C<middle>D<ring>E<pinky>`` curls, optional splays
  ``(AB)<v>`` .. ``(EB)<v>``, joystick ``F<x>G<y>``, and buttons as bare letters: ``H`` joystick
  click, ``I`` trigger, ``J`` A, ``K`` B, ``L`` grab, ``M`` pinch, ``N`` menu, ``O`` calibrate.
  Per-joint keys such as ``(BAA)`` are accepted and ignored.
- legacy (early LucidGloves): ``thumb&index&middle&ring&pinky&joyX&joyY&joyClick&trigger&A&B&
  grab&pinch[&menu&calibrate]``.

Values are 10-bit (0..1023) or 12-bit (0..4095); ``bits=auto`` starts at 10 and switches to 12
for good as soon as a value above 1023 arrives. Curls are published normalised to [0, 1] (0 open,
1 fully curled) on channels ``index_r`` etc., splays likewise in [0, 1], buttons as
``trigger_r``, ``a_r``, ``b_r``, ``grab_r``, ``pinch_r``, ``menu_r``, ``calibrate_r``,
``joystick_r``. A garbage line is counted and skipped; an unplugged glove turns the source
stale and it reopens the port as soon as the port is back.
"""

from __future__ import annotations

import logging
import re
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

from ..core.formats.frame import TrackerFrame
from ..core.model.humanoid import FINGERS
from .source_base import SourceError, SourceUnavailable, ThreadedSource
from .sources import SourceSpec

log = logging.getLogger(__name__)

DEFAULT_BAUD = 115200
MAX_LINE = 256
"""Bytes; a longer run without a newline is garbage and is dropped."""

PROBE_SECONDS = 0.6
"""How long auto-detection listens on each candidate port for a valid glove line."""

KNOWN_USB_IDS = frozenset({
    (0x10C4, 0xEA60),  # Silicon Labs CP210x (ESP32 dev boards)
    (0x1A86, 0x7523),  # WCH CH340
    (0x1A86, 0x55D4),  # WCH CH9102
    (0x0403, 0x6001),  # FTDI FT232
    (0x303A, 0x1001),  # Espressif native USB
    (0x2341, 0x0043), (0x2341, 0x0001), (0x2341, 0x8036),  # Arduino
})
"""USB serial adapters the glove boards are built on, probed first by ``serial://auto``."""

_FINGER_KEYS = {"A": "thumb", "B": "index", "C": "middle", "D": "ring", "E": "pinky"}
BUTTON_KEYS: MappingProxyType[str, str] = MappingProxyType({
    "H": "joystick", "I": "trigger", "J": "a", "K": "b", "L": "grab", "M": "pinch",
    "N": "menu", "O": "calibrate",
})
"""Alpha-encoding button letters -> button names (the side is appended: ``trigger_r``)."""

_LEGACY_BUTTONS = ("joystick", "trigger", "a", "b", "grab", "pinch", "menu", "calibrate")
_TOKEN = re.compile(r"\(([A-Z]{2,3})\)(-?\d+)|([A-Z])(-?\d*)")


class GloveLineError(ValueError):
    """A line that is not a glove sample."""


@dataclass(frozen=True)
class GloveSample:
    """One parsed line, raw integer readings: ``curls`` finger -> value, ``splays`` finger ->
    value, ``buttons`` pressed names (no side), ``joystick`` (x, y) or None."""

    curls: MappingProxyType[str, int]
    splays: MappingProxyType[str, int]
    buttons: frozenset[str]
    joystick: tuple[int, int] | None

    @property
    def peak(self) -> int:
        values = [*self.curls.values(), *self.splays.values()]
        return max(values) if values else 0


def parse_glove_line(line: bytes | str) -> GloveSample:
    """Parse one glove line (alpha or legacy encoding, without or with its line ending)."""
    if isinstance(line, bytes):
        try:
            text = line.decode("ascii")
        except UnicodeDecodeError:
            raise GloveLineError(f"glove line is not ASCII: {line[:40]!r}") from None
    else:
        text = line
    text = text.strip()
    if not text:
        raise GloveLineError("empty glove line")
    if "&" in text:
        return _parse_legacy(text)
    return _parse_alpha(text)


def _int(text: str, what: str) -> int:
    if not text or len(text) > 6:
        raise GloveLineError(f"glove {what} value {text!r} is not a number of at most 6 digits")
    try:
        return int(text)
    except ValueError:
        raise GloveLineError(f"glove {what} value {text!r} is not an integer") from None


def _parse_alpha(text: str) -> GloveSample:
    curls: dict[str, int] = {}
    splays: dict[str, int] = {}
    buttons: set[str] = set()
    joy: dict[str, int] = {}
    pos = 0
    while pos < len(text):
        match = _TOKEN.match(text, pos)
        if match is None:
            raise GloveLineError(f"unexpected {text[pos:pos + 8]!r} at column {pos} of glove "
                                 f"line {text[:40]!r}")
        pos = match.end()
        group, group_value, key, value = match.groups()
        if group is not None:
            if len(group) == 2 and group[1] == "B" and group[0] in _FINGER_KEYS:
                splays[_FINGER_KEYS[group[0]]] = _int(group_value, f"splay {group}")
            # Per-joint curls ((BAA) ...) and unknown groups: accepted, not used.
            continue
        if key in _FINGER_KEYS:
            curls[_FINGER_KEYS[key]] = _int(value, f"curl {key}")
        elif key in ("F", "G"):
            joy[key] = _int(value, f"joystick {key}")
        elif key in BUTTON_KEYS:
            if value:
                # Some firmware sends a value with a button letter; nonzero means pressed.
                if _int(value, f"button {key}"):
                    buttons.add(BUTTON_KEYS[key])
            else:
                buttons.add(BUTTON_KEYS[key])
        else:
            # Haptic and other keys (P..Z) are not ours; a line made only of them is no sample.
            continue
    if not curls:
        raise GloveLineError(f"glove line has no finger curl (A..E): {text[:40]!r}")
    joystick = (joy["F"], joy["G"]) if "F" in joy and "G" in joy else None
    return GloveSample(MappingProxyType(curls), MappingProxyType(splays), frozenset(buttons),
                       joystick)


def _parse_legacy(text: str) -> GloveSample:
    fields = text.split("&")
    if not 5 <= len(fields) <= 15:
        raise GloveLineError(f"legacy glove line has {len(fields)} fields, expected 5 to 15: "
                             f"{text[:40]!r}")
    values = [_int(f.strip(), f"field {i}") for i, f in enumerate(fields)]
    curls = dict(zip(FINGERS, values[:5], strict=True))
    joystick = (values[5], values[6]) if len(values) >= 7 else None
    buttons = {name for name, v in zip(_LEGACY_BUTTONS, values[7:], strict=False) if v}
    return GloveSample(MappingProxyType(curls), MappingProxyType({}), frozenset(buttons),
                       joystick)


class GloveScale:
    """Maps raw readings to [0, 1]; ``bits`` 10, 12 or None for auto (10, then 12 for good
    once a reading above 1023 is seen)."""

    def __init__(self, bits: int | None = None) -> None:
        self.auto = bits is None
        self.bits = 10 if bits is None else bits

    def observe(self, sample: GloveSample) -> None:
        if self.auto and self.bits == 10 and sample.peak > 1023:
            log.info("glove values above 1023: switching to the 12-bit range")
            self.bits = 12

    def normalised(self, value: int) -> float:
        top = (1 << self.bits) - 1
        return min(1.0, max(0.0, value / top))


def frame_from_sample(sample: GloveSample, hand: str, scale: GloveScale,
                      time_s: float) -> TrackerFrame:
    """A TrackerFrame for one glove sample of ``hand`` ("l" or "r")."""
    return TrackerFrame(
        time_s,
        curls={f"{f}_{hand}": scale.normalised(v) for f, v in sample.curls.items()},
        splays={f"{f}_{hand}": scale.normalised(v) for f, v in sample.splays.items()},
        buttons=frozenset(f"{b}_{hand}" for b in sample.buttons),
    )


class LineSplitter:
    """Bytes in, complete lines out; a run longer than :data:`MAX_LINE` without a newline is
    dropped and counted, up to and including the newline that ends it (its tail is no line)."""

    def __init__(self) -> None:
        self.buffer = bytearray()
        self.overflows = 0
        self._discarding = False

    def feed(self, data: bytes) -> list[bytes]:
        self.buffer += data
        if self._discarding:
            end = self.buffer.find(b"\n")
            if end < 0:
                self.buffer.clear()
                return []
            del self.buffer[: end + 1]
            self._discarding = False
        *lines, rest = bytes(self.buffer).split(b"\n")
        self.buffer = bytearray(rest)
        if len(self.buffer) > MAX_LINE:
            self.buffer.clear()
            self.overflows += 1
            self._discarding = True
        out = []
        for line in lines:
            if len(line) > MAX_LINE:
                self.overflows += 1
            elif line.strip(b"\r \t\0"):
                out.append(line.strip(b"\r \t\0"))
        return out


PortLister = Callable[[], Sequence[str]]


def usb_serial_ports() -> list[str]:
    """Serial ports worth probing for a glove: known USB adapters first, then other USB/ACM
    ports."""
    from serial.tools import list_ports

    known, other = [], []
    for info in list_ports.comports():
        if info.vid is not None and (info.vid, info.pid) in KNOWN_USB_IDS:
            known.append(info.device)
        elif info.vid is not None or "ACM" in info.device or "USB" in info.device:
            other.append(info.device)
    return known + other


class SerialGloveSource(ThreadedSource):
    """A LucidGloves-protocol glove on a serial port, read on its own thread."""

    read_timeout = 0.05

    def __init__(self, spec: str, port: str, hand: str, baud: int = DEFAULT_BAUD,
                 bits: int | None = None, stale_after: float = 0.5,
                 list_ports: PortLister | None = None) -> None:
        super().__init__(spec, stale_after=stale_after)
        if hand not in ("l", "r"):
            raise SourceError(f"{spec}: hand must be 'l' or 'r', got {hand!r}")
        self.port = port
        self.hand = hand
        self.baud = baud
        self.scale = GloveScale(bits)
        self._list_ports = list_ports or usb_serial_ports
        self._serial: Any = None
        self._lines = LineSplitter()
        self.active_port: str | None = None

    def _open_port(self, port: str) -> Any:  # a serial.Serial
        import serial

        return serial.Serial(port, self.baud, timeout=self.read_timeout)

    def _connect(self) -> None:
        try:
            import serial  # noqa: F401
        except ImportError:
            raise SourceUnavailable("the 'pyserial' package is not installed "
                                    "(pip install pyserial)") from None
        self._lines = LineSplitter()
        if self.port != "auto":
            self._serial = self._open_port(self.port)
            self.active_port = self.port
            return
        for candidate in self._list_ports():
            if self._stop_event.is_set():
                break
            try:
                port = self._open_port(candidate)
            except Exception as exc:
                log.debug("glove probe: cannot open %s: %s", candidate, exc)
                continue
            if self._probe(port):
                log.info("glove found on %s", candidate)
                self._serial = port
                self.active_port = candidate
                return
            port.close()
        raise OSError("no serial port sends glove data (probed: "
                      f"{', '.join(self._list_ports()) or 'none found'})")

    def _probe(self, port: Any) -> bool:
        splitter = LineSplitter()
        deadline = time.monotonic() + PROBE_SECONDS
        while time.monotonic() < deadline:
            try:
                data = port.read(port.in_waiting or 1)
            except Exception:
                return False
            for line in splitter.feed(data):
                try:
                    parse_glove_line(line)
                    return True
                except GloveLineError:
                    continue
        return False

    def _disconnect(self) -> None:
        port, self._serial = self._serial, None
        if port is not None:
            try:
                port.close()
            except Exception as exc:
                log.debug("closing %s: %s", self.active_port, exc)

    def _read(self) -> None:
        port = self._serial
        if port is None:
            raise OSError("port closed")
        data = port.read(port.in_waiting or 1)
        if data:
            self.process(data)

    def process(self, data: bytes) -> None:
        """Split received bytes into lines, parse them and publish the newest sample (garbage
        lines counted and skipped)."""
        lines = self._lines.feed(data)
        if self._lines.overflows:
            self._count_malformed(f"{self._lines.overflows} over-long line(s)",
                                  self._lines.overflows)
            self._lines.overflows = 0
        newest: GloveSample | None = None
        for line in lines:
            self._count_received()
            try:
                sample = parse_glove_line(line)
            except GloveLineError as exc:
                self._count_malformed(str(exc))
                continue
            self.scale.observe(sample)
            newest = sample
        if newest is not None:
            self._publish(frame_from_sample(newest, self.hand, self.scale, self.clock()))


def source_from_spec(spec: SourceSpec) -> SerialGloveSource:
    unknown = set(spec.options) - {"baud", "hand", "bits", "stale"}
    if unknown:
        raise SourceError(f"{spec.text}: unknown option(s) {sorted(unknown)}; serial:// takes "
                          "baud, hand, bits and stale")
    port = spec.location or "auto"
    hand = spec.choice("hand", ("l", "r"))
    bits_text = spec.choice("bits", ("auto", "10", "12"), "auto")
    bits = None if bits_text == "auto" else int(bits_text)
    return SerialGloveSource(spec.text, port, hand, spec.integer("baud", DEFAULT_BAUD, 300),
                             bits, spec.number("stale", 0.5, minimum=0.01))
