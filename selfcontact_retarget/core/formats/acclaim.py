"""Acclaim ASF/AMC files (the format of the CMU and HDM05 databases) as a clip.

The skeleton (``.asf``) gives each bone a rest ``direction`` and ``length`` in the world, an
``axis`` (three angles and their order) in which its degrees of freedom turn, and its ``dof``
(``rx``, ``ry``, ``rz`` in the order they apply); ``:units`` scales the lengths (``length 0.45``:
a file length divided by 0.45 is inches, as CMU and HDM05 write them) and says whether angles are
in degrees or radians. The motion (``.amc``) lists per frame each moving bone's values. A bone
turns as ``world_parent C M C^T`` (C its axis rotation, M its motion) and ends ``length`` along
that applied to its rest direction; its children start where it ends.

Anything malformed is one :class:`AcclaimError` saying what was expected and what came.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from . import clip as formats
from .bvh import axis_rotation
from .clip import ClipError, SkeletonClip

Array = NDArray[np.float64]

AMC_RATE = 120.0
"""Frames a second of an AMC file, which does not say (the CMU and HDM05 captures' rate)."""

INCH = 0.0254
ROTATIONS = ("rx", "ry", "rz")


class AcclaimError(ClipError):
    """An ASF or AMC file that cannot be read; the message says where and why."""


@dataclass(frozen=True, eq=False)
class AsfBone:
    """One bone: rest ``direction`` (3,) (unit, file axes), ``length`` (file units), ``axis``
    (3,) angles and their ``axis_order`` (``"XYZ"``), ``dofs`` (``("rx", "rz")``)."""

    name: str
    direction: Array
    length: float
    axis: Array
    axis_order: str
    dofs: tuple[str, ...]


@dataclass(frozen=True, eq=False)
class Asf:
    """A parsed skeleton: ``bones`` (``bones[0]`` the root, length 0), ``parents`` (-1 for the
    root; parents first), ``root_order`` (``("tx", "ty", "tz", "rx", "ry", "rz")``), the
    ``length_scale`` of ``:units length`` and whether angles are in ``degrees``."""

    bones: tuple[AsfBone, ...]
    parents: tuple[int, ...]
    root_order: tuple[str, ...]
    length_scale: float
    degrees: bool
    source: str = "ASF"

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(b.name for b in self.bones)


def _euler(angles: Array, order: str) -> Array:
    """Rotations (F, 3, 3) from angles (F, 3) radians about x, y, z applied in ``order``
    (``"XYZ"``: x first), each about the fixed axes."""
    out = np.broadcast_to(np.eye(3), (angles.shape[0], 3, 3))
    for letter in order:
        a = "XYZ".index(letter)
        out = axis_rotation(a, angles[:, a]) @ out
    return out


def _words(line: str) -> list[str]:
    return line.split("#", 1)[0].split()


def _floats(words: list[str], n: int, what: str, where: str) -> Array:
    if len(words) != n:
        raise AcclaimError(f"{where}: {what}: expected {n} numbers, got {len(words)} "
                           f"({' '.join(words)!r})")
    try:
        values = np.array([float(w) for w in words])
    except ValueError:
        raise AcclaimError(f"{where}: {what}: expected numbers, got {' '.join(words)!r}") \
            from None
    if not np.all(np.isfinite(values)):
        raise AcclaimError(f"{where}: {what} is {' '.join(words)}; expected finite numbers")
    return values


def _order(word: str, what: str, where: str) -> str:
    order = word.upper()
    if sorted(order) != ["X", "Y", "Z"]:
        raise AcclaimError(f"{where}: {what} order '{word}'; expected an order of X, Y and Z "
                           "such as XYZ")
    return order


def parse_asf(text: str, where: str = "ASF") -> Asf:
    """Parse ASF text; :class:`AcclaimError` naming ``where`` for anything malformed."""
    section = ""
    scale, degrees = 1.0, True
    root_order: tuple[str, ...] = ("tx", "ty", "tz", "rx", "ry", "rz")
    root_axis, root_orientation = "XYZ", np.zeros(3)
    bones: list[dict] = []
    current: dict | None = None
    links: list[list[str]] = []
    seen = set()
    for number, line in enumerate(text.splitlines(), 1):
        words = _words(line)
        if not words:
            continue
        at = f"{where} line {number}"
        if words[0].startswith(":"):
            section = words[0].lower()
            seen.add(section)
            continue
        key = words[0].lower()
        if section == ":units":
            if key == "length":
                scale = float(_floats(words[1:], 1, "the length unit", at)[0])
                if not scale > 0:
                    raise AcclaimError(f"{at}: length unit {scale}; expected a positive scale")
            elif key == "angle":
                if len(words) != 2 or words[1].lower() not in ("deg", "rad"):
                    raise AcclaimError(f"{at}: angle unit {' '.join(words[1:])!r}; expected "
                                       "'deg' or 'rad'")
                degrees = words[1].lower() == "deg"
        elif section == ":root":
            if key == "order":
                root_order = tuple(w.lower() for w in words[1:])
                if sorted(root_order) != ["rx", "ry", "rz", "tx", "ty", "tz"]:
                    raise AcclaimError(f"{at}: root order {' '.join(words[1:])!r}; expected "
                                       "TX TY TZ RX RY RZ in some order")
            elif key == "axis":
                root_axis = _order(words[1] if len(words) == 2 else "", "root axis", at)
            elif key == "orientation":
                root_orientation = _floats(words[1:], 3, "the root orientation", at)
        elif section == ":bonedata":
            if key == "begin":
                if len(bones) >= formats.MAX_JOINTS:
                    raise AcclaimError(f"{at}: more than {formats.MAX_JOINTS} bones")
                current = {"line": number}
                bones.append(current)
            elif key == "end":
                current = None
            elif current is None:
                raise AcclaimError(f"{at}: '{words[0]}' outside a bone's begin ... end")
            elif key == "name" and len(words) == 2:
                current["name"] = words[1]
            elif key == "direction":
                current["direction"] = _floats(words[1:], 3, "the direction", at)
            elif key == "length":
                current["length"] = float(_floats(words[1:], 1, "the length", at)[0])
            elif key == "axis":
                current["axis"] = _floats(words[1:4], 3, "the axis", at)
                current["axis_order"] = _order(words[4] if len(words) == 5 else "", "axis", at)
            elif key == "dof":
                dofs = tuple(w.lower() for w in words[1:])
                if any(d not in ROTATIONS for d in dofs) or len(set(dofs)) != len(dofs):
                    raise AcclaimError(f"{at}: dof {' '.join(words[1:])!r}; expected some of "
                                       "rx ry rz, each once (bones that translate or stretch "
                                       "are not read)")
                current["dofs"] = dofs
        elif section == ":hierarchy" and key not in ("begin", "end"):
            links.append(words)
    if ":bonedata" not in seen or ":hierarchy" not in seen:
        raise AcclaimError(f"{where}: expected an ASF skeleton with :bonedata and :hierarchy "
                           f"sections, got {sorted(seen) or 'none'}")
    radians = np.pi / 180.0 if degrees else 1.0
    root = AsfBone("root", np.array([0.0, 1.0, 0.0]), 0.0, root_orientation * radians,
                   root_axis, ())
    parsed = {"root": root}
    for b in bones:
        missing = [k for k in ("name", "direction", "length") if k not in b]
        if missing:
            raise AcclaimError(f"{where} line {b['line']}: the bone has no {missing}")
        norm = float(np.linalg.norm(b["direction"]))
        if not norm > 0 or not b["length"] >= 0:
            raise AcclaimError(f"{where}: bone '{b['name']}' has direction "
                               f"{b['direction'].tolist()} and length {b['length']}; expected "
                               "a non-zero direction and a length of 0 or more")
        if b["name"] in parsed:
            raise AcclaimError(f"{where}: bone '{b['name']}' is defined twice")
        parsed[b["name"]] = AsfBone(b["name"], b["direction"] / norm, b["length"],
                                    b.get("axis", np.zeros(3)) * radians,
                                    b.get("axis_order", "XYZ"), b.get("dofs", ()))
    parent_of: dict[str, str] = {}
    for words in links:
        for child in words[1:]:
            if words[0] not in parsed or child not in parsed:
                unknown = words[0] if words[0] not in parsed else child
                raise AcclaimError(f"{where}: the hierarchy names '{unknown}', which no bone "
                                   "defines")
            if child in parent_of or child == "root":
                raise AcclaimError(f"{where}: bone '{child}' has more than one parent")
            parent_of[child] = words[0]
    order = ["root"]
    for name in order:  # breadth first from the root: parents before children
        order += [c for c in parsed if parent_of.get(c) == name]
    index = {n: k for k, n in enumerate(order)}
    return Asf(tuple(parsed[n] for n in order),
               tuple(-1 if n == "root" else index[parent_of[n]] for n in order),
               root_order, scale, degrees, where)


def parse_amc(text: str, asf: Asf, where: str = "AMC") -> tuple[dict[str, Array], bool]:
    """Each moving bone's values (F, D) (the root's in ``asf.root_order``) and whether its
    angles are in degrees (``:DEGREES`` / ``:RADIANS``, else the ASF's unit)."""
    degrees = asf.degrees
    width = {b.name: len(b.dofs) for b in asf.bones if b.dofs}
    width["root"] = len(asf.root_order)
    rows: dict[str, list[list[str]]] = {n: [] for n in width}
    frames = 0
    for number, line in enumerate(text.splitlines(), 1):
        words = _words(line)
        if not words:
            continue
        if words[0].startswith(":"):
            if words[0].upper() in (":DEGREES", ":RADIANS"):
                degrees = words[0].upper() == ":DEGREES"
            continue
        at = f"{where} line {number}"
        if len(words) == 1 and words[0].isdigit():
            frames += 1
            continue
        if frames == 0:
            raise AcclaimError(f"{at}: '{words[0]}' before the first frame number")
        name = words[0]
        if name not in width:
            raise AcclaimError(f"{at}: bone '{name}' is not a moving bone of the skeleton "
                               f"{asf.source}")
        if len(words) - 1 != width[name]:
            raise AcclaimError(f"{at}: bone '{name}' has {len(words) - 1} values; its dof "
                               f"need {width[name]}")
        if len(rows[name]) != frames - 1:
            raise AcclaimError(f"{at}: bone '{name}' appears twice in frame {frames}")
        rows[name].append(words[1:])
    if frames == 0:
        raise AcclaimError(f"{where}: the motion has no frames")
    out = {}
    for name, values in rows.items():
        if len(values) != frames:
            raise AcclaimError(f"{where}: bone '{name}' is in {len(values)} of the {frames} "
                               "frames; expected it in every frame")
        try:
            out[name] = np.array(values, dtype=np.float64).reshape(frames, width[name])
        except ValueError:
            raise AcclaimError(f"{where}: bone '{name}' has a value that is not a number") \
                from None
        formats.check_finite(out[name], where, f"bone '{name}'", error=AcclaimError)
    return out, degrees


def acclaim_skeleton_clip(asf: Asf, motion: dict[str, Array], degrees: bool,
                          frame_time: float, unit: str | None = None,
                          where: str = "AMC") -> SkeletonClip:
    """The skeleton moving as ``motion`` says, Z up, metres (``unit`` what a file length over
    the ASF's length scale is; inches unless given)."""
    metres = (INCH if unit is None else formats.UNIT_SCALES[unit]) / asf.length_scale
    to_rad = np.pi / 180.0 if degrees else 1.0
    f = len(motion["root"])
    n = len(asf.bones)
    rot = np.empty((f, n, 3, 3))
    pos = np.empty((f, n, 3))
    ends = np.empty((f, n, 3))
    root_values = motion["root"]
    order = asf.root_order
    angles = np.stack([root_values[:, order.index(r)] for r in ROTATIONS], -1) * to_rad
    # the root's rotations apply in the order they are listed
    moves = "".join(r[1].upper() for r in order if r in ROTATIONS)
    for k, bone in enumerate(asf.bones):
        c = _euler(bone.axis[None], bone.axis_order)[0]
        if k == 0:
            m = _euler(angles, moves)
            rot[:, 0] = c @ m @ c.T
            pos[:, 0] = np.stack([root_values[:, order.index(t)] for t in ("tx", "ty", "tz")],
                                 -1) * metres
            ends[:, 0] = pos[:, 0]
            continue
        parent = asf.parents[k]
        values = motion.get(bone.name)
        full = np.zeros((f, 3))
        for d, name in enumerate(bone.dofs):
            full[:, ROTATIONS.index(name)] = values[:, d] * to_rad
        m = _euler(full, "".join(d[1].upper() for d in bone.dofs) or "XYZ")
        rot[:, k] = rot[:, parent] @ (c @ m @ c.T)
        pos[:, k] = ends[:, parent]
        ends[:, k] = pos[:, k] + bone.length * metres * np.einsum("fij,j->fi", rot[:, k],
                                                                  bone.direction)
    z_rot = formats.Y_UP_TO_Z_UP @ rot @ formats.Y_UP_TO_Z_UP.T
    z_pos = np.einsum("ij,fkj->fki", formats.Y_UP_TO_Z_UP, pos)
    z_ends = np.einsum("ij,fkj->fki", formats.Y_UP_TO_Z_UP, ends)
    has_child = np.zeros(n, dtype=bool)
    has_child[[p for p in asf.parents if p >= 0]] = True
    z_ends[:, has_child] = np.nan
    return SkeletonClip(asf.names, asf.parents, z_rot, z_pos, z_ends, frame_time, where,
                        "in" if unit is None else unit)


def _read(path: str | os.PathLike[str], what: str) -> str:
    try:
        return Path(path).read_text(encoding="utf-8", errors="replace")
    except OSError as exc:
        raise AcclaimError(f"{path}: cannot read the {what} file: {exc}") from exc


def read_asf_amc(asf_path: str | os.PathLike[str], amc_path: str | os.PathLike[str],
                 unit: str | None = None, rate: float | None = None) -> SkeletonClip:
    """The clip of the motion ``amc_path`` on the skeleton ``asf_path`` at ``rate`` frames a
    second (:data:`AMC_RATE` when None)."""
    asf = parse_asf(_read(asf_path, "ASF skeleton"), str(asf_path))
    motion, degrees = parse_amc(_read(amc_path, "AMC motion"), asf, str(amc_path))
    frame_time = formats.check_frame_time(1.0 / (AMC_RATE if rate is None else rate), str(amc_path),
                                  AcclaimError)
    return acclaim_skeleton_clip(asf, motion, degrees, frame_time, unit, str(amc_path))


