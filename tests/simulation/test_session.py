"""The virtual performer against its own ground truth: determinism, exact streams without
noise, scripted contacts, noise statistics, calibration gestures and the session folder."""

from __future__ import annotations

import json
from dataclasses import replace
from functools import lru_cache

import numpy as np
import pytest

from selfcontact_retarget.cli import main
from selfcontact_retarget.core.formats.frame import MOUNT_JOINTS, STANDARD_ROLES
from selfcontact_retarget.core.formats.profiles import load_avatar_profile, load_user_profile
from selfcontact_retarget.core.formats.take import read_take
from selfcontact_retarget.core.geometry import transforms as tf
from selfcontact_retarget.core.model.calibration_steps import CALIBRATION_STEPS, step
from selfcontact_retarget.simulation import motion_calibration, motions
from selfcontact_retarget.simulation.bodies import PRESETS, performer_body
from selfcontact_retarget.simulation.session import CONTACT_DISTANCE, simulate, write_session
from selfcontact_retarget.simulation.wearables import NoiseSettings

FEW_STEPS = tuple(step(n) for n in ("palms_together", "wrist_top_l", "elbow_flex_r",
                                    "sole_heel_outer_l", "jaw_chin", "torso_sternum",
                                    "glove_fist"))


@lru_cache(maxsize=8)
def _performance(body: str, noise: str = "none"):
    return simulate(body, seed=3, script="all", noise=noise, calibration=False)


def test_presets_are_plausible_bodies() -> None:
    heights = {}
    for name in PRESETS:
        p = performer_body(name)
        joints = p.skeleton.joint_positions()
        heights[name] = joints["head_top"][2]
        assert abs(heights[name] - PRESETS[name].height) < 1e-9
        assert p.sacrum_height == pytest.approx(joints["pelvis"][2])
        # mirror symmetric
        assert np.allclose(joints["wrist_l"], joints["wrist_r"] * [-1, 1, 1])
    child, adult = performer_body("child"), performer_body("default")
    head = {n: performer_body(n).body.sphere("skull").radius / PRESETS[n].height
            for n in ("child", "default")}
    assert head["child"] > 1.2 * head["default"]
    tall = performer_body("tall").skeleton
    arm = tall.lengths[tall.topology.bone_index["upperarm_l"]] / 2.0
    assert arm > adult.skeleton.lengths[adult.topology.bone_index["upperarm_l"]] / 1.75
    del child
    with pytest.raises(ValueError, match="unknown performer body 'ogre'"):
        performer_body("ogre")


def test_same_seed_same_bytes_other_seed_other_mounts(tmp_path) -> None:
    a = simulate("default", seed=5, script="contacts", steps=FEW_STEPS)
    b = simulate("default", seed=5, script="contacts", steps=FEW_STEPS)
    pa, pb = write_session(a, tmp_path / "a"), write_session(b, tmp_path / "b")
    for x, y in zip(pa.all(), pb.all(), strict=True):
        assert x.name == y.name
        assert x.read_bytes() == y.read_bytes(), x
    c = simulate("default", seed=6, script="calibration", steps=FEW_STEPS[:1])
    assert not np.allclose(c.wearables.mounts["hand_l"], a.wearables.mounts["hand_l"])
    with pytest.raises(FileExistsError):
        write_session(a, tmp_path / "a")


@pytest.mark.parametrize("body", ["default", "heavy"])
def test_without_noise_streams_are_the_truth_exactly(body: str) -> None:
    session = _performance(body)
    rec = session.performance
    assert rec is not None
    index = session.performer.topology.bone_index
    for r, role in enumerate(rec.streams.roles):
        mount = session.profile.tracker(role)
        bone = mount.bone
        expected = rec.frames[:, index[bone]] @ tf.rigid_inverse(mount.bone_in_tracker)
        assert np.max(np.abs(rec.streams.poses[:, r] - expected)) < 1e-9
        # joints stored in the tracker frame land on the true joints
        tracker = rec.streams.poses[:, r]
        from selfcontact_retarget.core.model.pose import BodyPose
        pose = BodyPose(session.performer.topology, rec.frames, rec.lengths)
        for joint in MOUNT_JOINTS[role]:
            if "_j" in joint or "_tip_" in joint or "_base_" in joint:
                continue  # finger joints are stored with the fingers extended
            world = tf.transform_points(tracker, mount.joints[joint])
            assert np.max(np.abs(world - pose.joint(joint))) < 1e-9, (role, joint)
    assert rec.streams.pose_valid.all() and rec.streams.marker_valid.all()


@pytest.mark.parametrize("body", ["default", "child", "heavy", "tall"])
def test_scripted_contacts_hold_and_nothing_touches_elsewhere(body: str) -> None:
    rec = _performance(body).performance
    names = {c.name for c in rec.contacts}
    assert len(names) == 14  # 12 scripts, two of them two-handed
    for c in rec.contacts:
        hold = c.end_time - c.start_time
        assert 0.9 <= hold <= 1.1, c.name
        assert c.max_gap_during_hold < CONTACT_DISTANCE, c.name
        assert c.min_gap_outside_hold >= CONTACT_DISTANCE, (c.name, c.min_gap_outside_hold)


def test_noise_statistics_match_their_settings() -> None:
    session = _performance("default")
    exact = session.performance
    settings = replace(NoiseSettings(), wobble=0.0, wobble_per_speed=0.0, dropout_rate=0.0,
                       occlusion_rate=0.0)
    noisy = simulate(session.performer, seed=3, script="all", noise=settings,
                     calibration=False).performance
    error = noisy.streams.poses[..., :3, 3] - exact.streams.poses[..., :3, 3]
    assert np.std(error) == pytest.approx(settings.position_sigma, rel=0.05)
    assert abs(np.mean(error)) < 1e-4
    marker_error = noisy.streams.markers - exact.streams.markers
    assert np.std(marker_error) == pytest.approx(settings.marker_sigma, rel=0.05)
    # dropouts: about rate * duration of the time invalid
    drops = replace(NoiseSettings(), dropout_rate=0.5, dropout_duration=0.2)
    dropped = simulate(session.performer, seed=4, script="all", noise=drops,
                       calibration=False).performance
    invalid = 1.0 - dropped.streams.pose_valid.mean()
    assert 0.05 < invalid < 0.15
    # wobble: a few millimetres, larger when the limb moves
    wob = replace(NoiseSettings.none(), wobble=0.002, wobble_per_speed=0.004,
                  wobble_max=0.008)
    wobbly = simulate(session.performer, seed=3, script="all", noise=wob,
                      calibration=False).performance
    off = np.linalg.norm(wobbly.streams.poses[..., :3, 3] - exact.streams.poses[..., :3, 3],
                         axis=-1)
    rms = np.sqrt(np.mean(off ** 2))
    assert wob.wobble < rms < wob.wobble_max
    speed = np.linalg.norm(np.gradient(exact.streams.poses[..., :3, 3], 1 / 90, axis=0), axis=-1)
    still, fast = speed < 0.02, speed > 0.5
    assert np.sqrt(np.mean(off[fast] ** 2)) > 1.5 * np.sqrt(np.mean(off[still] ** 2))
    assert np.sqrt(np.mean(off[still] ** 2)) == pytest.approx(wob.wobble, rel=0.25)
    # curls: integer sensor counts in range, close to the exact response
    assert np.all((noisy.streams.curls >= 0) & (noisy.streams.curls <= 1023))
    assert np.all(noisy.streams.curls == np.round(noisy.streams.curls))
    assert np.std(noisy.streams.curls - exact.streams.curls) == pytest.approx(3.0, rel=0.15)


def test_every_calibration_gesture_touches_its_point() -> None:
    performer = performer_body("default")
    stage = motions.Stage(performer)
    for k, s in enumerate(CALIBRATION_STEPS):
        clip = motion_calibration.calibration_clip(stage, s, phase=0.7 * k)
        assert len(clip) >= s.min_frames, s.name
        if s.kind != "touch":
            continue
        frames = stage.rig.pose(clip.local, clip.root).frames
        q, _ = motion_calibration._target_of(stage, s).world(performer.body, frames)
        w = motion_calibration._toucher_of(s).world(performer.body, frames)
        assert np.max(np.linalg.norm(w - q, axis=-1)) < 1e-9, s.name


def test_elbow_flexion_keeps_upper_arm_and_wrist_still() -> None:
    session = simulate("default", seed=1, script="calibration", noise="none",
                       steps=(step("elbow_flex_l"),))
    rec = session.recording("elbow_flex_l")
    roles = rec.streams.roles
    up = rec.streams.poses[:, roles.index("upperarm_l")]
    hand = rec.streams.poses[:, roles.index("hand_l")]
    # the upper-arm tracker seen from the hand: a circle around the elbow's hinge axis
    seen = tf.transform_points(tf.rigid_inverse(hand), up[:, :3, 3])
    elbow = session.profile.tracker("hand_l")
    pose_elbow = rec.frames[:, session.performer.topology.bone_index["forearm_l"], :3, 3]
    elbow_in_hand = tf.transform_points(tf.rigid_inverse(hand), pose_elbow)
    assert np.ptp(elbow_in_hand, axis=0).max() < 1e-9
    radii = np.linalg.norm(seen - elbow_in_hand[0], axis=-1)
    assert np.ptp(radii) < 0.05  # on a sphere/circle about the elbow (its axis offset aside)
    angles = np.degrees(np.arccos(np.clip(np.einsum(
        "fi,fi->f", tf.normalized(seen - elbow_in_hand[0]),
        tf.normalized(seen[0] - elbow_in_hand[0])[None]), -1, 1)))
    assert angles.max() > 100
    assert elbow is not None and len(rec) >= 150


def test_cli_writes_a_readable_session(tmp_path, capsys) -> None:
    out = tmp_path / "s"
    assert main(["simulate", "--out", str(out), "--body", "child", "--seed", "2",
                 "--script", "contacts", "--noise", "none"]) == 0
    printed = capsys.readouterr().out
    assert "calibration takes" in printed and "performance.take" in printed
    takes = sorted((out / "calibration").glob("*.take"))
    assert {t.stem for t in takes} == {s.name for s in CALIBRATION_STEPS}
    take = read_take(out / "calibration" / "jaw_chin.take")
    assert take.header.metadata["step"] == "jaw_chin"
    assert set(take.header.roles) == set(STANDARD_ROLES)
    perf = read_take(out / "performance.take")
    profile = load_user_profile(out / "truth" / "profile.json")
    avatar = load_avatar_profile(out / "truth" / "avatar.json")
    assert avatar.rig.preset == "simulated" and avatar.rig.bone_map["hand_l"] == "hand_l"
    assert {t.role for t in profile.trackers} == set(STANDARD_ROLES)
    truth = np.load(out / "truth" / "poses.npz")
    assert truth["frames"].shape[0] == len(perf) == truth["times"].shape[0]
    assert np.allclose(truth["times"], perf.times)
    contacts = json.loads((out / "truth" / "contacts.json").read_text())
    assert len(contacts["contacts"]) == 14
    assert all(c["max_gap_during_hold"] < 0.002 for c in contacts["contacts"])
    assert main(["simulate", "--out", str(tmp_path / "x"), "--script", "dance"]) == 1


def test_flex_gloves_read_the_true_curl_through_their_sensor() -> None:
    session = simulate("heavy", seed=7, script="calibration", noise="none", splay=True,
                       steps=(step("glove_open"), step("glove_fist")))
    calib = {c.channel: c for c in session.profile.curls}
    opened = session.recording("glove_open").streams
    fist = session.recording("glove_fist").streams
    for k, channel in enumerate(opened.curl_names):
        assert np.allclose(opened.curls[:, k], calib[channel].open_value)
        if not channel.startswith("thumb"):
            assert np.allclose(fist.curls[:, k], calib[channel].fist_value)
    # half a fist reads past the linear midpoint: the sensor bows
    sensor = session.wearables.sensors["index_l"]
    half = sensor.reading(np.array(0.5 * sensor.fist_flexion))
    assert half > 0.5 * (sensor.open_value + sensor.fist_value) + 10
    assert np.all((fist.splays >= 0) & (fist.splays <= 1023)) and fist.splays.shape[1] == 10
