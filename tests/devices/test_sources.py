"""The source protocol: specs, the scheme registry, sanitising, stale marking, time, merging."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from selfcontact_retarget.core.formats.frame import MarkerPoint, RigidPose, TrackerFrame
from selfcontact_retarget.devices import sources
from selfcontact_retarget.devices.source_base import (
    BaseSource,
    SourceError,
    SourceState,
    ThreadedSource,
)
from selfcontact_retarget.devices.sources import MergedSource, merge_frames, open_source, parse_spec

from .helpers import ManualClock, random_rigid, wait_until


def test_spec_parts_and_options() -> None:
    spec = parse_spec("replay:///tmp/my%20take.take?speed=2.5&loop=1")
    assert (spec.scheme, spec.location) == ("replay", "/tmp/my take.take")
    assert spec.number("speed", 1.0) == 2.5 and spec.flag("loop") is True
    assert parse_spec("vmc://127.0.0.1:39539").host_port("x", 1) == ("127.0.0.1", 39539)
    assert parse_spec("vmc://").host_port("127.0.0.1", 39539) == ("127.0.0.1", 39539)
    assert parse_spec("serial:///dev/ttyUSB0?baud=115200&hand=r").integer("baud", 9600) == 115200
    assert parse_spec("hid://1915:eeee?map=m.json&hand=l").location == "1915:eeee"
    assert parse_spec("serial://auto?hand=l").location == "auto"


@pytest.mark.parametrize("text, fragment", [
    ("nothing", "scheme://location"),
    ("://x", "scheme://location"),
    ("bogus://x", "unknown source scheme 'bogus://'"),
    ("replay://?speed=fast", "must be a number"),
    ("replay://a.take?loop=maybe", "must be 1/0"),
    ("vmc://127.0.0.1:99999", "port must be in"),
    ("vmc://127.0.0.1:39539?color=red", "unknown option"),
    ("serial:///dev/null", "option 'hand' is required"),
    ("serial:///dev/null?hand=x", "must be one of ['l', 'r']"),
    ("hid://1915:eeee?hand=l", "needs map=PATH"),
    ("replay:///no/such/file.take", "no take file"),
])
def test_bad_specs_raise_one_clear_error(text: str, fragment: str) -> None:
    with pytest.raises(SourceError) as info:
        open_source(text)
    assert fragment in str(info.value)


def test_sim_scheme_is_registered_and_lazy() -> None:
    import importlib.util

    assert sources.SCHEMES["sim"] == "simulated"
    spec = parse_spec("sim://default?colour=red")
    if importlib.util.find_spec("selfcontact_retarget.devices.simulated") is None:
        with pytest.raises(SourceError, match="sim://"):  # not there yet: a clear message
            sources.make_source(spec)
        return
    factory = sources._factory(spec)
    assert factory.__module__ == "selfcontact_retarget.devices.simulated"
    with pytest.raises(SourceError, match="unknown option"):  # rejected before simulating
        factory(spec)


class _Pushed(BaseSource):
    """A source the test pushes frames into."""

    def push(self, frame: TrackerFrame) -> TrackerFrame:
        return self._publish(frame)


def _frame(t: float, **poses: np.ndarray) -> TrackerFrame:
    return TrackerFrame(t, {k: RigidPose(v) for k, v in poses.items()})


def test_poll_returns_newest_and_marks_stale_after_silence() -> None:
    clock = ManualClock()
    src = _Pushed("test://", clock=clock, stale_after=0.5)
    src.open()
    assert src.poll() is None
    m = random_rigid(np.random.default_rng(1), 2)
    src.push(_frame(1.0, hand_l=m[0]))
    src.push(_frame(1.1, hand_l=m[1]))
    frame = src.poll()
    assert frame is not None and not frame.stale and frame.time == pytest.approx(1.1)
    np.testing.assert_allclose(frame.poses["hand_l"].matrix, m[1])
    assert src.poll() is frame  # nothing new: the same newest frame
    clock.advance(0.6)
    stale = src.poll()
    assert stale is not None and stale.stale and not stale.poses["hand_l"].valid
    np.testing.assert_allclose(stale.poses["hand_l"].matrix, m[1])  # last pose kept
    assert src.status.state is SourceState.STALE
    assert "no data for 0.6 s" in src.status.text
    src.push(_frame(1.2, hand_l=m[0]))
    assert not src.poll().stale and src.status.ok
    src.close()
    assert src.status.state is SourceState.CLOSED


def test_bad_poses_are_rejected_and_the_last_good_one_held_invalid() -> None:
    src = _Pushed("test://")
    good = random_rigid(np.random.default_rng(2), 1)[0]
    src.push(_frame(0.0, root=good))
    nan = good.copy()
    nan[0, 3] = np.nan
    skewed = good.copy()
    skewed[:3, :3] *= 1.05  # scaled: not orthonormal
    mirrored = good.copy()
    mirrored[:3, 0] *= -1.0  # determinant -1
    inf = good.copy()
    inf[2, 2] = np.inf
    far = good.copy()
    far[1, 3] = 3e38  # finite, but no tracker is there
    for t, bad in enumerate((nan, skewed, mirrored, inf, far), start=1):
        out = src.push(_frame(float(t), root=bad))
        assert not out.poses["root"].valid
        np.testing.assert_array_equal(out.poses["root"].matrix, good)
    assert src.status.rejected == 5
    marker = TrackerFrame(9.0, markers={"index_tip_l": MarkerPoint([np.nan, 0, 0])},
                          curls={"index_l": float("nan"), "thumb_l": 0.5})
    out = src.push(marker)
    assert not out.markers["index_tip_l"].valid
    assert dict(out.curls) == {"thumb_l": 0.5}


def test_time_going_backwards_is_folded_into_a_monotonic_clock() -> None:
    src = _Pushed("test://")
    times = [src.push(TrackerFrame(t)).time for t in (10.0, 10.1, 10.2, 0.0, 0.1, 0.2, 0.15)]
    assert np.all(np.diff(times) >= 0)
    np.testing.assert_allclose(times[:6], [10.0, 10.1, 10.2, 10.2, 10.3, 10.4])
    assert src.status.time_regressions == 2


def test_world_from_source_moves_poses_and_markers() -> None:
    src = _Pushed("test://")
    rng = np.random.default_rng(3)
    world, pose = random_rigid(rng, 2)
    src.world_from_source = world
    out = src.push(TrackerFrame(0.0, {"hmd": RigidPose(pose)},
                                {"thumb_tip_r": MarkerPoint([0.1, 0.2, 0.3])}))
    np.testing.assert_allclose(out.poses["hmd"].matrix, world @ pose, atol=1e-12)
    np.testing.assert_allclose(out.markers["thumb_tip_r"].position,
                               world[:3, :3] @ [0.1, 0.2, 0.3] + world[:3, 3], atol=1e-12)


def test_listener_errors_do_not_reach_the_publisher() -> None:
    src = _Pushed("test://")
    seen: list[float] = []
    src.add_listener(lambda f: seen.append(f.time))
    src.add_listener(lambda f: 1 / 0)
    src.push(TrackerFrame(1.0))
    assert seen == [1.0]


class _Flaky(ThreadedSource):
    """A reader whose device fails to open twice, streams, then is unplugged."""

    read_timeout = 0.01
    retry_interval = 0.02

    def __init__(self) -> None:
        super().__init__("flaky://")
        self.attempts = 0
        self.plugged = threading.Event()
        self.disconnects = 0

    def _connect(self) -> None:
        self.attempts += 1
        if not self.plugged.is_set():
            raise OSError("no such device")

    def _read(self) -> None:
        if not self.plugged.is_set():
            raise OSError("device unplugged")
        self._publish(TrackerFrame(self.clock()))
        self._stop_event.wait(self.read_timeout)

    def _disconnect(self) -> None:
        self.disconnects += 1


def test_threaded_reader_survives_unplug_and_stops_on_close() -> None:
    with _Flaky() as src:
        wait_until(lambda: src.attempts >= 2)
        assert src.status.state is SourceState.DISCONNECTED
        assert "no such device" in src.status.message
        src.plugged.set()
        wait_until(lambda: src.status.state is SourceState.STREAMING)
        src.plugged.clear()
        wait_until(lambda: src.status.state is SourceState.DISCONNECTED)
        assert src.poll().stale
        src.plugged.set()
        wait_until(lambda: src.status.state is SourceState.STREAMING)
        assert src.status.reconnects == 1
        thread = src._thread
    assert thread is not None and not thread.is_alive()


def test_merge_takes_the_newest_valid_entry_per_role() -> None:
    rng = np.random.default_rng(4)
    a, b, c = random_rigid(rng, 3)
    old = TrackerFrame(1.0, {"hmd": RigidPose(a), "hand_l": RigidPose(b)},
                       curls={"index_l": 0.2}, buttons={"a_l"})
    new = TrackerFrame(2.0, {"hmd": RigidPose(c), "hand_l": RigidPose(a, valid=False)},
                       curls={"index_l": 0.7, "thumb_l": 0.1})
    merged = merge_frames([new, old])
    assert merged is not None and merged.time == 2.0 and not merged.stale
    np.testing.assert_array_equal(merged.poses["hmd"].matrix, c)
    np.testing.assert_array_equal(merged.poses["hand_l"].matrix, b)  # the valid one wins
    assert dict(merged.curls) == {"index_l": 0.7, "thumb_l": 0.1}
    assert merged.buttons == {"a_l"}
    assert merge_frames([]) is None


def test_merged_source_polls_parts_and_reports_worst_state() -> None:
    first, second = _Pushed("one://"), _Pushed("two://")
    with MergedSource([first, second]) as merged:
        assert merged.poll() is None
        first.push(_frame(1.0, hmd=np.eye(4)))
        frame = merged.poll()
        assert frame is not None and set(frame.poses) == {"hmd"}
        assert merged.poll() is frame  # nothing changed, nothing rebuilt
        second.push(TrackerFrame(1.5, curls={"index_r": 0.5}))
        frame = merged.poll()
        assert set(frame.poses) == {"hmd"} and frame.curls["index_r"] == 0.5
        assert "one://" in merged.status.text and "two://" in merged.status.text
    assert first.status.state is SourceState.CLOSED and second.status.state is SourceState.CLOSED
