"""Baking takes into actions: the keys reproduce the solver's poses on the rig, only mapped
bones are keyed, existing actions are never touched, each bake is a new action on an NLA strip
named after the take, and key reduction keeps its error bound."""

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from selfcontact_retarget.blender.bake import bake_frames, rig_pose_map  # noqa: E402
from selfcontact_retarget.blender.overlay import posed_canonical_frames  # noqa: E402
from selfcontact_retarget.blender.scene_arrays import matrix_array  # noqa: E402
from selfcontact_retarget.core.formats.profiles import save_profile  # noqa: E402
from selfcontact_retarget.core.formats.take import write_take  # noqa: E402
from selfcontact_retarget.core.model.pose import world_from_local  # noqa: E402
from selfcontact_retarget.production.keys import CHANNEL_PROPERTY, rotation_channels  # noqa: E402
from selfcontact_retarget.production.solving import build_solver  # noqa: E402

from .bake_support import (  # noqa: E402
    MIXAMO,
    bases,
    calibrated,
    performance,
    pose_matrices,
    solved_on,
)

pytestmark = [pytest.mark.blender, pytest.mark.usefixtures("registered")]


@pytest.fixture(scope="module")
def solved_woman():
    """The performance solved onto the calibrated woman (the profile and the poses)."""
    return solved_on()


def _frame_of(scene, bake, times, k):
    f = bake.frame_start + (times[k] - times[0]) * scene.render.fps / scene.render.fps_base
    whole = int(np.floor(f))
    scene.frame_set(whole, subframe=f - whole)


def _assert_plays(profile, armature, want_world, moved=None, follow_joints=True):
    """The armature's pose reproduces canonical world frames ``want_world`` (B, 4, 4): every
    mapped bone's whole frame when following the joints; else every mapped bone's rotation, the
    root-most mapped bone's position, and the other mapped bones at their rest offsets under
    their parents (no location)."""
    now = matrix_array(armature.matrix_world)
    got = posed_canonical_frames(profile, now, pose_matrices(armature))
    want = want_world if moved is None else moved @ want_world
    names = profile.body.topology.bone_names
    mapped = [i for i, b in enumerate(names) if b in profile.rig.bone_map]
    if follow_joints:
        assert np.abs(got[mapped] - want[mapped]).max() < 1e-4
        return
    assert np.abs(got[mapped, :3, :3] - want[mapped, :3, :3]).max() < 1e-4
    pelvis = names.index("pelvis")
    assert np.abs(got[pelvis] - want[pelvis]).max() < 1e-4
    rig = [b.name for b in armature.pose.bones]
    others = [rig.index(profile.rig.bone_map[names[i]]) for i in mapped if i != pelvis]
    assert np.abs(bases(armature)[others, :3, 3]).max() < 1e-6


def _fcurve_bones(action):
    bag = action.layers[0].strips[0].channelbag(action.slots[0])
    return {fc.data_path.split('"')[1] for fc in bag.fcurves}, bag


@pytest.mark.parametrize("follow_joints", [True, False])
def test_keys_reproduce_the_solver_poses_on_mapped_bones_only(solved_woman, follow_joints):
    _user, take, profile, solved = solved_woman
    armature, _ = calibrated()
    bake = bake_frames(armature, profile, solved, "clap", follow_joints=follow_joints,
                       resample=False)
    action = bpy.data.actions[bake.action]
    keyed, bag = _fcurve_bones(action)
    assert keyed == set(profile.rig.bone_map.values())
    assert "Root" in armature.pose.bones and "Root" not in keyed  # an unmapped rig bone
    assert all(len(fc.keyframe_points) == len(take) for fc in bag.fcurves)
    scene = bpy.context.scene
    for k in (0, 77, 150, len(take) - 1):
        _frame_of(scene, bake, solved.times, k)
        _assert_plays(profile, armature, world_from_local(
            profile.body.skeleton, solved.local_quats[k], solved.root[k]).frames,
            follow_joints=follow_joints)


def _curve_values(action, path, index):
    bag = action.layers[0].strips[0].channelbag(action.slots[0])
    fc = bag.fcurves.find(path, index=index)
    if fc is None:
        return None
    co = np.empty(2 * len(fc.keyframe_points), dtype=np.float32)
    fc.keyframe_points.foreach_get("co", co)
    return co[1::2]


@pytest.mark.parametrize("scale", [1.0, 0.5])
def test_keys_are_the_rig_tree_walks_channels(solved_woman, scale):
    """The bake's bases (each bone's product chain over the whole take) key what the rig's
    tree walk gives (the unmapped "Root" carrying the pelvis), on an armature as it comes and
    on one calibrated at half scale (the tree walk's general, non-rigid path): every f-curve
    within float32 rounding (plus 1e-9) of the tree walk's channel values."""
    user, take, profile, solved = solved_woman
    armature, _ = calibrated()
    if scale != 1.0:
        from selfcontact_retarget.blender.avatar_ops import calibrate_armature

        armature.scale = (scale, scale, scale)
        bpy.context.view_layer.update()
        profile = calibrate_armature(armature)[0].profile
        solved = build_solver(user, profile).solve(take)
    bake = bake_frames(armature, profile, solved, "walk", resample=False)
    action = bpy.data.actions[bake.action]
    pm = rig_pose_map(armature, profile)
    assert "Root" in pm.rig_bones and pm.rig_bones.index("Root") not in pm.mapped
    want = pm.basis_from_local(solved.local_quats, solved.root)[:, pm.mapped]
    located = 0
    for k, r in enumerate(pm.mapped):
        name = pm.rig_bones[r]
        mode = armature.pose.bones[name].rotation_mode
        path = f'pose.bones["{name}"]'
        channels = [(f"{path}.{CHANNEL_PROPERTY[mode]}", c, v)
                    for c, v in enumerate(rotation_channels(want[:, k, :3, :3], mode).T)]
        if _curve_values(action, f"{path}.location", 0) is not None:
            located += 1
            channels += [(f"{path}.location", c, want[:, k, c, 3]) for c in range(3)]
        for curve, index, values in channels:
            got = _curve_values(action, curve, index)
            # float32 keys: half a float32 step of rounding, 1e-9 of the bases' own
            bound = 0.5 * np.spacing(np.abs(values).astype(np.float32)) + 1e-9
            assert np.all(np.abs(got - values) <= bound), (curve, index)
    assert located >= 1 and bake.fcurves == sum(
        len(s.channelbag(action.slots[0]).fcurves) for s in action.layers[0].strips)


def test_a_scaled_moved_armature_plays_the_poses_where_it_stands(solved_woman):
    user, take, _, _ = solved_woman
    armature, _ = calibrated()
    armature.scale = (0.5, 0.5, 0.5)
    armature.location = (1.0, -2.0, 0.3)
    bpy.context.view_layer.update()
    from selfcontact_retarget.blender.avatar_ops import calibrate_armature

    profile = calibrate_armature(armature)[0].profile
    solved = build_solver(user, profile).solve(take)
    armature.location = (3.0, 0.0, 0.0)  # moved after calibration
    armature.rotation_euler = (0.0, 0.0, 0.5)
    bpy.context.view_layer.update()
    bake = bake_frames(armature, profile, solved, "scaled", resample=False)
    moved = matrix_array(armature.matrix_world) @ np.linalg.inv(profile.rig.armature_matrix)
    for k in (0, 120, len(take) - 1):
        _frame_of(bpy.context.scene, bake, solved.times, k)
        _assert_plays(profile, armature, world_from_local(
            profile.body.skeleton, solved.local_quats[k], solved.root[k]).frames, moved)


def test_existing_actions_are_untouched_and_every_bake_is_a_new_strip(solved_woman):
    _user, _take, profile, solved = solved_woman
    armature, _ = calibrated()
    pb = armature.pose.bones["upperarm_l"]
    pb.rotation_euler = (0.3, 0.0, 0.0)
    pb.keyframe_insert("rotation_euler", frame=1)
    pb.rotation_euler = (0.6, 0.0, 0.0)
    pb.keyframe_insert("rotation_euler", frame=10)
    existing = armature.animation_data.action
    existing.name = "Existing"

    def snapshot(action):
        out = {}
        for layer in action.layers:
            for strip in layer.strips:
                for slot in action.slots:
                    for fc in strip.channelbag(slot).fcurves:
                        co = np.empty(2 * len(fc.keyframe_points), dtype=np.float32)
                        fc.keyframe_points.foreach_get("co", co)
                        out[(fc.data_path, fc.array_index)] = co
        return out

    before = snapshot(existing)
    first = bake_frames(armature, profile, solved, "clap")
    second = bake_frames(armature, profile, solved, "clap")
    after = snapshot(bpy.data.actions["Existing"])
    assert before.keys() == after.keys()
    assert all(np.array_equal(before[k], after[k]) for k in before)
    # the active action was pushed down onto a muted track (unchanged), the takes play above it
    assert armature.animation_data.action is None
    assert first.pushed_down == "Existing" and second.pushed_down is None
    pushed = [t for t in armature.animation_data.nla_tracks
              if any(s.action == existing for s in t.strips)]
    assert len(pushed) == 1 and pushed[0].mute
    assert first.action != second.action and {first.action, second.action} <= set(
        bpy.data.actions.keys())
    tracks = armature.animation_data.nla_tracks
    strips = [(s.name, s.action.name) for t in tracks for s in t.strips]
    # NLA strip names are unique per object: the second bake of the same take is "clap.001"
    assert (first.strip, first.action) in strips and (second.strip, second.action) in strips
    assert first.strip == "clap" and second.strip.startswith("clap")
    for t in tracks:
        for s in t.strips:
            assert s.action_slot is not None and s.action_slot.name_display == armature.name
    assert [t.name for t in tracks if not t.mute] == [second.track]  # the newest take plays


def test_key_reduction_stays_within_its_bound(solved_woman):
    _user, take, profile, solved = solved_woman
    armature, _ = calibrated()
    full = bake_frames(armature, profile, solved, "full", resample=False)
    reduced = bake_frames(armature, profile, solved, "reduced", reduce_degrees=1.0,
                          resample=False)
    assert reduced.keys < 0.7 * full.keys
    pm = rig_pose_map(armature, profile)
    want = pm.basis_from_local(solved.local_quats, solved.root)
    tracks = armature.animation_data.nla_tracks
    for t in tracks:
        t.mute = t.name != "reduced"
    scene = bpy.context.scene
    worst = 0.0
    for k in range(0, len(take), 7):
        _frame_of(scene, reduced, solved.times, k)
        got = bases(armature)[pm.mapped, :3, :3]
        rel = np.swapaxes(got, -1, -2) @ want[k, pm.mapped, :3, :3]
        cos = np.clip((np.trace(rel, axis1=-2, axis2=-1) - 1) / 2, -1, 1)
        worst = max(worst, float(np.degrees(np.arccos(cos)).max()))
    assert worst <= 1.0 + 0.05


def test_bake_operator_bakes_several_avatars_and_refuses_an_uncalibrated_one(tmp_path):
    user, take = performance()
    user_path = tmp_path / "user.json"
    save_profile(user, user_path)
    take_path = tmp_path / "clap_take.take"
    write_take(take_path, take.header, take.frames())
    armature, _ = calibrated(MIXAMO)
    armature.name = "Mixamo"
    assert bpy.ops.selfcontact.calibrate_avatar(armature_name="Mixamo") == {"FINISHED"}
    # a second, uncalibrated armature
    data = bpy.data.armatures.new("Bare")
    bare = bpy.data.objects.new("Bare", data)
    bpy.context.scene.collection.objects.link(bare)
    with pytest.raises(RuntimeError, match="has no avatar profile"):
        bpy.ops.selfcontact.bake_take(take_path=str(take_path), armature_names="Mixamo, Bare",
                                      user_profile_path=str(user_path))
    assert not bpy.data.actions
    result = bpy.ops.selfcontact.bake_take(take_path=str(take_path), armature_names="Mixamo",
                                           user_profile_path=str(user_path),
                                           reduce_degrees=0.5)
    assert result == {"FINISHED"}
    strips = [s for t in armature.animation_data.nla_tracks for s in t.strips]
    assert [s.name for s in strips] == ["clap_take"]
    assert strips[0].action.name == "clap_take.Mixamo"
