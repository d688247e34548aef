"""The avatar profile's skin (:class:`AvatarSkin`) and its part of the profile file.

The skin's arrays are stored packed: base64 of their little-endian bytes (exact, and a tenth of
the text a list of numbers takes), each named with its type and checked for its length on load.
"""

from __future__ import annotations

import base64
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..geometry import transforms
from ..geometry.skin import Skin
from ..kernels import skin as skin_kernels
from ..kernels.arrays import contiguous
from ..model.humanoid import Topology
from ..model.skin_regions import REGIONS
from ..model.skin_rig import SkinRig
from .skin_rig_json import read_skin_rig, skin_rig_to_json

Array = NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class AvatarSkin:
    """The avatar's skin, decimated, in the world it was calibrated in: ``skin`` its rest
    vertices, weights on the canonical bones (bone index B, one past the topology's bones,
    stays in rest) and each vertex's region (an index into ``skin_regions.REGIONS``);
    ``dominant`` (V,) each vertex's heaviest bone; ``source_vertices`` (V,) each vertex's index
    in the evaluated rest mesh it was taken from (``mesh``, the mesh objects joined in name
    order).

    ``rig``: where the rig moves the skin other than by the canonical bones' rigid motions (a
    control rig's constraint-driven bones, B-bones), the rig bones to evaluate; each vertex then
    blends ``columns`` (V, K) of the palette (:meth:`SkinRig.palette`) by ``column_weights``
    (V, K), all its deform bones as Blender blends them, and :meth:`vertices` gives the mesh
    Blender shows. ``skin``'s four canonical bones stay its coarse description (its regions,
    dominant bones, the solver's solid)."""

    skin: Skin
    dominant: NDArray[np.int64]
    source_vertices: NDArray[np.int64]
    mesh: str = ""
    rig: SkinRig | None = None
    columns: NDArray[np.int64] | None = None
    column_weights: Array | None = None

    def __post_init__(self) -> None:
        if self.rig is None:
            return
        v = self.skin.vertex_count
        c, w = np.asarray(self.columns), np.asarray(self.column_weights)
        if c.ndim != 2 or c.shape[0] != v or w.shape != c.shape:
            raise ValueError(f"AvatarSkin: expected columns and column_weights (V={v}, K), got "
                             f"{c.shape} and {w.shape}")
        if c.size and c.min() < 0:
            raise ValueError("AvatarSkin.columns: expected non-negative palette columns")
        object.__setattr__(self, "columns", contiguous(c.astype(np.int64)))
        object.__setattr__(self, "column_weights", contiguous(w.astype(np.float64)))

    def bone_matrices(self, frames: Array, rest_frames: Array,
                      rest_inverse: Array | None = None) -> Array:
        """Each skinning bone's motion (..., B + 1, 4, 4) from canonical world ``frames``
        (..., B, 4, 4) and their rest ``rest_frames`` (B, 4, 4): W_b W0_b^-1, and the
        identity for the static bone. ``rest_inverse``: W0^-1 (B, 4, 4) where the caller
        keeps it (a live step's)."""
        w = np.asarray(frames, dtype=np.float64)
        inverse = transforms.rigid_inverse(rest_frames) if rest_inverse is None \
            else rest_inverse
        flat = contiguous(w.reshape(-1, *w.shape[-3:]))
        out = np.empty((flat.shape[0], w.shape[-3] + 1, 4, 4))
        skin_kernels.bone_motions(flat, contiguous(inverse), out)
        return out.reshape(*w.shape[:-3], w.shape[-3] + 1, 4, 4)

    def vertices(self, frames: Array, rest_frames: Array) -> Array:
        """The skin's vertices (..., V, 3) at canonical world ``frames`` (..., B, 4, 4)."""
        motions = self.bone_matrices(frames, rest_frames)
        if self.rig is None:
            return self.skin.posed(motions)
        lead = motions.shape[:-3]
        flat = motions.reshape(-1, *motions.shape[-3:])
        palette = contiguous(self.rig.palette(flat))
        out = np.empty((len(flat), self.skin.vertex_count, 3))
        skin_kernels.blend_skin(self.skin.rest, self.columns, self.column_weights, palette, out)
        return out.reshape(*lead, self.skin.vertex_count, 3)


def _packed(a: Array, dtype: str) -> str:
    """An array's values as base64 of little-endian ``dtype``: exact, and a tenth of the text."""
    return base64.b64encode(np.ascontiguousarray(a, dtype=np.dtype(dtype).newbyteorder("<"))
                            .tobytes()).decode("ascii")


_SKIN_ARRAYS = (("rest", "<f8", 3), ("bones", "<i2", 4), ("weights", "<f8", 4),
                ("triangles", "<i4", 3), ("regions", "<u1", 1), ("dominant", "<i2", 1),
                ("source_vertices", "<i4", 1))
"""The skin's packed arrays: name, stored type, values per row."""


def skin_to_json(skin: AvatarSkin, topology: Topology) -> dict[str, Any]:
    """The skin's JSON document (arrays packed as base64)."""
    s = skin.skin
    values = {"rest": s.rest, "bones": s.bones, "weights": s.weights, "triangles": s.triangles,
              "regions": s.labels, "dominant": skin.dominant,
              "source_vertices": skin.source_vertices}
    doc = {"mesh": skin.mesh, "vertices": s.vertex_count, "triangle_count": len(s.triangles),
           "bone_names": [*topology.bone_names, ""], "region_names": list(REGIONS),
           **{name: _packed(values[name], dtype) for name, dtype, _ in _SKIN_ARRAYS},
           "rig": None}
    if skin.rig is not None:
        assert skin.columns is not None and skin.column_weights is not None
        doc["rig"] = {**skin_rig_to_json(skin.rig, _packed),
                      "influences": int(skin.columns.shape[1]),
                      "columns": _packed(skin.columns, "<i4"),
                      "column_weights": _packed(skin.column_weights, "<f8")}
    return doc


def _unpacked(f: Any, dtype: str, rows: int, width: int) -> NDArray[Any]:
    try:
        raw = base64.b64decode(f.string(), validate=True)
    except ValueError:
        raise f.fail("base64 text") from None
    if len(raw) != rows * width * np.dtype(dtype).itemsize:
        raise f.fail(f"{rows * width} values of {dtype}")
    a = np.frombuffer(raw, dtype=dtype).astype(np.float64 if dtype[1] == "f" else np.int64)
    return a.reshape(rows, width) if width > 1 else a


def read_skin(f: Any, topology: Topology) -> AvatarSkin:
    """The skin of an avatar profile document (``f`` the profile reader's field of it; its
    errors name the field)."""
    bones = [b.string() for b in f["bone_names"].list()]
    if bones != [*topology.bone_names, ""]:
        raise f["bone_names"].fail(f"the body's {len(topology.bone_names)} bones and '' (the skin "
                              "was made for another skeleton; recalibrate the avatar)")
    if [r.string() for r in f["region_names"].list()] != list(REGIONS):
        raise f["region_names"].fail(f"the regions {list(REGIONS)}")
    v, t = f["vertices"].integer(), f["triangle_count"].integer()
    rows = {"triangles": t}
    a = {name: _unpacked(f[name], dtype, rows.get(name, v), width)
         for name, dtype, width in _SKIN_ARRAYS}
    if a["bones"].size and (a["bones"].max() > len(topology.bones) or a["bones"].min() < 0):
        raise f["bones"].fail(f"bone indices in [0, {len(topology.bones)}]")
    if a["regions"].size and a["regions"].max() >= len(REGIONS):
        raise f["regions"].fail(f"region indices below {len(REGIONS)}")
    try:
        skin = Skin(a["rest"], a["bones"], a["weights"], a["triangles"], a["regions"])
    except ValueError as exc:
        raise f.fail(f"a valid skin ({exc})") from None
    rig_field = f.get("rig", None)
    if rig_field.value is None:
        return AvatarSkin(skin, a["dominant"], a["source_vertices"], f["mesh"].string())
    rig = read_skin_rig(rig_field, _unpacked)
    if rig.follow.size and (rig.follow.min() < -1 or rig.follow.max() > len(topology.bones)):
        raise rig_field["follow"].fail(f"canonical bones in [-1, {len(topology.bones)}]")
    k = rig_field["influences"].integer()
    columns = _unpacked(rig_field["columns"], "<i4", v, k).reshape(v, k)
    weights = _unpacked(rig_field["column_weights"], "<f8", v, k).reshape(v, k)
    top = len(topology.bones) + rig.palette_size
    if columns.size and (columns.min() < 0 or columns.max() > top):
        raise rig_field["columns"].fail(f"palette columns in [0, {top}]")
    try:
        return AvatarSkin(skin, a["dominant"], a["source_vertices"], f["mesh"].string(), rig,
                          columns, weights)
    except ValueError as exc:
        raise rig_field.fail(f"a valid skin rig ({exc})") from None


__all__ = ["AvatarSkin", "read_skin", "skin_to_json"]
