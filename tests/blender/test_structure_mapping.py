"""A bundled avatar whose bones are renamed to meaningless names (bone_017) maps by structure
onto the same canonical bones as by its names, and retargets to the same poses."""

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from selfcontact_retarget.blender.avatar_ops import (  # noqa: E402
    calibrate_armature,
    open_avatar_file,
)
from selfcontact_retarget.blender.bake import rig_pose_map  # noqa: E402
from selfcontact_retarget.blender.rig_mapping import detect_armature_mapping  # noqa: E402
from selfcontact_retarget.core.model.skeleton_mapping import STRUCTURE_PRESET  # noqa: E402
from selfcontact_retarget.production.solving import build_solver  # noqa: E402

from .bake_support import RIG, WOMAN, performance  # noqa: E402

pytestmark = [pytest.mark.blender, pytest.mark.usefixtures("registered")]


def _calibrated_and_solved(armature, take, user):
    calibration, mapping = calibrate_armature(armature, "auto")
    profile = calibration.profile
    frames = build_solver(user, profile).solve(take)
    pm = rig_pose_map(armature, profile)
    bases = pm.basis_chains().take_bases(frames.local_quats, frames.root)
    return mapping, frames, {pm.rig_bones[r]: bases[:, k] for k, r in enumerate(pm.mapped)}


def test_renamed_bones_map_by_structure_and_retarget_to_the_same_poses():
    user, take = performance(90, 40)
    open_avatar_file(WOMAN)
    armature = bpy.data.objects[RIG]
    named, named_frames, named_bases = _calibrated_and_solved(armature, take, user)

    open_avatar_file(WOMAN)
    armature = bpy.data.objects[RIG]
    rng = np.random.default_rng(17)
    bones = list(armature.data.bones)
    renamed = {}
    for k, i in enumerate(rng.permutation(len(bones))):
        old = bones[i].name
        bones[i].name = f"bone_{k:03d}"
        renamed[old] = bones[i].name
    assert not detect_armature_mapping(armature, "mpfb").complete
    mapping, frames, got_bases = _calibrated_and_solved(armature, take, user)

    assert mapping.preset == STRUCTURE_PRESET
    assert dict(mapping.bone_map) == {c: renamed[r] for c, r in named.bone_map.items()}
    assert mapping.topology == named.topology
    assert dict(mapping.toe_bones) == {s: renamed[r] for s, r in named.toe_bones.items()}
    assert np.abs(frames.local_quats - named_frames.local_quats).max() < 1e-6
    assert np.abs(frames.root - named_frames.root).max() < 1e-6
    assert set(got_bases) == {renamed[r] for r in named_bases}
    worst = max(np.abs(got_bases[renamed[r]] - b).max() for r, b in named_bases.items())
    assert worst < 1e-6
