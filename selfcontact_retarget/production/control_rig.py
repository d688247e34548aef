"""Retargeting onto a control rig (bpy-free): the controls that drive a rig's deform bones are
keyed, so that what the rig's constraints make of them puts the deform bones where the solver
put the canonical bones.

A control takes the rigid motion of the canonical bone it stands for: with ``A`` the armature's
world matrix at calibration, ``W_b`` and ``W0_b`` the canonical bone's solved and rest world
frames and ``R_c`` the control's rest matrix, its pose matrix is ``P_c = A^-1 W_b W0_b^-1 A R_c``
(as a mapped bone's is in ``rig_pose.py``). Its basis is then ``B_c = C_c^-1 P_c``, where
``C_c = P_p R_p^-1 R_c`` is where its parent carries it; the parent may be a mechanism bone
whose constraints blend other controls (Rigify's spine follows ``hips`` and ``chest`` part of
the way), so the bones between the controls are evaluated as Blender does, in dependency order:
the parent carried down, then each constraint on the result, blended by its influence (location
and scale linearly, rotation by slerp). The constraints reproduced are Copy Transforms, Copy
Rotation and Copy Location with their default options, between world spaces or between local
spaces; Copy Scale changes nothing (no control is scaled, the rig's bones are at unit scale).
Bones no control moves keep the pose the rig has at rest (``neutral``), whatever constrains
them. Anything else on the way from a control to the root is refused, naming it.

For a generated Rigify rig (:func:`rigify_control_map`): the FK controls of arms, legs, spine,
neck, head and fingers, ``torso`` for the root, and the arms' and legs' IK/FK switches set to
FK in the new action.
"""

from __future__ import annotations

from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..core.formats.profiles import AvatarProfile
from ..core.geometry import transforms as tf
from ..core.model.control_rigs import BoneConstraint, ControlRigError
from ..core.model.humanoid import FINGERS, SIDES
from ..core.model.pose import world_from_local
from ..core.model.skin_rig import axis_scales, blend_constraint

Array = NDArray[np.float64]

__all__ = ["ControlMap", "ControlRigSolver", "rigify_control_map"]

MODELLED = frozenset({"COPY_TRANSFORMS", "COPY_ROTATION", "COPY_LOCATION", "COPY_SCALE"})


@dataclass(frozen=True)
class ControlMap:
    """What to key on a control rig: ``controls`` (C,) rig bones, the ``canonical`` bone (C,)
    whose motion each takes, and custom ``properties`` (bone, property, value) set with the take
    (the IK/FK switches)."""

    kind: str
    controls: tuple[str, ...]
    canonical: tuple[str, ...]
    properties: tuple[tuple[str, str, float], ...] = ()


def _rigify_controls(side: str) -> dict[str, tuple[str, ...]]:
    """Deform bone -> the controls that take its canonical bone's motion, for one side."""
    x = side.upper()
    table = {f"DEF-shoulder.{x}": (f"shoulder.{x}",),
             f"DEF-upper_arm.{x}": (f"upper_arm_fk.{x}",),
             f"DEF-forearm.{x}": (f"forearm_fk.{x}",), f"DEF-hand.{x}": (f"hand_fk.{x}",),
             f"DEF-thigh.{x}": (f"thigh_fk.{x}",), f"DEF-shin.{x}": (f"shin_fk.{x}",),
             f"DEF-foot.{x}": (f"foot_fk.{x}",)}
    for finger in FINGERS:
        stem = "thumb" if finger == "thumb" else f"f_{finger}"
        for k in ("01", "02", "03"):
            table[f"DEF-{stem}.{k}.{x}"] = (f"{stem}.{k}.{x}",)
    return table


RIGIFY_SPINE: Mapping[str, tuple[str, ...]] = {
    # the pelvis: the root control, and the lowest FK control (whose tweaks place the pelvis
    # and the head of the first vertebra)
    "DEF-spine": ("torso", "spine_fk"),
    # the pivot between the two FK chains blends spine_fk.001 into spine_fk.002: both move
    # as the second vertebra, so the blend is that motion
    "DEF-spine.002": ("spine_fk.001", "spine_fk.002"),
    "DEF-spine.003": ("spine_fk.003",), "DEF-spine.004": ("spine_fk.004",),
    "DEF-spine.005": ("neck",), "DEF-spine.006": ("head",),
}
"""Rigify's spine. DEF-spine.001 has no control of its own: it starts on the pelvis' tweak and
aims at the pivot, so it follows the pelvis' roll and the second vertebra's head."""


def rigify_control_map(bone_map: Mapping[str, str], bone_names: Collection[str]) -> ControlMap:
    """The controls of a generated Rigify rig for a mapping of its deform bones; a
    ControlRigError naming the controls the rig lacks."""
    table = dict(RIGIFY_SPINE)
    for side in SIDES:
        table.update(_rigify_controls(side))
    controls: list[str] = []
    canonical: list[str] = []
    lacking: list[str] = []
    for c, deform in bone_map.items():
        for control in table.get(deform, ()):
            if control in bone_names:
                controls.append(control)
                canonical.append(c)
            else:
                lacking.append(control)
    properties = tuple((f"{limb}_parent.{s.upper()}", "IK_FK", 1.0)
                       for limb in ("upper_arm", "thigh") for s in SIDES)
    lacking += [bone for bone, _, _ in properties if bone not in bone_names]
    if lacking or "torso" not in controls:
        raise ControlRigError(
            f"the rig looks like a generated Rigify rig but lacks its controls "
            f"{', '.join(sorted(set(lacking))[:6]) or 'torso'}; expected Rigify's human "
            "meta-rig generated with its FK controls")
    return ControlMap("rigify", tuple(controls), tuple(canonical), properties)


# ---------------------------------------------------------------------------- evaluation


def _solution(kind: str, owner: Array, target: Array) -> Array:
    """What a world-space constraint of ``kind`` with default options makes of ``owner`` given
    its ``target``'s pose (F, 4, 4)."""
    if kind == "COPY_TRANSFORMS":
        return target
    out = owner.copy()
    if kind == "COPY_LOCATION":
        out[:, :3, 3] = target[:, :3, 3]
    elif kind == "COPY_ROTATION":
        out[:, :3, :3] = (target[:, :3, :3] / axis_scales(target)[:, None]) \
            * axis_scales(owner)[:, None]
    elif kind == "COPY_SCALE":
        out[:, :3, :3] = (owner[:, :3, :3] / axis_scales(owner)[:, None]) \
            * axis_scales(target)[:, None]
    return out


@dataclass(frozen=True)
class _Step:
    """One bone to evaluate: ``bone``, carried from ``parent`` (-1: none, or replaced by its
    constraints) and then its ``constraints`` (kind, target, influence) in order; a control has
    ``control`` >= 0 (its row) and no constraints; a bone no control moves is ``constant``.
    A constraint is (kind, target, influence, whether it works in local spaces)."""

    bone: int
    parent: int
    constraints: tuple[tuple[str, int, float, bool], ...] = ()
    control: int = -1
    constant: bool = False


@dataclass(frozen=True, eq=False)
class ControlRigSolver:
    """Control bases for canonical poses of one avatar profile on its control rig."""

    profile: AvatarProfile
    control_map: ControlMap
    controls: NDArray[np.int64]
    canonical: NDArray[np.int64]
    rest: Array
    neutral: Array
    steps: tuple[_Step, ...]
    _offsets: Array
    _right: Array

    @classmethod
    def build(cls, profile: AvatarProfile, control_map: ControlMap, names: Sequence[str],
              parents: Sequence[int], rest: ArrayLike, constraints: Sequence[BoneConstraint],
              neutral: ArrayLike, no_inherit_rotation: Collection[str] = ()
              ) -> ControlRigSolver:
        """From the armature: bone ``names`` (R,), ``parents`` (R,) indices (-1: none),
        ``rest`` (R, 4, 4) matrices and ``neutral`` (R, 4, 4) pose matrices (every basis at
        rest, the map's properties set), both in armature space, every pose-bone constraint
        (influences as they are with those properties), and the bones that do not inherit
        their parent's rotation. ControlRigError when the network between the controls and
        the root holds what this does not reproduce."""
        index = {n: i for i, n in enumerate(names)}
        rest_m = np.asarray(rest, dtype=np.float64).copy()
        rest_m[:, :3, :3] = tf.orthonormalized(rest_m[:, :3, :3])
        neutral_m = np.asarray(neutral, dtype=np.float64)
        parent = np.asarray(parents, dtype=np.int64)
        topo = profile.body.topology
        missing = [c for c in control_map.canonical if c not in topo.bone_index]
        if missing:
            raise ControlRigError(f"the control map follows canonical bones {missing[:3]} that "
                                  f"the avatar profile of {profile.name!r} lacks")
        row = {index[c]: k for k, c in enumerate(control_map.controls)}
        by_bone: dict[int, list[BoneConstraint]] = {}
        for c in constraints:
            # Scales stay 1 (no control is scaled): copying one changes nothing.
            if c.drives and c.bone in index and c.kind != "COPY_SCALE":
                by_bone.setdefault(index[c.bone], []).append(c)
        plans: dict[int, tuple[int, list[tuple[BoneConstraint, int]]]] = {}

        def plan(b: int) -> tuple[int, list[tuple[BoneConstraint, int]]]:
            if b in plans:
                return plans[b]
            cons = by_bone.get(b, [])
            start = 0
            local = any(c.space != "WORLD" for c in cons)
            for k, c in enumerate(cons):
                if (c.kind == "COPY_TRANSFORMS" and c.space == "WORLD" and c.plain
                        and c.influence >= 1.0 - 1e-9 and c.target in index and not local):
                    start = k  # everything before it, the parent included, is replaced
            replaced = not local and any(
                c.kind == "COPY_TRANSFORMS" and c.space == "WORLD" and c.plain
                and c.influence >= 1.0 - 1e-9 for c in cons[start:start + 1])
            kept = [(c, index.get(c.target, -1)) for c in cons[start:]]
            plans[b] = (-1 if replaced else int(parent[b]), kept)
            return plans[b]

        # Bones the controls hang from, parents and constraint targets before their users.
        order: list[int] = []
        state: dict[int, int] = {}

        def visit(b: int) -> None:
            if state.get(b) == 2:
                return
            if state.get(b) == 1:
                raise ControlRigError(f"a dependency cycle through bone '{names[b]}'")
            state[b] = 1
            if b in row:
                if by_bone.get(b):
                    c = by_bone[b][0]
                    raise ControlRigError(f"control '{names[b]}' is itself constrained "
                                          f"({c.kind.lower()}); expected a control that "
                                          "takes keys")
                deps = [int(parent[b])]
            else:
                p, kept = plan(b)
                deps = [p, *(t for _, t in kept)]
            for d in deps:
                if d >= 0:
                    visit(d)
            state[b] = 2
            order.append(b)

        for b in row:
            visit(b)
        affected: set[int] = set()
        steps: list[_Step] = []
        for b in order:
            p = plan(b)[0] if b not in row else int(parent[b])
            if names[b] in no_inherit_rotation and p >= 0 and (p in affected or b in row):
                raise ControlRigError(f"bone '{names[b]}' between the controls and the root does "
                                      "not inherit its parent's rotation, which the retarget "
                                      "does not reproduce")
            if b in row:
                affected.add(b)
                steps.append(_Step(b, int(parent[b]), control=row[b]))
                continue
            p, kept = plan(b)
            if not ({p, *(t for _, t in kept)} & affected):
                steps.append(_Step(b, p, constant=True))
                continue
            affected.add(b)
            modelled = []
            for c, t in kept:
                if (c.space == "LOCAL/LOCAL" and t >= 0 and not modelled and t not in row
                        and not by_bone.get(t)):
                    # local transforms at rest on both sides (the target is an unkeyed,
                    # unconstrained bone, nothing came before on the owner): no change
                    continue
                if c.space in ("WORLD", "LOCAL/LOCAL") and c.plain and c.kind in MODELLED \
                        and t >= 0:
                    local = c.space != "WORLD"
                    modelled.append((c.kind, t, float(min(c.influence, 1.0)), local))
                else:
                    raise ControlRigError(
                        f"bone '{names[b]}' between the controls and the root has a "
                        f"{c.kind.lower()} constraint ({c.space.lower()} space"
                        f"{'' if c.plain else ', non-default options'}) that the retarget "
                        "does not reproduce")
            steps.append(_Step(b, p, tuple(modelled)))
        offsets = rest_m.copy()
        child = parent >= 0
        offsets[child] = np.linalg.inv(rest_m[parent[child]]) @ rest_m[child]
        controls = np.array([index[c] for c in control_map.controls], dtype=np.int64)
        canonical = np.array([topo.bone_index[c] for c in control_map.canonical],
                             dtype=np.int64)
        a = profile.rig.armature_matrix
        w0 = profile.body.skeleton.rest_frames
        right = tf.rigid_inverse(w0[canonical]) @ a @ rest_m[controls]
        return cls(profile, control_map, controls, canonical, rest_m, neutral_m, tuple(steps),
                   offsets, right)

    def bases_from_world(self, frames: ArrayLike) -> Array:
        """Control bases (F, C, 4, 4) for canonical world frames (F, B, 4, 4). Every pose on the
        way is rigid (unit scales), so inverses are transposes."""
        w = np.asarray(frames, dtype=np.float64)
        f = w.shape[0]
        a_inv = np.linalg.inv(self.profile.rig.armature_matrix)
        target = a_inv @ w[:, self.canonical] @ self._right  # (F, C, 4, 4)
        pose: dict[int, Array] = {}
        carry: dict[int, Array] = {}  # where each bone's parent carries it (identity basis)
        out = np.empty((f, len(self.controls), 4, 4))
        for step in self.steps:
            b = step.bone
            # a root, or a bone whose constraints replace what its parent gives: its rest
            if step.parent >= 0:
                parent = pose.get(step.parent)
                if parent is None:
                    parent = np.broadcast_to(self.neutral[step.parent], (f, 4, 4))
                carried = parent @ self._offsets[b]
            else:
                carried = np.broadcast_to(self.rest[b], (f, 4, 4)).copy()
            carry[b] = carried
            if step.constant:
                pose[b] = np.broadcast_to(self.neutral[b], (f, 4, 4))
                continue
            if step.control >= 0:
                p = target[:, step.control]
                out[:, step.control] = tf.rigid_inverse(carried) @ p
                pose[b] = p
                continue
            m = carried
            for kind, t, w_, local in step.constraints:
                if local:
                    # in the owner's and the target's local spaces (their rest under their
                    # parents): the target's local transform onto the owner's
                    own = tf.rigid_inverse(carried) @ m
                    theirs = tf.rigid_inverse(carry[t]) @ pose[t]
                    m_new = carried @ _solution(kind, own, theirs)
                else:
                    m_new = _solution(kind, m, pose[t])
                m = blend_constraint(m, m_new, w_)
            pose[b] = m
        return out

    def bases(self, local_quats: ArrayLike, root: ArrayLike) -> Array:
        """Control bases (F, C, 4, 4) for the solver's output: local rotations (F, B, 4)
        (w, x, y, z) and the root bone's head (F, 3)."""
        pose = world_from_local(self.profile.body.skeleton, np.asarray(local_quats),
                                np.asarray(root))
        return self.bases_from_world(pose.frames)
