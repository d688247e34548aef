"""Egocentric encoding and decoding against the scalar reference and exact ground truths."""

import numpy as np
import pytest

from selfcontact_retarget.core.model.body_model import (
    BodyModel,
    Capsule,
    CrudeMesh,
    MeshPoint,
    Skeleton,
    Sphere,
)
from selfcontact_retarget.core.model.humanoid import Topology
from selfcontact_retarget.core.model.pose import BodyPose
from selfcontact_retarget.core.retarget.chains import chain_graph
from selfcontact_retarget.core.retarget.egocentric import EgocentricMap, decode, encode
from selfcontact_retarget.core.retarget.targets import TARGETS, limb_of_bone
from tests.core import reference_egocentric as ref
from tests.core.bodies import standing_body
from tests.core.test_surface import random_pose

RNG = np.random.default_rng(77)


def scaled_body(body: BodyModel, k: float) -> BodyModel:
    """``body`` scaled by ``k`` about the world origin: every length, radius and point."""
    frames = body.skeleton.rest_frames.copy()
    frames[:, :3, 3] *= k
    skeleton = Skeleton(body.topology, frames, body.skeleton.lengths * k)
    capsules = tuple(Capsule(c.bone, c.radius_head * k, c.radius_tail * k)
                     for c in body.capsules)
    spheres = tuple(Sphere(s.name, s.bone, s.center * k, s.radius * k) for s in body.spheres)
    meshes = tuple(CrudeMesh(m.name, tuple(MeshPoint(p.name, p.bone, p.position * k)
                                           for p in m.points), m.triangles)
                   for m in body.meshes)
    return BodyModel(skeleton, capsules, spheres, meshes)


def scaled_pose(pose: BodyPose, k: float) -> BodyPose:
    frames = pose.frames.copy()
    frames[..., :3, 3] *= k
    return BodyPose(pose.topology, frames, pose.lengths * k)


def random_body(rng: np.random.Generator, vertebrae: int = 12) -> BodyModel:
    topology = Topology(vertebrae=vertebrae, clavicle_vertebra=min(5, vertebrae - 1) or 1)
    return standing_body(topology, height=rng.uniform(1.1, 2.1))


def test_targets_and_exclusions() -> None:
    names = [t.name for t in TARGETS]
    assert len(names) == 6 + 6 + 10 + 4 and len(set(names)) == len(names)
    body = standing_body()
    ego = EgocentricMap.build(body, body)
    topo = body.topology
    for j, t in enumerate(ego.targets):
        for i, name in enumerate(ego.names):
            bone = ego.source_elements.bones[i]
            own = bone >= 0 and limb_of_bone(topo, topo.bone_names[bone]) == t.limb
            assert ego.active[j, i] == (not own), (t.name, name)
    wrist = [t.name for t in ego.targets].index("wrist_l")
    seen = {n for n, a in zip(ego.names, ego.active[wrist], strict=True) if a}
    assert "forearm_r" in seen and "palm_r[0]" in seen and "torso[0]" in seen and "floor" in seen
    assert not {"forearm_l", "upperarm_l", "palm_l[0]", "index_02_l"} & seen


def test_chain_graph_is_a_tree_over_every_body() -> None:
    for vertebrae, clavicle in ((12, 5), (3, 2), (1, 1)):
        topo = Topology(vertebrae=vertebrae, clavicle_vertebra=clavicle)
        edges = chain_graph(topo)
        nodes = {j for e in edges for j in e}
        assert len(edges) == len(nodes) - 1  # connected (BodyChains finds every path) + tree
        assert not any(j.startswith("vertebra") and j != topo.clavicle_root for j in nodes)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_vectorised_encoding_agrees_with_the_scalar_reference(seed: int) -> None:
    rng = np.random.default_rng(seed)
    source = random_body(rng)
    destination = random_body(rng, vertebrae=int(rng.integers(2, 9)))
    ego = EgocentricMap.build(source, destination)
    pose = random_pose(source, rng, spread=0.8)
    raw = random_pose(destination, rng, spread=0.8)
    enc = encode(ego, pose)
    decoded = decode(ego, enc, raw)
    names = list(ego.names)
    for j, target in enumerate(ego.targets):
        p, support, pairs = ref.encode_target(source, pose, target, names)
        assert enc.support == (0 if support == "ankle_l" else 1)
        for i, pair in enumerate(pairs):
            np.testing.assert_allclose(enc.parameters[j, i], pair.params, atol=1e-9)
            np.testing.assert_allclose(enc.offsets[j, i], pair.v, atol=1e-9)
            assert enc.lam[j, i] == pytest.approx(pair.lam, abs=1e-9)
            assert enc.lam_g[j, i] == pytest.approx(pair.lam_g, abs=1e-9)
            assert enc.tau[j, i] == pytest.approx(pair.tau, abs=1e-9)
        expected = ref.decode_target(destination, raw, target, p, support, pairs)
        np.testing.assert_allclose(decoded[j], expected, atol=1e-9)


def test_batch_encoding_agrees_with_single_frames() -> None:
    source, destination = random_body(RNG), random_body(RNG, vertebrae=4)
    ego = EgocentricMap.build(source, destination)
    poses = random_pose(source, RNG, batch=(5,))
    raws = random_pose(destination, RNG, batch=(5,))
    batch = decode(ego, encode(ego, poses), raws)
    for f in range(5):
        single = decode(ego, encode(ego, poses[f]), raws[f])
        np.testing.assert_allclose(batch[f], single, atol=1e-12)


def test_same_body_same_pose_gives_the_targets_back() -> None:
    body = random_body(RNG)
    ego = EgocentricMap.build(body, body)
    pose = random_pose(body, RNG)
    decoded = decode(ego, encode(ego, pose), pose)
    np.testing.assert_allclose(decoded, ego.source_targets.positions(pose), atol=1e-12)


def test_a_uniformly_scaled_body_gets_uniformly_scaled_targets() -> None:
    # Every x', tau' and h' scales by k, so Eq. 1 returns k p exactly: the normalisation is
    # what makes this hold (without it the offsets v would not scale).
    body = random_body(RNG)
    k = 0.62
    small = scaled_body(body, k)
    ego = EgocentricMap.build(body, small)
    pose = random_pose(body, RNG)
    decoded = decode(ego, encode(ego, pose), scaled_pose(pose, k))
    np.testing.assert_allclose(decoded, k * ego.source_targets.positions(pose), atol=1e-12)


def test_a_touching_target_lands_on_the_same_element_point() -> None:
    # A fingertip exactly on the belly of a body: the avatar's fingertip goes onto the same
    # belly point of a differently shaped avatar, whatever its raw pose does.
    body = standing_body()
    avatar = scaled_body(body, 1.3)
    ego = EgocentricMap.build(body, avatar)
    pose = random_pose(body, RNG, spread=0.3)
    posed = ego.source_elements.at_pose(pose)
    k = ego.names.index("torso[4]")
    tri = posed.triangles[k - ego.source_elements.counts[0] - ego.source_elements.counts[1]]
    touch = tri.mean(axis=0)
    targets = ego.source_targets.positions(pose)
    j = [t.name for t in ego.targets].index("index_tip_r")
    targets[j] = touch
    enc = encode(ego, pose, targets)
    assert enc.lam[j, k] > 0.99
    raw = random_pose(avatar, RNG, spread=0.3)
    decoded = decode(ego, enc, raw)
    on_avatar = ego.destination_elements.at_pose(raw).points_from_parameters(enc.parameters)
    np.testing.assert_allclose(decoded[j], on_avatar[j, k], atol=2e-3)


def test_a_missing_element_is_left_out_of_the_map() -> None:
    body = standing_body()
    no_skull = BodyModel(body.skeleton, body.capsules, (), body.meshes)
    ego = EgocentricMap.build(body, no_skull)
    assert "skull" not in ego.names and ego.missing == ("skull",)
    pose = random_pose(body, RNG)
    decoded = decode(ego, encode(ego, pose), random_pose(body, RNG))
    assert np.all(np.isfinite(decoded))


def test_bodies_listing_their_parts_in_another_order_line_up() -> None:
    body = standing_body()
    shuffled = BodyModel(body.skeleton, body.capsules[::-1], body.spheres, body.meshes[::-1])
    ego = EgocentricMap.build(body, shuffled)
    assert ego.source_elements.names == ego.destination_elements.names
    pose = random_pose(body, RNG)
    decoded = decode(ego, encode(ego, pose), pose)
    np.testing.assert_allclose(decoded, ego.source_targets.positions(pose), atol=1e-12)
