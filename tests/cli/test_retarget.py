"""The retarget command: a take onto an avatar file, calibrated on the fly, saved as a .blend
whose armature plays the baked action from an NLA strip named after the take; the report has
the solver's quality fields; bad input ends in one line; a glTF character that arrives walking
plays the take, its walk kept on a muted track."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from selfcontact_retarget.cli import main  # noqa: E402
from selfcontact_retarget.core.formats.profiles import save_profile  # noqa: E402
from selfcontact_retarget.core.formats.take import write_take  # noqa: E402
from selfcontact_retarget.production.keys import CHANNEL_PROPERTY  # noqa: E402

from ..blender.bake_support import AVATARS, performance  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    folder = tmp_path_factory.mktemp("retarget")
    user, take = performance(90, 60)
    save_profile(user, folder / "user.json")
    write_take(folder / "clap.take", take.header, take.frames())
    return folder


def test_retarget_writes_a_blend_with_the_nla_strip_and_a_report(inputs, tmp_path):
    out = tmp_path / "clap_child.blend"
    report = tmp_path / "report.json"
    status = main(["retarget", "--user", str(inputs / "user.json"), "--avatar",
                   f"{AVATARS / 'mpfb_child_game_engine.blend'}:Human.rig", "--take",
                   str(inputs / "clap.take"), "--out", str(out), "--report", str(report),
                   "--reduce", "0.5"])
    assert status == 0
    doc = json.loads(report.read_text())
    for field in ("contact_gap_mm", "baseline_contact_gap_mm", "penetration_mm", "jitter_mm",
                  "frames_per_s"):
        assert field in doc
    assert doc["frames"] == 60 and doc["armature"] == "Human.rig"
    bpy.ops.wm.open_mainfile(filepath=str(out))
    armature = bpy.data.objects["Human.rig"]
    strips = [s for t in armature.animation_data.nla_tracks for s in t.strips]
    assert [s.name for s in strips] == ["clap"]
    assert strips[0].action.name == doc["action"]


@pytest.mark.parametrize(("avatar", "message"), [
    ("missing.blend", "no such file"),
    ("{assets}/LICENSE.ASSETS.CC0.md", "expected a .blend"),
    ("{assets}/mpfb_child_game_engine.blend:NoSuchRig", "no object named 'NoSuchRig'"),
])
def test_bad_input_ends_in_one_line(inputs, tmp_path, avatar, message):
    cmd = [sys.executable, "-m", "selfcontact_retarget", "retarget", "--user",
           str(inputs / "user.json"), "--avatar", avatar.format(assets=AVATARS), "--take",
           str(inputs / "clap.take"), "--out", str(tmp_path / "x.blend")]
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 1
    errors = [ln for ln in proc.stderr.splitlines() if ln.startswith("ERROR")]
    assert len(errors) == 1 and message in errors[0], proc.stderr
    assert "Traceback" not in proc.stderr
    assert not (tmp_path / "x.blend").exists()


def _walking_glb(path: Path) -> None:
    """A bundled avatar with a walk keyed on its thighs (its active action), exported as .glb."""
    bpy.ops.wm.open_mainfile(filepath=str(AVATARS / "mpfb_female_average_game_engine.blend"))
    armature = bpy.data.objects["Human.rig"]
    for name, sign in (("thigh_l", 1.0), ("thigh_r", -1.0)):
        bone = armature.pose.bones[name]
        bone.rotation_mode = "XYZ"
        for frame, angle in ((1, 0.4), (13, -0.4), (25, 0.4)):
            bone.rotation_euler = (sign * angle, 0.0, 0.0)
            bone.keyframe_insert("rotation_euler", frame=frame)
    armature.animation_data.action.name = "Walk"
    bpy.ops.export_scene.gltf(filepath=str(path), export_animations=True)


def _channels(bone) -> np.ndarray:
    mode = bone.rotation_mode
    return np.array(bone.rotation_quaternion if mode == "QUATERNION" else
                    bone.rotation_axis_angle if mode == "AXIS_ANGLE" else bone.rotation_euler)


def test_a_glb_that_walks_plays_the_take_and_keeps_the_walk_on_a_muted_track(inputs, tmp_path):
    glb = tmp_path / "walker.glb"
    _walking_glb(glb)
    out, report = tmp_path / "walker.blend", tmp_path / "walker.json"
    assert main(["retarget", "--user", str(inputs / "user.json"), "--avatar", str(glb),
                 "--take", str(inputs / "clap.take"), "--out", str(out), "--report",
                 str(report)]) == 0
    doc = json.loads(report.read_text())
    assert doc["pushed_down_action"] == "Walk"
    bpy.ops.wm.open_mainfile(filepath=str(out))
    armature = bpy.data.objects[doc["armature"]]
    anim = armature.animation_data
    assert anim.action is None
    walk = bpy.data.actions["Walk"]
    walking = [t for t in anim.nla_tracks if any(s.action == walk for s in t.strips)]
    assert walking and all(t.mute for t in walking)
    playing = [t for t in anim.nla_tracks if not t.mute]
    assert [t.name for t in playing] == ["clap"] and anim.nla_tracks[-1].name == "clap"
    # the evaluated pose is the take's, not the walk's
    take = playing[0].strips[0].action
    bag = take.layers[0].strips[0].channelbag(playing[0].strips[0].action_slot)
    scene = bpy.context.scene
    for frame in (doc["frame_start"] + 3, doc["frame_start"] + 12):
        scene.frame_set(int(frame))
        for name in ("thigh_l", "upperarm_r"):
            bone = armature.pose.bones[name]
            path = f'pose.bones["{name}"].{CHANNEL_PROPERTY[bone.rotation_mode]}'
            want = [bag.fcurves.find(path, index=c).evaluate(frame)
                    for c in range(len(_channels(bone)))]
            assert np.abs(_channels(bone) - want).max() < 1e-5


def test_retarget_source_bakes_a_clip_at_the_scene_rate(tmp_path):
    """A mocap clip straight onto an avatar file: resampled to the avatar scene's rate, baked
    on an NLA strip named after the clip; the report names the source body."""
    from ..clips.samples import bvh_text

    clip = tmp_path / "walk.bvh"
    clip.write_text(bvh_text(frames=16, frame_time="0.03125"))
    out, report = tmp_path / "walk_child.blend", tmp_path / "walk.json"
    status = main(["retarget", "--source", str(clip), "--avatar",
                   str(AVATARS / "mpfb_child_game_engine.blend"), "--out", str(out),
                   "--report", str(report), "--range", "2:14"])
    assert status == 0
    doc = json.loads(report.read_text())
    assert doc["source_body"]["body"].startswith("parametric body fitted")
    assert doc["source"]["first_frame"] == 2 and doc["source"]["source_rate"] == 32.0
    bpy.ops.wm.open_mainfile(filepath=str(out))
    scene = bpy.context.scene
    assert doc["source"]["rate"] == pytest.approx(scene.render.fps / scene.render.fps_base)
    armature = bpy.data.objects[doc["armature"]]
    strips = [s for t in armature.animation_data.nla_tracks for s in t.strips]
    assert [s.name for s in strips] == ["walk"]
    assert main(["retarget", "--source", str(clip), "--user", "u.json", "--avatar",
                 str(AVATARS / "mpfb_child_game_engine.blend"), "--out", str(out)]) == 1


def test_retarget_source_measures_the_shown_mesh_with_the_skin_kept_out(tmp_path):
    """A clip whose hands clasp, its hands kept out of the skin: the report measures the
    avatar's skin, and the evaluated mesh at the contact frames as a take's does."""
    from ..clips.samples import MOTION

    bow = MOTION / "bandai_bow_happy_001.bvh"
    if not bow.is_file():
        pytest.skip("the shared Bandai clip is not here")
    out, report = tmp_path / "bow_child.blend", tmp_path / "bow.json"
    assert main(["retarget", "--source", str(bow), "--range", "100:112", "--avatar",
                 str(AVATARS / "mpfb_child_game_engine.blend"), "--out", str(out),
                 "--report", str(report), "--skin-keep-out"]) == 0
    doc = json.loads(report.read_text())
    assert doc["skin_keep_out"] is True and doc["at_source_contacts"]["measured_on"] == "skin"
    shown = doc["shown"]
    assert shown["frames"] == doc["at_source_contacts"]["contact_frames"] > 0
    assert shown["shown_vs_solved_mm"]["max"] < 5.0  # the bake moves the mesh as solved
    assert shown["contact_gap_mm"]["samples"] > 0


@pytest.mark.parametrize(("command", "content", "message"), [
    ("retarget", b"not a blend file at all", "not a .blend file"),
    ("retarget", b"BLENDER-v404" + bytes(range(256)) * 4, "Blender cannot read it as a .blend"),
    ("calibrate-avatar", b"not a blend file at all", "not a .blend file"),
    ("calibrate-avatar", b"BLENDER-v404" + bytes(range(256)) * 4,
     "Blender cannot read it as a .blend"),
])
def test_a_file_that_is_not_a_blend_ends_in_one_line(inputs, tmp_path, caplog, command,
                                                     content, message):
    avatar = tmp_path / "avatar.blend"
    avatar.write_bytes(content)
    if command == "retarget":
        args = ["--user", str(inputs / "user.json"), "--avatar", str(avatar), "--take",
                str(inputs / "clap.take"), "--out", str(tmp_path / "x.blend")]
    else:
        args = [str(avatar), "--out", str(tmp_path / "x.json")]
    assert main([command, *args]) == 1  # a RuntimeError from bpy would escape main here
    errors = [r.getMessage() for r in caplog.records if r.levelname == "ERROR"]
    assert len(errors) == 1 and message in errors[0] and "\n" not in errors[0]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["avatar.blend"]


def test_retarget_never_writes_over_its_avatar_nor_over_an_output_unasked(inputs, tmp_path,
                                                                         caplog):
    avatar = tmp_path / "child.blend"
    avatar.write_bytes((AVATARS / "mpfb_child_game_engine.blend").read_bytes())
    before = avatar.read_bytes()
    common = ["retarget", "--user", str(inputs / "user.json"), "--take",
              str(inputs / "clap.take")]
    assert main([*common, "--avatar", f"{avatar}:Human.rig", "--out", str(avatar),
                 "--force"]) == 1
    assert avatar.read_bytes() == before and "an input is never overwritten" in caplog.text
    out = tmp_path / "out.blend"
    out.write_bytes(b"an earlier result")
    caplog.clear()
    assert main([*common, "--avatar", str(avatar), "--out", str(out)]) == 1
    assert out.read_bytes() == b"an earlier result" and "pass --force" in caplog.text
    assert main([*common, "--avatar", str(avatar), "--out", str(out), "--report",
                 str(inputs / "clap.take"), "--force"]) == 1
