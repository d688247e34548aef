"""Faults of the device layer found by fault injection: replays of takes whose times go back,
a recorder on a full disk, VMC under overload and flooded with invented names, a clock that
jumps back, a HID glove that flaps while it is plugged back in, the tail of an over-long glove
line, and frames published before a recorder listens."""

from __future__ import annotations

import errno
import logging
import socket
import threading
import time

import numpy as np
import pytest

import selfcontact_retarget.core.formats.take as take_module
from selfcontact_retarget.core.formats.frame import RigidPose, TrackerFrame
from selfcontact_retarget.core.formats.take import TakeHeader, read_take, write_take
from selfcontact_retarget.devices import osc
from selfcontact_retarget.devices.axes import unity_pose_from_blender
from selfcontact_retarget.devices.hid_glove import HidGloveSource, report_map_from_json
from selfcontact_retarget.devices.recorder import Recorder
from selfcontact_retarget.devices.roles import RoleMap
from selfcontact_retarget.devices.serial_glove import LineSplitter, SerialGloveSource
from selfcontact_retarget.devices.source_base import (
    JOIN_TIMEOUT,
    BaseSource,
    SourceError,
    SourceState,
)
from selfcontact_retarget.devices.sources import make_source
from selfcontact_retarget.devices.vmc import MAX_UNASSIGNED, VmcSource

from .helpers import ManualClock, random_rigid, wait_until
from .test_hid_glove import MAP, FakeBus, FakeHid, report


def _take(path, times, rate=50.0) -> None:
    rng = np.random.default_rng(11)
    poses = random_rigid(rng, len(times))
    header = TakeHeader(roles=("hand_r",), curls=("index_r",), rate=rate)
    write_take(path, header, [TrackerFrame(float(t), {"hand_r": RigidPose(poses[i])},
                                           curls={"index_r": i / len(times)})
                              for i, t in enumerate(times)])


# --------------------------------------------------------------------------- 5: replay loops


def test_replay_refuses_a_take_whose_times_go_back(tmp_path) -> None:
    path = tmp_path / "back.take"
    _take(path, [5.0, 4.0, 3.0, 2.0])
    with pytest.raises(SourceError, match=r"go back at frame 1 .*never decrease"):
        make_source(f"replay://{path}?loop=1")


def test_looping_replay_of_one_instant_stays_bounded_and_closes(tmp_path) -> None:
    # every frame at the same time and an absurd rate: a lap of (almost) no time
    path = tmp_path / "instant.take"
    _take(path, [1.0] * 50, rate=1e9)
    seen: list[float] = []
    source = make_source(f"replay://{path}?loop=1&speed=1000")
    source.add_listener(lambda f: seen.append(f.time))
    source.open()
    time.sleep(0.2)
    start = time.monotonic()
    source.close()
    assert time.monotonic() - start < JOIN_TIMEOUT
    thread = source._thread
    assert thread is None
    assert len(seen) > 0 and np.all(np.diff(seen) >= 0)
    # at most one bounded batch a millisecond, never an unbounded catch-up
    assert len(seen) <= 256 * 1000


def test_replay_with_repeated_times_plays_them_together(tmp_path) -> None:
    path = tmp_path / "repeat.take"
    _take(path, [0.0, 0.02, 0.02, 0.04])
    seen: list[float] = []
    source = make_source(f"replay://{path}?speed=4")
    source.add_listener(lambda f: seen.append(f.time))
    with source:
        wait_until(lambda: source.status.state is SourceState.ENDED)
    assert seen == pytest.approx([0.0, 0.02, 0.02, 0.04])


# ------------------------------------------------------------------------ 6: recorder, full disk


class _FullDisk:
    """A take file on a disk that fills up: after the header, ``room`` more bytes fit; the
    write that overflows puts what fits on disk and fails with ENOSPC, as does every flush
    after it."""

    def __init__(self, path, room: int) -> None:
        self._file = open(path, "xb")  # noqa: SIM115
        self.room = room
        self.armed = False
        self.full = False

    def write(self, data: bytes) -> int:
        if self.armed:
            if len(data) > self.room:
                self._file.write(data[: self.room])
                self._file.flush()
                self.room = 0
                self.full = True
                raise OSError(errno.ENOSPC, "No space left on device")
            self.room -= len(data)
        return self._file.write(data)

    def flush(self) -> None:
        if self.full:
            raise OSError(errno.ENOSPC, "No space left on device")
        self._file.flush()
        self.armed = True  # the header is out

    def fileno(self) -> int:
        return self._file.fileno()

    def close(self) -> None:
        self._file.close()

    @property
    def closed(self) -> bool:
        return self._file.closed


def test_recorder_on_a_full_disk_keeps_what_it_wrote_closes_and_says_so(tmp_path,
                                                                        monkeypatch) -> None:
    source_path = tmp_path / "clip.take"
    _take(source_path, [3.0 + i / 50 for i in range(20)])
    record = take_module.TakeHeader(roles=("hand_r",), curls=("index_r",)).record_dtype()
    files: list[_FullDisk] = []

    def full_disk_open(path, mode="r", *args, **kwargs):
        assert mode == "xb"
        files.append(_FullDisk(path, room=5 * record.itemsize + record.itemsize // 2))
        return files[-1]

    escaped: list[BaseException] = []
    monkeypatch.setattr(threading, "excepthook", lambda args: escaped.append(args.exc_value))
    monkeypatch.setattr(take_module, "open", full_disk_open, raising=False)
    out = tmp_path / "recorded.take"
    source = make_source(f"replay://{source_path}?speed=8")
    header = TakeHeader(roles=("hand_r",), curls=("index_r",))
    with Recorder(source, out, header) as recorder, source:
        wait_until(lambda: source.status.state is SourceState.ENDED)
    monkeypatch.undo()
    assert not escaped
    assert files and files[0].closed
    assert recorder.failed and "No space left" in recorder.error
    assert recorder.written == 5 and recorder.failed_frames == 20 - 6
    problems = source.status.problems
    assert len(problems) == 1 and "recording" in problems[0] and "failed" in problems[0]
    assert "failed" in source.status.text
    kept = read_take(out)
    assert len(kept) == 5 and "truncated" in kept.problems[0]
    np.testing.assert_allclose(kept.times, read_take(source_path).times[:5])


# ------------------------------------------------------------------------- 11, 12: VMC


def _hmd_at(x: float) -> bytes:
    frame = np.eye(4)
    frame[0, 3] = x
    p, q = unity_pose_from_blender(frame)
    return osc.encode_message("/VMC/Ext/Hmd/Pos", ["HMD", *map(float, p[0]), *map(float, q[0])])


def test_vmc_overload_drains_the_socket_and_publishes_the_newest_packet() -> None:
    source = VmcSource("vmc://127.0.0.1:0", "127.0.0.1", 0)
    source._connect()  # the reader's steps, driven by hand
    try:
        port = source.bound_port
        sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        for i in range(600):
            sender.sendto(_hmd_at(i / 1000), ("127.0.0.1", port))
        sender.close()
        seen: list[TrackerFrame] = []
        source.add_listener(seen.append)
        source._read()
        queued = source.status.received
        assert queued > 300  # more than one old read took off the socket
        assert len(seen) == 1
        assert seen[0].poses["hmd"].matrix[0, 3] == pytest.approx((queued - 1) / 1000,
                                                                  abs=1e-6)
        # older packets are drained, not parsed: only what fits the parse budget is
        assert queued - 100 <= source.superseded < queued
    finally:
        source._disconnect()


def test_invented_vmc_names_cannot_lock_a_real_tracker_out() -> None:
    source = VmcSource("vmc://fuzz", role_map=RoleMap({"LHR-REAL": "hand_l"}))
    pose = _pose_message_for(np.eye(4))
    for i in range(5 * MAX_UNASSIGNED):
        source.feed(osc.encode_message("/VMC/Ext/Tra/Pos", [f"fake-{i}", *pose]), 1.0)
    source.feed(osc.encode_message("/VMC/Ext/Tra/Pos", ["hand_r", *pose]), 1.0)
    source.feed(osc.encode_message("/VMC/Ext/Tra/Pos", ["LHR-REAL", *pose]), 1.0)
    for i in range(5 * MAX_UNASSIGNED):  # more flooding after they came
        source.feed(osc.encode_message("/VMC/Ext/Tra/Pos", [f"more-{i}", *pose]), 1.0)
    frame = source.state.frame(1.0, 0.5)
    assert frame.poses["hand_r"].valid and frame.poses["hand_l"].valid
    assert len(source.state.raw) == MAX_UNASSIGNED + 2
    assert source.status.malformed == 0
    # the unassigned table keeps the most recently heard
    assert ("tracker", f"more-{5 * MAX_UNASSIGNED - 1}") in source.state.raw


def _pose_message_for(frame: np.ndarray) -> list[float]:
    p, q = unity_pose_from_blender(frame)
    return [*map(float, p[0]), *map(float, q[0])]


# ----------------------------------------------------------------------- 13: clock jumps back


class _Pushed(BaseSource):
    def push(self, frame: TrackerFrame) -> TrackerFrame:
        return self._publish(frame)


def test_a_clock_jumping_back_still_shows_the_silence() -> None:
    clock = ManualClock(1000.0)
    source = _Pushed("test://", clock=clock, stale_after=0.2)
    source.open()
    source._set_state(SourceState.STREAMING)
    source.push(TrackerFrame(1.0, {"hmd": RigidPose(np.eye(4))}))
    assert source.status.state is SourceState.STREAMING
    clock.now = 400.0  # set back ten minutes, and the sender says nothing more
    time.sleep(0.3)
    status = source.status
    assert status.state is SourceState.STALE and status.age >= 0.2
    assert source.poll().stale


def test_a_vmc_device_heard_after_the_clock_is_not_fresh() -> None:
    source = VmcSource("vmc://fuzz")
    source.feed(osc.encode_message("/VMC/Ext/Tra/Pos", ["hand_r", *_pose_message_for(np.eye(4))]),
                1000.0)
    assert source.state.frame(1000.1, 0.5).poses["hand_r"].valid
    assert not source.state.frame(400.0, 0.5).poses["hand_r"].valid


# --------------------------------------------------------------------- 14: the small ones


class _LingeringHid(FakeHid):
    """A glove that was unplugged: its node lingers, so opening it works ``bus.linger``
    more times while every read fails, before it is really back."""

    def open(self, vendor_id: int, product_id: int) -> None:
        if self.bus.linger > 0:
            self.bus.linger -= 1
            self.bus.failing = True
            self.opened = (vendor_id, product_id)
            return
        self.bus.failing = False
        super().open(vendor_id, product_id)

    def read(self, max_length: int, timeout_ms: int = 0) -> list[int]:
        if self.bus.failing:
            raise OSError("read error")
        return super().read(max_length, timeout_ms)


def test_one_hid_unplug_counts_as_one_reconnect() -> None:
    bus = FakeBus()
    bus.linger = 0
    bus.failing = False
    source = HidGloveSource("hid://test", report_map_from_json(MAP), "l",
                            device_factory=lambda: _LingeringHid(bus))
    with source:
        bus.reports.put(report([10] * 5))
        wait_until(lambda: not source.poll().stale if source.poll() else False)
        bus.linger = 3
        bus.failing = True  # unplugged: the open device's reads fail
        wait_until(lambda: bus.linger == 0)

        def streaming():
            bus.reports.put(report([20] * 5))
            frame = source.poll()
            return frame is not None and not frame.stale and frame.curls["thumb_l"] > 0.004

        wait_until(streaming, interval=0.01)
        assert source.status.reconnects == 1


def test_the_tail_of_an_over_long_glove_line_is_no_sample() -> None:
    splitter = LineSplitter()
    assert splitter.feed(b"A1" * 200) == [] and splitter.overflows == 1
    assert splitter.feed(b"A4000B4000C4000D4000E4000\nA100B200C300D400E500\n") == \
        [b"A100B200C300D400E500"]
    assert splitter.feed(b"A" * 100) == [] and splitter.overflows == 1  # ordinary again
    source = SerialGloveSource("serial://fuzz", "/dev/null", "r", bits=10)
    source.process(b"A9" * 200)
    source.process(b"A1023B1023C1023D1023E1023\nA0B0C0D0E0\n")
    assert source.poll().curls["index_r"] == 0.0
    assert source.status.received == 1


class _ReadyAtOpen(BaseSource):
    """A device with a frame ready the moment it opens (published on the opening thread)."""

    def _start(self) -> None:
        self._publish(TrackerFrame(1.0, {"hmd": RigidPose(np.eye(4))}))


def test_a_recorder_made_before_the_source_opens_records_its_first_frame(tmp_path) -> None:
    source = _ReadyAtOpen("test://ready")
    with Recorder(source, tmp_path / "all.take") as recorder, source:
        source._publish(TrackerFrame(2.0, {"hmd": RigidPose(np.eye(4))}))
    assert recorder.written == 2 == source.status.frames


def test_a_recorder_made_after_the_source_opened_says_what_it_missed(tmp_path, caplog) -> None:
    source = _ReadyAtOpen("test://ready")
    source.open()
    with caplog.at_level(logging.WARNING), Recorder(source, tmp_path / "late.take") as recorder:
        pass
    source.close()
    assert recorder.written == 0
    assert "1 frame(s) went out before the recorder listened" in caplog.text


def test_a_live_session_records_from_the_first_frame(tmp_path) -> None:
    from selfcontact_retarget.production.live import LiveSession

    class _Solver:
        def reset(self) -> None:
            pass

    source = _ReadyAtOpen("test://ready")
    session = LiveSession(_Solver(), source, lambda quats, root: None,
                          record_take=tmp_path / "live.take")
    session.start()
    session.stop()
    assert read_take(tmp_path / "live.take").times.tolist() == [1.0]
