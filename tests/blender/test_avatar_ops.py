"""The avatar operators headless: the profile kept in the .blend across save and reload, JSON
export and import, a missing required bone named, the rig mapping stored and edited per bone,
hand-edited point empties, and the overlay geometry following the pose."""

import json

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from selfcontact_retarget.blender import overlay  # noqa: E402
from selfcontact_retarget.blender.avatar_ops import (  # noqa: E402
    POINT_PROPERTY,
    open_avatar_file,
    point_empties,
    stored_avatar_profile,
)
from selfcontact_retarget.blender.avatar_panels import mapping_summary  # noqa: E402
from selfcontact_retarget.blender.properties import object_settings  # noqa: E402
from selfcontact_retarget.blender.rig_mapping import stored_mapping  # noqa: E402
from selfcontact_retarget.core.formats.profiles import dumps_profile, load_avatar_profile  # noqa: E402
from selfcontact_retarget.core.geometry import transforms  # noqa: E402

from .bake_support import MIXAMO, RIG, WOMAN  # noqa: E402

pytestmark = [pytest.mark.blender, pytest.mark.usefixtures("registered")]


@pytest.fixture
def woman():
    """The average woman freshly loaded and calibrated through the operator."""
    open_avatar_file(WOMAN)
    assert bpy.ops.selfcontact.calibrate_avatar(armature_name=RIG) == {"FINISHED"}
    return bpy.data.objects[RIG]


def world(profile, point):
    return transforms.transform_points(profile.body.skeleton.frame(point.bone), point.position)


def test_the_profile_survives_saving_and_reopening_the_blend(woman, tmp_path):
    text = object_settings(woman).avatar_profile_json
    profile = stored_avatar_profile(woman)
    assert profile.rig.armature == RIG and profile.rig.preset == "mpfb"
    path = tmp_path / "calibrated.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    bpy.ops.wm.read_factory_settings(use_empty=True)
    assert RIG not in bpy.data.objects
    bpy.ops.wm.open_mainfile(filepath=str(path))
    again = bpy.data.objects[RIG]
    assert object_settings(again).avatar_profile_json == text
    assert dumps_profile(stored_avatar_profile(again)) == dumps_profile(profile)
    # The rig mapping is kept too.
    assert object_settings(again).rig_preset == "mpfb"
    assert stored_mapping(again).bone_map == profile.rig.bone_map


def test_export_and_import_round_trip_through_json(woman, tmp_path):
    before = object_settings(woman).avatar_profile_json
    path = tmp_path / "woman.avatar.json"
    assert bpy.ops.selfcontact.export_avatar_profile(armature_name=RIG,
                                                     filepath=str(path)) == {"FINISHED"}
    exported = load_avatar_profile(path)
    assert dumps_profile(exported) == before
    assert bpy.ops.selfcontact.clear_avatar_profile(armature_name=RIG) == {"FINISHED"}
    assert stored_avatar_profile(woman) is None
    assert bpy.ops.selfcontact.import_avatar_profile(armature_name=RIG,
                                                     filepath=str(path)) == {"FINISHED"}
    assert object_settings(woman).avatar_profile_json == before


def test_import_refuses_a_profile_of_another_rig_and_a_broken_file(woman, tmp_path):
    path = tmp_path / "woman.avatar.json"
    bpy.ops.selfcontact.export_avatar_profile(armature_name=RIG, filepath=str(path))
    open_avatar_file(MIXAMO)
    with pytest.raises(RuntimeError, match=r"maps 50 bones that 'Human\.rig' lacks: "
                       r".*forearm_l -> 'lowerarm_l'"):
        bpy.ops.selfcontact.import_avatar_profile(armature_name=RIG, filepath=str(path))
    broken = tmp_path / "broken.json"
    doc = json.loads(path.read_text())
    doc["body"]["capsules"]["forearm_l"]["radius_head"] = -1
    broken.write_text(json.dumps(doc))
    with pytest.raises(RuntimeError, match=r"capsules\.forearm_l\.radius_head: expected a "
                       r"length in metres in \[0\.0001, 100\], got -1"):
        bpy.ops.selfcontact.import_avatar_profile(armature_name=RIG, filepath=str(broken))
    assert stored_avatar_profile(bpy.data.objects[RIG]) is None


def test_a_missing_required_bone_is_named():
    open_avatar_file(WOMAN)
    armature = bpy.data.objects[RIG]
    armature.data.bones["calf_l"].name = "bone_017"
    # by the preset's names (auto maps it by structure: test_structure_mapping.py)
    with pytest.raises(RuntimeError, match=r"shin_l \(expected a bone named 'calf_l'\)"):
        bpy.ops.selfcontact.calibrate_avatar(armature_name=RIG, rig="mpfb")
    assert stored_avatar_profile(armature) is None
    # The mapping is stored anyway, with the gap shown in the panel summary.
    assert any("shin_l" in line for line in mapping_summary(armature))


def test_a_bad_armature_name_is_reported():
    open_avatar_file(WOMAN)
    with pytest.raises(RuntimeError, match="no object named 'Nobody'"):
        bpy.ops.selfcontact.calibrate_avatar(armature_name="Nobody")
    with pytest.raises(RuntimeError, match="'Human' is a mesh, expected an armature"):
        bpy.ops.selfcontact.calibrate_avatar(armature_name="Human")


def test_an_armature_without_a_skinned_mesh_is_reported():
    open_avatar_file(WOMAN)
    bpy.data.objects.remove(bpy.data.objects["Human"])
    with pytest.raises(RuntimeError, match=r"no mesh is deformed by the armature 'Human\.rig'"):
        bpy.ops.selfcontact.calibrate_avatar(armature_name=RIG)


def test_the_rig_mapping_is_stored_and_edits_win(woman):
    settings = object_settings(woman)
    rows = {row.canonical: row for row in settings.rig_bone_map}
    assert rows["shin_l"].bone == "calf_l"
    assert rows["spine_04"].bone == "neck_01"
    assert mapping_summary(woman)[:2] == ["Rig: mpfb",
                                          "4 vertebrae, clavicles on 3, with fingers"]
    # Map the left hand onto its parent bone by hand: the next calibration uses the edit.
    rows["hand_l"].bone = "lowerarm_l"
    rows["forearm_l"].bone = "upperarm_l"
    rows["upperarm_l"].bone = "clavicle_l"
    rows["clavicle_l"].bone = ""
    assert bpy.ops.selfcontact.calibrate_avatar(armature_name=RIG) == {"FINISHED"}
    profile = stored_avatar_profile(woman)
    assert profile.rig.bone_map["hand_l"] == "lowerarm_l"
    assert "clavicle_l" not in profile.rig.bone_map
    # Detect Rig puts the preset's mapping back.
    assert bpy.ops.selfcontact.detect_rig(armature_name=RIG) == {"FINISHED"}
    assert {r.canonical: r.bone for r in settings.rig_bone_map}["hand_l"] == "hand_l"


def test_forcing_a_preset(woman):
    assert bpy.ops.selfcontact.calibrate_avatar(armature_name=RIG, rig="mixamo") == {"FINISHED"}
    # Mixamo names find nothing on this rig; names matching still maps every required bone.
    assert object_settings(woman).rig_preset == "mixamo"
    assert stored_avatar_profile(woman).rig.bone_map["shin_r"] == "calf_r"


def test_a_scaled_and_moved_armature_calibrates_in_world_units():
    open_avatar_file(WOMAN)
    bpy.ops.selfcontact.calibrate_avatar(armature_name=RIG)
    normal = stored_avatar_profile(bpy.data.objects[RIG])
    armature = bpy.data.objects[RIG]
    armature.scale = (1.5, 1.5, 1.5)
    armature.location = (2.0, 1.0, 0.0)
    armature.rotation_euler = (0.0, 0.0, 0.3)
    bpy.context.view_layer.update()
    bpy.ops.selfcontact.calibrate_avatar(armature_name=RIG)
    big = stored_avatar_profile(armature)
    # A giant: every length and radius 1.5 times the woman's, wherever it stands.
    assert big.sacrum_height == pytest.approx(1.5 * normal.sacrum_height, rel=1e-4)
    # (Fingertips are found by rays, so the last phalanges agree to a fraction of a mm.)
    np.testing.assert_allclose(big.body.skeleton.lengths, 1.5 * normal.body.skeleton.lengths,
                               rtol=2e-3)
    for a, b in zip(normal.body.capsules, big.body.capsules, strict=True):
        assert b.radius_head == pytest.approx(1.5 * a.radius_head, rel=0.02, abs=2e-4), a.name
    np.testing.assert_allclose(big.rig.armature_matrix, np.array(armature.matrix_world),
                               atol=1e-6)


def test_point_empties_are_made_moved_and_read_back(woman):
    profile = stored_avatar_profile(woman)
    assert bpy.ops.selfcontact.edit_avatar_points(armature_name=RIG) == {"FINISHED"}
    empties = point_empties(woman)
    assert len(empties) == 42
    sternum = bpy.data.objects["torso.sternum"]
    assert sternum[POINT_PROPERTY] == "torso.sternum"
    assert (sternum.parent, sternum.parent_type, sternum.parent_bone) == (woman, "BONE",
                                                                          "spine_03")
    point = profile.body.mesh("torso").point("sternum")
    np.testing.assert_allclose(np.array(sternum.matrix_world.translation), world(profile, point),
                               atol=1e-5)
    chin = bpy.data.objects["jaw.chin"]
    assert chin.parent_bone == "head"
    # Push the belly out by 4 cm, as for an ogre's belly the mesh points missed.
    belly = bpy.data.objects["torso.belly_centre_lower_l"]
    m = belly.matrix_world.copy()
    m.translation.y -= 0.04
    belly.matrix_world = m
    assert bpy.ops.selfcontact.apply_avatar_points(armature_name=RIG) == {"FINISHED"}
    assert point_empties(woman) == []
    after = stored_avatar_profile(woman)
    name = "belly_centre_lower_l"
    moved = world(after, after.body.mesh("torso").point(name)) - \
        world(profile, profile.body.mesh("torso").point(name))
    np.testing.assert_allclose(moved, [0.0, -0.04, 0.0], atol=1e-5)
    # Everything else stayed where it was.
    for mesh_a, mesh_b in zip(profile.body.meshes, after.body.meshes, strict=True):
        for a, b in zip(mesh_a.points, mesh_b.points, strict=True):
            if b.name != name:
                np.testing.assert_allclose(a.position, b.position, atol=1e-5)


def test_point_empties_follow_the_pose_and_apply_in_the_rest_pose(woman):
    profile = stored_avatar_profile(woman)
    bpy.ops.selfcontact.edit_avatar_points(armature_name=RIG)
    head = woman.pose.bones["head"]
    head.rotation_mode = "XYZ"
    head.rotation_euler = (0.4, 0.0, 0.2)
    bpy.context.view_layer.update()
    chin = bpy.data.objects["jaw.chin"]
    rest_chin = world(profile, profile.body.mesh("jaw").point("chin"))
    assert np.linalg.norm(np.array(chin.matrix_world.translation) - rest_chin) > 0.01
    # Applying without moving anything leaves the profile as it was, pose or not.
    assert bpy.ops.selfcontact.apply_avatar_points(armature_name=RIG) == {"FINISHED"}
    after = stored_avatar_profile(woman)
    np.testing.assert_allclose(after.body.mesh("jaw").point("chin").position,
                               profile.body.mesh("jaw").point("chin").position, atol=1e-5)


def test_apply_without_empties_and_edit_without_profile_are_reported():
    open_avatar_file(WOMAN)
    with pytest.raises(RuntimeError, match="has no avatar profile; calibrate it first"):
        bpy.ops.selfcontact.edit_avatar_points(armature_name=RIG)
    bpy.ops.selfcontact.calibrate_avatar(armature_name=RIG)
    with pytest.raises(RuntimeError, match="no point empties to apply"):
        bpy.ops.selfcontact.apply_avatar_points(armature_name=RIG)


def test_operators_that_change_the_avatar_are_undo_steps():
    from selfcontact_retarget.blender import avatar_ops

    for cls in (avatar_ops.SELFCONTACT_OT_calibrate_avatar,
                avatar_ops.SELFCONTACT_OT_edit_avatar_points,
                avatar_ops.SELFCONTACT_OT_apply_avatar_points,
                avatar_ops.SELFCONTACT_OT_import_avatar_profile,
                avatar_ops.SELFCONTACT_OT_detect_rig,
                avatar_ops.SELFCONTACT_OT_clear_avatar_profile):
        assert {"REGISTER", "UNDO"} <= cls.bl_options, cls.__name__


def test_the_overlay_draws_the_profile_and_follows_the_pose(woman):
    profile = stored_avatar_profile(woman)
    lines = overlay.scene_lines(bpy.context.scene)
    assert len(lines) == 1
    (at_rest,) = lines
    assert at_rest.axes.shape == (34, 2, 3)
    assert at_rest.meshes.shape[0] == 3 * sum(len(m.triangles) for m in profile.body.meshes)
    # At rest, the flex axis of the left elbow starts at the elbow.
    elbow = profile.body.skeleton.joint_positions()["elbow_l"]
    assert np.min(np.linalg.norm(at_rest.axes[:, 0] - elbow, axis=1)) < 1e-6
    # Bend the left elbow: its axis moves with the forearm's head, the hand's palm mesh moves.
    upper = woman.pose.bones["upperarm_l"]
    upper.rotation_mode = "XYZ"
    upper.rotation_euler = (0.0, 0.0, 0.5)
    bpy.context.view_layer.update()
    (posed,) = overlay.scene_lines(bpy.context.scene)
    new_elbow = np.array(woman.matrix_world @ woman.pose.bones["lowerarm_l"].head)
    assert np.min(np.linalg.norm(posed.axes[:, 0] - new_elbow, axis=1)) < 1e-5
    assert not np.allclose(posed.meshes, at_rest.meshes)
    # Headless, toggling never installs a draw handler.
    assert bpy.ops.selfcontact.toggle_avatar_overlay() == {"FINISHED"}
    assert overlay.is_enabled() and overlay._state["handle"] is None
    assert bpy.ops.selfcontact.toggle_avatar_overlay() == {"FINISHED"}
    assert not overlay.is_enabled()
