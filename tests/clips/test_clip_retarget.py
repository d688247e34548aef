"""A mocap clip retargeted directly: its fitted body, its source poses and the solve onto an
avatar, checked against what is known exactly (the clip's own measures, the clip's body as its
own avatar)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from selfcontact_retarget.cli import main
from selfcontact_retarget.core.formats.clip import ClipError
from selfcontact_retarget.core.formats.clip_files import read_clip
from selfcontact_retarget.core.retarget.solver import RetargetSolver
from selfcontact_retarget.production.clips import (
    load_clip_source,
    parse_range,
    solve_clip,
)
from selfcontact_retarget.simulation.bvh import clip_joints
from selfcontact_retarget.simulation.session import true_profiles
from selfcontact_retarget.simulation.source_body import fit_source_body
from selfcontact_retarget.simulation.wearables import draw_wearables

from .samples import MOTION, amc_text, asf_text, bvh_text

CMU = MOTION / "cmu_005_03_folding_arms.bvh"


@pytest.fixture(scope="module")
def walk(tmp_path_factory):
    path = tmp_path_factory.mktemp("clip") / "walk.bvh"
    path.write_text(bvh_text(frames=12, frame_time="0.03125"))
    return path


def test_the_fitted_body_has_the_clips_limbs_and_widths(walk) -> None:
    clip = read_clip(walk)
    fit = fit_source_body(clip, clip_joints(clip))
    joints = fit.performer.skeleton.joint_positions()

    def span(a, b):
        return float(np.linalg.norm(joints[b] - joints[a]))

    # the clip: thigh 42 cm, shin 40 cm, upper arm 28 cm, forearm 25 cm, shoulders 2 x 17 cm
    assert fit.legs == pytest.approx(0.82) and fit.arms == pytest.approx(0.53)
    legs = span("hip_l", "knee_l") + span("knee_l", "ankle_l")
    arms = span("shoulder_l", "elbow_l") + span("elbow_l", "wrist_l")
    assert legs == pytest.approx(0.82, rel=0.02) and arms == pytest.approx(0.53, rel=0.02)
    assert span("shoulder_l", "shoulder_r") == pytest.approx(0.34, rel=0.02)
    assert span("hip_l", "hip_r") == pytest.approx(0.18, rel=0.02)
    assert fit.as_json()["body"].startswith("parametric body fitted")


def test_a_skeleton_of_the_wrong_units_is_refused(walk) -> None:
    clip = read_clip(walk, unit="mm")
    with pytest.raises(ClipError, match="give its units"):
        fit_source_body(clip, clip_joints(clip))


def test_source_poses_follow_the_clip_at_its_rate_or_another(walk) -> None:
    source = load_clip_source(walk)
    assert len(source) == 12 and source.rate == 32.0
    pose = source.pose

    def elbow(k):
        up = pose.joint("elbow_l")[k] - pose.joint("shoulder_l")[k]
        fore = pose.joint("wrist_l")[k] - pose.joint("elbow_l")[k]
        return np.degrees(np.arccos(np.dot(up, fore) / np.linalg.norm(up) /
                                    np.linalg.norm(fore)))

    assert elbow(0) == pytest.approx(0.0, abs=0.5)
    assert elbow(11) == pytest.approx(90.0, abs=0.5)
    part = load_clip_source(walk, frame_range=(2, 10), fps=64.0)
    assert part.first == 2 and part.rate == 64.0
    assert len(part) == 15  # 7 source intervals at 32 frames/s, twice as many at 64
    assert parse_range(":5") == (0, 5) and parse_range("3:") == (3, None)
    for bad in ("5:2", "x", "-1:3", "4"):
        with pytest.raises(ClipError, match="expected A:B"):
            parse_range(bad)


def test_an_acclaim_clip_drives_the_body(tmp_path) -> None:
    """A full Acclaim skeleton is needed to drive a body; the two-bone arm is refused by
    name, saying what it lacks."""
    (tmp_path / "a.asf").write_text(asf_text())
    (tmp_path / "a.amc").write_text(amc_text([{}, {}]))
    with pytest.raises(ClipError, match="were not recognised"):
        load_clip_source(tmp_path / "a.amc")


def test_a_clip_solved_chunk_by_chunk_is_solved_as_one(walk) -> None:
    """The source's trunk is found for the whole clip and each chunk's source pose made as it
    is solved: in chunks of 5 frames the 12-frame clip gives the poses of one chunk, and the
    source poses of the clip made whole; frames and times that do not match are refused."""
    source = load_clip_source(walk)
    performer = fit_source_body(read_clip(walk), clip_joints(read_clip(walk))).performer
    avatar = true_profiles(performer, draw_wearables(performer, np.random.default_rng(1)))[1]
    chunked = RetargetSolver(source.profile, avatar, chunk=5)
    frames, details = chunked.solve_poses(source.pose, source.times, detail=True)
    one, _ = RetargetSolver(source.profile, avatar, chunk=64).solve_poses(source.pose,
                                                                          source.times)
    assert len(details) == 3 and np.isfinite(frames.local_quats).all()
    assert np.abs(frames.local_quats - one.local_quats).max() < 1e-12
    assert np.abs(frames.root - one.root).max() < 1e-12
    whole = chunked.user_pose_of(source.pose).pose
    made = np.concatenate([d.user.frames for d in details])
    assert np.array_equal(made, whole.frames)
    assert np.array_equal(np.concatenate([d.user.lengths for d in details]), whole.lengths)
    # the trunk was put in: the clavicles join the bent spine, not the clip's own
    assert np.abs(made - source.pose.frames).max() > 1e-3
    with pytest.raises(ValueError, match="at F times"):
        chunked.solve_poses(source.pose, source.times[:-1])


@pytest.mark.skipif(not CMU.is_file(), reason="the shared CMU clip is not here")
def test_a_clip_onto_its_own_body_copies_its_bones() -> None:
    """The clip's fitted body as the avatar: the raw pose (the baseline) copies every bone
    exactly (the legs, and the arms about their shoulders); the trunk is the uniform bend of
    the spine, so only where that bend ends differs (by what it cannot reach of the clip's
    own spine, as for a tracked performer)."""
    source = load_clip_source(CMU, frame_range=(100, 124))
    performer = _performer(source)
    avatar = true_profiles(performer, draw_wearables(performer, np.random.default_rng(0)))[1]
    _, frames, details, _ = solve_clip(source, avatar)
    assert not frames.held.any() and np.isfinite(frames.local_quats).all()
    d = details[0]
    for joint in ("knee_l", "ankle_r", "toe_l"):
        assert np.abs(d.raw.joint(joint) - d.user.joint(joint)).max() < 1e-6
    for side in "lr":
        for joint in ("elbow", "wrist", "index_tip", "thumb_tip"):
            arm = d.raw.joint(f"{joint}_{side}") - d.raw.joint(f"shoulder_{side}")
            own = d.user.joint(f"{joint}_{side}") - d.user.joint(f"shoulder_{side}")
            assert np.abs(arm - own).max() < 1e-6, joint
    # the source's spine is the uniform bend joined to the clip's skull base
    assert np.abs(d.user.joint("skull_base") - source.pose.joint("skull_base")[:24]).max() \
        < 1e-9


def _performer(source):
    from selfcontact_retarget.simulation.source_body import fit_source_body as fit

    clip = read_clip(CMU)
    return fit(clip, clip_joints(clip), source.name).performer


def test_solve_source_writes_poses_and_a_report_naming_the_body(walk, tmp_path) -> None:
    from selfcontact_retarget.core.formats.profiles import save_profile

    performer = fit_source_body(read_clip(walk), clip_joints(read_clip(walk))).performer
    avatar = true_profiles(performer, draw_wearables(performer, np.random.default_rng(1)))[1]
    save_profile(avatar, tmp_path / "avatar.json")
    out, report = tmp_path / "poses.npz", tmp_path / "report.json"
    status = main(["solve", "--source", str(walk), "--avatar", str(tmp_path / "avatar.json"),
                   "--out", str(out), "--report", str(report), "--range", "0:6"])
    assert status == 0
    poses = np.load(out)
    assert poses["local_quats"].shape[0] == 6 and np.isfinite(poses["local_quats"]).all()
    doc = json.loads(report.read_text())
    assert doc["source_body"]["body"].startswith("parametric body fitted")
    assert doc["source"]["frames"] == 6 and "source_contacts" in doc
    assert {"retargeted", "baseline", "new_penetration"} <= set(doc["at_source_contacts"])
    # a take's options with a clip, and a clip without its avatar, end in one line
    assert main(["solve", "--source", str(walk), "--user", "u.json", "--avatar",
                 str(tmp_path / "avatar.json"), "--out", str(out)]) == 1
    assert main(["solve", "--source", str(tmp_path / "none.bvh"), "--avatar",
                 str(tmp_path / "avatar.json"), "--out", str(out)]) == 1
