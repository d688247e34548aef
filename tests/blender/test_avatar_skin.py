"""The avatar profile's skin against Blender's own: calibrated on each bundled MPFB avatar, the
skin skinned bpy-free at the solver's poses of the contact script agrees with Blender's
evaluated mesh (the same poses written onto the armature) within a millimetre at every kept
vertex; a shape key shown in rest is in the skin's rest positions."""

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from selfcontact_retarget.blender.avatar_ops import calibrate_armature, open_avatar_file  # noqa: E402
from selfcontact_retarget.blender.bake import rig_pose_map  # noqa: E402
from selfcontact_retarget.blender.live_ops import ArmaturePoseWriter  # noqa: E402
from selfcontact_retarget.blender.scene_arrays import (  # noqa: E402
    evaluated_vertices,
    skinned_meshes,
)
from selfcontact_retarget.calibration.avatar_skin import SKIN_VERTEX_BUDGET  # noqa: E402
from selfcontact_retarget.core.formats.profiles import dumps_profile, loads_profile  # noqa: E402
from selfcontact_retarget.core.model.pose import world_from_local  # noqa: E402
from selfcontact_retarget.core.model.skin_regions import REGION_INDEX, REGIONS  # noqa: E402
from selfcontact_retarget.production.solving import build_solver  # noqa: E402

from .bake_support import AVATARS, performance  # noqa: E402

pytestmark = pytest.mark.blender

STEMS = ["mpfb_child_game_engine", "mpfb_female_average_game_engine",
         "mpfb_male_short_heavy_game_engine", "mpfb_female_average_mixamo"]
FRAMES = (10, 60, 110, 160, 210, 260)
"""Frames of the contact script's stretch (bake_support.performance) compared: the clap and
the holds around it, and the moves between."""


def _compare(armature, profile, solved) -> float:
    """The largest distance (m) between the skin and Blender's evaluated mesh over FRAMES."""
    writer = ArmaturePoseWriter(armature, rig_pose_map(armature, profile))
    meshes = skinned_meshes(armature)
    skeleton = profile.body.skeleton
    worst = 0.0
    try:
        for f in FRAMES:
            writer(solved.local_quats[f], solved.root[f])
            shown = evaluated_vertices(meshes)[profile.skin.source_vertices]
            pose = world_from_local(skeleton, solved.local_quats[f], solved.root[f])
            ours = profile.skin.vertices(pose.frames, skeleton.rest_frames)
            worst = max(worst, float(np.linalg.norm(ours - shown, axis=1).max()))
    finally:
        writer.restore()
    return worst


@pytest.mark.parametrize("stem", STEMS)
def test_skin_matches_blenders_evaluated_mesh(registered, stem):
    open_avatar_file(AVATARS / f"{stem}.blend")
    armature = next(o for o in bpy.data.objects if o.type == "ARMATURE")
    calibration, _ = calibrate_armature(armature)
    profile = calibration.profile
    skin = profile.skin
    assert skin is not None
    assert skin.skin.vertex_count <= SKIN_VERTEX_BUDGET
    counts = np.bincount(skin.skin.labels, minlength=len(REGIONS))
    assert (counts > 0).all(), dict(zip(REGIONS, counts, strict=True))
    # the hands kept dense: each hand's fingers have more vertices than its whole forearm
    for side in "lr":
        assert counts[REGION_INDEX[f"fingers_{side}"]] > 2 * counts[REGION_INDEX[f"forearm_{side}"]]
    # the profile round trip keeps the skin exactly
    again = loads_profile(dumps_profile(profile)).skin
    np.testing.assert_array_equal(again.skin.rest, skin.skin.rest)
    np.testing.assert_array_equal(again.skin.triangles, skin.skin.triangles)
    user, take = performance()
    solved = build_solver(user, profile).solve(take)
    # every deform bone of a vertex blended as the Armature modifier blends them (four
    # canonical bones per vertex had left up to 7.7 mm at the contact script's holds)
    assert _compare(armature, profile, solved) < 1e-4


def test_skin_rest_shows_shape_keys(registered):
    open_avatar_file(AVATARS / "mpfb_female_average_game_engine.blend")
    armature = next(o for o in bpy.data.objects if o.type == "ARMATURE")
    (mesh,) = skinned_meshes(armature)
    mesh.shape_key_add(name="Basis")
    key = mesh.shape_key_add(name="Belly")
    co = np.empty(len(mesh.data.vertices) * 3, dtype=np.float32)
    key.data.foreach_get("co", co)
    co = co.reshape(-1, 3)
    belly = (co[:, 2] > 0.9) & (co[:, 2] < 1.1) & (co[:, 1] < 0)  # the front of the waist
    co[belly, 1] -= 0.03
    key.data.foreach_set("co", co.ravel())
    key.value = 1.0
    calibration, _ = calibrate_armature(armature)
    profile = calibration.profile
    rest = co[profile.skin.source_vertices].astype(np.float64)
    world = np.array(mesh.matrix_world)
    rest = rest @ world[:3, :3].T + world[:3, 3]
    np.testing.assert_allclose(profile.skin.skin.rest, rest, atol=1e-6)
    user, take = performance()
    solved = build_solver(user, profile).solve(take)
    assert _compare(armature, profile, solved) < 1e-3
