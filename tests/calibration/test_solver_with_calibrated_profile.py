"""The solver's contact target with the performer's profile from user calibration, not the true
one: the default performer calibrated from its own simulated captures (realistic noise), its
contact script retargeted onto the child, heavy and tall true bodies. The same measurement as
``tests/core/test_solver_quality.py``; only the performer's profile differs."""

from __future__ import annotations

import logging

import pytest

from selfcontact_retarget.calibration.captures import captures_from_takes
from selfcontact_retarget.calibration.user import calibrate_user
from selfcontact_retarget.core.metrics import quality_report
from selfcontact_retarget.core.solver import RetargetSolver
from tests.core.test_solver_quality import (  # the same assertions, on this module's report
    arrays_of,
    test_contacts_are_kept_within_five_millimetres_median,  # noqa: F401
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
