"""Profile files: exact round trips, and one clear error naming the field for each bad file."""

import json
from pathlib import Path

import numpy as np
import pytest

from selfcontact_retarget.core.formats.profiles import (
    AvatarProfile,
    ProfileError,
    UserProfile,
    dumps_profile,
    load_avatar_profile,
    load_profile,
    load_user_profile,
    profile_to_json,
    save_profile,
)
from tests.core.profile_samples import sample_avatar, sample_user


@pytest.mark.parametrize("make", [sample_user, sample_avatar])
def test_round_trip_is_exact(make, tmp_path: Path) -> None:
    profile = make()
    path = tmp_path / "p.json"
    save_profile(profile, path)
    loaded = load_profile(path)
    assert type(loaded) is type(profile)
    assert profile_to_json(loaded) == profile_to_json(profile)
    np.testing.assert_array_equal(loaded.body.skeleton.rest_frames,
                                  profile.body.skeleton.rest_frames)
    assert dumps_profile(loaded) == path.read_text()


def test_user_profile_contents_survive(tmp_path: Path) -> None:
    save_profile(sample_user(), tmp_path / "u.json")
    user = load_user_profile(tmp_path / "u.json")
    assert user.tracker("upperarm_l").joints["elbow_l"][0] == 0.1 / 3
    assert user.curls[0].flexion(510.0) == pytest.approx(0.7)
    assert user.body.missing[0].name == "belly_centre_upper_r"
    assert user.metadata["seed"] == 3
    assert {m.name for m in user.body.meshes} >= {"torso", "jaw", "palm_l", "sole_r"}


def test_expecting_the_other_kind_is_refused(tmp_path: Path) -> None:
    save_profile(sample_avatar(), tmp_path / "a.json")
    assert isinstance(load_avatar_profile(tmp_path / "a.json"), AvatarProfile)
    with pytest.raises(ProfileError, match="expected a UserProfile"):
        load_user_profile(tmp_path / "a.json")


def _write(tmp_path: Path, doc) -> Path:
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(doc) if not isinstance(doc, str) else doc)
    return path


def _user_doc() -> dict:
    return profile_to_json(sample_user())


def _expect_error(tmp_path: Path, doc, *fragments: str) -> str:
    path = _write(tmp_path, doc)
    with pytest.raises(ProfileError) as info:
        load_profile(path)
    message = str(info.value)
    assert str(path) in message
    for fragment in fragments:
        assert fragment in message, message
    return message


def test_missing_field(tmp_path: Path) -> None:
    doc = _user_doc()
    del doc["body"]["bones"]["forearm_l"]["length"]
    _expect_error(tmp_path, doc, "body.bones.forearm_l.length", "missing field")


def test_missing_bone(tmp_path: Path) -> None:
    doc = _user_doc()
    del doc["body"]["bones"]["shin_r"]
    _expect_error(tmp_path, doc, "body.bones.shin_r", "missing field")


def test_wrong_type(tmp_path: Path) -> None:
    doc = _user_doc()
    doc["sacrum_height"] = "tall"
    _expect_error(tmp_path, doc, "sacrum_height", "expected a finite number", '"tall"')
    doc = _user_doc()
    doc["body"]["capsules"]["forearm_l"]["radius_tail"] = [0.03]
    _expect_error(tmp_path, doc, "body.capsules.forearm_l.radius_tail", "expected a finite")


@pytest.mark.parametrize("bad", ["NaN", "Infinity", "-Infinity"])
def test_nan_or_infinite_number(tmp_path: Path, bad: str) -> None:
    text = json.dumps(_user_doc()).replace('"sacrum_height": 0.95', f'"sacrum_height": {bad}')
    assert bad in text
    _expect_error(tmp_path, text, "sacrum_height", "finite number")
    doc = _user_doc()
    doc["body"]["bones"]["hand_l"]["x_axis"][1] = float("nan")
    _expect_error(tmp_path, json.dumps(doc), "body.bones.hand_l.x_axis[1]", "nan")


def test_unknown_schema_version(tmp_path: Path) -> None:
    doc = _user_doc()
    doc["version"] = 7
    _expect_error(tmp_path, doc, "schema version 7 is not supported", "reads version 1")
    doc["schema"] = "something.else"
    _expect_error(tmp_path, doc, "not a profile schema")


def test_bone_not_in_topology(tmp_path: Path) -> None:
    doc = _user_doc()
    doc["body"]["bones"]["forarm_l"] = doc["body"]["bones"]["forearm_l"]
    _expect_error(tmp_path, doc, "body.bones.forarm_l", "'forarm_l' is not a bone",
                  "12 vertebrae")
    doc = _user_doc()
    doc["body"]["spheres"]["skull"]["bone"] = "skull"
    _expect_error(tmp_path, doc, "body.spheres.skull.bone", "'skull' is not a bone")
    doc = _user_doc()
    doc["trackers"]["hand_l"]["joints"]["wrist_x"] = [0, 0, 0]
    _expect_error(tmp_path, doc, "trackers.hand_l.joints.wrist_x", "not a joint")


def test_truncated_file(tmp_path: Path) -> None:
    text = dumps_profile(sample_user())
    for cut in (1, len(text) // 3, len(text) - 2):
        _expect_error(tmp_path, text[:cut], "not valid JSON", "truncated")


def test_non_orthonormal_frame_and_bad_triangle(tmp_path: Path) -> None:
    doc = _user_doc()
    doc["body"]["bones"]["pelvis"]["x_axis"] = [1.0, 0.5, 0.0]
    _expect_error(tmp_path, doc, "body.bones.pelvis", "orthonormal")
    doc = _user_doc()
    doc["body"]["meshes"]["jaw"]["triangles"][0] = [0, 1, 99]
    _expect_error(tmp_path, doc, "body.meshes.jaw.triangles[0]", "indices in 0..5")


def test_not_utf8(tmp_path: Path) -> None:
    path = tmp_path / "bin.json"
    path.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(ProfileError, match="not a UTF-8 text file"):
        load_profile(path)


def test_user_profile_type() -> None:
    assert isinstance(sample_user(), UserProfile)
