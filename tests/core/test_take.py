"""Take files: exact round trip, truncation at every byte of the last record, corruption."""

import logging
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from selfcontact_retarget.core.formats.frame import (
    MarkerPoint,
    RigidPose,
    TrackerFrame,
    pose_problem,
)
from selfcontact_retarget.core.formats.take import (
    TakeError,
    TakeHeader,
    TakeWriter,
    read_take,
    read_take_header,
    write_take,
)

HEADER = TakeHeader(roles=("hmd", "hand_l", "hand_r"), markers=("index_tip_l",),
                    curls=("index_l", "thumb_l"), splays=("index_l",), buttons=("a", "trigger"),
                    rate=90.0, metadata={"performer": "ada", "script": "contacts"})


def make_frames(n: int, seed: int = 5) -> list[TrackerFrame]:
    rng = np.random.default_rng(seed)
    rotations = Rotation.random(n * 3, random_state=seed).as_matrix().reshape(n, 3, 3, 3)
    frames = []
    for i in range(n):
        poses = {}
        for r, role in enumerate(HEADER.roles):
            m = np.eye(4)
            m[:3, :3] = rotations[i, r]
            m[:3, 3] = rng.normal(size=3)
            poses[role] = RigidPose(m, valid=not (role == "hand_r" and i % 4 == 3))
        markers = {"index_tip_l": MarkerPoint(rng.normal(size=3), valid=i % 5 != 0)}
        curls = {"index_l": float(rng.uniform(0, 1023))}
        if i % 2:
            curls["thumb_l"] = 12.5
        frames.append(TrackerFrame(i / 90.0, poses, markers, curls, {"index_l": 0.1 * i},
                                   frozenset({"trigger"} if i % 3 == 0 else ())))
    return frames


def assert_same(take, frames: list[TrackerFrame]) -> None:
    assert len(take) == len(frames)
    for i, expected in enumerate(frames):
        got = take.frame(i)
        assert got.time == expected.time
        for role, pose in expected.poses.items():
            assert got.poses[role].valid == pose.valid
            if pose.valid:
                np.testing.assert_array_equal(got.poses[role].matrix, pose.matrix)
        assert got.markers["index_tip_l"].valid == expected.markers["index_tip_l"].valid
        np.testing.assert_array_equal(got.markers["index_tip_l"].position,
                                      expected.markers["index_tip_l"].position)
        assert dict(got.curls) == dict(expected.curls)
        assert dict(got.splays) == dict(expected.splays)
        assert got.buttons == expected.buttons


def test_round_trip_exact_and_arrays(tmp_path: Path) -> None:
    frames = make_frames(40)
    path = tmp_path / "a.take"
    assert write_take(path, HEADER, frames) == 40
    take = read_take(path)
    assert not take.problems
    assert_same(take, frames)
    assert take.poses.shape == (40, 3, 4, 4)
    assert take.curls.shape == (40, 2) and np.isnan(take.curls[0, 1])
    assert take.duration == pytest.approx(39 / 90.0)
    header = read_take_header(path)
    assert header.roles == HEADER.roles and header.metadata["performer"] == "ada"
    # an invalid pose holds the last valid matrix
    np.testing.assert_array_equal(take.poses[3, 2], take.poses[2, 2])


def test_every_cut_inside_the_last_record_recovers_the_rest(tmp_path: Path) -> None:
    frames = make_frames(6)
    path = tmp_path / "full.take"
    write_take(path, HEADER, frames)
    data = path.read_bytes()
    record = HEADER.record_dtype().itemsize
    cut_path = tmp_path / "cut.take"
    for cut in range(len(data) - record + 1, len(data)):
        cut_path.write_bytes(data[:cut])
        take = read_take(cut_path)
        assert len(take) == 5
        assert take.truncated and "truncated" in take.problems[0]
        assert_same(take, frames[:5])


def test_corrupt_record_is_dropped_and_reported(tmp_path: Path) -> None:
    frames = make_frames(10)
    path = tmp_path / "c.take"
    write_take(path, HEADER, frames)
    data = bytearray(path.read_bytes())
    record = HEADER.record_dtype().itemsize
    data[len(data) - 4 * record + 20] ^= 0xFF  # inside record 6
    path.write_bytes(bytes(data))
    take = read_take(path)
    assert len(take) == 9 and "corrupt" in take.problems[0] and "record 6" in take.problems[0]
    np.testing.assert_array_equal(take.times, [f.time for k, f in enumerate(frames) if k != 6])


def test_not_a_take_and_bad_header(tmp_path: Path) -> None:
    path = tmp_path / "x.take"
    path.write_bytes(b"hello world, not a take")
    with pytest.raises(TakeError, match="not a take file"):
        read_take(path)
    write_take(tmp_path / "ok.take", HEADER, [])
    data = (tmp_path / "ok.take").read_bytes()
    path.write_bytes(data[:30])
    with pytest.raises(TakeError, match="ends inside the take header"):
        read_take(path)
    broken = bytearray(data)
    broken[20] ^= 0x01
    path.write_bytes(bytes(broken))
    with pytest.raises(TakeError, match="corrupt"):
        read_take(path)


def test_writer_never_overwrites_and_flushes(tmp_path: Path) -> None:
    path = tmp_path / "w.take"
    frames = make_frames(3)
    with TakeWriter(path, HEADER) as writer:
        writer.append(frames[0])
        # flushed: another reader sees the record before close
        assert len(read_take(path)) == 1
        writer.append(frames[1])
    with pytest.raises(FileExistsError, match="never overwritten"):
        TakeWriter(path, HEADER)


def test_unknown_channels_are_dropped_not_fatal(tmp_path: Path, caplog) -> None:
    caplog.set_level(logging.WARNING, logger="selfcontact_retarget.core.formats.take")
    path = tmp_path / "u.take"
    frame = TrackerFrame(0.0, {"foot_l": RigidPose(np.eye(4))}, {}, {"pinky_r": 3.0}, {},
                         frozenset({"menu"}))
    with TakeWriter(path, HEADER) as writer:
        writer.append(frame)
        writer.append(frame)
    take = read_take(path)
    assert len(take) == 1 + 1 and not take.pose_valid.any()
    assert sum("not in the header" in r.message for r in caplog.records) == 3


def test_header_validation() -> None:
    with pytest.raises(ValueError, match="unique"):
        TakeHeader(roles=("hmd", "hmd"))
    with pytest.raises(ValueError, match="rate"):
        TakeHeader(roles=("hmd",), rate=0)


def test_pose_problem() -> None:
    assert pose_problem(np.eye(4)) is None
    m = np.eye(4)
    m[0, 0] = np.nan
    assert "NaN" in pose_problem(m)
    m = np.eye(4)
    m[:3, :3] *= 2
    assert "orthonormal" in pose_problem(m)
    assert "shape" in pose_problem(np.eye(3))
