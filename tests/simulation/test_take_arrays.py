"""Bulk take writing gives the bytes TakeWriter gives, and reads back."""

import numpy as np
import pytest

from selfcontact_retarget.core.formats.frame import MarkerPoint, RigidPose, TrackerFrame
from selfcontact_retarget.core.formats.take import (
    TakeHeader,
    TakeWriter,
    read_take,
    write_take_arrays,
)
from selfcontact_retarget.simulation.kinematics import rotvec_matrix


def test_bulk_writing_matches_the_frame_writer(tmp_path) -> None:
    rng = np.random.default_rng(11)
    header = TakeHeader(roles=("hmd", "hand_l"), markers=("index_tip_l",), curls=("index_l",),
                        rate=90.0, metadata={"step": "jaw_chin"})
    f = 25
    poses = np.tile(np.eye(4), (f, 2, 1, 1))
    poses[:, :, :3, :3] = rotvec_matrix(rng.normal(size=(f, 2, 3)))
    poses[:, :, :3, 3] = rng.normal(size=(f, 2, 3))
    valid = rng.random((f, 2)) > 0.2
    valid[0] = True
    # an invalid pose holds the last valid matrix, as TakeWriter writes it
    for k in range(1, f):
        poses[k, ~valid[k]] = poses[k - 1, ~valid[k]]
    markers = rng.normal(size=(f, 1, 3))
    marker_valid = rng.random((f, 1)) > 0.3
    curls = rng.uniform(0, 1023, size=(f, 1))
    times = np.arange(f) / 90.0
    with TakeWriter(tmp_path / "a.take", header) as writer:
        for k in range(f):
            writer.append(TrackerFrame(
                times[k], {r: RigidPose(poses[k, i], bool(valid[k, i]))
                           for i, r in enumerate(header.roles)},
                {"index_tip_l": MarkerPoint(markers[k, 0], bool(marker_valid[k, 0]))},
                {"index_l": curls[k, 0]}))
    n = write_take_arrays(tmp_path / "b.take", header, times, poses, valid, markers,
                          marker_valid, curls)
    assert n == f
    assert (tmp_path / "a.take").read_bytes() == (tmp_path / "b.take").read_bytes()
    take = read_take(tmp_path / "b.take")
    assert np.array_equal(take.poses, poses) and take.header.metadata["step"] == "jaw_chin"
    with pytest.raises(FileExistsError):
        write_take_arrays(tmp_path / "b.take", header, times, poses)
    with pytest.raises(ValueError, match=r"poses must be \(25, 2, 4, 4\)"):
        write_take_arrays(tmp_path / "c.take", header, times, poses[:, :1])
