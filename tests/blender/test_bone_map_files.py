"""Bone map presets in Blender: Save Preset / Load Preset round-trip an armature's mapping,
and ``--map FILE`` maps the avatar on ``calibrate-avatar`` and ``retarget``."""

import dataclasses

import pytest

bpy = pytest.importorskip("bpy")

import selfcontact_retarget  # noqa: E402
from selfcontact_retarget import cli  # noqa: E402
from selfcontact_retarget.blender import registration  # noqa: E402
from selfcontact_retarget.blender.avatar_ops import (  # noqa: E402
    open_avatar_file,
    stored_avatar_profile,
)
from selfcontact_retarget.blender.batch import retarget_file  # noqa: E402
from selfcontact_retarget.blender.rig_mapping import (  # noqa: E402
    detect_armature_mapping,
    store_mapping,
    stored_mapping,
)
from selfcontact_retarget.core.formats.bone_map_file import BoneMapFile, save_bone_map  # noqa: E402
from selfcontact_retarget.core.formats.profiles import load_avatar_profile, save_profile  # noqa: E402
from selfcontact_retarget.core.formats.take import write_take  # noqa: E402

from .bake_support import RIG, WOMAN, performance  # noqa: E402

pytestmark = pytest.mark.blender


@pytest.fixture(autouse=True)
def _registered():
    was = registration.is_registered()
    selfcontact_retarget.register()
    yield
    if not was:
        selfcontact_retarget.unregister()


def _woman_map(tmp_path, **change):
    open_avatar_file(WOMAN)
    mapping = detect_armature_mapping(bpy.data.objects[RIG])
    doc = dataclasses.replace(BoneMapFile.of(mapping), preset="shared-woman", **change)
    return mapping, save_bone_map(tmp_path / "woman_map.json", doc)


def test_save_and_load_preset_round_trip(tmp_path):
    open_avatar_file(WOMAN)
    armature = bpy.data.objects[RIG]
    mapping = detect_armature_mapping(armature)
    store_mapping(armature, mapping)
    assert bpy.ops.selfcontact.bone_map_save(armature_name=RIG, name="woman",
                                             directory=str(tmp_path)) == {"FINISHED"}
    path = tmp_path / "woman.json"
    saved = path.read_bytes()
    # a second save of that name is refused and leaves the file as it was
    with pytest.raises(RuntimeError, match="exists"):
        bpy.ops.selfcontact.bone_map_save(armature_name=RIG, name="woman",
                                          directory=str(tmp_path))
    assert path.read_bytes() == saved
    store_mapping(armature, dataclasses.replace(mapping, bone_map={}))
    assert bpy.ops.selfcontact.bone_map_load(armature_name=RIG,
                                             filepath=str(path)) == {"FINISHED"}
    loaded = stored_mapping(armature)
    assert dict(loaded.bone_map) == dict(mapping.bone_map)
    assert loaded.topology == mapping.topology and loaded.complete


def test_map_on_calibrate_avatar_and_a_map_naming_a_missing_bone(tmp_path, caplog):
    mapping, path = _woman_map(tmp_path)
    out = tmp_path / "woman.json"
    assert cli.main(["calibrate-avatar", str(WOMAN), "--out", str(out), "--map", str(path)]) == 0
    profile = load_avatar_profile(out)
    assert profile.rig.preset == "shared-woman"
    assert dict(profile.rig.bone_map) == dict(mapping.bone_map)

    _, bad = _woman_map(tmp_path / "bad", bones={**mapping.bone_map, "hand_r": "wrist_R"})
    status = cli.main(["calibrate-avatar", str(WOMAN), "--out", str(tmp_path / "no.json"),
                       "--map", str(bad)])
    assert status != 0
    err = caplog.text
    assert "hand_r" in err and "wrist_R" in err and "lacks" in err
    assert not (tmp_path / "no.json").exists()


def test_map_on_retarget(tmp_path):
    _, path = _woman_map(tmp_path)
    user, take = performance(90, 30)
    save_profile(user, tmp_path / "user.json")
    write_take(tmp_path / "t.take", take.header, take.frames())
    doc = retarget_file(tmp_path / "user.json", str(WOMAN), tmp_path / "t.take",
                        tmp_path / "out.blend", bone_map=path)
    assert doc["calibrated_avatar"] is True
    open_avatar_file(tmp_path / "out.blend")
    assert stored_avatar_profile(bpy.data.objects[RIG]).rig.preset == "shared-woman"
