"""The control rig solve against an independent forward evaluation of a small network: a
mechanism bone that copies half a still bone's rotation, one that copies a control's local
transform, and controls hanging from them; and what it refuses."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from selfcontact_retarget.core.model.control_rigs import BoneConstraint, ControlRigError
from selfcontact_retarget.production.control_rig import ControlMap, ControlRigSolver
from tests.core.profile_samples import sample_avatar

NAMES = ("root_ctrl", "still", "mch", "ctrl", "mch_local", "ctrl2")
PARENTS = (-1, -1, 0, 2, 0, 4)
CONSTRAINTS = (BoneConstraint("mch", "COPY_ROTATION", "still", 0.5),
               BoneConstraint("mch_local", "COPY_TRANSFORMS", "ctrl", 1.0, space="LOCAL/LOCAL"))
CONTROLS = ControlMap("test", ("root_ctrl", "ctrl", "ctrl2"), ("pelvis", "spine_01", "spine_02"))


def _rest(rng):
    rots = Rotation.random(len(NAMES), random_state=rng).as_matrix()
    rest = np.tile(np.eye(4), (len(NAMES), 1, 1))
    rest[:, :3, :3] = rots
    rest[:, :3, 3] = rng.normal(size=(len(NAMES), 3)) * 0.2
    return rest


def _solver(rest, constraints=CONSTRAINTS, no_inherit_rotation=()):
    return ControlRigSolver.build(sample_avatar(), CONTROLS, NAMES, PARENTS, rest,
                                  constraints, rest, no_inherit_rotation)


def _forward(rest, bases):
    """Poses of every bone from the controls' bases (F, 3, 4, 4), written out bone by bone."""
    f = len(bases)
    pose = {}

    def carried(b):
        p = PARENTS[b]
        return pose[p] @ np.linalg.inv(rest[p]) @ rest[b] if p >= 0 else np.broadcast_to(
            rest[b], (f, 4, 4))

    pose[0] = rest[0] @ bases[:, 0]
    pose[1] = np.broadcast_to(rest[1], (f, 4, 4))
    pre = carried(2)
    half = np.empty_like(pre)
    for k in range(f):
        both = Rotation.from_matrix([pre[k, :3, :3], rest[1, :3, :3]])
        half[k] = pre[k]
        half[k, :3, :3] = Slerp([0, 1], both)(0.5).as_matrix()
    pose[2] = half
    pose[3] = carried(3) @ bases[:, 1]
    pose[4] = carried(4) @ bases[:, 1]  # the local copy of ctrl's transform
    pose[5] = carried(5) @ bases[:, 2]
    return pose


def test_the_controls_land_on_their_canonical_bones_through_the_mechanism():
    rng = np.random.default_rng(4)
    rest = _rest(rng)
    solver = _solver(rest)
    profile = solver.profile
    frames = np.tile(profile.body.skeleton.rest_frames, (5, 1, 1, 1))
    turn = Rotation.random(5 * 3, random_state=rng).as_matrix().reshape(5, 3, 3, 3)
    moved = {b: k for k, b in enumerate(("pelvis", "spine_01", "spine_02"))}
    for b, k in moved.items():
        i = profile.body.topology.bone_index[b]
        frames[:, i, :3, :3] = turn[:, k] @ frames[:, i, :3, :3]
        frames[:, i, :3, 3] += rng.normal(size=(5, 3)) * 0.1
    bases = solver.bases_from_world(frames)
    pose = _forward(rest, bases)
    a = profile.rig.armature_matrix
    w0 = profile.body.skeleton.rest_frames
    for bone, canonical in zip(CONTROLS.controls, CONTROLS.canonical, strict=True):
        row = NAMES.index(bone)
        c = profile.body.topology.bone_index[canonical]
        want = np.linalg.inv(a) @ frames[:, c] @ np.linalg.inv(w0[c]) @ a @ rest[row]
        assert np.abs(pose[row] - want).max() < 1e-9, bone


def test_unreproduced_constraints_and_constrained_controls_are_refused():
    rest = _rest(np.random.default_rng(5))
    with pytest.raises(ControlRigError, match=r"'mch'.*damped_track"):
        _solver(rest, (BoneConstraint("mch", "DAMPED_TRACK", "still"),))
    with pytest.raises(ControlRigError, match="non-default"):
        _solver(rest, (BoneConstraint("mch", "COPY_ROTATION", "root_ctrl", plain=False),))
    with pytest.raises(ControlRigError, match="control 'ctrl' is itself constrained"):
        _solver(rest, (BoneConstraint("ctrl", "COPY_ROTATION", "still"),))
    with pytest.raises(ControlRigError, match=r"'mch'.*inherit"):
        _solver(rest, no_inherit_rotation=("mch",))
    # a constraint on a bone no control moves is the rig's own business
    _solver(rest, (BoneConstraint("still", "DAMPED_TRACK", "root_ctrl", influence=0.0),
                   BoneConstraint("mch", "LIMIT_ROTATION")))
