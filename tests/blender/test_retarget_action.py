"""Retarget Action: a source armature's action (Blender's own BVH import of a clip) and a clip
file, each onto a calibrated avatar as a new action on a new NLA track that plays; the avatar's
left elbow bends as the clip's does while its right arm stays."""

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from ..clips.samples import bvh_text  # noqa: E402
from .bake_support import AVATARS  # noqa: E402

pytestmark = [pytest.mark.blender, pytest.mark.usefixtures("registered")]


def _one_item_a_line(text: str) -> str:
    """The sample BVH laid out a statement a line, as Blender's importer reads it."""
    hierarchy, motion = text.split("MOTION", 1)
    lines, line = [], []
    for word in hierarchy.replace("{", " { ").replace("}", " } ").split():
        if word in ("ROOT", "JOINT", "OFFSET", "CHANNELS", "End", "{", "}") and line:
            lines.append(" ".join(line))
            line = []
        line.append(word)
        if word in ("{", "}", "HIERARCHY"):
            lines.append(" ".join(line))
            line = []
    lines.append(" ".join(line))
    return "\n".join(x for x in lines if x) + "\nMOTION" + motion


def _elbow_degrees(armature, side: str) -> float:
    bones = armature.pose.bones
    upper, lower = bones[f"upperarm_{side}"], bones[f"lowerarm_{side}"]
    a = np.array(upper.tail - upper.head)
    b = np.array(lower.tail - lower.head)
    return float(np.degrees(np.arccos(np.dot(a, b) / np.linalg.norm(a) / np.linalg.norm(b))))


def test_an_armatures_action_and_a_clip_file_retarget_onto_an_avatar(tmp_path) -> None:
    import addon_utils

    clip = tmp_path / "walk.bvh"
    clip.write_text(_one_item_a_line(bvh_text(frames=24)))
    bpy.ops.wm.open_mainfile(filepath=str(AVATARS / "mpfb_child_game_engine.blend"))
    assert bpy.ops.selfcontact.calibrate_avatar(armature_name="Human.rig") == {"FINISHED"}
    addon_utils.enable("io_anim_bvh", default_set=False)
    bpy.ops.import_anim.bvh(filepath=str(clip), global_scale=0.01, update_scene_fps=False,
                            update_scene_duration=True)
    source = next(o for o in bpy.data.objects if o.type == "ARMATURE" and o.name != "Human.rig")
    avatar = bpy.data.objects["Human.rig"]
    tracks_before = len(avatar.animation_data.nla_tracks) if avatar.animation_data else 0
    result = bpy.ops.selfcontact.retarget_action(source_armature=source.name,
                                                 armature_names="Human.rig")
    assert result == {"FINISHED"}
    tracks = avatar.animation_data.nla_tracks
    assert len(tracks) == tracks_before + 1
    strip = tracks[-1].strips[0]
    assert strip.name == source.animation_data.action.name
    assert strip.action is not source.animation_data.action
    scene = bpy.context.scene
    scene.frame_set(int(strip.frame_start))
    left0, right0 = _elbow_degrees(avatar, "l"), _elbow_degrees(avatar, "r")
    scene.frame_set(int(strip.frame_end))
    left1, right1 = _elbow_degrees(avatar, "l"), _elbow_degrees(avatar, "r")
    assert left1 - left0 > 60.0, (left0, left1)
    assert abs(right1 - right0) < 10.0, (right0, right1)
    # the source keeps its own action; a clip file goes the same way onto a new track
    assert source.animation_data.action is not None
    assert bpy.ops.selfcontact.retarget_action(filepath=str(clip),
                                               armature_names="Human.rig") == {"FINISHED"}
    assert len(avatar.animation_data.nla_tracks) == tracks_before + 2
    with pytest.raises(RuntimeError, match="no source"):
        bpy.ops.selfcontact.retarget_action(armature_names="Human.rig")


def _hdm05_and_the_calibrated_child():
    """HDM05's elbow-to-knee skeleton and motion files (skipped where the shared clips are not
    here), and the bundled child opened and calibrated (its armature)."""
    from ..clips.samples import MOTION

    asf, amc = MOTION / "hdm05_tr.asf", MOTION / "hdm05_tr_elbowToKnee_021.amc"
    if not asf.is_file():
        pytest.skip(f"the motion fixtures are not here ({MOTION})")
    bpy.ops.wm.open_mainfile(filepath=str(AVATARS / "mpfb_child_game_engine.blend"))
    assert bpy.ops.selfcontact.calibrate_avatar(armature_name="Human.rig") == {"FINISHED"}
    avatar = bpy.data.objects["Human.rig"]
    return asf, amc, avatar


def test_a_real_asf_amc_clip_retargets_from_the_operator_and_moves_the_mesh() -> None:
    """HDM05's elbow to knee (Acclaim ASF/AMC, 99 frames at 120 Hz) through the operator's
    clip file onto a bundled avatar: a new track of the clip's length at the scene's rate, and
    the evaluated mesh (what the viewport shows) moves as the strip plays."""
    from selfcontact_retarget.blender.scene_arrays import evaluated_vertices, skinned_meshes

    asf, amc, avatar = _hdm05_and_the_calibrated_child()
    assert bpy.ops.selfcontact.retarget_action(filepath=f"{asf}:{amc}",
                                               armature_names="Human.rig") == {"FINISHED"}
    (track,) = avatar.animation_data.nla_tracks
    strip = track.strips[0]
    scene = bpy.context.scene
    seconds = 98 / 120.0
    assert abs((strip.frame_end - strip.frame_start) - seconds * scene.render.fps) <= 1.0
    meshes = skinned_meshes(avatar)
    shown = []
    for frame in np.linspace(strip.frame_start, strip.frame_end, 4).round():
        scene.frame_set(int(frame))
        shown.append(evaluated_vertices(meshes))
    travel = np.linalg.norm(np.array(shown) - shown[0], axis=2).max(axis=1)
    assert travel[1:].min() > 0.1, travel  # the body bends down to the knee: decimetres


def test_keep_out_of_skin_keeps_the_hand_out_of_the_belly_on_the_shown_mesh() -> None:
    """HDM05's elbow to knee onto the child by Retarget Action, without and then with Keep Out
    of Skin (the scene's setting): measured on the evaluated mesh, its hands and forearms sink
    into the rest of the body less with it, frame by frame and at the deepest (the elbow on the
    knee holds the forearm where it touches, so the deepest frames keep some)."""
    from selfcontact_retarget.blender.avatar_ops import stored_avatar_profile
    from selfcontact_retarget.blender.properties import scene_settings
    from selfcontact_retarget.blender.scene_arrays import evaluated_vertices, skinned_meshes
    from selfcontact_retarget.core.retarget.skin_metrics import SkinMeter

    asf, amc, avatar = _hdm05_and_the_calibrated_child()
    profile = stored_avatar_profile(avatar)
    meter = SkinMeter(profile.skin, profile.body.topology, profile.body.skeleton.rest_frames)
    meshes = skinned_meshes(avatar)
    scene = bpy.context.scene

    def depths(keep_out: bool) -> np.ndarray:
        """The deepest forearm, hand or finger vertex inside the rest of the body (F,),
        metres, every other frame of the new strip."""
        scene_settings(scene).skin_keep_out = keep_out
        assert bpy.ops.selfcontact.retarget_action(filepath=f"{asf}:{amc}",
                                                   armature_names="Human.rig") == {"FINISHED"}
        strip = avatar.animation_data.nla_tracks[-1].strips[0]
        out = []
        for frame in range(int(strip.frame_start), int(strip.frame_end) + 1, 2):
            scene.frame_set(frame)
            shown = evaluated_vertices(meshes)[profile.skin.source_vertices]
            out.append(meter.measure_frame(shown, [])[1])
        return np.array(out)

    without, kept_out = depths(False), depths(True)
    # measured: deepest 24.1 mm without, 18.7 with; summed over the frames 66 against 33 mm
    assert kept_out.max() < without.max() - 0.003, (without, kept_out)
    assert kept_out.sum() < 0.75 * without.sum(), (without, kept_out)
