"""Replay of take files in real time (speed, loop, end) and recording any source to a take."""

from __future__ import annotations

import numpy as np
import pytest

from selfcontact_retarget.core.formats.frame import MarkerPoint, RigidPose, TrackerFrame
from selfcontact_retarget.core.formats.take import TakeHeader, read_take, write_take
from selfcontact_retarget.devices.recorder import Recorder, default_header
from selfcontact_retarget.devices.source_base import SourceState
from selfcontact_retarget.devices.sources import make_source, open_source

from .helpers import random_rigid, wait_until

RATE = 50.0


@pytest.fixture
def take_path(tmp_path):
    rng = np.random.default_rng(5)
    n = 20
    poses = random_rigid(rng, n)
    frames = [TrackerFrame(3.0 + i / RATE, {"hand_r": RigidPose(poses[i], valid=i % 7 != 3)},
                           {"index_tip_r": MarkerPoint(poses[i][:3, 3])},
                           curls={"index_r": i / n}, buttons={"a_r"} if i % 2 else set())
              for i in range(n)]
    path = tmp_path / "clip.take"
    header = TakeHeader(roles=("hand_r",), markers=("index_tip_r",), curls=("index_r",),
                        buttons=("a_r",), rate=RATE)
    write_take(path, header, frames)
    return path


def test_replay_plays_every_frame_in_order_then_ends(take_path) -> None:
    take = read_take(take_path)
    seen: list[TrackerFrame] = []
    source = make_source(f"replay://{take_path}?speed=4")
    source.add_listener(seen.append)
    with source:
        wait_until(lambda: source.status.state is SourceState.ENDED)
        last = source.poll()
        assert "20 frames played" in source.status.text
    assert [f.time for f in seen] == pytest.approx(list(take.times))
    for frame, i in zip(seen, range(len(take)), strict=True):
        np.testing.assert_array_equal(frame.poses["hand_r"].matrix, take.poses[i, 0])
        assert frame.poses["hand_r"].valid == bool(take.pose_valid[i, 0])
        assert frame.curls["index_r"] == take.curls[i, 0]
    assert last.stale and last.time == pytest.approx(take.times[-1])


def test_replay_keeps_real_time_at_its_speed(take_path) -> None:
    take = read_take(take_path)
    arrivals: list[tuple[float, float]] = []
    source = make_source(f"replay://{take_path}?speed=2")
    source.add_listener(lambda f: arrivals.append((source.clock(), f.time)))
    with source:
        wait_until(lambda: source.status.state is SourceState.ENDED)
    wall = np.array([a for a, _ in arrivals])
    # 19 intervals of 20 ms at double speed: 0.19 s of wall time (loose upper bound for a
    # loaded machine; the lower bound is what real-time pacing guarantees)
    assert wall[-1] - wall[0] >= (take.times[-1] - take.times[0]) / 2 - 0.02
    assert wall[-1] - wall[0] < 2.0


def test_looping_replay_keeps_time_moving_forward(take_path) -> None:
    seen: list[float] = []
    source = make_source(f"replay://{take_path}?speed=8&loop=1")
    source.add_listener(lambda f: seen.append(f.time))
    with source:
        wait_until(lambda: len(seen) > 45)
        assert source.status.state is SourceState.STREAMING
    assert np.all(np.diff(seen) > 0)
    # the second lap starts one frame interval after the first lap's last frame
    assert seen[20] == pytest.approx(seen[19] + 1 / RATE)


def test_recorder_writes_every_published_frame(take_path, tmp_path) -> None:
    out = tmp_path / "recorded.take"
    source = make_source(f"replay://{take_path}?speed=8")
    with Recorder(source, out) as recorder:
        source.open()
        wait_until(lambda: source.status.state is SourceState.ENDED)
    source.close()
    assert recorder.written == 20 and recorder.dropped == 0
    original, copy = read_take(take_path), read_take(out)
    assert copy.header.metadata["source"] == source.spec
    np.testing.assert_allclose(copy.times, original.times)
    r = copy.role_index("hand_r")
    valid = original.pose_valid[:, 0]
    np.testing.assert_array_equal(copy.pose_valid[:, r], valid)
    np.testing.assert_array_equal(copy.poses[valid, r], original.poses[valid, 0])
    c = copy.header.curls.index("index_r")
    np.testing.assert_array_equal(copy.curls[:, c], original.curls[:, 0])
    b = copy.header.buttons.index("a_r")
    np.testing.assert_array_equal((copy.buttons >> np.uint64(b)) & np.uint64(1),
                                  original.buttons & np.uint64(1))


def test_recorder_never_overwrites(take_path) -> None:
    source = open_source(f"replay://{take_path}")
    try:
        with pytest.raises(FileExistsError, match="never overwritten"):
            Recorder(source, take_path)
    finally:
        source.close()


def test_default_header_covers_every_channel() -> None:
    header = default_header()
    assert "hand_l" in header.roles and "index_tip_l" in header.markers
    assert "index_l" in header.curls and "trigger_r" in header.buttons


def test_recording_a_merged_source_writes_each_merged_frame(take_path, tmp_path) -> None:
    from selfcontact_retarget.devices.sources import MergedSource

    out = tmp_path / "merged.take"
    replay = make_source(f"replay://{take_path}?speed=8")
    merged = MergedSource([replay])
    with Recorder(merged, out) as recorder:
        merged.open()
        wait_until(lambda: (merged.poll(), replay.status.state is SourceState.ENDED)[1])
        merged.close()
    copy = read_take(out)
    assert recorder.written == len(copy) >= 1
    assert np.all(np.diff(copy.times) > 0)  # each merged frame once, stale repeats left out
