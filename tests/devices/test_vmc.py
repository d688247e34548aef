"""VMC through real UDP on loopback from a test sender."""

from __future__ import annotations

import json
import math
import socket
import time

import numpy as np
import pytest

from selfcontact_retarget.devices import osc
from selfcontact_retarget.devices.axes import blender_from_unity_pose, unity_pose_from_blender
from selfcontact_retarget.devices.source_base import SourceState
from selfcontact_retarget.devices.sources import open_source

from .helpers import random_rigid, wait_until


class Sender:
    def __init__(self, port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.port = port

    def send(self, payload: bytes) -> None:
        self.sock.sendto(payload, ("127.0.0.1", self.port))

    def close(self) -> None:
        self.sock.close()


def _poses(source) -> dict:
    frame = source.poll()
    return {} if frame is None else dict(frame.poses)


def _pose_message(address: str, serial: str, frame: np.ndarray) -> bytes:
    p, q = unity_pose_from_blender(frame)
    return osc.encode_message(address, [serial, *map(float, p[0]), *map(float, q[0])])


@pytest.fixture
def vmc():
    source = open_source("vmc://127.0.0.1:0?stale=0.3")
    wait_until(lambda: source.bound_port)
    sender = Sender(source.bound_port)
    yield source, sender
    sender.close()
    source.close()


def test_unity_axes_become_blender_axes() -> None:
    # Unity: the performer faces +Z with +Y up. A quarter turn about Unity's up takes forward to
    # the performer's right; in Blender forward is -Y and right is -X.
    s = math.sqrt(0.5)
    m = blender_from_unity_pose([[1.0, 2.0, 3.0]], [[0.0, s, 0.0, s]])[0]
    np.testing.assert_allclose(m[:3, 3], [-1.0, -3.0, 2.0])
    np.testing.assert_allclose(m[:3, :3] @ [0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(m[:3, :3] @ [0.0, 0.0, 1.0], [0.0, 0.0, 1.0], atol=1e-12)
    assert np.isclose(np.linalg.det(m[:3, :3]), 1.0)
    bad = blender_from_unity_pose([[0.0, 0.0, 0.0]], [[0.0, 0.0, 0.0, 2.0]])
    assert np.all(np.isnan(bad))


def test_trackers_hmd_and_fingers_over_udp(vmc, tmp_path) -> None:
    source, sender = vmc
    rng = np.random.default_rng(7)
    hand, hmd, root = random_rigid(rng, 3)
    s45 = math.sin(math.radians(22.5))  # a 45-degree turn: half angle 22.5
    c45 = math.cos(math.radians(22.5))
    fingers = [osc.encode_message("/VMC/Ext/Bone/Pos",
                                  [f"LeftIndex{j}", 0.0, 0.0, 0.0, s45, 0.0, 0.0, c45])
               for j in ("Proximal", "Intermediate", "Distal")]
    packet = osc.encode_bundle([
        _pose_message("/VMC/Ext/Tra/Pos", "hand_l", hand),
        _pose_message("/VMC/Ext/Hmd/Pos", "HMD-0001", hmd),
        _pose_message("/VMC/Ext/Tra/Pos", "LHR-ROOT", root),
        osc.encode_message("/VMC/Ext/T", [12.5]),
        osc.encode_message("/VMC/Ext/Blend/Val", ["Joy", 1.0]),
        osc.encode_bundle(fingers),
    ])
    sender.send(packet)
    frame = wait_until(source.poll)
    # The role map is not given: the root tracker is not assigned, only listed.
    assert set(frame.poses) == {"hand_l", "hmd"}
    np.testing.assert_allclose(frame.poses["hand_l"].matrix, hand, atol=1e-6)
    np.testing.assert_allclose(frame.poses["hmd"].matrix, hmd, atol=1e-6)
    assert frame.curls["index_l"] == pytest.approx(0.5, abs=1e-6)  # 45 of 90 degrees per joint
    devices = {d.serial: d for d in source.devices}
    assert devices["LHR-ROOT"].role is None
    np.testing.assert_allclose(devices["LHR-ROOT"].position, root[:3, 3], atol=1e-6)
    assert source.status.malformed == 0


def test_role_map_assigns_serials(tmp_path) -> None:
    roles = tmp_path / "roles.json"
    roles.write_text(json.dumps({"format": "selfcontact_retarget.roles", "version": 1,
                                 "roles": {"LHR-ROOT": "root"}}))
    with open_source(f"vmc://127.0.0.1:0?roles={roles}") as source:
        wait_until(lambda: source.bound_port)
        sender = Sender(source.bound_port)
        sender.send(_pose_message("/VMC/Ext/Tra/Pos", "LHR-ROOT", np.eye(4)))
        frame = wait_until(source.poll)
        sender.close()
    assert set(frame.poses) == {"root"}


def test_malformed_packets_are_counted_and_skipped(vmc) -> None:
    source, sender = vmc
    good = _pose_message("/VMC/Ext/Tra/Pos", "foot_r", np.eye(4))
    bad_args = osc.encode_message("/VMC/Ext/Tra/Pos", ["foot_l", 1.0, 2.0])
    nan_pose = osc.encode_message("/VMC/Ext/Tra/Pos", ["foot_l", *([float("nan")] * 7)])
    for payload in (b"garbage!", b"#bundle\0\0\0\0\0\0\0\0\1\0\0\0\x40", bad_args, nan_pose,
                    good[:-4]):
        sender.send(payload)
    sender.send(good)
    wait_until(lambda: source.status.received >= 6)
    wait_until(lambda: "foot_r" in _poses(source))
    status = source.status
    assert status.malformed == 4  # garbage, broken bundle, short args, truncated packet
    assert status.rejected >= 1  # the NaN pose
    frame = source.poll()
    assert frame.poses["foot_r"].valid
    assert "foot_l" not in frame.poses or not frame.poses["foot_l"].valid


def test_sender_going_quiet_marks_frames_stale_then_recovers(vmc) -> None:
    source, sender = vmc
    sender.send(_pose_message("/VMC/Ext/Tra/Pos", "hand_r", np.eye(4)))
    wait_until(source.poll)
    wait_until(lambda: source.poll().stale, timeout=2.0)
    assert source.status.state is SourceState.STALE
    assert not source.poll().poses["hand_r"].valid
    sender.send(_pose_message("/VMC/Ext/Tra/Pos", "hand_r", np.eye(4)))
    wait_until(lambda: not source.poll().stale)
    assert source.poll().poses["hand_r"].valid


def test_one_device_going_quiet_is_invalid_while_others_stream(vmc) -> None:
    source, sender = vmc
    sender.send(_pose_message("/VMC/Ext/Tra/Pos", "hand_l", np.eye(4)))
    wait_until(lambda: "hand_l" in _poses(source))
    for _ in range(100):
        sender.send(_pose_message("/VMC/Ext/Tra/Pos", "hand_r", np.eye(4)))
        frame = source.poll()
        if frame is not None and not frame.poses["hand_l"].valid:
            break
        time.sleep(0.01)
    frame = source.poll()
    assert frame.poses["hand_r"].valid and not frame.poses["hand_l"].valid
    assert not frame.stale


def test_binding_loopback_is_the_default() -> None:
    from selfcontact_retarget.devices.sources import make_source

    source = make_source("vmc://")
    assert (source.host, source.port) == ("127.0.0.1", 39539)


def test_a_sender_inventing_names_cannot_grow_memory() -> None:
    from selfcontact_retarget.devices.vmc import MAX_UNASSIGNED, VmcSource

    source = VmcSource("vmc://fuzz")
    for i in range(MAX_UNASSIGNED + 10):
        source.feed(_pose_message("/VMC/Ext/Tra/Pos", f"LHR-{i}", np.eye(4)), 1.0)
    serials = [d.serial for d in source.devices]
    assert len(serials) == MAX_UNASSIGNED  # the ten heard first gave way
    assert serials[0] == "LHR-10" and serials[-1] == f"LHR-{MAX_UNASSIGNED + 9}"


def test_a_busy_port_is_reported_and_taken_once_free() -> None:
    blocker = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    blocker.bind(("127.0.0.1", 0))
    port = blocker.getsockname()[1]
    with open_source(f"vmc://127.0.0.1:{port}") as source:
        wait_until(lambda: source.status.state is SourceState.DISCONNECTED)
        assert f"cannot listen on udp 127.0.0.1:{port}" in source.status.message
        blocker.close()
        freed = time.monotonic()
        wait_until(lambda: source.status.state is SourceState.WAITING)
        assert time.monotonic() - freed < 1.0
