"""The bundled average woman comes twice, one body under two rigs: MPFB's game_engine rig and a
Mixamo-named one. The two rigs place their limb joints identically but their spines differ: the
game_engine spine starts 8 cm above the hip centre and 4 cm behind it (the pelvis bone leans back
as the performer model's does, 10 cm up and 5 cm back), the Mixamo spine 17 cm straight above
it. Retargeting the same take onto both must put the limbs in the same places: the trunk is one
body, whatever bones a rig draws inside it."""

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from selfcontact_retarget.core.model.pose import world_from_local  # noqa: E402
from selfcontact_retarget.production.solving import build_solver  # noqa: E402

from .bake_support import MIXAMO, WOMAN, calibrated, performance  # noqa: E402

pytestmark = [pytest.mark.blender, pytest.mark.usefixtures("registered")]

# joints both rigs place within a millimetre of each other in their rest poses
SHARED_JOINTS = ("shoulder_l", "shoulder_r", "elbow_l", "elbow_r", "wrist_l", "wrist_r",
                 "hip_l", "hip_r", "knee_l", "knee_r", "ankle_l", "ankle_r")


@pytest.fixture(scope="module")
def twins():
    """Each twin's calibrated profile and the true performer's contact-script stretch solved
    onto it: {file stem: (profile, joint positions (F, J, 3))}."""
    user, take = performance()
    out = {}
    for path in (WOMAN, MIXAMO):
        _armature, profile = calibrated(path)
        solved = build_solver(user, profile).solve(take)
        pose = world_from_local(profile.body.skeleton, solved.local_quats, solved.root)
        out[path.stem] = (profile, pose.joint_positions())
    return out


def _joint_indices(profile):
    names = profile.body.topology.joint_names
    return [names.index(j) for j in SHARED_JOINTS]


def test_the_twins_share_their_limb_joints_at_rest(twins):
    (woman, _), (mixamo, _) = twins.values()
    a = woman.body.skeleton.joint_positions()
    b = mixamo.body.skeleton.joint_positions()
    for joint in SHARED_JOINTS:
        assert np.linalg.norm(a[joint] - b[joint]) < 1e-3, joint
    # ... while their spines differ (so the test below is about the trunk, not the limbs)
    assert np.linalg.norm(a["spine_root"] - b["spine_root"]) > 0.05


def test_the_twins_are_posed_alike(twins):
    (woman, joints_a), (mixamo, joints_b) = twins.values()
    ia, ib = _joint_indices(woman), _joint_indices(mixamo)
    gap = np.linalg.norm(joints_a[:, ia] - joints_b[:, ib], axis=-1)  # (F, J) metres
    # The pelvis turns from its own rest: median 1.2 mm, at most 3.3 mm at the shoulders and
    # wrists and 4.9 mm at the ankles (copying the performer's world pelvis instead leaned the
    # upright-hipped Mixamo twin back 27 degrees: median 101 mm, 210 mm at the shoulders).
    assert np.median(gap) < 0.005, f"median {1000 * np.median(gap):.1f} mm"
    assert gap.max() < 0.01, (f"max {1000 * gap.max():.1f} mm at "
                              f"{SHARED_JOINTS[int(np.argmax(gap.max(axis=0)))]}")
