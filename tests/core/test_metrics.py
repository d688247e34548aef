"""Quality metrics: source contacts, gaps to the same element point, penetration, jitter."""

import numpy as np
import pytest

from selfcontact_retarget.core.model.pose import BodyPose, rest_pose
from selfcontact_retarget.core.retarget.egocentric import EgocentricMap
from selfcontact_retarget.core.retarget.metrics import (
    Stats,
    contact_gaps,
    jitter,
    penetration_depths,
    source_contacts,
)
from tests.core.bodies import standing_body

BODY = standing_body()
EGO = EgocentricMap.build(BODY, BODY)
NAMES = [t.name for t in EGO.targets]


def batch(pose: BodyPose, n: int = 1) -> BodyPose:
    return BodyPose(pose.topology, np.repeat(pose.frames[None], n, 0),
                    np.repeat(pose.lengths[None], n, 0))


def targets_touching(pose: BodyPose, target: str, element: str, gap: float) -> np.ndarray:
    """The pose's targets with ``target`` moved ``gap`` off ``element``'s surface."""
    p = EGO.source_targets.positions(pose)
    j = NAMES.index(target)
    i = EGO.names.index(element)
    res = EGO.source_elements.at_pose(pose).closest(p)
    direction = (p[:, j] - res.points[:, j, i])
    direction /= np.linalg.norm(direction, axis=-1, keepdims=True)
    p[:, j] = res.points[:, j, i] + gap * direction
    return p


def test_contacts_are_found_on_other_limbs_only() -> None:
    pose = batch(rest_pose(BODY.skeleton))
    p = targets_touching(pose, "index_tip_r", "torso[4]", 0.004)
    contact, _, _ = source_contacts(EGO, pose, p)
    j = NAMES.index("index_tip_r")
    assert EGO.names[contact[0, j]].startswith("torso")
    # a fingertip on its own palm is not a contact (own limb); far away is none either
    p = targets_touching(pose, "index_tip_r", "palm_r[0]", 0.0)
    contact, _, _ = source_contacts(EGO, pose, p)
    assert contact[0, j] == -1 or not EGO.names[contact[0, j]].startswith("palm_r")


def test_gap_is_the_distance_to_the_same_element_point() -> None:
    pose = batch(rest_pose(BODY.skeleton))
    p = targets_touching(pose, "index_tip_l", "thigh_r", 0.006)
    contact, params, source = source_contacts(EGO, pose, p)
    j = NAMES.index("index_tip_l")
    # the avatar here is the same body at the same pose: its own target sits where the
    # performer's unmoved target was, so the gap is that target's distance to the contact point
    gaps = contact_gaps(EGO, pose, contact, params)
    point = EGO.destination_elements.at_pose(pose).points_from_parameters(
        np.broadcast_to(params[:, :, None, :], (*params.shape[:2], len(EGO.names), 4)))
    expected = np.linalg.norm(EGO.source_targets.positions(pose)[0, j]
                              - point[0, j, contact[0, j]])
    assert contact[0, j] == EGO.names.index("thigh_r")
    assert gaps[0, j] == np.float64(expected)
    assert source[0, j] == pytest.approx(0.006, abs=1e-12)
    assert np.all(np.isnan(gaps[contact < 0]))


def test_penetration_of_a_target_sunk_into_a_capsule() -> None:
    rest = rest_pose(BODY.skeleton)
    base = penetration_depths(EGO, batch(rest))
    frames = rest.frames.copy()
    # move the left hand (with its fingers, rigidly) into the right thigh capsule, 2 cm deep
    topo = BODY.topology
    thigh = frames[topo.bone_index["thigh_r"]]
    cap = BODY.capsule("thigh_r")
    centre = thigh[:3, 3] + 0.5 * rest.lengths[topo.bone_index["thigh_r"]] * thigh[:3, 2]
    radius = 0.5 * (cap.radius_head + cap.radius_tail)
    wrist = frames[topo.bone_index["hand_l"], :3, 3]
    goal = centre + (radius - 0.02) * thigh[:3, 1]
    left = [i for i, b in enumerate(topo.bones) if b.side == "l" and b.name.split("_")[0]
            in ("hand", "thumb", "index", "middle", "ring", "pinky")]
    frames[left, :3, 3] += goal - wrist
    moved = BodyPose(topo, frames[None], rest.lengths[None])
    depth = penetration_depths(EGO, moved)
    assert depth[0] >= 0.02 - 1e-9 and depth[0] > base[0]


def test_jitter_of_smooth_and_noisy_motion() -> None:
    t = np.linspace(0, 1, 50)
    line = np.stack([t, 2 * t, -t], axis=-1)[:, None, :]
    np.testing.assert_allclose(jitter(line), 0.0, atol=1e-12)
    noisy = line + np.random.default_rng(0).normal(scale=0.001, size=line.shape)
    assert np.median(jitter(noisy)) > 0.001


def test_stats_in_millimetres() -> None:
    s = Stats.of(np.array([0.001, 0.002, 0.003, np.nan]))
    assert (s.median, s.max, s.count) == (2.0, 3.0, 3)
    assert Stats.of(np.zeros(0)).count == 0
