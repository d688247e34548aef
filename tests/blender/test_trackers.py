"""The Trackers panel's operators, headless, on stand-in sources: the devices listed, a role
given from the list and one by moving the tracker, the role map saved as the file format reads
it, and an alignment captured from one point seen by two systems (a known rigid transform
apart) with its residual shown; plus the moved-device pick on its own."""

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from selfcontact_retarget.blender import trackers  # noqa: E402
from selfcontact_retarget.blender.properties import scene_settings  # noqa: E402
from selfcontact_retarget.core.formats.frame import RigidPose, TrackerFrame  # noqa: E402
from selfcontact_retarget.core.geometry import transforms as tf  # noqa: E402
from selfcontact_retarget.devices.alignment import load_alignment  # noqa: E402
from selfcontact_retarget.devices.roles import (  # noqa: E402
    MovedDevicePick,
    RoleMap,
    load_role_map,
)
from selfcontact_retarget.devices.vmc import VmcDevice  # noqa: E402

pytestmark = [pytest.mark.blender, pytest.mark.usefixtures("registered")]


class _Source:
    """A stand-in for an open source: devices that list, one of them moving with each poll
    (``moving``), and the pose ``hand_r`` along a path seen through ``world_from_system``."""

    def __init__(self, spec, serials, moving=None, world_from_system=None):
        self.spec, self.serials, self.moving = spec, serials, moving
        self.role_map = RoleMap({})
        self.world_from_source = np.eye(4)
        self.system = np.eye(4) if world_from_system is None else world_from_system
        self.polls = 0

    def _point(self, k):
        t = 0.05 * k
        return np.array([0.3 * np.cos(t), 0.2 * np.sin(1.3 * t), 1.0 + 0.1 * np.sin(0.7 * t)])

    @property
    def devices(self):
        out = []
        for k, serial in enumerate(self.serials):
            p = np.array([0.2 * k, 0.0, 1.0])
            if serial == self.moving:
                p = p + np.array([0.0, 0.01 * self.polls, 0.0])
            out.append(VmcDevice("tracker", serial, tuple(p), self.role_map.role(serial)))
        return tuple(out)

    def poll(self):
        self.polls += 1
        world = tf.rigid_from_rotation_translation(np.eye(3), self._point(self.polls))
        seen = np.linalg.inv(self.system) @ world
        return TrackerFrame(float(self.polls), {"hand_r": RigidPose(seen)})

    def close(self):
        pass


@pytest.fixture
def scene():
    bpy.ops.wm.read_factory_settings(use_empty=True)
    trackers.close_sources()
    yield bpy.context.scene
    trackers.close_sources()


def test_roles_from_the_list_by_moving_and_saved(scene, tmp_path):
    trackers.adopt_source(_Source("vmc://a", ["LHR-A", "LHR-B", "LHR-C"], moving="LHR-B"))
    assert bpy.ops.selfcontact.trackers_refresh() == {"FINISHED"}
    rows = scene_settings(scene).trackers
    assert [(r.serial, r.role) for r in rows] == [("LHR-A", "NONE"), ("LHR-B", "NONE"),
                                                  ("LHR-C", "NONE")]
    bpy.ops.selfcontact.tracker_assign(serial="LHR-A", role="hand_l")
    assert bpy.ops.selfcontact.tracker_detect(role="hand_r", seconds=5) == {"FINISHED"}
    assert {r.serial: r.role for r in rows} == {"LHR-A": "hand_l", "LHR-B": "hand_r",
                                                "LHR-C": "NONE"}
    # the role moves: giving hand_l to C takes it from A
    bpy.ops.selfcontact.tracker_assign(serial="LHR-C", role="hand_l")
    path = tmp_path / "roles.json"
    assert bpy.ops.selfcontact.trackers_save_roles(filepath=str(path)) == {"FINISHED"}
    assert dict(load_role_map(path).roles) == {"LHR-B": "hand_r", "LHR-C": "hand_l"}
    assert trackers.open_trackers()["vmc://a"].role_map.role("LHR-C") == "hand_l"


def test_nothing_moving_is_an_error_not_a_guess(scene):
    trackers.adopt_source(_Source("vmc://a", ["LHR-A", "LHR-B"]))
    with pytest.raises(RuntimeError, match="no device moved clearly"):
        bpy.ops.selfcontact.tracker_detect(role="hand_r", seconds=1)


def test_an_alignment_is_captured_with_its_residual(scene, tmp_path):
    rotation = tf.axis_angle_matrix(np.array([0.2, 0.3, 1.0]), 0.7)
    world_from_other = tf.rigid_from_rotation_translation(rotation, [0.5, -1.0, 0.2])
    trackers.adopt_source(_Source("openvr://", []))
    trackers.adopt_source(_Source("vmc://b", [], world_from_system=world_from_other))
    path = tmp_path / "alignment.json"
    assert bpy.ops.selfcontact.trackers_align(
        reference_source="openvr://", other_source="vmc://b", seconds=1.5,
        filepath=str(path)) == {"FINISHED"}
    settings = scene_settings(scene)
    assert settings.alignment_samples >= 20 and settings.alignment_rms_mm < 1e-6
    saved = load_alignment(path).for_spec("vmc://b")
    assert np.abs(saved.world_from_system - world_from_other).max() < 1e-9
    with pytest.raises(RuntimeError, match="'vmc://c' is not open"):
        bpy.ops.selfcontact.trackers_align(reference_source="openvr://",
                                           other_source="vmc://c", seconds=1)


def test_the_pick_waits_until_one_device_clearly_moved():
    pick = MovedDevicePick(threshold=0.15, margin=3.0)
    assert pick.add({"a": (0, 0, 1), "b": (1, 0, 1)}) is None
    assert pick.add({"a": (0, 0.1, 1), "b": (1, 0.05, 1)}) is None  # under the threshold
    assert pick.add({"a": (0, 0.2, 1), "b": (1, 0.09, 1)}) is None  # b moved too much as well
    pick = MovedDevicePick()
    pick.add({"a": (0, 0, 1), "b": (1, 0, 1)})
    assert pick.add({"a": (0, 0.2, 1), "b": (1, 0.02, 1)}) == "a"
    assert pick.add({"a": (np.nan, 0, 1)}) == "a"  # a lost sample changes nothing
