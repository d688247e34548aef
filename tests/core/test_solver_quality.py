"""The solver's measured targets on the virtual performer's contact script (realistic noise):
the default performer retargeted onto the child, heavy and tall bodies, with the baseline
(bone orientations copied, no egocentric step) measured in the same run."""

import logging

import numpy as np
import pytest

from selfcontact_retarget.core.formats.frame import (
    FINGER_CHANNELS,
    FINGERTIP_MARKERS,
    TRACKER_ROLES,
)
from selfcontact_retarget.core.retarget.metrics import quality_report
from selfcontact_retarget.core.retarget.reconstruction import TrackerArrays
from selfcontact_retarget.core.retarget.solver import RetargetSolver
from selfcontact_retarget.core.retarget.targets import TARGETS

simulation = pytest.importorskip("selfcontact_retarget.simulation.session")
bodies = pytest.importorskip("selfcontact_retarget.simulation.bodies")


def arrays_of(recording) -> TrackerArrays:
    """A simulated recording's device streams as TrackerArrays."""
    st = recording.streams
    f = len(recording)
    poses = np.broadcast_to(np.eye(4), (f, len(TRACKER_ROLES), 4, 4)).copy()
    valid = np.zeros((f, len(TRACKER_ROLES)), dtype=bool)
    for k, role in enumerate(st.roles):
        poses[:, TRACKER_ROLES.index(role)] = st.poses[:, k]
        valid[:, TRACKER_ROLES.index(role)] = st.pose_valid[:, k]
    markers = np.zeros((f, len(FINGERTIP_MARKERS), 3))
    seen = np.zeros((f, len(FINGERTIP_MARKERS)), dtype=bool)
    for k, name in enumerate(st.marker_names):
        markers[:, FINGERTIP_MARKERS.index(name)] = st.markers[:, k]
        seen[:, FINGERTIP_MARKERS.index(name)] = st.marker_valid[:, k]
    curls = np.full((f, len(FINGER_CHANNELS)), np.nan)
    for k, name in enumerate(st.curl_names):
        curls[:, FINGER_CHANNELS.index(name)] = st.curls[:, k]
    return TrackerArrays(np.asarray(recording.times, dtype=np.float64), poses, valid, markers,
                         seen, curls)


@pytest.fixture(scope="module")
def session():
    logging.getLogger("selfcontact_retarget").setLevel(logging.ERROR)
    return simulation.simulate("default", seed=0, script="contacts", noise="realistic",
                               calibration=False)


@pytest.fixture(scope="module", params=["child", "heavy", "tall"])
def report(request, session):
    avatar = simulation.true_profiles(bodies.performer_body(request.param),
                                      session.wearables)[1]
    solver = RetargetSolver(session.profile, avatar)
    _, details = solver.solve_with_detail(arrays_of(session.performance))
    return request.param, quality_report(solver.ego, details)


def test_contacts_are_kept_within_five_millimetres_median(report) -> None:
    name, rep = report
    gap = rep.retargeted.contact_gap
    assert gap.count > 1000, f"{name}: too few source contacts to measure ({gap.count})"
    assert gap.median <= 5.0, f"{name}: median contact gap {gap.median:.2f} mm"


def test_retargeting_beats_the_baseline(report) -> None:
    name, rep = report
    ours, base = rep.retargeted, rep.baseline
    assert ours.contact_gap.median <= base.contact_gap.median, name
    assert ours.penetration.p95 <= base.penetration.p95, name


def test_jitter_is_no_worse_than_the_baseline(report) -> None:
    name, rep = report
    assert rep.retargeted.jitter.median <= rep.baseline.jitter.median, name


def contact_gaps_mm(rep, targets=None) -> np.ndarray:
    """|avatar distance - performer distance| (mm) of every source contact (of ``targets``
    only, by name, when given)."""
    assert rep.contact.shape[1] == len(TARGETS)
    held = rep.contact >= 0
    if targets is not None:
        held &= np.isin([t.name for t in TARGETS], targets)[None, :]
    return np.abs(rep.gap[held] - rep.source_gap[held]) * 1000.0


def test_elbow_contacts_are_kept_on_bodies_the_arms_do_not_fit(report) -> None:
    """The right elbow on the chest (hand on the opposite shoulder) and held by the other hand
    (arms crossed): on the heavy body the decoded elbow target lies up to 7 cm beyond the
    upper arm from the shoulder and 5 cm beyond the forearm from the hand target, on the tall
    one short of both; the reach assist (clavicle turn, effector giving way) puts the elbow on
    it. Before it, median/p95 were 79/89 mm (heavy) and 43/51 mm (tall)."""
    name, rep = report
    gaps = contact_gaps_mm(rep, ["elbow_l", "elbow_r"])
    assert gaps.size > 200, f"{name}: too few elbow contacts to measure ({gaps.size})"
    assert np.median(gaps) <= 15.0, f"{name}: elbow contact gap median {np.median(gaps):.1f} mm"
    assert np.percentile(gaps, 95) <= 25.0, \
        f"{name}: elbow contact gap p95 {np.percentile(gaps, 95):.1f} mm"


def test_contact_gap_p95(report) -> None:
    """Every contact's p95, against the 15 mm target, which every body meets (heavy 14.5 mm,
    tall 11.6: 14.1 and 14.8 before the first-solved hand's fingertips were kept out of the
    unplaced other arm only by its share of their contacts, ``arm_contacts.other_arm_share``:
    the tall body's left pinky on the chest in the arms-crossed hold was pushed 2 to 3 cm along
    it out of the raw right upper arm, and the right elbow, decoded on those fingers, followed;
    the heavy body's left ring tip, as near the right forearm as the chest, is now pushed out of
    that forearm's raw place by half; the heavy body 14.9 before a fingertip target under and
    behind its finger's base kept its yaw, where it had flipped to a cap and folded the base
    back). The heavy
    body was at 17.2 mm before a hand giving way to its elbow was held back to what its
    touching fingertips can follow: in the arms-crossed hold its right hand
    gave way 2 cm toward the elbow's target on the left fingers, and the short pinky, at its
    flexion cap round the much thicker left upper arm, missed its target there by 2 to 3 cm.
    The elbow now misses its target instead, and the left fingers it rests on follow the arm
    they hold (elbow gap median 6 mm, 3 before; p95 21 mm). Its index-to-index fingertips
    (22 mm before the hand gave way to them) are no longer among the worst either."""
    name, rep = report
    p95 = rep.retargeted.contact_gap.p95
    assert p95 <= 15.0, f"{name}: contact gap p95 {p95:.1f} mm (bound 15 mm)"


def test_live_steps_equal_the_batch_solve_where_the_elbow_is_assisted(session) -> None:
    """The hand-on-shoulder and arms-crossed holds, where the reach assist turns the right
    clavicle on the heavy body: one frame at a time as the live step runs them, and in the
    batch's chunks, the same poses."""
    from selfcontact_retarget.core.retarget.live_state import LiveState, slice_arrays

    avatar = simulation.true_profiles(bodies.performer_body("heavy"), session.wearables)[1]
    data = arrays_of(session.performance)
    inside = np.flatnonzero((data.times >= 14.0) & (data.times <= 18.8))
    data = slice_arrays(data, int(inside[0]), int(inside[-1]) + 1)
    batch, details = RetargetSolver(session.profile, avatar).solve_with_detail(data)
    live = RetargetSolver(session.profile, avatar)
    state = LiveState()
    for k in range(len(data)):
        one = live._solve_arrays(slice_arrays(data, k, k + 1), state)
        np.testing.assert_allclose(one.local_quats[0], batch.local_quats[k], atol=1e-9)
        np.testing.assert_allclose(one.root[0], batch.root[k], atol=1e-9)
    # the assist did work here: the right clavicle turned from its raw pose by over 5 degrees
    clavicle = batch.bone_names.index("clavicle_r")
    raw = np.concatenate([d.raw.frames[:, clavicle, :3, :3] for d in details])
    final = np.concatenate([d.avatar.frames[:, clavicle, :3, :3] for d in details])
    cos = (np.trace(np.swapaxes(raw, -1, -2) @ final, axis1=-2, axis2=-1) - 1.0) / 2.0
    assert np.sum(cos < np.cos(np.radians(5.0))) > 100


def test_penetration_p95(report) -> None:
    """Targets sinking into the avatar's elements, p95 over frames, against the 5 mm target,
    which every body meets (the heavy one at 4.7 mm: 9.1 before a hand that gives way to its
    elbow was kept out of the chest, and fingertips beyond reach round its thick upper arms
    out of the trunk)."""
    name, rep = report
    p95 = rep.retargeted.penetration.p95
    assert p95 <= 5.0, f"{name}: penetration p95 {p95:.1f} mm (bound 5 mm)"
