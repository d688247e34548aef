"""Control rigs: deform bones driven by constraints, which keys on them would not move
(bpy-free: ``blender/control_rig.py`` reads the constraints and asks here).

A rig such as Rigify binds its mesh to deform bones (``DEF-*``) whose constraints copy the
``ORG-*``/``MCH-*`` bones, which follow the controls an animator keys. Keys on the deform bones
are then overridden at every evaluation and the mesh stays put. Where the mapped bones are driven
so, and no mapping onto the controls is known, the retarget is refused with the reason rather
than baked to nothing.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

__all__ = ["BoneConstraint", "ControlRigError", "control_rig_kind", "driven_mapped_bones",
           "refusal"]

NOT_DRIVING = frozenset({"LIMIT_ROTATION", "LIMIT_LOCATION", "LIMIT_SCALE", "LIMIT_DISTANCE",
                         "MAINTAIN_VOLUME", "TRANSFORM_CACHE"})
"""Constraint types that only bound or touch up what the keys say: keys still move the bone."""


class ControlRigError(ValueError):
    """Keys on the mapped bones would not move the mesh; the message says why and what to do."""


@dataclass(frozen=True)
class BoneConstraint:
    """One constraint of a pose bone: its ``kind`` (Blender's type name), the bone it reads
    (``target``, empty for none), its ``influence`` now and whether it is ``active``."""

    bone: str
    kind: str
    target: str = ""
    influence: float = 1.0
    active: bool = True
    space: str = "WORLD"
    """'WORLD' when owner and target spaces are both world, else e.g. 'LOCAL/LOCAL'."""
    plain: bool = True
    """Whether it has the default options (all axes, replace, no offset or inversion, the
    target's head), the only ones a control rig solve reproduces."""

    @property
    def drives(self) -> bool:
        return self.active and self.influence > 1e-6 and self.kind not in NOT_DRIVING


def driven_mapped_bones(bone_map: Mapping[str, str], constraints: Iterable[BoneConstraint]
                        ) -> tuple[str, ...]:
    """The mapped rig bones (sorted) that a constraint drives."""
    mapped = set(bone_map.values())
    return tuple(sorted({c.bone for c in constraints if c.drives and c.bone in mapped}))


def control_rig_kind(bone_names: Iterable[str]) -> str | None:
    """'rigify' for a generated Rigify rig (DEF-, ORG- and MCH- bones and a ``torso`` control),
    None for a rig of no known kind."""
    names = set(bone_names)
    prefixes = {p for n in names for p in ("DEF-", "ORG-", "MCH-") if n.startswith(p)}
    if len(prefixes) == 3 and "torso" in names:
        return "rigify"
    return None


def deform_twins(bone_names: Sequence[str]) -> dict[str, str]:
    """The deform twin of each mechanism bone of a known control rig: on a generated Rigify
    rig, ``ORG-spine.003`` -> ``DEF-spine.003`` (both follow the same controls, in FK, though
    neither is the other's ancestor: the breast and pelvis deform bones hang from the ORG
    chain); empty for a rig of no known kind."""
    if control_rig_kind(bone_names) != "rigify":
        return {}
    names = set(bone_names)
    return {n: f"DEF-{n[4:]}" for n in bone_names
            if n.startswith("ORG-") and f"DEF-{n[4:]}" in names}


def refusal(armature: str, driven: tuple[str, ...], kind: str | None,
            constraints: Iterable[BoneConstraint]) -> ControlRigError:
    """The error for an armature whose mapped bones are ``driven``."""
    by_bone: dict[str, list[str]] = {}
    for c in constraints:
        if c.drives and c.bone in driven:
            by_bone.setdefault(c.bone, []).append(
                c.kind.lower() + (f" of '{c.target}'" if c.target else ""))
    shown = "; ".join(f"{b} ({', '.join(by_bone[b][:2])})" for b in driven[:4])
    more = f" and {len(driven) - 4} more" if len(driven) > 4 else ""
    what = ("a generated Rigify control rig drives them from its controls" if kind == "rigify"
            else "constraints drive them from other bones")
    return ControlRigError(
        f"{armature}: {len(driven)} of the mapped deform bones are driven by constraints "
        f"({shown}{more}): {what}, so keys on them would not move the mesh. Keying that rig's "
        "controls is not supported here; retarget onto a rig whose deform bones take keys "
        "(remove or disable those constraints, or use the same body with a game_engine or "
        "Mixamo rig)")
