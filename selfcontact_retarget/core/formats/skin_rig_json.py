"""The skin rig's part of the avatar profile (:class:`..model.skin_rig.SkinRig`): its bones'
arrays packed as the skin's are, its constraints and B-bone settings as plain JSON (a few
dozen bones)."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import numpy as np

from ..geometry.bbones import BBone
from ..model.skin_rig import CONSTRAINT_KINDS, RigConstraint, SkinRig

_BBONE_PAIRS = ("handles", "handle_bbone", "handle_lengths", "ease", "rest_ease", "roll",
                "rest_roll")
_BBONE_VECTORS = {"curve": 4, "rest_curve": 4, "scale_in": 3, "scale_out": 3,
                  "rest_scale_in": 3, "rest_scale_out": 3}


def skin_rig_to_json(rig: SkinRig, packed: Callable[[Any, str], str]) -> dict[str, Any]:
    """The rig's JSON document; ``packed`` packs an array as the skin's arrays are."""
    return {
        "names": list(rig.names),
        "rest": packed(rig.rest, "<f8"), "lengths": packed(rig.lengths, "<f8"),
        "follow": packed(rig.follow, "<i4"), "parent": packed(rig.parent, "<i4"),
        "basis": packed(rig.basis, "<f8"), "armature": packed(rig.armature, "<f8"),
        "constraints": [[dataclasses.asdict(c) for c in row] for row in rig.constraints],
        "bbones": [{"row": row, "start": start, "end": end, **dataclasses.asdict(b)}
                   for row, b, start, end in rig.bbones],
        "deform": list(rig.deform),
        "offset": None if rig.offset is None else packed(rig.offset, "<f8"),
    }


def read_skin_rig(f: Any, unpacked: Callable[..., Any]) -> SkinRig:
    """The skin rig of a profile's ``skin.rig`` field (``unpacked`` reads a packed array)."""
    names = tuple(n.string() for n in f["names"].list())
    k = len(names)
    rest = unpacked(f["rest"], "<f8", k, 16).reshape(k, 4, 4)
    basis = unpacked(f["basis"], "<f8", k, 16).reshape(k, 4, 4)
    armature = unpacked(f["armature"], "<f8", 1, 16).reshape(4, 4)
    lengths = unpacked(f["lengths"], "<f8", k, 1)
    follow = unpacked(f["follow"], "<i4", k, 1)
    parent = unpacked(f["parent"], "<i4", k, 1)
    kinds = set(CONSTRAINT_KINDS.values())
    constraints = []
    for row in f["constraints"].list():
        cons = []
        for c in row.list():
            kind = c["kind"].integer()
            if kind not in kinds:
                raise c["kind"].fail(f"a constraint code in {sorted(kinds)}")
            cons.append(RigConstraint(
                kind, c["target"].integer(), c["influence"].number(), c["head_tail"].number(),
                c["rest_length"].number(), c["volume"].integer(), c["bulge"].number(),
                tuple(t.integer() for t in c["targets"].list()),
                tuple(w.number() for w in c["weights"].list()),
                tuple(i.integer() for i in c["segments"].list()),
                tuple(b.number() for b in c["blends"].list())))
        constraints.append(tuple(cons))
    bbones = []
    for b in f["bbones"].list():
        pairs = {name: tuple(x.value for x in b[name].list()) for name in _BBONE_PAIRS}
        vectors = {name: tuple(b[name].vector(size)) for name, size in _BBONE_VECTORS.items()}
        try:
            settings = BBone(b["segments"].integer(), b["length"].number(), **pairs, **vectors,
                             scale_easing=b["scale_easing"].boolean())
        except (TypeError, ValueError) as exc:
            raise b.fail(f"valid B-bone settings ({exc})") from None
        bbones.append((b["row"].integer(), settings, b["start"].integer(), b["end"].integer()))
    offset_field = f.get("offset", None)
    offset = None if offset_field.value is None else \
        unpacked(offset_field, "<f8", k, 16).reshape(k, 4, 4)
    try:
        return SkinRig(names, rest, lengths.astype(np.float64), follow, parent, basis,
                       tuple(constraints), armature, tuple(bbones),
                       tuple(d.integer() for d in f["deform"].list()), offset)
    except ValueError as exc:
        raise f.fail(f"a valid skin rig ({exc})") from None


__all__ = ["read_skin_rig", "skin_rig_to_json"]
