"""Fingertips on the other hand's fingers (core/retarget/tip_contacts.py): the virtual
performer's right index on the end of its left index, exact (no trackers, no noise),
retargeted onto the child, heavy and tall bodies with a skin of tubes round their hands and
phalanges, and measured on that skin as the quality report measures a scripted contact.

Eq. 1 gives the phalanx a fingertip touches end-on no weight (the sine of the offset's angle
to its axis), so the tip was decoded from the other hand's other phalanges: on these bodies
the tips' skins ended 8 (child) to 28 mm (tall) apart where the performer's touch."""

import dataclasses

import numpy as np
import pytest

from selfcontact_retarget.core.formats.profiles import AvatarProfile
from selfcontact_retarget.core.model.humanoid import FINGERS, SIDES, finger_bone_name
from selfcontact_retarget.core.model.pose import BodyPose
from selfcontact_retarget.core.model.surface import KIND_FLOOR
from selfcontact_retarget.core.retarget.egocentric import EgocentricMap, encode
from selfcontact_retarget.core.retarget.metrics import scripted_contacts
from selfcontact_retarget.core.retarget.solver import RetargetSolver
from selfcontact_retarget.core.retarget.tip_contacts import TipsOnFingers
from tests.core.test_skin_solid import _along, _part, _skin

simulation = pytest.importorskip("selfcontact_retarget.simulation.session")
bodies = pytest.importorskip("selfcontact_retarget.simulation.bodies")
motions = pytest.importorskip("selfcontact_retarget.simulation.motions")
scripts = pytest.importorskip("selfcontact_retarget.simulation.motion_contacts")
wearables = pytest.importorskip("selfcontact_retarget.simulation.wearables")

LEAD_IN, HELD = 12, 40
"""Frames solved before the hold starts, and in it."""

HAND_RADIUS = 0.02
"""Metres: the radius of the tube round each hand bone (its palm, roughly)."""


@pytest.fixture(scope="module")
def index_on_index():
    """The performer's profile, its index-to-index clip as poses (F frames) and the
    scripted contact as the quality report takes it."""
    performer = bodies.performer_body("default")
    stage = motions.Stage(performer)
    clip = scripts.contact_clip(stage, "index_to_index",
                                dict(scripts.CONTACT_SCRIPTS)["index_to_index"])
    worn = wearables.draw_wearables(performer, np.random.default_rng(0))
    user = simulation.true_profiles(performer, worn)[0]
    [spec] = clip.contacts
    # the end of the approach and the first 40 frames of the hold
    first, last = spec.hold_start - LEAD_IN, spec.hold_start + HELD
    frames = stage.rig.frames(clip.local[first:last], clip.root[first:last])
    lengths = np.broadcast_to(performer.skeleton.lengths, frames.shape[:2]).copy()
    contact = {"name": spec.name, "toucher": spec.toucher, "element": spec.target.element,
               "start_time": LEAD_IN / motions.RATE, "end_time": (HELD + LEAD_IN) / motions.RATE}
    return user, BodyPose(performer.skeleton.topology, frames, lengths), contact, worn


def _with_finger_skin(avatar: AvatarProfile) -> AvatarProfile:
    """``avatar`` with a skin of tubes: round each hand bone and, at its capsule's tip
    radius, each phalanx."""
    body = avatar.body
    index = body.topology.bone_index
    parts = []
    for side in SIDES:
        parts.append(_part(*_along(body, f"hand_{side}", HAND_RADIUS), index[f"hand_{side}"],
                           f"hand_{side}"))
        for finger in FINGERS:
            for segment in ("01", "02", "03"):
                bone = finger_bone_name(finger, segment, side)
                radius = body.capsule(bone).radius_tail
                parts.append(_part(*_along(body, bone, radius), index[bone],
                                   f"fingers_{side}"))
    return dataclasses.replace(avatar, skin=_skin(parts))


@pytest.mark.parametrize(("name", "kept_out"), [("child", False), ("heavy", False),
                                               ("tall", False), ("heavy", True)])
def test_index_tips_touch_on_the_skin(index_on_index, name, kept_out):
    user, pose, contact, worn = index_on_index
    avatar = _with_finger_skin(simulation.true_profiles(bodies.performer_body(name), worn)[1])
    solver = RetargetSolver(user, avatar, skin=kept_out)
    assert solver.skin_kept_out == kept_out
    times = np.arange(len(pose.frames)) / motions.RATE
    _, details = solver.solve_poses(pose, times, detail=True)
    [figures] = scripted_contacts(solver.ego, avatar, details, times, [contact], stride=3)
    ours, copy = figures["ours"], figures["baseline"]
    # the tips' skins touch, as the performer's do and the rotation copy's do on the child
    # and the tall body (on the heavy body the copy's stay 35 mm apart); the child's 2 mm
    # are the performer's tip radius, 8.5 mm, kept as the offset from the end of a phalanx
    # the child's is 6.5 mm thick at
    assert ours["gap_mm"]["p95"] < 3.0
    assert ours["gap_mm"]["median"] < 2.5
    assert ours["gap_mm"]["p95"] <= copy["gap_mm"]["p95"] + 3.0
    # touching, not pressed into each other
    assert ours["penetration_mm"]["p95"] < 6.0


def test_a_tip_off_the_other_hand_keeps_its_encoding(index_on_index):
    # A dozen frames before the hold the tips are over 3 cm apart: the encoding is the one
    # Eq. 1 gives.
    user, pose, _, _ = index_on_index
    ego = EgocentricMap.build(user.body, user.body)
    hands = {s: np.array([ego.targets.index(t) for t in ego.targets
                          if t.name in {f"{f}_tip_{s}" for f in FINGERS}]) for s in SIDES}
    frames = {s: np.array([k for k, t in enumerate(ego.targets)
                           if t.name in (f"wrist_{s}", f"hand_end_{s}", f"hand_side_{s}")])
              for s in SIDES}
    tips = TipsOnFingers.of(ego, user.body.topology, hands, frames)
    first = BodyPose(pose.topology, pose.frames[:1], pose.lengths[:1])
    encoding = encode(ego, first)
    distances = ego.source_elements.at_pose(first).closest(
        ego.source_targets.positions(first)).distances
    assert np.min(np.abs(distances[:, tips.tips][..., tips.fingers])) > 0.03
    assert tips.touching(distances) is None
    assert tips.encoding(encoding, None) is encoding
    near = np.full(distances.shape[:2], 0.5)
    assert tips.nearness(near, None) is near
    # ... and in the hold the right index's weights are on the left index's end alone
    hold = BodyPose(pose.topology, pose.frames[30:31], pose.lengths[30:31])
    encoding = encode(ego, hold)
    distances = ego.source_elements.at_pose(hold).closest(
        ego.source_targets.positions(hold)).distances
    touching = tips.touching(distances)
    np.testing.assert_array_equal(touching.rows, [0])
    moved = tips.encoding(encoding, touching)
    j = ego.targets.index(next(t for t in ego.targets if t.name == "index_tip_r"))
    e = ego.names.index("index_03_l")
    assert moved.lam[0, j, e] == pytest.approx(1.0, abs=0.02)
    assert moved.lam_g[0, j, e] == pytest.approx(1.0, abs=0.02)
    assert moved.lam_g[0, j, ego.kinds == KIND_FLOOR].sum() == pytest.approx(0.0, abs=1e-9)
    # the other targets' weights are as Eq. 1 gives them
    others = np.setdiff1d(np.arange(len(ego.targets)), tips.tips)
    np.testing.assert_array_equal(moved.lam[:, others], encoding.lam[:, others])
    # a free hand's tip is as near the other fingers as it is; a hand in contact keeps the
    # filtered nearness of its tips
    near = np.full(distances.shape[:2], 0.5)
    nearer = tips.nearness(near, touching)
    assert nearer[0, j] == pytest.approx(np.abs(distances[0, j, e]), abs=1e-12)
    assert nearer[0, j] < 0.012
    np.testing.assert_array_equal(nearer[:, others], near[:, others])
    held = near.copy()
    held[:, frames["r"]] = 0.0
    assert tips.nearness(held, touching)[0, j] == 0.5
