"""Open Sound Control 1.0 packets: parse messages and (nested) bundles, and encode them.

Only what a receiver needs and a test sender uses. Every malformed input raises
:class:`OscError` (never an IndexError or struct.error from inside), so a receiver can count the
packet and move on.
"""

from __future__ import annotations

import struct
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

BUNDLE_TAG = b"#bundle\0"
MAX_BUNDLE_DEPTH = 8
"""Bundles nested deeper than this are refused (a packet cannot make the parser recurse
without bound)."""

OscArgument = int | float | str | bytes | bool | None


class OscError(ValueError):
    """A packet that is not valid OSC; the message says where and why."""


@dataclass(frozen=True)
class OscMessage:
    """One OSC message: ``address`` ("/VMC/Ext/Tra/Pos") and its typed ``arguments``."""

    address: str
    arguments: tuple[OscArgument, ...]


_INT = struct.Struct(">i")
_FLOAT = struct.Struct(">f")
_UINT64 = struct.Struct(">Q")


def _read_string(data: bytes, offset: int) -> tuple[str, int]:
    end = data.find(b"\0", offset)
    if end < 0:
        raise OscError(f"OSC string at byte {offset} has no terminating NUL")
    try:
        text = data[offset:end].decode("ascii")
    except UnicodeDecodeError:
        # OSC strings are ASCII; some senders use UTF-8 names, which we accept.
        try:
            text = data[offset:end].decode("utf-8")
        except UnicodeDecodeError as exc:
            raise OscError(f"OSC string at byte {offset} is not text: {exc}") from None
    padded = (end + 4) & ~3
    if padded > len(data):
        raise OscError(f"OSC string at byte {offset} runs past the end of the packet")
    return text, padded


def _unpack(fmt: struct.Struct, data: bytes, offset: int, tag: str) -> tuple[object, int]:
    if offset + fmt.size > len(data):
        raise OscError(f"OSC argument '{tag}' at byte {offset} needs {fmt.size} bytes; the "
                       f"packet has {len(data) - offset} left")
    return fmt.unpack_from(data, offset)[0], offset + fmt.size


_FIXED_TAGS = {"f": "f", "i": "i", "d": "d", "h": "q", "t": "Q", "c": "i", "r": "i", "m": "i"}
"""Type tags of fixed size -> their struct code (big endian); a run of them unpacks at once."""
_CONSTANT_TAGS: dict[str, OscArgument] = {"T": True, "F": False, "N": None, "I": None}
_PLAN_CACHE: dict[str, tuple[tuple[str, object], ...]] = {}
_PLAN_CACHE_SIZE = 256
_PLAN_CACHE_TAGS = 32
"""Plans are cached for type tag strings up to this long (what real senders repeat), for at
most :data:`_PLAN_CACHE_SIZE` of them, so a sender of random tags cannot grow memory."""


def _plan(tags: str, address: str) -> tuple[tuple[str, object], ...]:
    """How to read the arguments ``tags`` (without the comma) names: steps ("run", Struct),
    ("const", value), ("str", None) or ("blob", None)."""
    plan = _PLAN_CACHE.get(tags)
    if plan is not None:
        return plan
    steps: list[tuple[str, object]] = []
    run = ""
    for tag in tags:
        code = _FIXED_TAGS.get(tag)
        if code is not None:
            run += code
            continue
        if run:
            steps.append(("run", struct.Struct(">" + run)))
            run = ""
        if tag in _CONSTANT_TAGS:
            steps.append(("const", _CONSTANT_TAGS[tag]))
        elif tag in "sS":
            steps.append(("str", None))
        elif tag == "b":
            steps.append(("blob", None))
        else:
            raise OscError(f"unknown OSC type tag {tag!r} in {',' + tags!r} for {address}")
    if run:
        steps.append(("run", struct.Struct(">" + run)))
    plan = tuple(steps)
    if len(tags) <= _PLAN_CACHE_TAGS and len(_PLAN_CACHE) < _PLAN_CACHE_SIZE:
        _PLAN_CACHE[tags] = plan
    return plan


def parse_message(data: bytes) -> OscMessage:
    """One OSC message from ``data`` (bytes, length a multiple of 4)."""
    if not data.startswith(b"/"):
        raise OscError(f"an OSC message starts with '/', got {data[:8]!r}")
    address, offset = _read_string(data, 0)
    if offset >= len(data):
        return OscMessage(address, ())  # type tags are optional in OSC 1.0
    tags, offset = _read_string(data, offset)
    if not tags.startswith(","):
        raise OscError(f"OSC type tags start with ',', got {tags[:8]!r} for {address}")
    args: list[OscArgument] = []
    for kind, how in _plan(tags[1:], address):
        if kind == "run":
            assert isinstance(how, struct.Struct)
            if offset + how.size > len(data):
                raise OscError(f"OSC arguments {how.format[1:]!r} at byte {offset} need "
                               f"{how.size} bytes; the packet has {len(data) - offset} left")
            args.extend(how.unpack_from(data, offset))
            offset += how.size
        elif kind == "const":
            args.append(how)  # type: ignore[arg-type]
        elif kind == "str":
            text, offset = _read_string(data, offset)
            args.append(text)
        else:
            size, offset = _unpack(_INT, data, offset, "b")
            assert isinstance(size, int)
            if size < 0 or offset + size > len(data):
                raise OscError(f"OSC blob of {size} bytes at byte {offset} does not fit the "
                               f"packet ({len(data) - offset} bytes left)")
            args.append(data[offset: offset + size])
            offset = (offset + size + 3) & ~3
    return OscMessage(address, tuple(args))


def parse_packet(data: bytes) -> list[OscMessage]:
    """Every message in an OSC packet, bundles flattened in order."""
    out: list[OscMessage] = []
    _parse_into(bytes(data), out, 0)
    return out


def _parse_into(data: bytes, out: list[OscMessage], depth: int) -> None:
    if len(data) == 0 or len(data) % 4:
        raise OscError(f"an OSC packet is a positive multiple of 4 bytes long, got {len(data)}")
    if not data.startswith(b"#"):
        out.append(parse_message(data))
        return
    if not data.startswith(BUNDLE_TAG):
        raise OscError(f"an OSC bundle starts with {BUNDLE_TAG!r}, got {data[:8]!r}")
    if depth >= MAX_BUNDLE_DEPTH:
        raise OscError(f"OSC bundles nested deeper than {MAX_BUNDLE_DEPTH} levels")
    if len(data) < 16:
        raise OscError(f"an OSC bundle needs a 16-byte header, got {len(data)} bytes")
    offset = 16  # tag and time tag
    while offset < len(data):
        if offset + 4 > len(data):
            raise OscError(f"OSC bundle element size at byte {offset} is cut off")
        (size,) = _INT.unpack_from(data, offset)
        offset += 4
        if size <= 0 or size % 4 or offset + size > len(data):
            raise OscError(f"OSC bundle element of {size} bytes at byte {offset} is not a "
                           f"positive multiple of 4 that fits ({len(data) - offset} left)")
        _parse_into(data[offset: offset + size], out, depth + 1)
        offset += size


# ---------------------------------------------------------------------------------- encoding


def _pad_string(text: str) -> bytes:
    raw = text.encode("utf-8") + b"\0"
    return raw + b"\0" * (-len(raw) % 4)


def encode_message(address: str, arguments: Sequence[OscArgument] = ()) -> bytes:
    """An OSC message: ints as 'i', floats as 'f', strings 's', bytes 'b', bools 'T'/'F',
    None 'N'."""
    tags = [","]
    payload = []
    for value in arguments:
        if isinstance(value, bool):
            tags.append("T" if value else "F")
        elif isinstance(value, int):
            tags.append("i")
            payload.append(_INT.pack(value))
        elif isinstance(value, float):
            tags.append("f")
            payload.append(_FLOAT.pack(value))
        elif isinstance(value, str):
            tags.append("s")
            payload.append(_pad_string(value))
        elif isinstance(value, bytes):
            tags.append("b")
            payload.append(_INT.pack(len(value)) + value + b"\0" * (-len(value) % 4))
        elif value is None:
            tags.append("N")
        else:
            raise TypeError(f"cannot encode {type(value).__name__} as an OSC argument")
    return _pad_string(address) + _pad_string("".join(tags)) + b"".join(payload)


def encode_bundle(elements: Iterable[bytes], timetag: int = 1) -> bytes:
    """An OSC bundle of already-encoded messages or bundles (time tag 1 = immediately)."""
    parts = [BUNDLE_TAG, _UINT64.pack(timetag)]
    for element in elements:
        parts.append(_INT.pack(len(element)))
        parts.append(element)
    return b"".join(parts)
