"""The avatar's rest pose does not change what the solver does: an avatar rigged with its
fingers curled at rest (as most rigs are) is posed exactly like the same avatar rigged with
them straight, fingers included."""

import dataclasses
import logging

import numpy as np
import pytest

from selfcontact_retarget.core.geometry.transforms import quat_wxyz_from_matrix
from selfcontact_retarget.core.model.body_model import Skeleton
from selfcontact_retarget.core.model.humanoid import FINGERS, SIDES, finger_bone_name
from selfcontact_retarget.core.model.pose import world_from_local
from selfcontact_retarget.core.retarget.ik import rotation_about
from selfcontact_retarget.core.retarget.reconstruction import TrackerArrays
from selfcontact_retarget.core.retarget.solver import RetargetSolver

from .test_solver_quality import arrays_of

simulation = pytest.importorskip("selfcontact_retarget.simulation.session")
bodies = pytest.importorskip("selfcontact_retarget.simulation.bodies")

X, Y = np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])


def curled_rest(body):
    """``body`` rigged with its fingers curled at rest: every phalanx flexed 25 degrees about
    its own flexion axis, the first ones also spread 10 degrees, the thumb's first turned 30
    degrees away from the palm; the surface elements stay in their bones' frames."""
    topo = body.topology
    quats = np.tile([1.0, 0.0, 0.0, 0.0], (len(topo.bones), 1))
    for s in SIDES:
        for finger in FINGERS:
            for seg in ("01", "02", "03"):
                turn = rotation_about(X, np.radians(25.0))
                if seg == "01":
                    spread = 30.0 if finger == "thumb" else 10.0
                    turn = rotation_about(Y, np.radians(spread)) @ turn
                quats[topo.bone_index[finger_bone_name(finger, seg, s)]] = \
                    quat_wxyz_from_matrix(turn)
    sk = body.skeleton
    curled = world_from_local(sk, quats, sk.rest_frames[0, :3, 3]).frames
    return dataclasses.replace(body, skeleton=Skeleton(topo, curled, sk.lengths))


@pytest.fixture(scope="module")
def session():
    logging.getLogger("selfcontact_retarget").setLevel(logging.ERROR)
    return simulation.simulate("default", seed=3, script="contacts", noise="realistic",
                               calibration=False)


def test_a_curled_finger_rest_poses_the_avatar_like_a_straight_one(session) -> None:
    avatar = simulation.true_profiles(bodies.performer_body("heavy"), session.wearables)[1]
    curled = curled_rest(avatar.body)
    assert not np.allclose(curled.skeleton.rest_frames, avatar.body.skeleton.rest_frames)
    whole = arrays_of(session.performance)
    # the clap, the clasped hands and the hand on the belly
    data = TrackerArrays(*(getattr(whole, f.name)[:600] for f in dataclasses.fields(whole)))
    straight_out = RetargetSolver(session.profile, avatar).solve(data)
    curled_out = RetargetSolver(session.profile, curled, avatar.sacrum_height).solve(data)
    straight = world_from_local(avatar.body.skeleton, straight_out.local_quats,
                                straight_out.root).frames
    bent = world_from_local(curled.skeleton, curled_out.local_quats, curled_out.root).frames
    assert np.abs(bent - straight).max() < 1e-9
