"""Blender data <-> numpy: armature rest arrays, evaluated meshes, and ray casts on them.

Reads go through ``foreach_get`` into flat numpy buffers (one call per property, never a Python
loop over vertices); the ray cast loops in Python over rays only, which is a few thousand per
avatar calibration.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator, Sequence

import bpy
import numpy as np
from mathutils import Vector
from mathutils.bvhtree import BVHTree
from numpy.typing import NDArray

from ..calibration.avatar_rays import RayCast
from ..calibration.avatar_skeleton import RigRest
from ..calibration.avatar_skin import SKIN_VERTEX_BUDGET, SkinnedMesh, avatar_skin
from ..core.formats.avatar_skin import AvatarSkin
from ..core.formats.profiles import AvatarProfile
from ..core.model.rig_bones import RigBones
from .skin_rig import rig_description, rig_samples

Array = NDArray[np.float64]

__all__ = ["MeshArrays", "armature_bones", "armature_rest", "armature_skin", "bvh_ray_cast",
           "evaluated_meshes", "evaluated_vertices", "matrix_array", "rest_pose",
           "skinned_meshes", "skinned_rest_mesh"]


def matrix_array(matrix: object) -> Array:
    """A mathutils Matrix (4, 4) as a numpy array, rows as in Blender (``m[row][col]``)."""
    return np.array([list(row) for row in matrix], dtype=np.float64)  # type: ignore[attr-defined]


def _bone_matrices(bones: bpy.types.bpy_prop_collection, n: int) -> Array:
    flat = np.empty(n * 16, dtype=np.float32)
    bones.foreach_get("matrix_local", flat)
    # foreach_get writes each matrix column by column (Blender's storage order).
    return flat.reshape(n, 4, 4).transpose(0, 2, 1).astype(np.float64)


def armature_bones(obj: bpy.types.Object) -> RigBones:
    """Names and parents of the armature object's bones."""
    bones = obj.data.bones
    return RigBones.from_parent_names((b.name, b.parent.name if b.parent else None)
                                      for b in bones)


def armature_rest(obj: bpy.types.Object) -> RigRest:
    """Rest heads, tails and matrices (armature space) of every bone, and the object's world
    matrix."""
    bones = obj.data.bones
    n = len(bones)
    heads = np.empty(n * 3, dtype=np.float32)
    tails = np.empty(n * 3, dtype=np.float32)
    bones.foreach_get("head_local", heads)
    bones.foreach_get("tail_local", tails)
    matrices = _bone_matrices(bones, n)
    # Re-orthonormalise the float32 rotations so the stored rest frames pass validation.
    u, _, vt = np.linalg.svd(matrices[:, :3, :3])
    matrices[:, :3, :3] = u @ vt
    matrices[:, 3] = (0.0, 0.0, 0.0, 1.0)
    return RigRest(tuple(b.name for b in bones), heads.reshape(n, 3).astype(np.float64),
                   tails.reshape(n, 3).astype(np.float64), matrices,
                   matrix_array(obj.matrix_world))


def skinned_meshes(armature: bpy.types.Object) -> list[bpy.types.Object]:
    """Mesh objects deformed by ``armature`` (an Armature modifier on it, or an armature
    parent), in name order."""
    out = []
    for obj in bpy.data.objects:
        if obj.type != "MESH":
            continue
        uses = any(m.type == "ARMATURE" and m.object == armature for m in obj.modifiers)
        if uses or (obj.parent == armature and obj.parent_type == "ARMATURE"):
            out.append(obj)
    return sorted(out, key=lambda o: o.name)


@contextlib.contextmanager
def rest_pose(armature: bpy.types.Object) -> Iterator[None]:
    """Show ``armature`` in its rest position while the block runs (the pose comes back)."""
    data = armature.data
    before = data.pose_position
    data.pose_position = "REST"
    try:
        bpy.context.view_layer.update()
        yield
    finally:
        data.pose_position = before
        bpy.context.view_layer.update()


class MeshArrays:
    """World vertices (V, 3) and triangles (T, 3) of one or several evaluated meshes."""

    def __init__(self, vertices: Array, triangles: NDArray[np.int64]) -> None:
        self.vertices = vertices
        self.triangles = triangles

    def bvh(self) -> BVHTree:
        return BVHTree.FromPolygons(self.vertices.tolist(), self.triangles.tolist(),
                                    all_triangles=True)


def evaluated_meshes(objects: Sequence[bpy.types.Object]) -> MeshArrays:
    """The evaluated (modifiers applied) meshes of ``objects`` in world space, joined."""
    depsgraph = bpy.context.evaluated_depsgraph_get()
    all_vertices, all_triangles = [], []
    offset = 0
    for obj in objects:
        evaluated = obj.evaluated_get(depsgraph)
        mesh = evaluated.to_mesh()
        try:
            mesh.calc_loop_triangles()
            nv, nt = len(mesh.vertices), len(mesh.loop_triangles)
            co = np.empty(nv * 3, dtype=np.float32)
            mesh.vertices.foreach_get("co", co)
            tris = np.empty(nt * 3, dtype=np.int32)
            mesh.loop_triangles.foreach_get("vertices", tris)
            world = matrix_array(evaluated.matrix_world)
            v = co.reshape(nv, 3).astype(np.float64) @ world[:3, :3].T + world[:3, 3]
            all_vertices.append(v)
            all_triangles.append(tris.reshape(nt, 3).astype(np.int64) + offset)
            offset += nv
        finally:
            evaluated.to_mesh_clear()
    if not all_vertices:
        return MeshArrays(np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64))
    return MeshArrays(np.concatenate(all_vertices), np.concatenate(all_triangles))


def bvh_ray_cast(tree: BVHTree) -> RayCast:
    """A ray cast (origins (N, 3), unit directions (N, 3)) -> (hits (N, 3), mask (N,)) on
    ``tree``: the first face each ray meets, front or back."""

    def cast(origins: Array, directions: Array) -> tuple[Array, NDArray[np.bool_]]:
        hits = np.full(origins.shape, np.nan)
        mask = np.zeros(len(origins), dtype=bool)
        ray = tree.ray_cast
        for k, (o, d) in enumerate(zip(origins.tolist(), directions.tolist(), strict=True)):
            location = ray(Vector(o), Vector(d))[0]
            if location is not None:
                hits[k] = location
                mask[k] = True
        return hits, mask

    return cast


@contextlib.contextmanager
def _armature_off(objects: Sequence[bpy.types.Object]) -> Iterator[None]:
    """Each object's Armature modifier and those after it hidden from the viewport while the
    block runs (what the modifier deforms is then what is evaluated)."""
    hidden = []
    try:
        for obj in objects:
            after = False
            for modifier in obj.modifiers:
                after = after or modifier.type == "ARMATURE"
                if after and modifier.show_viewport:
                    modifier.show_viewport = False
                    hidden.append(modifier)
        bpy.context.view_layer.update()
        yield
    finally:
        for modifier in hidden:
            modifier.show_viewport = True
        bpy.context.view_layer.update()


def skinned_rest_mesh(objects: Sequence[bpy.types.Object]) -> SkinnedMesh:
    """The mesh ``objects`` show in rest before their Armature modifiers (shape keys and the
    modifiers above it applied), in world space, joined in the given order, with their vertex
    groups' weights."""
    depsgraph_objects = list(objects)
    names: list[str] = []
    index_of: dict[str, int] = {}
    starts, groups, weights = [np.zeros(1, dtype=np.int64)], [], []
    with _armature_off(depsgraph_objects):
        arrays = evaluated_meshes(depsgraph_objects)
        depsgraph = bpy.context.evaluated_depsgraph_get()
        offset = 0
        for obj in depsgraph_objects:
            column = []
            for g in obj.vertex_groups:
                column.append(index_of.setdefault(g.name, len(names)))
                if column[-1] == len(names):
                    names.append(g.name)
            evaluated = obj.evaluated_get(depsgraph)
            mesh = evaluated.to_mesh()
            try:
                counts = np.empty(len(mesh.vertices), dtype=np.int64)
                g_index, g_weight = [], []
                for k, vertex in enumerate(mesh.vertices):
                    pairs = [(column[g.group], g.weight) for g in vertex.groups
                             if g.group < len(column)]
                    counts[k] = len(pairs)
                    g_index.extend(p[0] for p in pairs)
                    g_weight.extend(p[1] for p in pairs)
            finally:
                evaluated.to_mesh_clear()
            starts.append(np.cumsum(counts) + offset)
            offset += int(counts.sum())
            groups.append(np.array(g_index, dtype=np.int64))
            weights.append(np.array(g_weight, dtype=np.float64))
    return SkinnedMesh(arrays.vertices, arrays.triangles, np.concatenate(starts),
                       np.concatenate([np.zeros(0, dtype=np.int64), *groups]),
                       np.concatenate([np.zeros(0), *weights]), tuple(names),
                       ", ".join(o.name for o in depsgraph_objects))


def evaluated_vertices(objects: Sequence[bpy.types.Object]) -> Array:
    """World vertices (V, 3) of the evaluated ``objects`` as the scene shows them now (every
    modifier, constraint, driver and shape key), joined in the given order."""
    depsgraph = bpy.context.evaluated_depsgraph_get()
    out = []
    for obj in objects:
        evaluated = obj.evaluated_get(depsgraph)
        mesh = evaluated.to_mesh()
        try:
            co = np.empty(len(mesh.vertices) * 3, dtype=np.float32)
            mesh.vertices.foreach_get("co", co)
            world = matrix_array(evaluated.matrix_world)
            out.append(co.reshape(-1, 3).astype(np.float64) @ world[:3, :3].T + world[:3, 3])
        finally:
            evaluated.to_mesh_clear()
    return np.concatenate(out) if out else np.zeros((0, 3))


def armature_skin(armature: bpy.types.Object, mesh: SkinnedMesh, profile: AvatarProfile,
                  budget: int = SKIN_VERTEX_BUDGET) -> AvatarSkin:
    """The skin of ``profile`` (calibrated on ``armature``) from ``mesh``, read from the
    meshes ``armature`` deforms by :func:`skinned_rest_mesh`."""
    bones = armature.data.bones
    names = [b.name for b in bones]
    index = {n: i for i, n in enumerate(names)}
    parents = [index[b.parent.name] if b.parent else index.get(_followed(armature, b.name), -1)
               for b in bones]
    return avatar_skin(mesh, names, parents, [b.use_deform for b in bones],
                       profile.rig.bone_map, profile.body.skeleton, budget,
                       rig_description(armature), rig_samples(armature, profile))


_FOLLOWING = ("CHILD_OF", "COPY_TRANSFORMS")


def _followed(armature: bpy.types.Object, bone: str) -> str:
    """The bone of ``armature`` that a parentless ``bone`` moves with, by its first Armature
    (the heaviest target), Child Of or Copy Transforms constraint on a bone of the same
    armature; empty for none (Rigify's ``MCH-breast-parent`` rides two spine bones so)."""
    for c in armature.pose.bones[bone].constraints:
        if c.type == "ARMATURE":
            own = [t for t in c.targets if t.target == armature and t.subtarget]
            if own:
                return max(own, key=lambda t: t.weight).subtarget
        elif c.type in _FOLLOWING and getattr(c, "target", None) == armature and c.subtarget:
            return c.subtarget
    return ""
