"""Control rigs in Blender: an armature's constraints read for ``core/control_rigs.py`` and
``production/control_rig.py``. Where the mapped deform bones are driven by a generated Rigify
rig, the bake and the live session key its controls instead (and set its IK/FK switches to FK);
where they are driven by anything else, the retarget is refused with the reason, since keys on
those bones would not move the mesh."""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Iterator, Mapping, Sequence

import bpy
import numpy as np

from ..core.formats.profiles import AvatarProfile
from ..core.model.control_rigs import (
    BoneConstraint,
    control_rig_kind,
    driven_mapped_bones,
    refusal,
)
from ..production.control_rig import ControlRigSolver, rigify_control_map

__all__ = ["ControlRigPoseWriter", "armature_constraints", "check_keys_move_the_mesh",
           "control_keys",
           "control_rig_solver", "key_properties"]

logger = logging.getLogger(__name__)


def armature_constraints(armature: bpy.types.Object) -> list[BoneConstraint]:
    """Every pose bone constraint of ``armature``: its type, target bone, influence, whether
    it is on, its spaces and whether its options are the defaults."""
    return _read_constraints(armature)


def check_keys_move_the_mesh(armature: bpy.types.Object, bone_map: Mapping[str, str]) -> None:
    """ControlRigError (a ValueError) when constraints drive bones of ``bone_map`` and the
    rig is of no kind whose controls this can key."""
    constraints = armature_constraints(armature)
    driven = driven_mapped_bones(bone_map, constraints)
    if driven:
        kind = control_rig_kind(b.name for b in armature.data.bones)
        if kind != "rigify":  # whose controls are keyed instead (control_rig_solver)
            raise refusal(armature.name, driven, kind, constraints)


_DEFAULTS: dict[str, tuple[tuple[str, object], ...]] = {
    "COPY_TRANSFORMS": (("mix_mode", "REPLACE"), ("head_tail", 0.0)),
    "COPY_ROTATION": (("use_x", True), ("use_y", True), ("use_z", True), ("invert_x", False),
                      ("invert_y", False), ("invert_z", False), ("mix_mode", "REPLACE")),
    "COPY_LOCATION": (("use_x", True), ("use_y", True), ("use_z", True), ("invert_x", False),
                      ("invert_y", False), ("invert_z", False), ("use_offset", False),
                      ("head_tail", 0.0)),
    "COPY_SCALE": (("use_x", True), ("use_y", True), ("use_z", True), ("use_offset", False),
                   ("use_add", False), ("power", 1.0), ("use_make_uniform", False)),
}


def _plain(c: bpy.types.Constraint) -> bool:
    return all(getattr(c, name, default) == default for name, default in _DEFAULTS.get(c.type, ()))


def _space(c: bpy.types.Constraint) -> str:
    owner = getattr(c, "owner_space", "WORLD")
    target = getattr(c, "target_space", "WORLD")
    return "WORLD" if owner == target == "WORLD" else f"{owner}/{target}"


def _read_constraints(armature: bpy.types.Object,
                      evaluated: bpy.types.Object | None = None) -> list[BoneConstraint]:
    """Every pose bone constraint; influences from ``evaluated`` (drivers applied) if given."""
    source = evaluated or armature
    out = []
    for pose_bone in source.pose.bones:
        for c in pose_bone.constraints:
            out.append(BoneConstraint(pose_bone.name, c.type, getattr(c, "subtarget", "") or "",
                                      float(c.influence), not c.mute, _space(c), _plain(c)))
    return out


def _set_properties(bones: bpy.types.bpy_prop_collection,
                    properties: Sequence[tuple[str, str, float]]) -> list[tuple[str, str, object]]:
    """Set custom bone ``properties``; returns what to put back (None: it did not exist)."""
    was = [(b, p, bones[b].get(p)) for b, p, _ in properties]
    for b, p, v in properties:
        bones[b][p] = v
    return was


def _put_back(bones: bpy.types.bpy_prop_collection,
              was: Sequence[tuple[str, str, object]]) -> None:
    for b, p, v in was:
        if v is None:
            del bones[b][p]
        else:
            bones[b][p] = v


@contextlib.contextmanager
def _neutral(armature: bpy.types.Object, properties: Sequence[tuple[str, str, float]]
             ) -> Iterator[bpy.types.Object]:
    """Every basis at rest and ``properties`` set, evaluated (the evaluated object is yielded);
    the bases and properties are put back afterwards."""
    bones = armature.pose.bones
    n = len(bones)
    saved = np.empty(n * 16, dtype=np.float32)
    bones.foreach_get("matrix_basis", saved)
    was = _set_properties(bones, properties)
    try:
        bones.foreach_set("matrix_basis", np.tile(np.eye(4, dtype=np.float32).ravel(), n))
        armature.update_tag()
        bpy.context.view_layer.update()
        yield armature.evaluated_get(bpy.context.evaluated_depsgraph_get())
    finally:
        bones.foreach_set("matrix_basis", saved)
        _put_back(bones, was)
        armature.update_tag()
        bpy.context.view_layer.update()


def _pose_matrices(obj: bpy.types.Object) -> np.ndarray:
    bones = obj.pose.bones
    flat = np.empty(len(bones) * 16, dtype=np.float32)
    bones.foreach_get("matrix", flat)
    return flat.reshape(-1, 4, 4).transpose(0, 2, 1).astype(np.float64)


def control_rig_solver(armature: bpy.types.Object, profile: AvatarProfile
                       ) -> ControlRigSolver | None:
    """The solve onto ``armature``'s controls when its mapped deform bones are driven by a
    control rig this knows (Rigify), None when keys on the mapped bones move the mesh; a
    ControlRigError when they are driven by anything else."""
    constraints = armature_constraints(armature)
    driven = driven_mapped_bones(profile.rig.bone_map, constraints)
    if not driven:
        return None
    names = [b.name for b in armature.data.bones]
    kind = control_rig_kind(names)
    if kind != "rigify":
        raise refusal(armature.name, driven, kind, constraints)
    control_map = rigify_control_map(profile.rig.bone_map, set(names))
    with _neutral(armature, control_map.properties) as evaluated:
        constraints = _read_constraints(armature, evaluated)
        neutral = _pose_matrices(evaluated)
    data = armature.data.bones
    index = {n: i for i, n in enumerate(names)}
    parents = [index[b.parent.name] if b.parent else -1 for b in data]
    flat = np.empty(len(data) * 16, dtype=np.float32)
    data.foreach_get("matrix_local", flat)
    rest = flat.reshape(-1, 4, 4).transpose(0, 2, 1).astype(np.float64)
    no_rotation = [b.name for b in data if not b.use_inherit_rotation]
    return ControlRigSolver.build(profile, control_map, names, parents, rest, constraints,
                                  neutral, no_rotation)


def control_keys(armature: bpy.types.Object, solver: ControlRigSolver, basis: np.ndarray,
                 epsilon: float) -> tuple[list[str], np.ndarray]:
    """The controls to key and whether each gets location keys (C,): those that move off
    their rest offset by more than ``epsilon`` metres and are not connected to their parent
    (a connected bone's location is its parent's tail)."""
    names = list(solver.control_map.controls)
    moves = np.abs(basis[..., :3, 3]).max(axis=(0, 2)) > epsilon
    connected = np.array([armature.data.bones[n].use_connect for n in names], dtype=bool)
    lost = [n for n, m, c in zip(names, moves, connected, strict=True) if m and c]
    if lost:
        logger.info("%s: connected controls %s keep their parents' tails", armature.name, lost)
    return names, moves & ~connected


def key_properties(bag: bpy.types.ActionChannelbag,
                   properties: Sequence[tuple[str, str, float]], first: float,
                   last: float) -> int:
    """Constant keys at ``first`` and ``last`` for custom bone ``properties`` (bone, name,
    value) (the IK/FK switches of a control rig); returns the f-curves made."""
    if not properties:
        return 0
    group = bag.groups.new("Control rig switches")
    for bone, name, value in properties:
        path = (f'pose.bones["{bpy.utils.escape_identifier(bone)}"]'
                f'["{bpy.utils.escape_identifier(name)}"]')
        fc = bag.fcurves.new(path, index=0)
        fc.group = group
        points = fc.keyframe_points
        points.add(2)
        points.foreach_set("co", np.array([first, value, max(last, first + 1.0), value],
                                          dtype=np.float32))
        points.foreach_set("interpolation", np.zeros(2, dtype=np.uint8))  # CONSTANT
        fc.update()
    return len(properties)


class ControlRigPoseWriter:
    """The live writer for a control rig: each pose goes to the controls' bases in one
    ``foreach_set`` (every other bone keeps the basis it had at the start), with the rig's
    IK/FK switches set for the session and put back by :meth:`restore`."""

    def __init__(self, armature: bpy.types.Object, solver: ControlRigSolver) -> None:
        self.armature = armature
        self.solver = solver
        bones = armature.pose.bones
        flat = np.empty(len(bones) * 16, dtype=np.float32)
        bones.foreach_get("matrix_basis", flat)
        self._start = flat.copy()
        self._buffer = flat.reshape(-1, 4, 4)
        self._flat = flat
        properties = solver.control_map.properties
        self._was = _set_properties(bones, properties)

    def __call__(self, local_quats: np.ndarray, root: np.ndarray) -> None:
        bases = self.solver.bases(np.asarray(local_quats)[None], np.asarray(root)[None])[0]
        # Blender's matrices are column-major: each row of the buffer is a transpose
        self._buffer[self.solver.controls] = bases.transpose(0, 2, 1)
        self.armature.pose.bones.foreach_set("matrix_basis", self._flat)
        self.armature.update_tag()
        bpy.context.view_layer.update()

    def restore(self) -> None:
        """Put back the bases and switches the armature had when this writer was made."""
        bones = self.armature.pose.bones
        bones.foreach_set("matrix_basis", self._start)
        _put_back(bones, self._was)
        self.armature.update_tag()
        bpy.context.view_layer.update()
