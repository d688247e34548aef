"""Bone map files: a mapping saved and loaded gives the same mapping on the same rig; bad files
say what is wrong; a map applied to a rig that lacks some of its bones names them."""

import json

import pytest

from selfcontact_retarget.core.formats.bone_map_file import (
    BONE_MAP_FORMAT,
    BoneMapError,
    BoneMapFile,
    load_bone_map,
    mapping_from_file,
    save_bone_map,
)
from selfcontact_retarget.core.model.rig_bones import RigBones
from selfcontact_retarget.core.model.rig_matching import detect_rig
from tests.calibration.test_avatar_rig_presets import mixamo_rig, ue_rig


@pytest.mark.parametrize("rig", [ue_rig(metacarpals=True), mixamo_rig()])
def test_a_saved_map_loads_to_the_same_mapping(tmp_path, rig):
    mapping = detect_rig(rig)
    path = save_bone_map(tmp_path / "maps" / "rig.json", mapping)
    loaded = mapping_from_file(rig, load_bone_map(path))
    assert loaded.complete
    assert dict(loaded.bone_map) == dict(mapping.bone_map)
    assert loaded.topology == mapping.topology
    assert dict(loaded.toe_bones) == dict(mapping.toe_bones)
    assert loaded.preset == mapping.preset
    # saving again needs leave; the file is untouched without it
    before = path.read_bytes()
    with pytest.raises(FileExistsError):
        save_bone_map(path, mapping)
    assert path.read_bytes() == before
    save_bone_map(path, mapping, overwrite=True)


def test_a_map_applied_to_a_rig_that_lacks_bones_names_them():
    full = ue_rig()
    mapping = detect_rig(full)
    smaller = RigBones.from_parent_names(
        (n, full.parent(n)) for n in full.names if n not in ("hand_r",) and
        full.parent(n) != "hand_r" and not any(a == "hand_r" for a in full.ancestors(n)))
    applied = mapping_from_file(smaller, BoneMapFile.of(mapping))
    assert not applied.complete
    assert any("hand_r" in u and "lacks" in u for u in applied.unmapped)
    assert "hand_r" in applied.unmapped_message()


@pytest.mark.parametrize("doc, message", [
    ([1, 2], "JSON object"),
    ({"format": "other", "version": 1, "bones": {}}, "format"),
    ({"format": BONE_MAP_FORMAT, "version": 99, "bones": {}}, "version"),
    ({"format": BONE_MAP_FORMAT, "version": 1}, "'bones' is missing"),
    ({"format": BONE_MAP_FORMAT, "version": 1, "bones": {"pelvis": 3}}, "strings"),
    ({"format": BONE_MAP_FORMAT, "version": 1, "bones": {"tail_01": "x"}}, "canonical"),
    ({"format": BONE_MAP_FORMAT, "version": 1, "bones": {}, "toes": {"left": "x"}}, "side"),
    ({"format": BONE_MAP_FORMAT, "version": 1, "bones": {}, "finger_tips": {"a": "x"}},
     "fingertip"),
])
def test_bad_files_say_what_is_wrong(tmp_path, doc, message):
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(BoneMapError, match=message):
        load_bone_map(path)


def test_unreadable_and_non_json_files(tmp_path):
    with pytest.raises(BoneMapError, match="cannot read"):
        load_bone_map(tmp_path / "missing.json")
    (tmp_path / "x.json").write_text("{not json")
    with pytest.raises(BoneMapError, match="not JSON"):
        load_bone_map(tmp_path / "x.json")
