"""BVH files: a parser that checks everything, and the clip it gives.

:func:`parse_bvh` reads the text into a :class:`Bvh` (hierarchy, channels, motion) and refuses
anything malformed with one :class:`BvhError` naming what was expected and what came: a
hierarchy that is cut short or not closed, a channel count outside 0..6 or not an integer, an
unknown channel name, an offset or a motion value that is not a finite number, no frames, a
frame time outside 0.1 ms .. 1 s. :func:`read_bvh` converts it to a
:class:`~.clip.SkeletonClip`: world joint frames, Y up to Z up, file units to metres (guessed
from the skeleton's size unless given).
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from .clip import (
    MAX_JOINTS,
    UNIT_SCALES,
    Y_UP_TO_Z_UP,
    ClipError,
    SkeletonClip,
    check_finite,
    check_frame_time,
    guess_units,
)

Array = NDArray[np.float64]

MAX_CHANNELS = 6
"""Channels a BVH joint may have (three positions and three rotations)."""

CHANNEL_NAMES = tuple(f"{a}{kind}" for kind in ("position", "rotation") for a in "XYZ")


class BvhError(ClipError):
    """A BVH file that cannot be read; the message says where and why."""


@dataclass(frozen=True, eq=False)
class Bvh:
    """A parsed BVH: joint ``names`` (J,), ``parents`` (J,) (-1 for the root), ``offsets``
    (J, 3), ``end_sites`` (J, 3) (NaN where a joint has none), the channel names of each
    joint (canonical case, ``Xrotation``), ``motion`` (F, C) channel values and
    ``frame_time`` seconds, all in the file's own axes and units."""

    names: tuple[str, ...]
    parents: tuple[int, ...]
    offsets: Array
    end_sites: Array
    channels: tuple[tuple[str, ...], ...]
    motion: Array
    frame_time: float
    source: str = "BVH"

    def global_frames(self) -> tuple[Array, Array]:
        """World rotations (F, J, 3, 3) and positions (F, J, 3) in the BVH's own axes."""
        f = self.motion.shape[0]
        j = len(self.names)
        rot = np.empty((f, j, 3, 3))
        pos = np.empty((f, j, 3))
        column = 0
        for k in range(j):
            local_r = np.broadcast_to(np.eye(3), (f, 3, 3))
            local_t = np.broadcast_to(self.offsets[k], (f, 3)).copy()
            for ch in self.channels[k]:
                values = self.motion[:, column]
                column += 1
                axis = "XYZ".index(ch[0])
                if ch.endswith("position"):
                    # a position channel is the joint's place in its parent, in place of the
                    # offset (as Blender's importer reads it)
                    local_t[:, axis] = values
                else:
                    local_r = local_r @ axis_rotation(axis, np.radians(values))
            p = self.parents[k]
            if p < 0:
                rot[:, k] = local_r
                pos[:, k] = local_t
            else:
                rot[:, k] = rot[:, p] @ local_r
                pos[:, k] = pos[:, p] + np.einsum("fij,fj->fi", rot[:, p], local_t)
        return rot, pos


def axis_rotation(axis: int, angles: Array) -> Array:
    """Rotations (F, 3, 3) by ``angles`` (F,) radians about the coordinate axis 0, 1 or 2."""
    c, s = np.cos(angles), np.sin(angles)
    out = np.zeros((len(angles), 3, 3))
    i, k = (axis + 1) % 3, (axis + 2) % 3
    out[:, axis, axis] = 1.0
    out[:, i, i] = c
    out[:, k, k] = c
    out[:, k, i] = s
    out[:, i, k] = -s
    return out


class _Tokens:
    """The file's words (braces are words even when glued on), read one by one."""

    def __init__(self, text: str, where: str) -> None:
        self.words = re.findall(r"[{}]|[^\s{}]+", text)
        self.at = 0
        self.where = where

    def more(self) -> bool:
        return self.at < len(self.words)

    def peek(self) -> str | None:
        return self.words[self.at] if self.more() else None

    def take(self, what: str) -> str:
        if not self.more():
            raise BvhError(f"{self.where}: the file ends where {what} was expected")
        self.at += 1
        return self.words[self.at - 1]

    def expect(self, word: str) -> None:
        got = self.peek()
        if got != word:
            raise BvhError(f"{self.where}: expected '{word}', got "
                           f"{'the end of the file' if got is None else repr(got)}")
        self.at += 1

    def number(self, what: str) -> float:
        word = self.take(what)
        try:
            value = float(word)
        except ValueError:
            raise BvhError(f"{self.where}: {what}: expected a number, got '{word}'") from None
        if not np.isfinite(value):
            raise BvhError(f"{self.where}: {what} is {word}; expected a finite number")
        return value

    def integer(self, what: str, low: int, high: int) -> int:
        word = self.take(what)
        if not re.fullmatch(r"[+-]?\d+", word):
            raise BvhError(f"{self.where}: {what}: expected a whole number from {low} to "
                           f"{high}, got '{word}'")
        value = int(word)
        if not low <= value <= high:
            raise BvhError(f"{self.where}: {what} is {value}; expected {low} to {high}")
        return value


def parse_bvh(text: str, where: str = "BVH") -> Bvh:
    """Parse BVH text; :class:`BvhError` naming ``where`` for anything malformed."""
    tok = _Tokens(text, where)
    names: list[str] = []
    parents: list[int] = []
    offsets: list[list[float]] = []
    end_sites: list[list[float]] = []
    channels: list[tuple[str, ...]] = []
    stack: list[int] = []
    tok.expect("HIERARCHY")
    while True:
        word = tok.take("a joint or 'MOTION'")
        if word == "MOTION":
            break
        if word in ("ROOT", "JOINT"):
            if (word == "ROOT") != (not stack):
                raise BvhError(f"{where}: '{word}' where a "
                               f"{'ROOT' if not stack else 'JOINT'} was expected")
            if not stack and names:
                raise BvhError(f"{where}: a second ROOT; expected one skeleton")
            name = tok.take(f"the name of a {word}")
            if name in ("{", "}"):
                raise BvhError(f"{where}: expected the name of a {word}, got '{name}'")
            if len(names) >= MAX_JOINTS:
                raise BvhError(f"{where}: more than {MAX_JOINTS} joints")
            tok.expect("{")
            names.append(name)
            parents.append(stack[-1] if stack else -1)
            offsets.append([0.0, 0.0, 0.0])
            end_sites.append([np.nan, np.nan, np.nan])
            channels.append(())
            stack.append(len(names) - 1)
        elif word == "End":
            if not stack:
                raise BvhError(f"{where}: an End Site outside any joint")
            tok.expect("Site")
            tok.expect("{")
            tok.expect("OFFSET")
            end_sites[stack[-1]] = [tok.number(f"the end site of '{names[stack[-1]]}'")
                                    for _ in range(3)]
            tok.expect("}")
        elif word == "OFFSET":
            if not stack:
                raise BvhError(f"{where}: an OFFSET outside any joint")
            offsets[stack[-1]] = [tok.number(f"the offset of '{names[stack[-1]]}'")
                                  for _ in range(3)]
        elif word == "CHANNELS":
            if not stack:
                raise BvhError(f"{where}: CHANNELS outside any joint")
            joint = names[stack[-1]]
            n = tok.integer(f"the channel count of '{joint}'", 0, MAX_CHANNELS)
            found = []
            for _ in range(n):
                ch = tok.take(f"a channel name of '{joint}'")
                canonical = next((c for c in CHANNEL_NAMES if c.lower() == ch.lower()), None)
                if canonical is None:
                    raise BvhError(f"{where}: channel '{ch}' of '{joint}'; expected one of "
                                   f"{list(CHANNEL_NAMES)}")
                found.append(canonical)
            channels[stack[-1]] = tuple(found)
        elif word == "}":
            if not stack:
                raise BvhError(f"{where}: a '}}' closes no joint")
            stack.pop()
        else:
            raise BvhError(f"{where}: unexpected '{word}' in the hierarchy")
    if not names:
        raise BvhError(f"{where}: the hierarchy has no joints")
    if stack:
        raise BvhError(f"{where}: the hierarchy is not closed ('{names[stack[-1]]}' has no "
                       "'}') before MOTION")
    count = sum(len(c) for c in channels)
    tok.expect("Frames:")
    frames = tok.integer("the frame count", 0, 10**12)
    if frames == 0:
        raise BvhError(f"{where}: the motion has no frames")
    tok.expect("Frame")
    tok.expect("Time:")
    frame_time = check_frame_time(tok.number("the frame time"), where, BvhError)
    if count == 0:
        raise BvhError(f"{where}: no joint has channels; the motion cannot move anything")
    left = len(tok.words) - tok.at
    if frames * count > left:
        raise BvhError(f"{where}: the motion has {left} values; "
                       f"{frames} frames of {count} channels need {frames * count}")
    words = tok.words[tok.at:tok.at + frames * count]
    try:
        motion = np.array(words, dtype=np.float64).reshape(frames, count)
    except ValueError:
        bad = next(k for k, w in enumerate(words) if not _is_number(w))
        raise BvhError(f"{where}: motion value {words[bad]!r} (frame {bad // count}, channel "
                       f"{bad % count}) is not a number") from None
    columns = [f"{n} {c}" for n, cs in zip(names, channels, strict=True) for c in cs]
    check_finite(motion, where, "the motion value", columns, BvhError)
    return Bvh(tuple(names), tuple(parents), np.array(offsets), np.array(end_sites),
               tuple(channels), motion, frame_time, where)


def _is_number(word: str) -> bool:
    try:
        float(word)
    except ValueError:
        return False
    return True


def load_bvh(path: str | os.PathLike[str]) -> Bvh:
    """Parse the BVH file at ``path`` (see :func:`parse_bvh`)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8", errors="replace")
    except OSError as exc:
        raise BvhError(f"{p}: cannot read the BVH file: {exc}") from exc
    return parse_bvh(text, str(p))


def bvh_skeleton_clip(bvh: Bvh, unit: str | None = None) -> SkeletonClip:
    """The parsed BVH's joints in the world, Z up, in metres (``unit`` the file's, one of
    :data:`~.clip.UNIT_SCALES`; guessed from the skeleton's size when None)."""
    rot_b, pos_b = bvh.global_frames()
    unit = guess_units(pos_b[0], bvh.source) if unit is None else unit
    scale = UNIT_SCALES[unit]
    rot = Y_UP_TO_Z_UP @ rot_b @ Y_UP_TO_Z_UP.T
    pos = scale * np.einsum("ij,fkj->fki", Y_UP_TO_Z_UP, pos_b)
    ends = np.full_like(pos, np.nan)
    for k in np.flatnonzero(np.all(np.isfinite(bvh.end_sites), axis=-1)):
        ends[:, k] = pos[:, k] + scale * np.einsum("fij,j->fi", rot[:, k],
                                                   Y_UP_TO_Z_UP @ bvh.end_sites[k])
    return SkeletonClip(bvh.names, bvh.parents, rot, pos, ends, bvh.frame_time, bvh.source, unit)


def read_bvh(path: str | os.PathLike[str], unit: str | None = None) -> SkeletonClip:
    """The BVH file at ``path`` as a clip (see :func:`bvh_skeleton_clip`)."""
    return bvh_skeleton_clip(load_bvh(path), unit)
