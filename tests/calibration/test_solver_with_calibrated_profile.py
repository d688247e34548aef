"""The solver's contact target with the performer's profile from user calibration, not the true
one: the default performer calibrated from its own simulated captures (realistic noise), its
contact script retargeted onto the child, heavy and tall true bodies. The same measurement as
``tests/core/test_solver_quality.py``; only the performer's profile differs.

The calibrated spine is straight (no capture sees the vertebrae) where the performer's has an S
curve of about 2 cm, so a strongly bent trunk (the elbow on the opposite knee) is reconstructed
with its sternum and upper back 3 to 4.5 cm off: the right hand's targets, decoded from that
torso, put the hand too near the heavy body's trunk, and its pinky, beyond reach and at its yaw
cap, sinks 8 to 16 mm into it (penetration p95 8.2 mm). Lifting the whole hand by its deepest
fingertip's correction met the 5 mm target here (4.1 mm) but took the other fingertips off
their contacts on the bundled short heavy man (the demo's contact gap median 5.7 to 6.3 mm,
p95 25 to 31 mm), so it was not kept."""

from __future__ import annotations

import logging

import pytest

from selfcontact_retarget.calibration.captures import captures_from_takes
from selfcontact_retarget.calibration.user import calibrate_user
from selfcontact_retarget.core.retarget.metrics import quality_report
from selfcontact_retarget.core.retarget.solver import RetargetSolver
from tests.core import test_solver_quality as true_profile
from tests.core.test_solver_quality import (  # the same assertions, on this module's report
    arrays_of,
    test_contacts_are_kept_within_five_millimetres_median,  # noqa: F401
    test_jitter_is_no_worse_than_the_baseline,  # noqa: F401
    test_retargeting_beats_the_baseline,  # noqa: F401
)

from .sessions import take_of

simulation = pytest.importorskip("selfcontact_retarget.simulation.session")
bodies = pytest.importorskip("selfcontact_retarget.simulation.bodies")


@pytest.fixture(scope="module")
def session():
    """The contact script with its calibration captures, and the profile calibrated from them."""
    logging.getLogger("selfcontact_retarget").setLevel(logging.ERROR)
    recorded = simulation.simulate("default", seed=0, script="contacts", noise="realistic",
                                   calibration=True)
    calibration = calibrate_user(captures_from_takes({r.name: take_of(r)
                                                      for r in recorded.calibration}))
    assert calibration.failures == {}
    return recorded, calibration.profile


@pytest.fixture(scope="module", params=["child", "heavy", "tall"])
def report(request, session):
    recorded, profile = session
    avatar = simulation.true_profiles(bodies.performer_body(request.param),
                                      recorded.wearables)[1]
    solver = RetargetSolver(profile, avatar)
    _, details = solver.solve_with_detail(arrays_of(recorded.performance))
    return request.param, quality_report(solver.ego, details)


P95_SHORT_OF_TARGET: dict[str, str] = {}
"""Bodies whose p95 the calibrated profile still misses, with the figure and what drives it:
none since the first-solved hand's fingertips are kept out of the unplaced other arm only by
its share of their contacts (``arm_contacts.other_arm_share``): the tall body was at 15.25 mm
(the left pinky and ring on the chest in the arms-crossed hold pushed 2 to 3 cm along it out of
the raw right upper arm), now 11.7; heavy 14.6, child 4.8."""


PENETRATION_SHORT_OF_TARGET: dict[str, str] = {}
"""Bodies whose penetration p95 the calibrated profile still misses: none since a fingertip
kept out of a solid element is aimed again by what it still sinks, its yaw caps giving way by
``solver.PRESSED_YAW_GIVE`` (the heavy body was at 8.2 mm: the right pinky, beyond reach and at
its yaw cap, in the trunk with the elbow on the opposite knee), now 4.8."""


def test_penetration_p95(report, request) -> None:
    """The 5 mm target on every body; where the calibrated profile still misses it, the figure
    and what drives it (strict, as for the contact gap below)."""
    name, _ = report
    if name in PENETRATION_SHORT_OF_TARGET:
        request.applymarker(pytest.mark.xfail(strict=True,
                                              reason=PENETRATION_SHORT_OF_TARGET[name]))
    true_profile.test_penetration_p95(report)


def test_contact_gap_p95(report, request) -> None:
    """The 15 mm target on every body; where the calibrated profile still misses it, the
    figure and what drives it (strict: a body that meets it again fails here until listed)."""
    name, _ = report
    if name in P95_SHORT_OF_TARGET:
        request.applymarker(pytest.mark.xfail(strict=True, reason=P95_SHORT_OF_TARGET[name]))
    true_profile.test_contact_gap_p95(report)
