"""The skin figures on an analytic body: a box for the torso on the pelvis and a cube for the
left hand, the hand moved by its bone to known distances from the torso's face and into it."""

import numpy as np
import pytest

from selfcontact_retarget.core.formats.avatar_skin import AvatarSkin
from selfcontact_retarget.core.geometry.skin import Skin
from selfcontact_retarget.core.model.humanoid import Topology
from selfcontact_retarget.core.model.skin_regions import REGION_INDEX
from selfcontact_retarget.core.retarget.skin_metrics import SkinMeter, measure_skin, toucher_bone
from tests.core.bodies import standing_body
from tests.core.meshes import box

TOPOLOGY = Topology(vertebrae=3, clavicle_vertebra=3, fingers=True)
SKELETON = standing_body(TOPOLOGY).skeleton
HAND = TOPOLOGY.bone_index["hand_l"]
PELVIS = TOPOLOGY.bone_index["pelvis"]
TORSO_FACE = 0.15  # the torso box's +x face, where the hand comes from


def _meter() -> SkinMeter:
    torso_v, torso_t = box([-TORSO_FACE, -0.1, 0.8], [TORSO_FACE, 0.1, 1.2])
    hand_v, hand_t = box([0.5, -0.02, 0.98], [0.54, 0.02, 1.02])
    rest = np.concatenate([torso_v, hand_v])
    tri = np.concatenate([torso_t, hand_t + 8])
    bones = np.zeros((16, 4), dtype=np.int64)
    bones[:8, 0], bones[8:, 0] = PELVIS, HAND
    weights = np.tile([1.0, 0, 0, 0], (16, 1))
    labels = np.repeat([REGION_INDEX["torso"], REGION_INDEX["hand_l"]], 8)
    skin = AvatarSkin(Skin(rest, bones, weights, tri, labels), bones[:, 0], np.arange(16))
    return SkinMeter(skin, TOPOLOGY, SKELETON.rest_frames)


def _hand_moved(dx: float) -> np.ndarray:
    """Canonical frames (B, 4, 4) with only the hand moved ``dx`` along x from rest."""
    frames = SKELETON.rest_frames.copy()
    frames[HAND, 0, 3] += dx
    return frames


@pytest.mark.parametrize("gap", [0.0, 0.004, 0.03])
def test_gap_of_a_hand_held_off_the_torso(gap):
    meter = _meter()
    # the hand's near face, at x = 0.5 in rest, put ``gap`` from the torso's face
    vertices = meter.vertices(_hand_moved(TORSO_FACE + gap - 0.5))
    gaps, deepest, share = meter.measure_frame(vertices, [(0, HAND, REGION_INDEX["torso"])])
    assert gaps[0] == pytest.approx(gap, abs=1e-12)
    assert deepest == pytest.approx(0.0, abs=1e-12)  # on the face at 0: inside or not, 0 deep
    if gap > 0:
        assert share == 0.0


def test_penetration_of_a_hand_sunk_into_the_torso():
    meter = _meter()
    depth = 0.025  # the hand's near face 2.5 cm inside the torso's face, its far one outside
    vertices = meter.vertices(_hand_moved(TORSO_FACE - depth - 0.5))
    gaps, deepest, share = meter.measure_frame(vertices, [(0, HAND, REGION_INDEX["torso"])])
    assert deepest == pytest.approx(depth, abs=1e-12)
    assert share == pytest.approx(4 / 8)  # the hand's four near corners inside
    assert gaps[0] == 0.0  # the hand's vertices across the face: the gap closes


def test_measure_skin_takes_contact_frames_and_one_in_stride_of_the_others():
    meter = _meter()
    frames = np.stack([_hand_moved(TORSO_FACE + 0.01 - 0.5)] * 10)
    contact = np.full((10, 1), -1)
    contact[3:6, 0] = 0
    side = measure_skin(meter, frames, contact, np.array([PELVIS]), np.array([HAND]),
                        stride=4)
    measured = np.flatnonzero(np.isfinite(side.penetration))
    assert measured.tolist() == [0, 3, 8]  # of the contact frames 3 to 5, one in three
    np.testing.assert_allclose(side.gap[3], [0.01], atol=1e-12)
    assert np.isnan(side.gap[4, 0]) and np.isnan(side.gap[0, 0])
    doc = side.to_json()
    assert doc["contact_gap_mm"]["median"] == pytest.approx(10.0)
    assert doc["penetration_ratio"] == 0.0


def test_touchers_of_scripted_contacts():
    assert toucher_bone(TOPOLOGY, "palm_r") == TOPOLOGY.bone_index["hand_r"]
    assert toucher_bone(TOPOLOGY, "index_tip_l") == TOPOLOGY.bone_index["index_03_l"]
    assert toucher_bone(TOPOLOGY, "elbow_r") == TOPOLOGY.bone_index["forearm_r"]
    with pytest.raises(ValueError, match="expected a toucher"):
        toucher_bone(TOPOLOGY, "nose")


def test_the_benchmark_measures_a_skin_as_big_as_a_calibrated_one():
    from scripts.bench import setup, skin_figures

    _, target, _ = setup(10)
    rest = target.body.skeleton.rest_frames
    figures = skin_figures(target, np.stack([rest, rest]))
    assert 5000 <= figures["skin_vertices"] <= 7000
    assert figures["skin_measure_ms"]["samples"] == 2 and figures["skin_measure_ms"]["median"] > 0


def test_the_benchmark_steps_live_with_and_without_the_skin_kept_out():
    from scripts.bench import _frame, setup, skin_step_figures

    user, target, data = setup(30)
    figures = skin_step_figures(user, target, [_frame(data, k) for k in range(30)])
    assert figures["live_step_skin_ms"]["samples"] == figures["live_step_proxy_only_ms"][
        "samples"] == 10  # the first 20 warm up
    assert figures["live_step_skin_ratio"] == pytest.approx(
        figures["live_step_skin_ms"]["median"] / figures["live_step_proxy_only_ms"]["median"])
    assert figures["skin_balls"] > 500  # the benchmark's skin of 6,000 vertices, as balls
