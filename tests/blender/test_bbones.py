"""The B-bone maths against Blender's own: on the bundled Rigify rig, posed by turning its FK
controls and tweaks, every deforming B-bone's segment boundaries as ``core.geometry.bbones``
computes them from the evaluated pose (settings read by ``blender.skin_rig``) match
``PoseBone.bbone_segment_matrix`` at the pose and at rest."""

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from selfcontact_retarget.blender.avatar_ops import open_avatar_file  # noqa: E402
from selfcontact_retarget.blender.skin_rig import rig_description  # noqa: E402
from selfcontact_retarget.core.geometry import transforms  # noqa: E402

from .bake_support import AVATARS  # noqa: E402

pytestmark = [pytest.mark.blender, pytest.mark.usefixtures("registered")]

TURNED = ("upper_arm_fk.L", "forearm_fk.L", "hand_fk.L", "thigh_fk.R", "shin_fk.R",
          "spine_fk.001", "spine_fk.003", "chest", "hips", "neck", "f_index.01.L",
          "f_index.02.L", "thumb.02.R", "upper_arm_tweak.L.001", "shin_tweak.R", "brow.T.L.002")


def test_bbone_segments_match_blenders():
    open_avatar_file(AVATARS / "mpfb_female_average_rigify.blend")
    armature = bpy.data.objects["Human.rigify"]
    for bone in armature.pose.bones:
        if "IK_FK" in bone:
            bone["IK_FK"] = 1.0
    rng = np.random.default_rng(7)
    for name in TURNED:
        bone = armature.pose.bones[name]
        bone.rotation_mode = "QUATERNION"
        axis = transforms.normalized(rng.normal(size=3))
        angle = rng.uniform(0.3, 0.9)
        bone.rotation_quaternion = (np.cos(angle / 2), *(np.sin(angle / 2) * axis))
    bpy.context.view_layer.update()
    rig = rig_description(armature)
    evaluated = armature.evaluated_get(bpy.context.evaluated_depsgraph_get())
    poses = np.array([np.array(b.matrix) for b in evaluated.pose.bones])
    worst, checked = 0.0, 0
    for r, bbone in enumerate(rig.bbones):
        if bbone is None:
            continue
        start, end = rig.handles[r]

        def at(h, m):
            return None if h < 0 else m[h]

        got = bbone.boundaries(poses[r], at(start, poses), at(end, poses), at(start, rig.rest),
                               at(end, rig.rest))
        rest = bbone.boundaries(rig.rest[r], at(start, rig.rest), at(end, rig.rest),
                                at(start, rig.rest), at(end, rig.rest), rest=True)
        pose_bone = evaluated.pose.bones[rig.names[r]]
        want = np.array([np.array(pose_bone.bbone_segment_matrix(i, rest=False))
                         for i in range(bbone.segments + 1)])
        want_rest = np.array([np.array(pose_bone.bbone_segment_matrix(i, rest=True))
                              for i in range(bbone.segments + 1)])
        worst = max(worst, float(np.abs(got - want).max()), float(np.abs(rest - want_rest).max()))
        checked += 1
    assert checked > 100  # limbs, spine, fingers and face (automatic and custom handles)
    # Blender computes in float32: a part in ten thousand of a unit axis or a metre
    assert worst < 2e-4, worst
