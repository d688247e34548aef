"""Clips in files that Blender reads (.blend, .fbx, .glb) as ``--source``: an armature's action
read through Blender's importers moves the avatar as the same motion read from its BVH does,
``FILE:ACTION`` picks the action, and a file without one says what it holds."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from selfcontact_retarget.cli import main  # noqa: E402
from selfcontact_retarget.core.formats.clip import ClipError  # noqa: E402
from selfcontact_retarget.core.formats.profiles import save_profile  # noqa: E402

from ..clips.samples import bvh_text  # noqa: E402
from .bake_support import AVATARS, calibrated  # noqa: E402
from .test_retarget_action import _one_item_a_line  # noqa: E402

pytestmark = [pytest.mark.blender, pytest.mark.usefixtures("registered")]

FRAMES = 24


@pytest.fixture(scope="module")
def sources(tmp_path_factory, registered) -> dict[str, Path]:
    """The sample BVH (its left elbow bends 90 degrees), imported by Blender's BVH importer and
    saved as .blend (with a second, still action beside it), .fbx and .glb; the avatar's
    profile."""
    import addon_utils

    folder = tmp_path_factory.mktemp("scene_clips")
    bvh = folder / "bend.bvh"
    bvh.write_text(_one_item_a_line(bvh_text(frames=FRAMES)))
    _, profile = calibrated(AVATARS / "mpfb_child_game_engine.blend")
    save_profile(profile, folder / "child.json")
    bpy.ops.wm.read_factory_settings(use_empty=True)
    addon_utils.enable("io_anim_bvh", default_set=False)
    bpy.ops.import_anim.bvh(filepath=str(bvh), global_scale=0.01, update_scene_fps=True,
                            update_scene_duration=True)
    armature = next(o for o in bpy.data.objects if o.type == "ARMATURE")
    first, last = (round(v) for v in armature.animation_data.action.frame_range)
    bpy.context.scene.frame_start, bpy.context.scene.frame_end = first, last  # what FBX bakes
    armature.animation_data.action.name = "Bend"
    still = armature.animation_data.action.copy()
    still.name = "Still"
    still.use_fake_user = True
    for curve in _curves(still):
        for point in curve.keyframe_points:
            point.co[1] = curve.keyframe_points[0].co[1]
    files = {"bvh": bvh, "blend": folder / "bend.blend", "fbx": folder / "bend.fbx",
             "glb": folder / "bend.glb", "profile": folder / "child.json"}
    bpy.ops.wm.save_as_mainfile(filepath=str(files["blend"]))
    bpy.ops.export_scene.fbx(filepath=str(files["fbx"]), bake_anim=True, add_leaf_bones=False,
                             bake_anim_use_all_actions=False, bake_anim_use_nla_strips=False)
    bpy.ops.export_scene.gltf(filepath=str(files["glb"]), export_animations=True,
                              export_animation_mode="ACTIVE_ACTIONS")
    return files


def _curves(action) -> list:
    """The F-curves of ``action`` (in its channelbags where actions have slots)."""
    if hasattr(action, "layers") and action.layers:
        return [c for layer in action.layers for strip in layer.strips
                for bag in strip.channelbags for c in bag.fcurves]
    return list(action.fcurves)


def _solve(sources: dict[str, Path], spec: str, out: Path) -> np.lib.npyio.NpzFile:
    assert main(["solve", "--source", spec, "--avatar", str(sources["profile"]), "--out",
                 str(out), "--fps", "30"]) == 0
    return np.load(out)


def _elbow_degrees(sources: dict[str, Path], solved) -> np.ndarray:
    """Each frame's left and right elbow bend (F, 2), degrees: the angle between the upper arm's
    and the forearm's directions, from the solved local rotations."""
    from selfcontact_retarget.core.formats.profiles import load_avatar_profile
    from selfcontact_retarget.core.model.pose import world_from_local

    skeleton = load_avatar_profile(sources["profile"]).body.skeleton
    names = list(solved["bone_names"])
    assert names == [b.name for b in skeleton.topology.bones]
    joints = world_from_local(skeleton, solved["local_quats"], solved["root"]).frames[..., :3, 3]
    out = []
    for side in "lr":
        shoulder, elbow, wrist = (joints[:, names.index(f"{b}_{side}")]
                                  for b in ("upperarm", "forearm", "hand"))
        a, b = elbow - shoulder, wrist - elbow
        cos = np.sum(a * b, axis=-1) / np.linalg.norm(a, axis=-1) / np.linalg.norm(b, axis=-1)
        out.append(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))
    return np.stack(out, axis=-1)


def test_an_action_in_a_blend_fbx_or_glb_solves_as_its_bvh_does(sources, tmp_path) -> None:
    from_bvh = _solve(sources, str(sources["bvh"]), tmp_path / "bvh.npz")
    bend = _elbow_degrees(sources, from_bvh)
    assert bend[-1, 0] - bend[0, 0] > 60.0, bend[:, 0]
    assert np.ptp(bend[:, 1]) < 10.0, bend[:, 1]
    for kind in ("blend", "fbx", "glb"):
        got = _solve(sources, str(sources[kind]), tmp_path / f"{kind}.npz")
        assert got["local_quats"].shape == from_bvh["local_quats"].shape, kind
        np.testing.assert_allclose(_elbow_degrees(sources, got), bend, atol=2.0, err_msg=kind)
        np.testing.assert_allclose(got["root"], from_bvh["root"], atol=2e-3, err_msg=kind)


def test_file_action_picks_the_action_and_a_missing_one_is_named(sources, tmp_path) -> None:
    still = _solve(sources, f"{sources['blend']}:Still", tmp_path / "still.npz")
    assert np.ptp(_elbow_degrees(sources, still)[:, 0]) < 10.0
    from selfcontact_retarget.blender.clip_sources import read_scene_clip

    with pytest.raises(ClipError, match=r"no action 'Walk'; the file has actions Bend, Still"):
        read_scene_clip(sources["blend"], "Walk")


def test_a_file_without_an_animated_armature_is_one_clear_error(sources, tmp_path) -> None:
    from selfcontact_retarget.blender.clip_sources import read_scene_clip

    with pytest.raises(ClipError, match="no armature has an active action"):
        read_scene_clip(AVATARS / "mpfb_child_game_engine.blend")
    broken = tmp_path / "broken.glb"
    broken.write_bytes(b"not a glTF at all")
    with pytest.raises(ClipError, match=r"broken\.glb: not a \.glb file"):
        read_scene_clip(broken)
    out = tmp_path / "out.npz"
    assert main(["solve", "--source", f"{sources['blend']}:Walk", "--avatar",
                 str(sources["profile"]), "--out", str(out)]) != 0
    assert not out.exists()


def test_retarget_reads_a_glb_source_before_it_opens_the_avatar(sources, tmp_path) -> None:
    """``retarget --source`` onto an avatar file: the source is read first (opening the avatar
    replaces the file), and the saved avatar plays the clip's take."""
    import json

    out, report = tmp_path / "child_bend.blend", tmp_path / "child_bend.json"
    assert main(["retarget", "--source", str(sources["glb"]), "--avatar",
                 str(AVATARS / "mpfb_child_game_engine.blend"), "--out", str(out),
                 "--report", str(report)]) == 0
    doc = json.loads(report.read_text())
    assert doc["source"]["file"] == str(sources["glb"])
    bpy.ops.wm.open_mainfile(filepath=str(out))
    fps = bpy.context.scene.render.fps
    seconds = (FRAMES - 1) / 30.0  # the BVH's 24 frames at 30 frames/s, kept by the glTF
    assert doc["source"]["rate"] == pytest.approx(fps)
    assert abs(doc["frames"] - (1 + seconds * fps)) <= 1.0, doc["frames"]
    avatar = bpy.data.objects["Human.rig"]
    strips = [s for t in avatar.animation_data.nla_tracks for s in t.strips
              if s.action is not None and s.action.name == doc["action"]]
    assert len(strips) == 1
    assert abs((strips[0].frame_end - strips[0].frame_start) - seconds * fps) <= 1.0


def test_the_operator_asks_for_an_imported_armature_rather_than_importing(sources) -> None:
    """*Retarget Action*'s Clip File does not import a .glb into the user's scene: it says how."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    with pytest.raises(RuntimeError, match=r"bend\.glb: import it .* Source Armature"):
        bpy.ops.selfcontact.retarget_action(filepath=str(sources["glb"]))
    assert not [o for o in bpy.data.objects if o.type == "ARMATURE"]


@pytest.fixture(scope="module")
def character(tmp_path_factory, registered) -> dict[str, Path]:
    """A bundled avatar that carries its own action (the left arm raised and the elbow bent
    about its hinge, the bone's X, over 24 frames) saved as a .blend, and its profile
    calibrated from the file as it was."""
    folder = tmp_path_factory.mktemp("character")
    armature, profile = calibrated(AVATARS / "mpfb_female_average_game_engine.blend")
    save_profile(profile, folder / "woman.json")
    bones = armature.pose.bones
    armature.animation_data_create()
    armature.animation_data.action = bpy.data.actions.new("Raise")
    for frame, amount in ((1, 0.0), (12, 0.6), (24, 1.0)):
        for name, turn in (("upperarm_l", (0.0, 0.0, 0.9)), ("lowerarm_l", (1.6, 0.0, 0.0))):
            bones[name].rotation_mode = "XYZ"
            bones[name].rotation_euler = tuple(amount * a for a in turn)
            bones[name].keyframe_insert("rotation_euler", frame=frame)
    bpy.ops.wm.save_as_mainfile(filepath=str(folder / "woman_raise.blend"))
    return {"blend": folder / "woman_raise.blend", "profile": folder / "woman.json"}


def test_a_skinned_character_is_its_own_source_body(character, tmp_path) -> None:
    """The character's action retargeted onto the character itself: its own calibration is the
    source body, so the solve gives back the motion it played (the arm's joints where the
    armature put them, within millimetres), and the report says which body was used."""
    import json

    from selfcontact_retarget.blender.clip_sources import read_scene_clip
    from selfcontact_retarget.core.formats.profiles import load_avatar_profile

    out, report = tmp_path / "raise.npz", tmp_path / "raise.json"
    assert main(["solve", "--source", f"{character['blend']}:Raise", "--avatar",
                 str(character["profile"]), "--out", str(out), "--report", str(report)]) == 0
    body = json.loads(report.read_text())["source_body"]
    assert body["body"] == "the clip character's own calibration (its skin)"
    assert body["armature"] == "Human.rig" and body["skin_vertices"] > 1000
    read = read_scene_clip(character["blend"], "Raise")
    profile = load_avatar_profile(character["profile"])
    solved = np.load(out)
    from selfcontact_retarget.core.model.pose import world_from_local

    joints = world_from_local(profile.body.skeleton, solved["local_quats"],
                              solved["root"]).frames[..., :3, 3]
    names = list(solved["bone_names"])
    rig_names = list(read.clip.names)
    for bone in ("upperarm_l", "forearm_l", "hand_l"):
        rig_bone = profile.rig.bone_map[bone]
        played = read.clip.positions[:, rig_names.index(rig_bone)]
        apart = np.linalg.norm(joints[:, names.index(bone)] - played, axis=-1)
        assert apart.max() < 5e-3, (bone, apart.max())
    travel = np.linalg.norm(read.clip.positions[-1] - read.clip.positions[0], axis=-1)
    assert travel[rig_names.index(profile.rig.bone_map["hand_l"])] > 0.3  # it really moves
