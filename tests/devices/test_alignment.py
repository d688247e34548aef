"""Paired-point alignment of tracking systems."""

from __future__ import annotations

import json

import numpy as np
import pytest

from selfcontact_retarget.core.formats.frame import RigidPose, TrackerFrame
from selfcontact_retarget.core.geometry import transforms
from selfcontact_retarget.devices.alignment import (
    Alignment,
    AlignmentError,
    PairedPointCapture,
    PointRef,
    SystemAlignment,
    align_system,
    fit_rigid_transform,
    load_alignment,
    save_alignment,
)
from selfcontact_retarget.devices.source_base import BaseSource
from selfcontact_retarget.devices.sources import open_sources

from .helpers import random_rigid


def test_known_transform_recovered_to_a_tenth_of_a_millimetre() -> None:
    rng = np.random.default_rng(21)
    for world_from_system in random_rigid(rng, 5, reach=4.0):
        system_points = rng.uniform(-1.0, 1.0, (60, 3)) + np.array([0.0, 0.0, 1.0])
        world_points = transforms.transform_points(world_from_system, system_points)
        fit, rms, worst = fit_rigid_transform(world_points, system_points)
        probe = rng.uniform(-2.0, 2.0, (100, 3))
        error = np.linalg.norm(transforms.transform_points(fit, probe)
                               - transforms.transform_points(world_from_system, probe), axis=-1)
        assert error.max() < 1e-4
        assert rms < 1e-9 and worst < 1e-9


def test_residual_is_reported_for_noisy_pairs() -> None:
    rng = np.random.default_rng(22)
    truth = random_rigid(rng, 1)[0]
    system_points = rng.uniform(-0.5, 0.5, (400, 3))
    noise = rng.normal(scale=0.002, size=system_points.shape)
    world_points = transforms.transform_points(truth, system_points) + noise
    result = align_system("vmc://", world_points, system_points)
    # the RMS of 3-D Gaussian noise of 2 mm per axis is 2 * sqrt(3) mm, less what the fit absorbs
    assert result.rms == pytest.approx(0.002 * np.sqrt(3), rel=0.1)
    assert result.max_error > result.rms and result.samples == 400
    np.testing.assert_allclose(result.world_from_system, truth, atol=2e-3)


@pytest.mark.parametrize("points, fragment", [
    (np.zeros((2, 3)), "at least 3"),
    (np.c_[np.linspace(0, 1, 10), np.zeros(10), np.zeros(10)], "collinear"),
    (np.full((5, 3), np.nan), "NaN"),
])
def test_degenerate_pairs_are_refused(points, fragment) -> None:
    with pytest.raises(AlignmentError, match=fragment):
        fit_rigid_transform(points, points)


def test_capture_keeps_pairs_only_when_the_point_moves() -> None:
    rng = np.random.default_rng(23)
    truth = random_rigid(rng, 1)[0]
    offset = (0.0, 0.0, 0.05)
    capture = PairedPointCapture(PointRef("hand_r", offset), PointRef("index_tip_r"))
    path = rng.uniform(-0.4, 0.4, (80, 3))
    for i, world_tracker in enumerate(random_rigid(rng, 80)):
        world_tracker[:3, 3] = path[i]
        point_world = transforms.transform_points(world_tracker, np.array(offset))
        point_system = transforms.transform_points(transforms.rigid_inverse(truth), point_world)
        ref = TrackerFrame(i, {"hand_r": RigidPose(world_tracker)})
        other = TrackerFrame(i, markers={"index_tip_r": _marker(point_system)})
        assert capture.add(ref, other)
        assert not capture.add(ref, other)  # did not move: not kept twice
    assert not capture.add(TrackerFrame(0.0), None)
    result = capture.fit("vmc://")
    np.testing.assert_allclose(result.world_from_system, truth, atol=1e-9)


def _marker(position):
    from selfcontact_retarget.core.formats.frame import MarkerPoint

    return MarkerPoint(position)


def test_alignment_is_saved_reloaded_and_applied(tmp_path) -> None:
    rng = np.random.default_rng(24)
    a, b = random_rigid(rng, 2)
    alignment = Alignment((SystemAlignment("vmc://127.0.0.1:39539", a, 0.001, 0.002, 50),))
    alignment = alignment.with_system(SystemAlignment("serial", b))
    path = tmp_path / "alignment.json"
    save_alignment(alignment, path)
    loaded = load_alignment(path)
    assert [s.system for s in loaded.systems] == ["vmc://127.0.0.1:39539", "serial"]
    np.testing.assert_array_equal(loaded.for_spec("vmc://127.0.0.1:39539").world_from_system, a)
    assert loaded.for_spec("serial:///dev/ttyUSB0?hand=r").system == "serial"
    assert loaded.for_spec("openvr://") is None

    class Pushed(BaseSource):
        def push(self, frame):
            return self._publish(frame)

    vmc, other = Pushed("vmc://127.0.0.1:39539"), Pushed("openvr://")
    with open_sources([vmc, other], alignment=path) as merged:
        pose = random_rigid(rng, 1)[0]
        vmc.push(TrackerFrame(1.0, {"hmd": RigidPose(pose)}))
        other.push(TrackerFrame(1.0, {"root": RigidPose(pose)}))
        frame = merged.poll()
    np.testing.assert_allclose(frame.poses["hmd"].matrix, a @ pose, atol=1e-12)
    np.testing.assert_allclose(frame.poses["root"].matrix, pose)


@pytest.mark.parametrize("document, fragment", [
    ({"format": "x"}, "format"),
    ({"format": "selfcontact_retarget.alignment", "version": 9, "systems": []}, "version"),
    ({"format": "selfcontact_retarget.alignment", "version": 1, "systems": {}}, "list"),
    ({"format": "selfcontact_retarget.alignment", "version": 1,
      "systems": [{"system": "vmc", "world_from_system": [[2, 0, 0, 0], [0, 1, 0, 0],
                                                          [0, 0, 1, 0], [0, 0, 0, 1]]}]},
     "rigid"),
    ({"format": "selfcontact_retarget.alignment", "version": 1,
      "systems": [{"system": "vmc", "world_from_system": "eye"}]}, "systems[0]"),
])
def test_bad_alignment_files_say_what_is_wrong(document, fragment, tmp_path) -> None:
    path = tmp_path / "a.json"
    path.write_text(json.dumps(document))
    with pytest.raises(AlignmentError, match=fragment.replace("[", r"\[")):
        load_alignment(path)


def test_capture_alignment_polls_two_sources_and_applies_the_result() -> None:
    from selfcontact_retarget.devices.alignment import capture_alignment

    rng = np.random.default_rng(25)
    truth = random_rigid(rng, 1)[0]
    path = rng.uniform(-0.5, 0.5, (10_000, 3))

    class Moving:
        """Two views of one point moving along ``path``: the reference sees it in the world,
        the other in its own frame."""

        def __init__(self, spec, world):
            self.spec, self.world, self.i = spec, world, 0
            self.world_from_source = np.eye(4) * 2  # a stale alignment, set aside in capture

        def poll(self):
            self.i += 1
            p = path[self.i]
            if not self.world:
                p = transforms.transform_points(transforms.rigid_inverse(truth), p)
            pose = transforms.rigid_from_rotation_translation(np.eye(3), p)
            return TrackerFrame(self.i, {"hand_r": RigidPose(pose)})

    reference, other = Moving("openvr://", True), Moving("vmc://", False)
    reports = []
    result = capture_alignment(reference, other, PointRef("hand_r"), PointRef("hand_r"),
                               seconds=0.2, interval=0.002,
                               progress=lambda n, t: reports.append(n))
    np.testing.assert_allclose(result.world_from_system, truth, atol=1e-9)
    np.testing.assert_allclose(other.world_from_source, truth, atol=1e-9)
    assert result.samples >= 3 and reports and reports[-1] == result.samples
