"""``python -m selfcontact_retarget calibrate-avatar``: in-process (bpy is a module here), on a
bundled .glb and .blend, and its clear failures (unknown suffix, .vrm without the VRM add-on, a
wrong armature name, a rig missing a bone)."""

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

bpy = pytest.importorskip("bpy")

import selfcontact_retarget  # noqa: E402
from selfcontact_retarget import cli  # noqa: E402
from selfcontact_retarget.blender import registration  # noqa: E402
from selfcontact_retarget.core.formats.profiles import load_avatar_profile  # noqa: E402

pytestmark = pytest.mark.blender

ROOT = Path(__file__).resolve().parents[2]
AVATARS = ROOT / "assets" / "avatars"


@pytest.fixture(scope="module", autouse=True)
def _leave_registration_as_found():
    """The command registers the extension in-process; put things back for other modules."""
    was = registration.is_registered()
    yield
    if not was:
        selfcontact_retarget.unregister()


def test_calibrate_a_glb_and_print_what_was_found(tmp_path, capsys):
    out = tmp_path / "woman.json"
    status = cli.main(["calibrate-avatar", str(AVATARS / "mpfb_female_average_mixamo.glb"),
                       "--out", str(out)])
    assert status == 0
    printed = capsys.readouterr().out
    assert "detected rig: mixamo (score 0.98); 4 vertebrae, clavicles on vertebra 3, with " \
        "fingers" in printed
    assert "unmapped bones: none" in printed
    assert "time taken:" in printed and f"wrote {out}" in printed
    profile = load_avatar_profile(out)
    assert profile.rig.preset == "mixamo"
    assert profile.rig.bone_map["forearm_l"] == "mixamorig:LeftForeArm"
    assert profile.rig.source_file == ""  # imported, not opened from a .blend
    assert len(profile.body.capsules) == 38


def test_calibrate_a_blend_with_a_named_armature_and_forced_rig(tmp_path, capsys):
    out = tmp_path / "child.json"
    status = cli.main(["calibrate-avatar", str(AVATARS / "mpfb_child_game_engine.blend"),
                       "--out", str(out), "--armature", "Human.rig", "--rig", "mpfb"])
    assert status == 0
    assert "detected rig: mpfb" in capsys.readouterr().out
    profile = load_avatar_profile(out)
    assert profile.rig.source_file.endswith("mpfb_child_game_engine.blend")
    assert json.loads(out.read_text())["schema"] == "selfcontact_retarget.avatar_profile"


def test_calibrate_an_fbx(tmp_path, capsys):
    """An FBX written from the bundled Mixamo-named avatar calibrates like its .blend."""
    bpy.ops.wm.open_mainfile(filepath=str(AVATARS / "mpfb_female_average_mixamo.blend"))
    fbx = tmp_path / "woman.fbx"
    bpy.ops.export_scene.fbx(filepath=str(fbx), object_types={"ARMATURE", "MESH"},
                             add_leaf_bones=False)
    blend_out, fbx_out = tmp_path / "blend.json", tmp_path / "fbx.json"
    assert cli.main(["calibrate-avatar", str(AVATARS / "mpfb_female_average_mixamo.blend"),
                     "--out", str(blend_out)]) == 0
    assert cli.main(["calibrate-avatar", str(fbx), "--out", str(fbx_out)]) == 0
    assert "detected rig: mixamo" in capsys.readouterr().out
    a, b = load_avatar_profile(blend_out), load_avatar_profile(fbx_out)
    assert b.sacrum_height == pytest.approx(a.sacrum_height, abs=1e-4)
    for ca, cb in zip(a.body.capsules, b.body.capsules, strict=True):
        assert cb.radius_head == pytest.approx(ca.radius_head, abs=5e-4), ca.name


@pytest.mark.parametrize(("name", "message"), [
    ("avatar.obj", r"expected a \.blend, \.glb, \.gltf, \.fbx, \.vrm file, got '\.obj'"),
    ("missing.glb", "no such file"),
])
def test_bad_files_fail_in_one_line(tmp_path, caplog, name, message):
    path = tmp_path / name
    if name.endswith(".obj"):
        path.write_text("o cube\n")
    status = cli.main(["calibrate-avatar", str(path), "--out", str(tmp_path / "x.json")])
    assert status == 1
    assert any(re.search(message, r.getMessage()) for r in caplog.records)
    assert not (tmp_path / "x.json").exists()


def test_a_vrm_without_the_vrm_add_on_says_what_to_do(tmp_path, caplog):
    path = tmp_path / "avatar.vrm"
    path.write_bytes(b"glTF")
    assert not hasattr(bpy.types, "IMPORT_SCENE_OT_vrm")
    status = cli.main(["calibrate-avatar", str(path), "--out", str(tmp_path / "x.json")])
    assert status == 1
    text = " ".join(r.getMessage() for r in caplog.records)
    assert "needs the VRM add-on" in text and "export the avatar as .glb" in text


def test_a_wrong_armature_name_and_a_rig_missing_a_bone(tmp_path, caplog):
    blend = AVATARS / "mpfb_male_short_heavy_game_engine.blend"
    status = cli.main(["calibrate-avatar", str(blend), "--out", str(tmp_path / "x.json"),
                       "--armature", "Nobody"])
    assert status == 1
    assert any("no object named 'Nobody'" in r.getMessage() for r in caplog.records)
    # A copy of the rig with the right forearm renamed out of every naming scheme.
    bpy.ops.wm.open_mainfile(filepath=str(blend))
    bpy.data.objects["Human.rig"].data.bones["lowerarm_r"].name = "bone_042"
    broken = tmp_path / "broken.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(broken))
    caplog.clear()
    # (by the names of its preset: auto would map it by structure, test_structure_mapping.py)
    status = cli.main(["calibrate-avatar", str(broken), "--out", str(tmp_path / "x.json"),
                       "--rig", "mpfb"])
    assert status == 1
    text = " ".join(r.getMessage() for r in caplog.records)
    assert "forearm_r (expected a bone named 'lowerarm_r')" in text
    assert not (tmp_path / "x.json").exists()


def test_the_command_runs_and_exits_as_a_process(tmp_path):
    """A real process, so a hang at interpreter exit (bpy 4.5 with classes left registered)
    would show."""
    out = tmp_path / "heavy.json"
    result = subprocess.run([sys.executable, "-m", "selfcontact_retarget", "calibrate-avatar",
                             str(AVATARS / "mpfb_male_short_heavy_game_engine.blend"),
                             "--out", str(out)], capture_output=True, text=True, cwd=ROOT,
                            timeout=120, check=False)
    assert result.returncode == 0, result.stderr[-2000:]
    assert "detected rig: mpfb" in result.stdout
    assert load_avatar_profile(out).rig.armature == "Human.rig"


def test_the_command_is_listed_and_runs_as_a_module():
    result = subprocess.run([sys.executable, "-m", "selfcontact_retarget", "calibrate-avatar",
                             "--help"], capture_output=True, text=True, cwd=ROOT, timeout=120,
                            check=False)
    assert result.returncode == 0
    assert "--rig {auto,mpfb,mixamo,rigify,vrm,cmu,structure}" in result.stdout
    assert "--map FILE" in result.stdout
    assert "--armature NAME" in result.stdout and "--out AVATAR.json" in result.stdout
