"""The live writer's per-bone product chains give the rig bases that the tree walk of
``RigPoseMap.basis_from_local`` gives, to rounding, on a rig built to have every kind of bone
between its mapped ones: an unmapped root and twist bone with scaled bases, canonical bones the
rig lacks (two fingers hang from the hand, a vertebra is missing), a clavicle parented across
the canonical tree (to the head), rigid, scaled and sheared armature matrices, with and
without following the joints."""

from __future__ import annotations

import numpy as np
import pytest

from selfcontact_retarget.core.formats.profiles import AvatarProfile, RigBinding
from selfcontact_retarget.core.geometry import transforms as tf
from selfcontact_retarget.production.rig_pose import TAKE_BLOCK, RigPoseMap
from tests.core.bodies import standing_body

UNMAPPED = ("index_metacarpal_l", "middle_metacarpal_r", "spine_04")
"""Canonical bones the test rig lacks: their children hang from the bone above them."""


def _random_rigid(rng: np.random.Generator, count: int, reach: float) -> np.ndarray:
    """(count, 4, 4) rigid frames: random rotations, translations within ``reach``."""
    out = np.broadcast_to(np.eye(4), (count, 4, 4)).copy()
    out[:, :3, :3] = tf.matrix_from_quat_wxyz(rng.normal(size=(count, 4)))
    out[:, :3, 3] = rng.uniform(-reach, reach, size=(count, 3))
    return out


def _test_rig(armature_matrix: np.ndarray, follow_joints: bool,
              rng: np.random.Generator) -> RigPoseMap:
    """A rig over the test body: "Root" (unmapped) above the pelvis, a twist bone (unmapped)
    between the left upper arm and forearm, no bones for ``UNMAPPED``, the right clavicle
    hanging from the head; rest matrices the canonical ones moved a little, armature space."""
    body = standing_body()
    topo = body.skeleton.topology
    names, parents = topo.bone_names, topo.parent_indices
    rig_of = {b: f"rig_{b}" for b in names if b not in UNMAPPED}

    def rig_parent(b: str) -> str:
        p = parents[names.index(b)]
        while p >= 0 and names[p] in UNMAPPED:
            p = parents[p]
        return "Root" if p < 0 else rig_of[names[p]]

    bones, rig_parents = ["Root"], [None]
    for b in rig_of:
        parent = rig_parent(b)
        if b == "clavicle_r":
            parent = rig_of["head"]
        if b == "forearm_l":
            bones.append("twist_upperarm_l")
            rig_parents.append(rig_of["upperarm_l"])
            parent = "twist_upperarm_l"
        bones.append(rig_of[b])
        rig_parents.append(parent)
    a_inv = np.linalg.inv(armature_matrix)
    rest = _random_rigid(rng, len(bones), 0.02)
    for i, name in enumerate(bones):
        canonical = name.removeprefix("rig_")
        if canonical in names:
            world = body.skeleton.rest_frames[names.index(canonical)] @ rest[i]
            rest[i] = tf.rigid_from_rotation_translation(world[:3, :3], (a_inv @ world)[:3, 3])
    binding = RigBinding(armature="test", preset="test", bone_map=rig_of,
                         armature_matrix=armature_matrix)
    profile = AvatarProfile(body, binding, sacrum_height=0.95)
    return RigPoseMap.build(profile, bones, rig_parents, rest, follow_joints)


def _armature_matrix(kind: str) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = tf.matrix_from_quat_wxyz(np.array([0.9, 0.1, -0.3, 0.2]))
    m[:3, 3] = (0.4, -1.2, 0.1)
    if kind == "scaled":
        m[:3, :3] *= 1.7
    elif kind == "sheared":
        m[:3, :3] = m[:3, :3] @ np.array([[1.0, 0.3, 0.0], [0.0, 0.8, 0.0], [0.1, 0.0, 1.2]])
    return m


@pytest.mark.parametrize("kind", ["rigid", "scaled", "sheared"])
@pytest.mark.parametrize("follow_joints", [True, False])
def test_chains_give_the_tree_walks_bases(kind, follow_joints):
    rng = np.random.default_rng(7)
    pm = _test_rig(_armature_matrix(kind), follow_joints, rng)
    bones = len(pm.profile.body.skeleton.topology.bones)
    base = _random_rigid(rng, len(pm.rig_bones), 0.05)
    base[:, :3, :3] *= rng.uniform(0.8, 1.2, size=(len(base), 1, 1))  # scaled unmapped bones
    chains = pm.basis_chains(base)
    assert chains.factors.shape[0] >= 2  # the missing metacarpals make two-factor chains
    quats = rng.normal(size=(6, bones, 4))  # not unit: both normalise
    root = rng.uniform(-1.0, 1.0, size=(6, 3))
    want = pm.basis_from_local(quats, root, base)
    got = chains.basis_from_local(quats, root)
    assert got.shape == want.shape == (6, len(pm.rig_bones), 4, 4)
    assert np.abs(got - want).max() < 1e-9
    one = chains.mapped_bases(quats[3], root[3])
    assert np.abs(one - want[3][pm.mapped]).max() < 1e-9
    unmapped = np.setdiff1d(np.arange(len(pm.rig_bones)), pm.mapped)
    assert np.array_equal(got[:, unmapped], np.broadcast_to(base[unmapped], got[:, unmapped].shape))
    if not follow_joints:
        below_root = pm.mapped[~pm.translated]
        assert below_root.size and np.all(got[:, below_root, :3, 3] == 0.0)


@pytest.mark.parametrize("kind", ["rigid", "scaled", "sheared"])
@pytest.mark.parametrize("follow_joints", [True, False])
def test_a_takes_bases_are_the_tree_walks(kind, follow_joints):
    """The bake's path: a whole take at once, over several blocks of frames and a part one."""
    rng = np.random.default_rng(3)
    pm = _test_rig(_armature_matrix(kind), follow_joints, rng)
    bones = len(pm.profile.body.skeleton.topology.bones)
    base = _random_rigid(rng, len(pm.rig_bones), 0.05)
    base[:, :3, :3] *= rng.uniform(0.8, 1.2, size=(len(base), 1, 1))  # scaled unmapped bones
    chains = pm.basis_chains(base)
    layout = chains.factors[chains.factors < 2 * bones]
    assert np.any(layout % 2 == 1)  # the clavicle under the head: transposed rotations
    frames = 2 * TAKE_BLOCK + 37
    quats = rng.normal(size=(frames, bones, 4))
    root = rng.uniform(-1.0, 1.0, size=(frames, 3))
    want = pm.basis_from_local(quats, root, base)[:, pm.mapped]
    got = chains.take_bases(quats, root)
    assert got.shape == want.shape == (frames, len(pm.mapped), 4, 4)
    assert np.abs(got - want).max() < 1e-9
    assert np.abs(chains.take_bases(quats[:1], root[:1]) - want[:1]).max() < 1e-9
    with pytest.raises(ValueError, match=r"same F frames"):
        chains.take_bases(quats, root[:-1])


def test_chains_refuse_rotations_of_another_skeleton():
    pm = _test_rig(np.eye(4), True, np.random.default_rng(0))
    chains = pm.basis_chains()
    with pytest.raises(ValueError, match=r"expected local rotations \(\.\.\., 68, 4\)"):
        chains.mapped_bases(np.zeros((67, 4)), np.zeros(3))
