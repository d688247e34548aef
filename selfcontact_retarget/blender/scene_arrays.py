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

from ..calibration.avatar import RayCast, RigRest
from ..core.model.rig_presets import RigBones

Array = NDArray[np.float64]

__all__ = ["MeshArrays", "armature_bones", "armature_rest", "bvh_ray_cast", "evaluated_meshes",
           "matrix_array", "rest_pose", "skinned_meshes"]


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
