"""OpenVR: the absent package and absent runtime give a clear status, never a crash; with a
runtime (faked here, it needs SteamVR), roles come from serial numbers and axes are converted."""

from __future__ import annotations

import sys
import types

import numpy as np

from selfcontact_retarget.devices.axes import openvr_pose_from_blender
from selfcontact_retarget.devices.openvr_source import OpenVRSource
from selfcontact_retarget.devices.roles import RoleMap
from selfcontact_retarget.devices.source_base import SourceState
from selfcontact_retarget.devices.sources import open_source

from .helpers import random_rigid, wait_until


def test_without_the_package_the_status_says_so(monkeypatch) -> None:
    monkeypatch.setitem(sys.modules, "openvr", None)  # import openvr -> ImportError
    with open_source("openvr://") as source:
        wait_until(lambda: source.status.state is SourceState.UNAVAILABLE)
        assert "'openvr' package is not installed" in source.status.text
        assert source.poll() is None


class OpenVRError(Exception):
    pass


def fake_openvr(devices=None, fail_init=False):
    """A stand-in for the pyopenvr module: ``devices`` is a list of (class, serial, 4x4 Blender
    pose, valid) or None for an empty slot."""
    vr = types.SimpleNamespace(
        VRApplication_Background=3, TrackingUniverseStanding=1, k_unMaxTrackedDeviceCount=8,
        Prop_SerialNumber_String=1002, TrackedDeviceClass_HMD=1,
        TrackedDeviceClass_Controller=2, TrackedDeviceClass_GenericTracker=3,
        shutdowns=[],
    )
    slots = list(devices or []) + [None] * (8 - len(devices or []))

    class System:
        def getDeviceToAbsoluteTrackingPose(self, universe, predict, count):  # noqa: N802
            out = []
            for slot in slots[:count]:
                if slot is None:
                    out.append(types.SimpleNamespace(bDeviceIsConnected=False, bPoseIsValid=False,
                                                     mDeviceToAbsoluteTracking=None))
                    continue
                _, _, pose, valid = slot
                m = openvr_pose_from_blender(pose)[0]
                out.append(types.SimpleNamespace(
                    bDeviceIsConnected=True, bPoseIsValid=valid,
                    mDeviceToAbsoluteTracking=types.SimpleNamespace(m=m.tolist())))
            return out

        def getStringTrackedDeviceProperty(self, index, prop):  # noqa: N802
            return slots[index][1]

        def getTrackedDeviceClass(self, index):  # noqa: N802
            return slots[index][0]

    def init(kind):
        if fail_init:
            raise OpenVRError("VRInitError_Init_NoServerForBackgroundApp")
        return System()

    vr.init = init
    vr.shutdown = lambda: vr.shutdowns.append(1)
    return vr


def test_without_steamvr_running_the_status_says_so() -> None:
    with OpenVRSource("openvr://", openvr_module=fake_openvr(fail_init=True)) as source:
        wait_until(lambda: source.status.state is SourceState.UNAVAILABLE)
        assert "SteamVR is not running" in source.status.text
        assert "NoServerForBackgroundApp" in source.status.text
        assert source.poll() is None


def test_roles_from_serials_and_axes_converted() -> None:
    rng = np.random.default_rng(11)
    hmd, tracker, other, controller = random_rigid(rng, 4)
    vr = fake_openvr([(1, "HMD-1", hmd, True), None, (3, "LHR-AAAA", tracker, True),
                      (3, "LHR-BBBB", other, False), (2, "CTRL-1", controller, True)])
    roles = RoleMap({"LHR-AAAA": "foot_l", "LHR-BBBB": "foot_r"})
    with OpenVRSource("openvr://", roles, rate=200.0, openvr_module=vr) as source:
        frame = wait_until(source.poll)
        devices = {d.serial: d for d in source.devices}
    assert set(frame.poses) == {"hmd", "foot_l", "foot_r"}
    np.testing.assert_allclose(frame.poses["hmd"].matrix, hmd, atol=1e-9)
    np.testing.assert_allclose(frame.poses["foot_l"].matrix, tracker, atol=1e-9)
    assert frame.poses["foot_l"].valid and not frame.poses["foot_r"].valid
    assert devices["CTRL-1"].kind == "controller" and devices["CTRL-1"].role is None
    np.testing.assert_allclose(devices["CTRL-1"].position, controller[:3, 3], atol=1e-9)
    assert vr.shutdowns == [1]


def test_openvr_axes_are_y_up_minus_z_forward() -> None:
    from selfcontact_retarget.devices.axes import blender_from_openvr_pose

    m = np.zeros((3, 4))
    m[:, :3] = np.eye(3)
    m[:, 3] = [0.0, 1.7, -2.0]  # 1.7 m up, 2 m in front of the origin
    out = blender_from_openvr_pose(m)[0]
    np.testing.assert_allclose(out[:3, 3], [0.0, -2.0, 1.7])


def test_steamvr_started_later_is_picked_up_within_a_second() -> None:
    import time

    vr = fake_openvr([(1, "HMD-1", np.eye(4), True)], fail_init=True)
    working_init = fake_openvr([(1, "HMD-1", np.eye(4), True)]).init
    with OpenVRSource("openvr://", openvr_module=vr) as source:
        wait_until(lambda: source.status.state is SourceState.UNAVAILABLE)
        vr.init = working_init
        started = time.monotonic()
        wait_until(lambda: source.status.ok)
        assert time.monotonic() - started < 1.0
        assert source.poll().poses["hmd"].valid
