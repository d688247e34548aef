"""Four-segment fingers (three phalanges and a tip bone past the last, as many FBX rigs have):
a rig built from a bundled avatar by splitting each finger's last bone maps its fingers, by
names and by structure, and calibrates every finger with its tip found on the mesh."""

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from selfcontact_retarget.blender.avatar_ops import (  # noqa: E402
    calibrate_armature,
    open_avatar_file,
)
from selfcontact_retarget.core.model.humanoid import FINGERS, SIDES, finger_joint_name  # noqa: E402

from .bake_support import RIG, WOMAN  # noqa: E402

pytestmark = [pytest.mark.blender, pytest.mark.usefixtures("registered")]


def _split_last_phalanges(armature):
    """Each ``<finger>_03_<side>`` ends half way; a new ``<finger>_04_<side>`` carries on to
    where it ended (weights stay with the phalanx, as a tip bone deforms nothing)."""
    bpy.context.view_layer.objects.active = armature
    bpy.ops.object.mode_set(mode="EDIT")
    bones = armature.data.edit_bones
    for side in SIDES:
        for finger in FINGERS:
            last = bones[f"{finger}_03_{side}"]
            tail = last.tail.copy()
            last.tail = (last.head + tail) / 2
            tip = bones.new(f"{finger}_04_{side}")
            tip.head, tip.tail, tip.roll = last.tail, tail, last.roll
            tip.parent, tip.use_connect, tip.use_deform = last, True, False
    bpy.ops.object.mode_set(mode="OBJECT")


def _tips(profile):
    joints = profile.body.skeleton.joint_positions()
    return np.array([joints[finger_joint_name(f, "tip", s)] for s in SIDES for f in FINGERS])


@pytest.fixture(scope="module")
def plain_tips():
    open_avatar_file(WOMAN)
    calibration, _ = calibrate_armature(bpy.data.objects[RIG])
    return _tips(calibration.profile)


@pytest.mark.parametrize("renamed", [False, True])
def test_every_finger_calibrates_with_its_tip_on_the_mesh(plain_tips, renamed):
    open_avatar_file(WOMAN)
    armature = bpy.data.objects[RIG]
    _split_last_phalanges(armature)
    if renamed:
        for k, bone in enumerate(sorted(armature.data.bones, key=lambda b: b.name)):
            bone.name = f"bone_{k:03d}"
    calibration, mapping = calibrate_armature(armature, "auto")
    assert mapping.complete and mapping.topology.fingers
    assert len(mapping.finger_tips) == 10
    assert mapping.preset == ("structure" if renamed else "mpfb")
    assert calibration.errors == ()
    assert not [w for w in calibration.warnings if "fingertip" in w or "capsule" in w]
    capsules = {c.bone for c in calibration.profile.body.capsules}
    assert all(f"{f}_0{k}_{s}" in capsules for s in SIDES for f in FINGERS for k in (1, 2, 3))
    # found by the rays on the same mesh as on the unsplit rig (the tip bone aims the thumb's
    # ray along its own last phalanx: 7.8 mm from the unsplit rig's tip, the others 1.5 to 2.7)
    assert np.linalg.norm(_tips(calibration.profile) - plain_tips, axis=-1).max() < 0.01
