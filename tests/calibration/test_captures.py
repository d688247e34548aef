"""Captures are stored as take files the moment they are taken, read back in any order, never
overwritten, and give per-frame positions in any tracker's frame."""

from __future__ import annotations

import numpy as np
import pytest

from selfcontact_retarget.calibration import captures
from selfcontact_retarget.calibration.captures import CaptureError
from selfcontact_retarget.core.formats.frame import MarkerPoint, RigidPose, TrackerFrame
from selfcontact_retarget.core.formats.take import TakeHeader, read_take
from selfcontact_retarget.core.geometry import transforms

HEADER = TakeHeader(roles=("hand_l", "hand_r"), markers=("index_tip_r",), curls=("index_l",),
                    rate=90.0)


def _random_frame(rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=4)
    return transforms.rigid_from_rotation_translation(
        transforms.matrix_from_quat_wxyz(q / np.linalg.norm(q)), rng.normal(size=3))


def _frames(rng, count=10, marker_local=(0.01, 0.02, 0.03)):
    """Frames where the right index tip sits at ``marker_local`` in the left hand's frame."""
    out = []
    for k in range(count):
        hand_l = _random_frame(rng)
        tip = transforms.transform_points(hand_l, np.array(marker_local))
        out.append(TrackerFrame(k / 90.0, {"hand_l": RigidPose(hand_l),
                                           "hand_r": RigidPose(_random_frame(rng), k % 3 != 0)},
                                {"index_tip_r": MarkerPoint(tip, k != 4)},
                                {"index_l": 0.1 * k}))
    return out


def test_store_writes_take_with_step_metadata(tmp_path):
    rng = np.random.default_rng(0)
    path = captures.store_capture(tmp_path, "wrist_top_l", HEADER, _frames(rng))
    assert path == tmp_path / "calibration" / "wrist_top_l.take"
    take = read_take(path)
    assert take.header.metadata["step"] == "wrist_top_l"
    assert len(take) == 10


def test_live_writer_has_each_frame_on_disk_before_close(tmp_path):
    rng = np.random.default_rng(1)
    writer = captures.open_capture(tmp_path, "elbow_flex_l", HEADER)
    try:
        for k, frame in enumerate(_frames(rng, 5)):
            writer.append(frame)
            assert len(read_take(writer.path)) == k + 1
    finally:
        writer.close()


def test_marker_in_tracker_and_invalid_samples_are_nan(tmp_path):
    rng = np.random.default_rng(2)
    captures.store_capture(tmp_path, "wrist_top_l", HEADER, _frames(rng))
    capture = captures.load_capture(tmp_path / "calibration" / "wrist_top_l.take")
    local = capture.marker_in_tracker("index_tip_r", "hand_l")
    valid = np.arange(10) != 4
    assert np.allclose(local[valid], [0.01, 0.02, 0.03], atol=1e-12)
    assert np.isnan(local[4]).all()
    hand_r = capture.world_from_tracker("hand_r")
    assert np.isnan(hand_r[[0, 3, 6, 9]]).all()
    assert np.isfinite(hand_r[[1, 2, 4]]).all()
    assert np.allclose(capture.curl_values("index_l"), 0.1 * np.arange(10))
    relative = capture.tracker_in_tracker("hand_r", "hand_l")
    assert np.allclose(relative[1], transforms.rigid_inverse(capture.world_from_tracker("hand_l")
                                                             [1]) @ hand_r[1])


def test_missing_channels_named(tmp_path):
    rng = np.random.default_rng(3)
    captures.store_capture(tmp_path, "wrist_top_l", HEADER, _frames(rng, 3))
    capture = captures.load_capture(captures.capture_path(tmp_path, "wrist_top_l"))
    with pytest.raises(CaptureError, match="capture 'wrist_top_l' has no tracker 'foot_l'"):
        capture.world_from_tracker("foot_l")
    with pytest.raises(CaptureError, match="has no marker 'thumb_tip_l'"):
        capture.marker_world("thumb_tip_l")


def test_retake_keeps_the_earlier_capture(tmp_path):
    rng = np.random.default_rng(4)
    captures.store_capture(tmp_path, "skull_top", HEADER, _frames(rng, 3))
    captures.store_capture(tmp_path, "skull_top", HEADER, _frames(rng, 7))
    captures.store_capture(tmp_path, "skull_top", HEADER, _frames(rng, 5))
    assert len(read_take(captures.capture_path(tmp_path, "skull_top"))) == 5
    old = tmp_path / "calibration" / "superseded"
    assert len(read_take(old / "skull_top.1.take")) == 3
    assert len(read_take(old / "skull_top.2.take")) == 7
    loaded = captures.load_session_captures(tmp_path)
    assert set(loaded.captures) == {"skull_top"}  # superseded captures are not computed
    assert len(loaded.captures["skull_top"]) == 5


def test_session_loads_in_any_order_and_lists_unreadable(tmp_path):
    rng = np.random.default_rng(5)
    names = ["jaw_chin", "palms_together", "ankle_inner_l", "elbow_flex_r"]
    for name in names:
        captures.store_capture(tmp_path, name, HEADER, _frames(rng, 4))
    (tmp_path / "calibration" / "broken.take").write_bytes(b"not a take")
    loaded = captures.load_session_captures(tmp_path)
    assert set(loaded.captures) == set(names)
    assert "broken.take" in loaded.unreadable
    assert "capture 'broken'" in loaded.unreadable["broken.take"]
    assert "jaw_chin" in loaded and loaded.get("knee_flex_l") is None


def test_renamed_capture_refused(tmp_path):
    rng = np.random.default_rng(6)
    path = captures.store_capture(tmp_path, "jaw_chin", HEADER, _frames(rng, 4))
    path.rename(path.with_name("jaw_ear_l.take"))
    loaded = captures.load_session_captures(tmp_path)
    assert not loaded.captures
    assert "holds step 'jaw_chin'" in loaded.unreadable["jaw_ear_l.take"]


def test_no_calibration_folder(tmp_path):
    with pytest.raises(CaptureError, match="has no 'calibration' folder"):
        captures.load_session_captures(tmp_path)


def test_bad_step_name_refused(tmp_path):
    with pytest.raises(CaptureError, match="letters, digits and '_'"):
        captures.capture_path(tmp_path, "../escape")
