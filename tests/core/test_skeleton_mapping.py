"""Mapping by structure: skeletons built from a simulated performer's true body, with their
bones renamed and shuffled, map back onto the canonical bones they were made from."""

import numpy as np
import pytest

from selfcontact_retarget.core.geometry import transforms as tf
from selfcontact_retarget.core.model.humanoid import FINGERS, SIDES, finger_bone_name
from selfcontact_retarget.core.model.skeleton_mapping import (
    STRUCTURE_PRESET,
    SkeletonRest,
    map_by_structure,
)
from selfcontact_retarget.simulation.bodies import performer_body


def _canonical_skeleton(metacarpals: bool = True):
    """(names, parent names, heads, tails) of the default performer's canonical skeleton."""
    skeleton = performer_body("default").skeleton
    joints = skeleton.joint_positions()
    bones = [b for b in skeleton.topology.bones
             if metacarpals or b.kind.value != "metacarpal"]
    kept = {b.name for b in bones}
    names, parents, heads, tails = [], [], [], []
    for b in bones:
        parent = b.parent
        while parent is not None and parent not in kept:
            parent = skeleton.topology.bone(parent).parent
        names.append(b.name)
        parents.append(parent)
        heads.append(joints[b.head])
        tails.append(joints[b.tail])
    return names, parents, np.array(heads), np.array(tails)


def _add(names, parents, heads, tails, name, parent, head, tail):
    names.append(name)
    parents.append(parent)
    heads = np.vstack([heads, head])
    tails = np.vstack([tails, tail])
    return heads, tails


def _renamed(names, parents, heads, tails, seed=0, rotation=None, up=(0.0, 0.0, 1.0)):
    """The skeleton with meaningless names in a shuffled order; returns it and old -> new."""
    rotation = np.eye(3) if rotation is None else rotation
    rng = np.random.default_rng(seed)
    order = rng.permutation(len(names))
    new_name = {names[i]: f"bone_{k:03d}" for k, i in enumerate(order)}
    # parents must come from the shuffled positions
    position = {names[i]: k for k, i in enumerate(order)}
    rest = SkeletonRest.of([new_name[names[i]] for i in order],
                           [-1 if parents[i] is None else position[parents[i]] for i in order],
                           heads[order] @ rotation.T, tails[order] @ rotation.T, up)
    return rest, new_name


def _expected(new_name, canonical):
    return {c: new_name[c] for c in canonical}


def test_a_renamed_canonical_skeleton_maps_back_onto_every_bone():
    names, parents, heads, tails = _canonical_skeleton()
    rest, new_name = _renamed(names, parents, heads, tails)
    result = map_by_structure(rest)
    m = result.mapping
    assert m.complete and m.preset == STRUCTURE_PRESET
    assert dict(m.bone_map) == _expected(new_name, names)
    assert m.topology.vertebrae == 12 and m.topology.clavicle_vertebra == 5
    assert all(0.5 <= b.confidence <= 1.0 for b in result.matches)
    assert len(result.report()) >= len(names)


@pytest.mark.parametrize("facing", ["+y", "+x"])
def test_left_and_right_follow_the_rest_positions_whatever_the_facing_and_up(facing):
    names, parents, heads, tails = _canonical_skeleton()
    # turned to face +Y (a mirror would swap the sides: a rotation must not), or Y up facing +X
    if facing == "+y":
        rotation, up = tf.axis_angle_matrix(np.array([0.0, 0.0, 1.0]), np.pi), (0, 0, 1)
    else:
        rotation = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, 1.0], [-1.0, 0.0, 0.0]])
        up = (0, 1, 0)
    rest, new_name = _renamed(names, parents, heads, tails, seed=1, rotation=rotation, up=up)
    assert dict(map_by_structure(rest).mapping.bone_map) == _expected(new_name, names)


def test_extra_bones_root_twists_end_bones_and_tip_bones_are_passed_over():
    names, parents, heads, tails = _canonical_skeleton()
    z = np.array([0.0, 0.0, 1.0])
    index = {n: k for k, n in enumerate(names)}
    heads, tails = _add(names, parents, heads, tails, "root", None, np.zeros(3), 0.1 * z)
    parents[index["pelvis"]] = "root"
    for side in SIDES:
        for bone in ("upperarm", "forearm", "thigh"):
            b = index[f"{bone}_{side}"]
            mid = 0.5 * (heads[b] + tails[b])
            heads, tails = _add(names, parents, heads, tails, f"{bone}_twist_{side}",
                                f"{bone}_{side}", mid, tails[b])
        for finger in FINGERS:
            last = index[finger_bone_name(finger, "03", side)]
            tip = tails[last] + 0.3 * (tails[last] - heads[last])
            heads, tails = _add(names, parents, heads, tails, f"{finger}_tip_{side}",
                                finger_bone_name(finger, "03", side), tails[last], tip)
    head = index["head"]
    heads, tails = _add(names, parents, heads, tails, "head_end", "head", tails[head],
                        tails[head] + 0.05 * z)
    rest, new_name = _renamed(names, parents, heads, tails, seed=2)
    m = map_by_structure(rest).mapping
    canonical = [n for n in names if "twist" not in n and "tip" not in n
                 and n not in ("root", "head_end")]
    assert dict(m.bone_map) == _expected(new_name, canonical)
    assert dict(m.finger_tips) == {f"{f}_tip_{s}": new_name[f"{f}_tip_{s}"]
                                   for s in SIDES for f in FINGERS}


def test_three_phalanges_and_a_tip_bone_are_not_read_as_a_metacarpal():
    names, parents, heads, tails = _canonical_skeleton(metacarpals=False)
    index = {n: k for k, n in enumerate(names)}
    for side in SIDES:
        for finger in FINGERS:
            last = index[finger_bone_name(finger, "03", side)]
            heads, tails = _add(names, parents, heads, tails, f"{finger}_04_{side}",
                                finger_bone_name(finger, "03", side), tails[last],
                                tails[last] + 0.2 * (tails[last] - heads[last]))
    rest, new_name = _renamed(names, parents, heads, tails, seed=3)
    m = map_by_structure(rest).mapping
    assert m.complete and m.topology.fingers
    assert dict(m.bone_map) == _expected(new_name, [n for n in names if "_04_" not in n])
    assert m.finger_tips["index_tip_l"] == new_name["index_04_l"]


def test_something_that_is_not_a_humanoid_is_reported_not_raised():
    chain = np.array([[0.0, 0.0, k * 0.1] for k in range(6)])
    rest = SkeletonRest.of([f"b{k}" for k in range(5)], [-1, 0, 1, 2, 3], chain[:-1], chain[1:])
    result = map_by_structure(rest)
    assert not result.mapping.complete
    assert any("legs" in line for line in result.report())


def test_malformed_input_says_what_was_expected():
    with pytest.raises(ValueError, match="parents"):
        SkeletonRest.of(["a", "b"], [-1], np.zeros((2, 3)), np.ones((2, 3)))
    with pytest.raises(ValueError, match="heads"):
        SkeletonRest.of(["a", "b"], [-1, 0], np.zeros((3, 3)), np.ones((2, 3)))
    with pytest.raises(ValueError, match="finite"):
        SkeletonRest.of(["a"], [-1], np.full((1, 3), np.nan), np.ones((1, 3)))
