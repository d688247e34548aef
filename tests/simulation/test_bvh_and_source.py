"""BVH clips driving the performer, and the performer as a live source."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from selfcontact_retarget.core.formats.frame import STANDARD_ROLES
from selfcontact_retarget.core.geometry import transforms as tf
from selfcontact_retarget.devices.source_base import SourceError
from selfcontact_retarget.devices.sources import make_source, open_source
from selfcontact_retarget.simulation.bodies import performer_body
from selfcontact_retarget.simulation.bvh import BvhError, bvh_clip, canonical_part, read_bvh
from selfcontact_retarget.simulation.motions import Stage
from selfcontact_retarget.simulation.session import simulate

from ..clips.samples import bvh_text

CMU_CLIP = Path(__file__).resolve().parents[3] / "shared" / "assets" / "motion" / \
    "cmu_005_03_folding_arms.bvh"


@pytest.mark.parametrize(("name", "expected"), [
    ("Hips", (None, "hips")), ("LeftUpLeg", ("l", "thigh")), ("RightLeg", ("r", "shin")),
    ("LeftShoulder", ("l", "clavicle")), ("RightForeArm", ("r", "forearm")),
    ("LeftHandIndex1", ("l", "index1")), ("mixamorig:RightArm", ("r", "upperarm")),
    ("thigh_l", ("l", "thigh")), ("calf_r", ("r", "shin")), ("lowerarm_l", ("l", "forearm")),
    ("upperarm_r", ("r", "upperarm")), ("index_01_l", ("l", "index1")),
    ("thumb_03_r", ("r", "thumb3")), ("CC_Base_L_Calf", ("l", "shin")),
    ("CC_Base_R_Mid2", ("r", "middle2")), ("CC_Base_L_UpperarmTwist01", None),
    ("LeftToe_End", None), ("CC_Base_FacialBone", None),
])
def test_joint_names_of_the_common_conventions(name: str, expected) -> None:
    assert canonical_part(name) == expected


def _write_bvh(path: Path, frames: int = 30) -> None:
    """A small MotionBuilder-named T-pose skeleton (cm, Y up, facing +Z) whose left elbow
    bends over the clip."""
    path.write_text(bvh_text(frames=frames))


def test_a_bvh_drives_the_performer(tmp_path) -> None:
    path = tmp_path / "bend.bvh"
    _write_bvh(path)
    stage = Stage(performer_body("tall"))
    clip = bvh_clip(stage, read_bvh(path))
    pose = stage.rig.pose(clip.local, clip.root)
    assert len(clip) == int(29 * 0.033333 * 90) + 1
    # The left elbow bends by the clip's 90 degrees; the right stays as it started.
    def elbow_angle(side):
        up = pose.joint(f"elbow_{side}") - pose.joint(f"shoulder_{side}")
        fore = pose.joint(f"wrist_{side}") - pose.joint(f"elbow_{side}")
        cos = np.sum(tf.normalized(up) * tf.normalized(fore), -1)
        return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    left, right = elbow_angle("l"), elbow_angle("r")
    # (the last 90 Hz sample falls a few milliseconds before the last BVH frame)
    assert left[0] == pytest.approx(0.0, abs=1.0) and left[-1] == pytest.approx(90.0, abs=2.0)
    assert np.ptp(right) < 1e-6
    # walking forward (+Z in the BVH) is -Y here, scaled by leg length
    assert pose.joint("pelvis")[-1, 1] < pose.joint("pelvis")[0, 1] - 0.1
    with pytest.raises(BvhError, match="expected 'HIERARCHY'"):
        (tmp_path / "bad.bvh").write_text("MOTION")
        read_bvh(tmp_path / "bad.bvh")


@pytest.mark.skipif(not CMU_CLIP.exists(), reason="the shared CMU clip is not here")
def test_the_cmu_clip_drives_every_tracker() -> None:
    session = simulate("default", seed=1, script=f"bvh:{CMU_CLIP}", noise="none",
                       calibration=False)
    rec = session.performance
    assert rec is not None and len(rec) > 300
    assert set(rec.streams.roles) == set(STANDARD_ROLES)
    moved = np.ptp(rec.streams.poses[:, :, :3, 3], axis=0).max(axis=-1)
    assert np.all(moved > 0.02), dict(zip(rec.streams.roles, moved.round(3), strict=True))
    turned = np.array([np.degrees(np.max(np.arccos(np.clip(
        (np.trace(rec.streams.poses[0, r, :3, :3].T @ rec.streams.poses[:, r, :3, :3],
                  axis1=-2, axis2=-1) - 1) / 2, -1, 1)))) for r in range(len(moved))])
    assert np.all(turned > 3.0)
    index = session.performer.topology.bone_index
    for r, role in enumerate(rec.streams.roles):
        mount = session.profile.tracker(role)
        expected = rec.frames[:, index[mount.bone]] @ tf.rigid_inverse(mount.bone_in_tracker)
        assert np.max(np.abs(rec.streams.poses[:, r] - expected)) < 1e-9
    # feet near the floor, head near standing height
    assert abs(np.percentile(rec.frames[:, index["foot_l"], 2, 3], 10) - 0.075) < 0.02


def test_the_performer_streams_as_a_live_source() -> None:
    with open_source("sim://child?seed=2&script=contacts&noise=none&speed=20") as source:
        assert source.poll() is None or source.poll() is not None  # never blocks
        deadline = time.monotonic() + 10.0
        frame = source.poll()
        while (frame is None or frame.time < 1.0) and time.monotonic() < deadline:
            time.sleep(0.02)
            frame = source.poll()
        assert frame is not None and frame.time >= 1.0
        assert set(frame.poses) == set(STANDARD_ROLES)
        assert all(p.valid for p in frame.poses.values())
        assert len(frame.markers) == 10 and len(frame.curls) == 10
        assert source.status.ok
    for bad, message in (("sim://ogre", "unknown performer body"),
                         ("sim://default?tempo=2", "unknown option"),
                         ("sim://default?script=calibration", "no performance"),
                         ("sim://default?noise=loud", "noise must be")):
        with pytest.raises(SourceError, match=message):
            make_source(bad)
