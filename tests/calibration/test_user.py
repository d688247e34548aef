"""User calibration from the virtual performer's captures: a complete profile, exact recovery
from exact data, every bad capture named with what is wrong and how to redo it while the other
steps still compute, and the calibrate-user command."""

from __future__ import annotations

import dataclasses
import json
import re

import numpy as np
import pytest

from selfcontact_retarget.calibration.captures import LoadedCaptures
from selfcontact_retarget.calibration.user import (
    calibrate_session,
    calibrate_user,
    compare_profiles,
)
from selfcontact_retarget.cli import main
from selfcontact_retarget.core.formats.frame import STANDARD_ROLES
from selfcontact_retarget.core.formats.profiles import (
    dumps_profile,
    load_user_profile,
    loads_profile,
)
from selfcontact_retarget.core.formats.take import Take
from selfcontact_retarget.core.model.calibration_steps import CALIBRATION_STEPS, step
from selfcontact_retarget.core.retarget.reconstruction import UserRig

from .sessions import calibration_session
from .test_user_accuracy import hand_frame_errors_deg

MEASURED_JOINTS = [f"{j}_{s}" for s in "lr" for j in
                   ("shoulder", "elbow", "wrist", "hip", "knee", "ankle", "toe",
                    *(f"{f}_base" for f in ("thumb", "index", "middle", "ring", "pinky")),
                    *(f"{f}_tip" for f in ("thumb", "index", "middle", "ring", "pinky")),
                    "hand_end")] + \
    ["pelvis", "skull_base", "head_top"]


@pytest.fixture(scope="module")
def realistic():
    return calibration_session("default", 0, "realistic")


@pytest.fixture(scope="module")
def calibrated(realistic):
    captures, _ = realistic
    return calibrate_user(captures)


def _replace(captures: LoadedCaptures, name: str, take: Take | None) -> LoadedCaptures:
    changed = dict(captures.captures)
    if take is None:
        del changed[name]
    else:
        changed[name] = dataclasses.replace(changed[name], take=take)
    return LoadedCaptures(changed, {})


def _frames(take: Take, rows) -> Take:
    return dataclasses.replace(
        take, times=take.times[rows], poses=take.poses[rows], pose_valid=take.pose_valid[rows],
        markers=take.markers[rows], marker_valid=take.marker_valid[rows],
        curls=take.curls[rows], splays=take.splays[rows], buttons=take.buttons[rows])


# ------------------------------------------------------------------------ a good session


def test_complete_session_gives_a_complete_profile(calibrated):
    assert calibrated.failures == {}
    assert set(calibrated.steps) == {s.name for s in CALIBRATION_STEPS}
    profile = calibrated.profile
    assert profile.body.missing == ()
    assert {t.role for t in profile.trackers} == set(STANDARD_ROLES)
    names = set(profile.body.element_names())
    assert {"torso", "jaw", "palm_l", "palm_r", "sole_l", "sole_r", "skull"} <= names
    assert {"upperarm_l", "forearm_r", "thigh_l", "shin_r", "index_02_l", "thumb_03_r"} <= names
    assert len(profile.curls) == 10  # the session wears flex gloves


def test_profile_round_trips_and_drives_reconstruction(calibrated):
    text = dumps_profile(calibrated.profile)
    again = loads_profile(text)
    assert dumps_profile(again) == text
    rig = UserRig.build(again)  # the reconstruction accepts every mount and joint
    assert rig.mounted[: len(STANDARD_ROLES)].all()


def test_standing_sacrum_height_and_spine(realistic, calibrated):
    _, truth = realistic
    profile = calibrated.profile
    assert abs(profile.sacrum_height - truth.sacrum_height) < 0.01
    sk = profile.body.skeleton
    joints = sk.joint_positions()
    # The spine root sits 10 cm above and 5 cm behind the sacrum origin while standing.
    offset = joints["spine_root"] - joints["pelvis"]
    assert abs(offset[2] - 0.10) < 0.01 and abs(offset[1] - 0.05) < 0.01
    lengths = sk.lengths[[sk.topology.bone_index[b] for b in sk.topology.spine_bone_names]]
    assert np.allclose(lengths, lengths.mean(), rtol=1e-9)  # 12 equal vertebrae


@pytest.mark.parametrize("body", ["default", "tall"])
def test_exact_data_recovers_measured_joints_and_radii(body):
    captures, truth = calibration_session(body, 3, "none")
    result = calibrate_user(captures)
    assert result.failures == {}
    errors = compare_profiles(result.profile, truth)
    for joint in MEASURED_JOINTS:
        if joint.startswith("toe"):
            continue  # placed by a typical height above the ball of the foot
        assert errors.joints[joint] < 1e-6, joint
    for name, error in errors.radii.items():
        assert error < 1e-6, name
    for hand, angle in hand_frame_errors_deg(result.profile, truth).items():
        assert angle < 1e-4, hand  # degrees: the hand bone runs along the extended middle finger


def _flex_axis_in_tracker(profile, bone: str, role: str) -> np.ndarray:
    """Rest +X of ``bone`` in the frame of tracker ``role`` (rest poses differ between bodies;
    the trackers' frames do not)."""
    sk = profile.body.skeleton
    mount = profile.tracker(role)
    tracker_world = sk.frame(mount.bone) @ np.linalg.inv(mount.bone_in_tracker)
    return tracker_world[:3, :3].T @ sk.frame(bone)[:3, 0]


def test_flex_axes_point_the_anatomical_way(realistic, calibrated):
    _, truth = realistic
    for bone, role in (("forearm_l", "upperarm_l"), ("forearm_r", "upperarm_r"),
                       ("shin_l", "thigh_l"), ("shin_r", "thigh_r"), ("index_02_l", "hand_l"),
                       ("middle_03_r", "hand_r"), ("hand_l", "hand_l")):
        mine = _flex_axis_in_tracker(calibrated.profile, bone, role)
        true = _flex_axis_in_tracker(truth, bone, role)
        angle = np.degrees(np.arccos(np.clip(mine @ true, -1, 1)))
        assert angle < 5.0, (bone, angle)


def test_calibration_is_independent_of_capture_order(realistic, calibrated):
    captures, _ = realistic
    reordered = LoadedCaptures(dict(reversed(list(captures.captures.items()))), {})
    again = calibrate_user(reordered)
    assert dumps_profile(again.profile) == dumps_profile(calibrated.profile)


# ------------------------------------------------------------------------- bad captures


def _other_steps_still_compute(result, broken: set[str]) -> None:
    ok = {n for n, m in result.steps.items() if m == "ok"}
    assert ok == {s.name for s in CALIBRATION_STEPS} - broken
    assert result.profile.tracker("upperarm_r").joints["elbow_r"] is not None
    assert "skull" in result.profile.body.element_names()


def test_too_few_samples(realistic):
    captures, _ = realistic
    take = captures.captures["elbow_flex_l"].take
    result = calibrate_user(_replace(captures, "elbow_flex_l", _frames(take, slice(0, 40))))
    message = result.steps["elbow_flex_l"]
    assert message.startswith("step 'elbow_flex_l': 40 samples; it needs at least 150; redo "
                              "it: Keep your left upper arm still and bend")
    missing = {m.name: m.reason for m in result.missing}
    assert "40 samples" in missing["elbow_l.axis"]
    # The side touches still place the elbow and measure the arm there.
    assert "elbow_l" in result.profile.tracker("upperarm_l").joints
    assert "forearm_l" in result.profile.body.element_names()
    _other_steps_still_compute(result, {"elbow_flex_l"})


def test_too_little_angular_spread(realistic):
    captures, _ = realistic
    take = captures.captures["knee_flex_r"].take
    # Keep only the samples within 10 degrees of the first one: the knee barely moves.
    thigh, foot = take.role_index("thigh_r"), take.role_index("foot_r")
    rel = np.swapaxes(take.poses[:, thigh, :3, :3], -1, -2) @ take.poses[:, foot, :3, :3]
    turn = np.degrees(np.arccos(np.clip((np.trace(rel[0].T @ rel, axis1=-2, axis2=-1) - 1) / 2,
                                        -1, 1)))
    near = np.flatnonzero(turn < 10.0)
    assert len(near) >= 5
    rows = np.resize(near, len(take))
    result = calibrate_user(_replace(captures, "knee_flex_r", _frames(take, rows)))
    message = result.steps["knee_flex_r"]
    assert message.startswith("step 'knee_flex_r': the joint turned ")
    assert "degrees; it needs at least 60 degrees (flex and extend it fully while " \
           "capturing); redo it: Stand on your left leg" in message
    assert "knee_r.axis" in {m.name for m in result.missing}
    _other_steps_still_compute(result, {"knee_flex_r"})


def test_motion_that_never_turns(realistic):
    captures, _ = realistic
    take = captures.captures["hip_swing_l"].take
    poses = take.poses.copy()
    # The thigh tracker slides along a line without turning: no joint can be found.
    thigh, root = take.role_index("thigh_l"), take.role_index("root")
    poses[:, thigh, :3, :3] = poses[0, thigh, :3, :3]
    poses[:, root, :3, :3] = poses[0, root, :3, :3]
    t = np.linspace(0.0, 0.3, len(take))[:, None]
    poses[:, thigh, :3, 3] = poses[0, thigh, :3, 3] + t * np.array([0.0, 0.0, 1.0])
    poses[:, root, :3, 3] = poses[0, root, :3, 3]
    result = calibrate_user(_replace(captures, "hip_swing_l",
                                     dataclasses.replace(take, poses=poses)))
    assert result.steps["hip_swing_l"].startswith("step 'hip_swing_l': the two bodies never turn "
                                                  "relative to each other")
    assert "redo it: Stand on your right leg and swing your left leg" in \
        result.steps["hip_swing_l"]
    # The diametric touches still place the hip and measure the thigh there.
    assert "hip_l" in result.profile.tracker("thigh_l").joints
    assert "thigh_l" in result.profile.body.element_names()
    _other_steps_still_compute(result, {"hip_swing_l"})


def test_collinear_skull_touches(realistic):
    captures, _ = realistic
    takes = {n: captures.captures[n].take for n in ("skull_top", "skull_left", "skull_right",
                                                     "skull_back")}
    top = takes["skull_top"]
    left = takes["skull_left"]
    marker_top = top.header.markers.index("index_tip_r")
    marker_left = left.header.markers.index("index_tip_l")
    # Move the back touch onto the line through the top and left touches (in the HMD frame
    # the three then lie on one line with the right one mirrored): a degenerate sphere.
    mid = 0.5 * (top.markers[:, marker_top].mean(0) + left.markers[:, marker_left].mean(0))
    changed = captures
    for name in ("skull_back", "skull_right"):
        take = takes[name]
        k = take.header.markers.index(step(name).toucher)
        markers = take.markers.copy()
        markers[:, k] = mid
        poses = take.poses.copy()
        poses[:, take.role_index("hmd")] = top.poses[0, top.role_index("hmd")]
        changed = _replace(changed, name, dataclasses.replace(take, markers=markers,
                                                               poses=poses))
    for name in ("skull_top", "skull_left"):
        take = takes[name]
        poses = take.poses.copy()
        poses[:, take.role_index("hmd")] = top.poses[0, top.role_index("hmd")]
        changed = _replace(changed, name, dataclasses.replace(take, poses=poses))
    result = calibrate_user(changed)
    message = result.steps["skull_top"]
    assert "the 4 skull touches" in message and ("collinear" in message or "coplanar" in message)
    assert "redo it: Put an index fingertip on the top of your skull" in message
    assert "skull" not in result.profile.body.element_names()
    assert "skull" in {m.name for m in result.missing}


def test_nan_samples(realistic):
    captures, _ = realistic
    take = captures.captures["wrist_top_l"].take
    markers = take.markers.copy()
    k = take.header.markers.index("index_tip_r")
    markers[2:, k] = np.nan
    result = calibrate_user(_replace(captures, "wrist_top_l",
                                     dataclasses.replace(take, markers=markers)))
    message = result.steps["wrist_top_l"]
    assert f"{len(take) - 2} of {len(take)} samples are NaN or lost" in message
    assert "2 usable, it needs at least 5" in message
    assert "redo it: Put your right index fingertip on top of your left wrist" in message
    assert result.steps["wrist_bottom_l"] == "ok"
    missing = {m.name for m in result.missing}
    assert {"wrist_l", "forearm_l"} <= missing
    assert "wrist_l" not in result.profile.tracker("hand_l").joints
    assert "forearm_l" not in result.profile.body.element_names()
    _other_steps_still_compute(result, {"wrist_top_l"})


def test_missing_step(realistic):
    captures, truth = realistic
    result = calibrate_user(_replace(captures, "ankle_outer_r", None))
    assert result.steps["ankle_outer_r"] == (
        "step 'ankle_outer_r': was not captured; redo it: Put your left index fingertip on the "
        "outer ankle bone of your right foot.")
    missing = {m.name: m.reason for m in result.missing}
    assert "ankle_outer_r" in missing["ankle_r"]
    assert {"shin_r", "toe_r"} <= set(missing)
    assert "ankle_r" not in result.profile.tracker("foot_r").joints
    # Everything else is still measured as well as in the complete session.
    errors = compare_profiles(result.profile, truth)
    assert errors.joints["ankle_l"] < 5 and errors.joints["knee_r"] < 8
    _other_steps_still_compute(result, {"ankle_outer_r"})


def test_thumb_not_pressed_flat_is_measured_at_its_knuckle(realistic):
    captures, truth = realistic
    take = captures.captures["palms_together"].take
    markers = take.markers.copy()
    valid = take.marker_valid.copy()
    left, right = (take.header.markers.index(f"thumb_tip_{s}") for s in "lr")
    index_l, index_r = (take.header.markers.index(f"index_tip_{s}") for s in "lr")
    # The index tips face each other across the contact plane: its normal, left to right.
    normal = markers[:, index_r] - markers[:, index_l]
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    # Each thumb 4 cm across the plane, as thumbs held over the other palm are (their
    # mid-points stay on the plane).
    markers[:, right] -= 0.04 * normal
    markers[:, left] += 0.04 * normal
    valid[:, [left, right]] &= valid[:, [index_l]] & valid[:, [index_r]]
    changed = _replace(captures, "palms_together",
                       dataclasses.replace(take, markers=markers, marker_valid=valid))
    result = calibrate_user(changed)
    assert result.failures == {}
    errors = compare_profiles(result.profile, truth)
    for s in "lr":
        assert errors.radii[f"thumb_01_{s}"] < 2.0
        assert errors.joints[f"thumb_base_{s}"] < 5.0
        assert errors.radii[f"index_01_{s}"] < 2.0


def test_missing_optional_belly_centre_is_interpolated(realistic):
    captures, _ = realistic
    changed = captures
    for point in ("upper_r", "upper_l", "lower_r", "lower_l"):
        changed = _replace(changed, f"torso_belly_centre_{point}", None)
    result = calibrate_user(changed)
    assert result.failures == {}
    assert result.profile.body.missing == ()
    assert "torso" in result.profile.body.element_names()


def test_unreadable_capture_is_named(tmp_path):
    folder = tmp_path / "calibration"
    folder.mkdir()
    (folder / "jaw_chin.take").write_bytes(b"garbage")
    result = calibrate_session(tmp_path)
    assert result.steps["jaw_chin"].startswith("capture 'jaw_chin' in ")
    assert "redo the step" in result.steps["jaw_chin"]
    assert result.steps["palms_together"].startswith("step 'palms_together': was not captured")


# --------------------------------------------------------------------------- the command


@pytest.fixture(scope="module")
def session_dir(tmp_path_factory):
    from selfcontact_retarget.simulation.session import simulate_session

    root = tmp_path_factory.mktemp("calibrate_user") / "session"
    simulate_session(root, body="default", seed=1, script="calibration")
    return root


def test_command_json_report(session_dir, tmp_path, capsys):
    out = tmp_path / "user.json"
    status = main(["calibrate-user", str(session_dir), "--out", str(out), "--truth",
                   str(session_dir / "truth" / "profile.json"), "--json"])
    report = json.loads(capsys.readouterr().out)
    assert set(report) == {"joints", "radii", "steps"}
    assert status == (0 if all(v == "ok" for v in report["steps"].values()) else 1)
    assert set(report["steps"]) == {s.name for s in CALIBRATION_STEPS}
    assert report["joints"]["elbow_l"] < 8 and report["joints"]["hip_r"] < 15
    assert report["radii"]["forearm_l"] < 5 and report["radii"]["index_01_r"] < 2
    profile = load_user_profile(out)
    assert profile.tracker("hand_l") is not None


def test_command_text_report(session_dir, tmp_path, capsys):
    out = tmp_path / "user.json"
    main(["calibrate-user", str(session_dir), "--out", str(out), "--truth",
          str(session_dir / "truth" / "profile.json")])
    text = capsys.readouterr().out
    assert "palms_together" in text and "steps ok" in text
    assert "joint errors (mm):" in text and "shoulder_l" in text
    assert f"wrote {out}" in text


def test_command_without_captures(tmp_path, capsys):
    status = main(["calibrate-user", str(tmp_path), "--out", str(tmp_path / "u.json")])
    assert status == 1
    assert not (tmp_path / "u.json").exists()


def test_command_leaves_an_existing_profile_alone_unless_forced_and_the_run_succeeds(
        session_dir, tmp_path, caplog):
    import shutil

    out = tmp_path / "user.json"
    out.write_text("the performer's good profile")
    args = ["calibrate-user", str(session_dir), "--out", str(out)]
    assert main(args) == 1  # exists, no --force: refused before any work
    assert "already exists; pass --force" in caplog.text
    # a run with a step that fails leaves --out as it was, even with --force
    broken = tmp_path / "session"
    shutil.copytree(session_dir / "calibration", broken / "calibration")
    (broken / "calibration" / "palms_together.take").unlink()
    caplog.clear()
    assert main(["calibrate-user", str(broken), "--out", str(out), "--force"]) == 1
    assert out.read_text() == "the performer's good profile"
    assert re.search(r"not written: \d+ step\(s\) failed", caplog.text)
    # the truth profile is an input: never the output
    truth = session_dir / "truth" / "profile.json"
    before = truth.read_bytes()
    assert main([*args[:2], "--out", str(truth), "--truth", str(truth), "--force"]) == 1
    assert truth.read_bytes() == before
    assert main([*args, "--force"]) == 0
    assert load_user_profile(out).tracker("hand_l") is not None


# ------------------------------------------------------------------------------- gloves


def test_glove_open_and_fist_readings_and_fist_flexion(realistic, calibrated):
    _, truth = realistic
    true = {c.channel: c for c in truth.curls}
    for c in calibrated.profile.curls:
        t = true[c.channel]
        assert abs(c.open_value - t.open_value) < 5 and abs(c.fist_value - t.fist_value) < 5
        # Measured from the fingertip markers in the fist (the thumb's joints bend unevenly,
        # the model bends them alike).
        assert abs(c.fist_flexion - t.fist_flexion) < (0.1 if "thumb" not in c.channel else 0.15)


def test_fist_flexion_from_reach_inverts_the_curl():
    from selfcontact_retarget.calibration.user_steps import fist_flexion_from_reach

    lengths, radius = (0.045, 0.027, 0.02), 0.008
    for alpha in (0.0, 0.4, 1.0, 1.45):
        x = sum(length * np.cos((k + 1) * alpha) for k, length in
                enumerate((*lengths[:2], lengths[2] + radius)))
        y = sum(length * np.sin((k + 1) * alpha) for k, length in
                enumerate((*lengths[:2], lengths[2] + radius)))
        assert abs(fist_flexion_from_reach(lengths, radius, float(np.hypot(x, y))) - alpha) < 2e-3


def test_gloves_that_do_not_respond(realistic):
    captures, _ = realistic
    take = captures.captures["glove_fist"].take
    opened = captures.captures["glove_open"].take
    k = take.header.curls.index("ring_r")
    curls = take.curls.copy()
    curls[:, k] = np.median(opened.curls[:, opened.header.curls.index("ring_r")])
    result = calibrate_user(_replace(captures, "glove_fist", dataclasses.replace(take,
                                                                                 curls=curls)))
    assert result.steps["glove_fist"].startswith("step 'glove_fist': channel 'ring_r' reads the "
                                                 "same open and closed")
    assert "redo it: Close both hands into fists and hold." in result.steps["glove_fist"]
    assert [c.channel for c in result.profile.curls] == [c for c in (
        "thumb_l", "index_l", "middle_l", "ring_l", "pinky_l", "thumb_r", "index_r", "middle_r",
        "ring_r", "pinky_r") if c != "ring_r"]
    assert "curl.ring_r" in {m.name for m in result.missing}
    assert result.steps["glove_open"] == "ok"


def errors_mm(result, truth, joint: str) -> float:
    return compare_profiles(result.profile, truth).joints[joint]


def test_capture_without_a_needed_tracker(realistic):
    captures, truth = realistic
    take = captures.captures["hip_swing_l"].take
    keep = [k for k, r in enumerate(take.header.roles) if r != "root"]
    header = dataclasses.replace(take.header, roles=tuple(take.header.roles[k] for k in keep))
    without = dataclasses.replace(take, header=header, poses=take.poses[:, keep],
                                  pose_valid=take.pose_valid[:, keep])
    result = calibrate_user(_replace(captures, "hip_swing_l", without))
    message = result.steps["hip_swing_l"]
    assert message.startswith("step 'hip_swing_l': capture 'hip_swing_l' has no tracker 'root'")
    assert "redo it: Stand on your right leg and swing your left leg" in message
    # The touches still place the hip for the thigh and, through the front touch's frames,
    # for the root tracker.
    assert result.steps["hip_back_l"] == "ok"
    assert errors_mm(result, truth, "hip_l") < 15
    assert "thigh_l" in result.profile.body.element_names()


def test_optional_forearm_tracker_gets_the_joints_the_others_measured(realistic, calibrated):
    captures, _ = realistic
    take = captures.captures["stand_straight"].take
    upper = take.role_index("upperarm_l")
    header = dataclasses.replace(take.header, roles=(*take.header.roles, "forearm_l"))
    offset = np.eye(4)
    offset[:3, 3] = [0.0, 0.0, 0.15]
    poses = np.concatenate([take.poses, (take.poses[:, upper] @ offset)[:, None]], axis=1)
    valid = np.concatenate([take.pose_valid, take.pose_valid[:, [upper]]], axis=1)
    with_forearm = dataclasses.replace(take, header=header, poses=poses, pose_valid=valid)
    result = calibrate_user(_replace(captures, "stand_straight", with_forearm))
    mount = result.profile.tracker("forearm_l")
    assert mount is not None and mount.bone == "forearm_l"
    elbow_in_upper = result.profile.tracker("upperarm_l").joints["elbow_l"]
    # The forearm tracker sits 15 cm along the upper-arm tracker's z: the elbow it sees is the
    # upper-arm tracker's, shifted back by that.
    assert np.allclose(mount.joints["elbow_l"], elbow_in_upper - [0.0, 0.0, 0.15], atol=1e-3)
    assert set(mount.joints) == {"elbow_l", "wrist_l"}
    assert dumps_profile(result.profile)  # still a valid profile
