"""The avatar's skin from a skinned mesh, bpy-free: rig bones onto canonical bones, four
influences that reproduce a vertex's full blend, decimation within the budget with the hands
kept dense, and every kept vertex an original one."""

import numpy as np
import pytest

from selfcontact_retarget.calibration.avatar_skin import (
    avatar_skin,
    canonical_followers,
    canonical_weights,
    decimation_clusters,
    sample_motions,
    skinned_mesh,
)
from selfcontact_retarget.core.model.humanoid import Topology
from selfcontact_retarget.core.model.skin_regions import REGION_INDEX, bone_regions
from tests.core.bodies import standing_body

TOPOLOGY = Topology(vertebrae=3, clavicle_vertebra=3, fingers=True)


def test_unmapped_bones_follow_their_nearest_mapped_ancestor():
    names = ["Root", "hips", "twist", "spine", "child_of_twist"]
    parents = [-1, 0, 1, 1, 2]
    bone_map = {"pelvis": "hips", "spine_01": "spine"}
    out = canonical_followers(names, parents, bone_map, TOPOLOGY)
    pelvis, spine = TOPOLOGY.bone_index["pelvis"], TOPOLOGY.bone_index["spine_01"]
    assert out.tolist() == [len(TOPOLOGY.bones), pelvis, pelvis, spine, pelvis]


def test_a_control_rigs_deform_bones_follow_the_deform_twins_of_their_mechanism_bones():
    """Rigify's breast hangs from ORG-breast, under ORG-spine.003, which no map names: it
    follows DEF-spine.003, the mapped twin that moves as ORG-spine.003 does."""
    names = ["root", "DEF-spine", "DEF-spine.003", "ORG-spine", "ORG-spine.003", "ORG-breast.L",
             "DEF-breast.L", "MCH-eye", "DEF-eye"]
    parents = [-1, 0, 1, 0, 3, 4, 5, 0, 7]
    bone_map = {"pelvis": "DEF-spine", "spine_03": "DEF-spine.003"}
    twins = {"ORG-spine": "DEF-spine", "ORG-spine.003": "DEF-spine.003"}
    out = canonical_followers(names, parents, bone_map, TOPOLOGY, twins)
    b, static = TOPOLOGY.bone_index, len(TOPOLOGY.bones)
    assert out.tolist() == [static, b["pelvis"], b["spine_03"], b["pelvis"], b["spine_03"],
                            b["spine_03"], b["spine_03"], static, static]
    without = canonical_followers(names, parents, bone_map, TOPOLOGY)
    assert without[names.index("DEF-breast.L")] == static  # what the twins fix


def test_a_loop_of_parents_taken_from_constraints_stays_in_rest():
    names = ["hips", "a", "b"]
    parents = [-1, 2, 1]  # a follows b by a constraint, b is a's child
    out = canonical_followers(names, parents, {"pelvis": "hips"}, TOPOLOGY)
    assert out.tolist() == [TOPOLOGY.bone_index["pelvis"], len(TOPOLOGY.bones),
                            len(TOPOLOGY.bones)]


def test_rigify_mechanism_bones_have_deform_twins():
    from selfcontact_retarget.core.model.control_rigs import deform_twins

    names = ["root", "torso", "DEF-spine", "ORG-spine", "MCH-spine", "ORG-breast.L",
             "ORG-face"]
    assert deform_twins(names) == {"ORG-spine": "DEF-spine"}
    assert deform_twins(["root", "hips", "ORG-spine", "DEF-spine"]) == {}  # not a Rigify rig


def test_more_than_four_bones_keep_the_four_that_move_the_vertex_alike():
    skeleton = standing_body(TOPOLOGY).skeleton
    motions = sample_motions(skeleton)
    b = TOPOLOGY.bone_index
    # five groups, two of them rig bones that follow the same canonical bone: four canonical
    # bones, kept exactly
    groups = [[(0, 0.4), (1, 0.2), (2, 0.2), (3, 0.1), (4, 0.1)]]
    followers = {"a": b["spine_01"], "b": b["spine_02"], "c": b["spine_03"],
                 "d": b["clavicle_l"], "e": b["clavicle_l"]}
    mesh = skinned_mesh([[0.1, 0.0, 1.3]], np.zeros((0, 3)), groups, list("abcde"))
    bones, weights, misfit = canonical_weights(mesh, followers, motions)
    assert sorted(bones[0]) == sorted([b["spine_01"], b["spine_02"], b["spine_03"],
                                       b["clavicle_l"]])
    assert misfit[0] == 0.0 and weights.sum() == pytest.approx(1.0)
    # five canonical bones: the least-squares four are nearer the full blend over the samples
    # than the four heaviest, renormalised
    followers["e"] = b["upperarm_l"]
    bones, weights, misfit = canonical_weights(mesh, followers, motions)
    rest = mesh.vertices[0]
    full = sum(w * (motions[:, followers[g], :3, :3] @ rest + motions[:, followers[g], :3, 3])
               for g, w in zip("abcde", [0.4, 0.2, 0.2, 0.1, 0.1], strict=True))
    heaviest = [followers[g] for g in "abcd"]
    naive = sum(w / 0.9 * (motions[:, k, :3, :3] @ rest + motions[:, k, :3, 3])
                for k, w in zip(heaviest, [0.4, 0.2, 0.2, 0.1], strict=True))
    ours = sum(w * (motions[:, k, :3, :3] @ rest + motions[:, k, :3, 3])
               for k, w in zip(bones[0], weights[0], strict=True))
    rms = np.sqrt(np.square(ours - full).sum(axis=1).mean())
    assert rms == pytest.approx(misfit[0], rel=1e-6)
    assert rms < np.sqrt(np.square(naive - full).sum(axis=1).mean())


def test_an_unweighted_vertex_stays_in_rest():
    motions = sample_motions(standing_body(TOPOLOGY).skeleton, count=2)
    mesh = skinned_mesh([[0, 0, 1.0]], np.zeros((0, 3)), [[(0, 1.0)]], ["not_a_bone"])
    bones, weights, _ = canonical_weights(mesh, {}, motions)
    assert bones[0, 0] == len(TOPOLOGY.bones) and weights[0, 0] == 1.0


def test_decimation_keeps_the_budget_and_the_fine_parts_finer():
    rng = np.random.default_rng(4)
    points = rng.random((5000, 3))
    fine = points[:, 0] < 0.2
    cluster = decimation_clusters(points, np.zeros(5000, dtype=np.int64), fine, 1200)
    count = cluster.max() + 1
    assert 1000 < count <= 1200
    per_cluster = np.bincount(cluster)
    assert per_cluster[np.unique(cluster[fine])].mean() < per_cluster[
        np.unique(cluster[~fine])].mean() / 3
    assert (decimation_clusters(points[:50], np.zeros(50, dtype=np.int64), fine[:50], 100)
            == np.arange(50)).all()


def test_the_skin_of_a_box_per_bone():
    """Two boxes, one on the pelvis and one a hand: the skin keeps original vertices, their
    weights, and their regions."""
    from tests.core.meshes import box

    skeleton = standing_body(TOPOLOGY).skeleton
    hand = skeleton.frame("hand_l")[:3, 3]
    v1, t1 = box([-0.15, -0.1, 0.8], [0.15, 0.1, 1.1])
    v2, t2 = box(hand - 0.03, hand + 0.03)
    vertices = np.concatenate([v1, v2])
    triangles = np.concatenate([t1, t2 + 8])
    groups = [[(0, 1.0)]] * 8 + [[(1, 1.0)]] * 8
    mesh = skinned_mesh(vertices, triangles, groups, ["hips", "hand"], "Boxes")
    skin = avatar_skin(mesh, ["hips", "hand"], [-1, 0], [True, True],
                       {"pelvis": "hips", "hand_l": "hand"}, skeleton, budget=100)
    np.testing.assert_array_equal(skin.skin.rest, vertices[skin.source_vertices])
    regions = bone_regions(TOPOLOGY)
    assert set(skin.skin.labels.tolist()) == {REGION_INDEX["torso"], REGION_INDEX["hand_l"]}
    assert (skin.skin.labels == regions[skin.dominant]).all()
    assert len(skin.skin.triangles) == 24
    with pytest.raises(ValueError, match="budget of at least 100"):
        avatar_skin(mesh, ["hips", "hand"], [-1, 0], [True, True], {}, skeleton, budget=5)
