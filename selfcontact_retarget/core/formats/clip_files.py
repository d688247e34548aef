"""Reading a mocap clip file, whatever its format: :func:`read_clip` picks the reader by the
file's suffix (``bvh``, ``acclaim``)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .acclaim import read_asf_amc
from .bvh import read_bvh
from .clip import UNIT_SCALES, ClipError, SkeletonClip, check_frame_time


def read_clip(path: str | os.PathLike[str], unit: str | None = None,
              rate: float | None = None) -> SkeletonClip:
    """The clip in ``path``: a ``.bvh``, or an ``.amc`` beside its skeleton (``.asf``: the
    one of the same stem, else the only one in the folder; ``motion.amc`` with
    ``skeleton.asf`` as ``skeleton.asf:motion.amc`` too). ``unit`` overrides the length unit
    (one of :data:`UNIT_SCALES`), ``rate`` the frame rate (frames per second; an AMC states
    none and is read at 120, the rate of the CMU and HDM05 captures)."""
    text = os.fspath(path)
    if unit is not None and unit not in UNIT_SCALES:
        raise ClipError(f"unit '{unit}': expected one of {sorted(UNIT_SCALES)}")
    if rate is not None and not (np.isfinite(rate) and rate > 0):
        raise ClipError(f"frame rate {rate!r}: expected a positive number of frames a second")
    if ".asf:" in text.lower():
        cut = text.lower().index(".asf:") + 4
        return read_asf_amc(text[:cut], text[cut + 1:], unit, rate)
    p = Path(text)
    suffix = p.suffix.lower()
    if suffix == ".bvh":
        clip = read_bvh(p, unit)
        if rate is not None:
            clip = SkeletonClip(clip.names, clip.parents, clip.rotations, clip.positions,
                                clip.ends, check_frame_time(1.0 / rate, text), clip.source,
                                clip.units)
        return clip
    if suffix == ".amc":
        return read_asf_amc(_skeleton_of(p), p, unit, rate)
    raise ClipError(f"{p}: expected a .bvh, or an .amc with its .asf skeleton, got "
                    f"'{suffix or p.name}'")


def _skeleton_of(amc: Path) -> Path:
    same = amc.with_suffix(".asf")
    if same.is_file():
        return same
    found = sorted(amc.parent.glob("*.asf")) + sorted(amc.parent.glob("*.ASF"))
    if len(found) == 1:
        return found[0]
    raise ClipError(f"{amc}: cannot tell its skeleton: expected {same.name} or exactly one .asf "
                    f"beside it (found {len(found)}); name it as SKELETON.asf:{amc}")
