"""The solver's measured targets on the virtual performer's contact script (realistic noise):
the default performer retargeted onto the child, heavy and tall bodies, with the baseline
(bone orientations copied, no egocentric step) measured in the same run."""

import logging

import numpy as np
import pytest

from selfcontact_retarget.core.frame import FINGER_CHANNELS, FINGERTIP_MARKERS, TRACKER_ROLES
from selfcontact_retarget.core.metrics import quality_report
from selfcontact_retarget.core.reconstruction import TrackerArrays
from selfcontact_retarget.core.solver import RetargetSolver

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
