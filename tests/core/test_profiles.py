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


def _skinned_avatar():
    import dataclasses

    from selfcontact_retarget.core.formats.profiles import AvatarSkin
    from selfcontact_retarget.core.geometry.skin import Skin
    from tests.core.meshes import uv_sphere

    avatar = sample_avatar()
    v, t = uv_sphere(0.1, rings=6, segments=8)
    rng = np.random.default_rng(2)
    bones = rng.integers(0, len(avatar.body.topology.bones) + 1, size=(len(v), 4))
    weights = rng.random((len(v), 4))
    weights /= weights.sum(axis=1, keepdims=True)
    skin = Skin(v, bones, weights, t, rng.integers(0, 5, size=len(v)))
    return dataclasses.replace(avatar, skin=AvatarSkin(skin, bones[:, 0],
                                                       np.arange(len(v)) * 2, "Body"))


def test_avatar_skin_round_trip_is_exact(tmp_path: Path) -> None:
    avatar = _skinned_avatar()
    save_profile(avatar, tmp_path / "a.json")
    again = load_avatar_profile(tmp_path / "a.json").skin
    for name in ("rest", "bones", "weights", "triangles", "labels"):
        np.testing.assert_array_equal(getattr(again.skin, name), getattr(avatar.skin.skin, name))
    np.testing.assert_array_equal(again.dominant, avatar.skin.dominant)
    np.testing.assert_array_equal(again.source_vertices, avatar.skin.source_vertices)
    assert again.mesh == "Body"


def test_an_avatar_profile_of_schema_one_says_to_recalibrate(tmp_path: Path) -> None:
    from selfcontact_retarget.core.formats.profiles import profile_to_json

    doc = profile_to_json(sample_avatar())
    doc["version"] = 1
    del doc["skin"]
    _expect_error(tmp_path, doc, "schema version 1", "recalibrate the avatar")


def test_an_avatar_profile_of_schema_two_says_its_skin_lacks_the_bbones(tmp_path: Path) -> None:
    from selfcontact_retarget.core.formats.profiles import profile_to_json

    doc = profile_to_json(_skinned_avatar())
    doc["version"] = 2
    _expect_error(tmp_path, doc, "schema version 2", "B-bones", "recalibrate the avatar")


def _rigged_avatar():
    """The skinned avatar with a skin rig: a follower, a bone that copies it halfway towards
    another and tracks it, and a B-bone between them; every vertex on three palette columns."""
    import dataclasses

    from selfcontact_retarget.core.geometry.bbones import HANDLE_AUTO, HANDLE_TANGENT, BBone
    from selfcontact_retarget.core.model.skin_rig import (
        ARMATURE,
        COPY_TRANSFORMS,
        STRETCH_TO,
        VOLUME_XZ,
        RigConstraint,
        SkinRig,
    )

    avatar = _skinned_avatar()
    rest = np.stack([np.eye(4)] * 4)
    rest[1, :3, 3] = (0.0, 0.2, 0.0)
    rest[2, :3, 3] = (0.0, 0.1, 0.05)
    cons = ((), (), (RigConstraint(COPY_TRANSFORMS, 0), RigConstraint(
        STRETCH_TO, 1, 0.7, 0.5, 0.12, VOLUME_XZ, 0.8)),
        (RigConstraint(ARMATURE, 2, targets=(2, 0), weights=(0.6, 0.4), segments=(3, -1),
                       blends=(0.25, 0.0)),))
    bbone = BBone(5, 0.2, (HANDLE_AUTO, HANDLE_TANGENT), (False, True), (0.3, 0.1),
                  ease=(0.5, 1.2), roll=(0.1, -0.2), curve=(0.01, 0.0, 0.0, -0.02),
                  scale_in=(1.1, 1.0, 0.9), scale_easing=True)
    rig = SkinRig(("a", "b", "c", "d"), rest, np.array([0.2, 0.1, 0.2, 0.05]),
                  np.array([0, 3, -1, -1]), np.array([-1, -1, 0, -1]),
                  np.broadcast_to(np.eye(4), (4, 4, 4)).copy(), cons, np.eye(4),
                  ((2, bbone, 0, 1),), (3,), rest + 1e-3)
    skin = avatar.skin
    v = skin.skin.vertex_count
    rng = np.random.default_rng(4)
    top = len(avatar.body.topology.bones) + rig.palette_size
    columns = rng.integers(0, top + 1, size=(v, 3))
    weights = rng.random((v, 3))
    weights /= weights.sum(axis=1, keepdims=True)
    return dataclasses.replace(avatar, skin=dataclasses.replace(
        skin, rig=rig, columns=columns, column_weights=weights))


def test_a_skin_rig_round_trip_is_exact(tmp_path: Path) -> None:
    from selfcontact_retarget.calibration.avatar_skin import sample_poses

    avatar = _rigged_avatar()
    save_profile(avatar, tmp_path / "a.json")
    again = load_avatar_profile(tmp_path / "a.json").skin
    assert again.rig is not None
    assert again.rig.constraints == avatar.skin.rig.constraints
    assert again.rig.bbones == avatar.skin.rig.bbones and again.rig.deform == (3,)
    np.testing.assert_array_equal(again.columns, avatar.skin.columns)
    np.testing.assert_array_equal(again.rig.offset, avatar.skin.rig.offset)
    skeleton = avatar.body.skeleton
    _, _, frames = sample_poses(skeleton, 2, seed=3, root_motion=True)
    np.testing.assert_array_equal(again.vertices(frames, skeleton.rest_frames),
                                  avatar.skin.vertices(frames, skeleton.rest_frames))


def test_a_damaged_skin_rig_names_its_field(tmp_path: Path) -> None:
    from selfcontact_retarget.core.formats.profiles import profile_to_json

    doc = profile_to_json(_rigged_avatar())
    doc["skin"]["rig"]["constraints"][2][0]["kind"] = 17
    _expect_error(tmp_path, doc, "skin.rig.constraints[2][0].kind", "constraint code")
    doc = profile_to_json(_rigged_avatar())
    doc["skin"]["rig"]["constraints"][0] = [doc["skin"]["rig"]["constraints"][2][0]]
    _expect_error(tmp_path, doc, "skin.rig", "dependency order")
    doc = profile_to_json(_rigged_avatar())
    doc["skin"]["rig"]["bbones"][0]["segments"] = 1
    _expect_error(tmp_path, doc, "skin.rig.bbones[0]", "at least 2 segments")


def test_a_damaged_skin_names_its_field(tmp_path: Path) -> None:
    from selfcontact_retarget.core.formats.profiles import profile_to_json

    doc = profile_to_json(_skinned_avatar())
    doc["skin"]["weights"] = doc["skin"]["weights"][:-8]
    _expect_error(tmp_path, doc, "skin.weights", "values of <f8")
    doc = profile_to_json(_skinned_avatar())
    doc["skin"]["bone_names"] = doc["skin"]["bone_names"][1:]
    _expect_error(tmp_path, doc, "skin.bone_names", "recalibrate")
