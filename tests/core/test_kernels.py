"""The egocentric kernels against their numpy reference (tests/core/reference): the same posed
elements, closest points, weights, torso penetrations, encodings and decodings (to rounding) on
random bodies and poses and on the benchmark's take."""

import dataclasses
from collections.abc import Callable
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from selfcontact_retarget.core.kernels import surface as kernels
from selfcontact_retarget.core.model.pose import BodyPose
from selfcontact_retarget.core.model.surface import (
    KIND_CAPSULE,
    KIND_FLOOR,
    KIND_SPHERE,
    KIND_TRIANGLE,
    SurfaceElements,
    raw_weights,
)
from selfcontact_retarget.core.retarget import egocentric
from selfcontact_retarget.core.retarget.egocentric import EgocentricMap, decode, encode
from tests.core.bodies import standing_body
from tests.core.reference import egocentric as reference_egocentric
from tests.core.reference import surface as reference_surface
from tests.core.test_egocentric import random_body
from tests.core.test_surface import random_pose
from tests.core.test_torso_inside import shell_and_points

TOLERANCE = 1e-9

KERNELS = SimpleNamespace(
    at_pose=lambda elements, pose: elements.at_pose(pose),
    closest=lambda posed, *a, **k: posed.closest(*a, **k),
    points_from_parameters=lambda posed, q: posed.points_from_parameters(q),
    raw_weights=raw_weights,
    penetration=lambda shell, *a: shell.penetration(*a),
    positions=lambda targets, pose: targets.positions(pose),
    encode=egocentric.encode, decode=egocentric.decode)
"""The production code (the kernels)."""

REFERENCE = SimpleNamespace(
    at_pose=reference_surface.at_pose, closest=reference_surface.closest,
    points_from_parameters=reference_surface.points_from_parameters,
    raw_weights=reference_surface.raw_weights, penetration=reference_surface.penetration,
    positions=reference_egocentric.positions, encode=reference_egocentric.encode,
    decode=reference_egocentric.decode)
"""The numpy reference, called as :data:`KERNELS`."""


def both_paths(compute: Callable[[SimpleNamespace], Any]) -> tuple[Any, Any]:
    """``compute(path)`` by the kernels, then by the numpy reference."""
    return compute(KERNELS), compute(REFERENCE)


def assert_same(compiled: np.ndarray, reference: np.ndarray) -> None:
    assert compiled.shape == reference.shape
    np.testing.assert_array_equal(np.isnan(compiled), np.isnan(reference))
    np.testing.assert_allclose(compiled, reference, atol=TOLERANCE, rtol=0, equal_nan=True)


def test_the_kernels_know_the_element_kinds() -> None:
    assert kernels.KINDS == (KIND_CAPSULE, KIND_SPHERE, KIND_TRIANGLE, KIND_FLOOR)


@pytest.mark.parametrize(("pose_batch", "point_batch"),
                         [((), ()), ((4,), (4,)), ((4,), ()), ((), (3,)), ((1,), (3,))])
def test_closest_points_and_weights_agree(pose_batch: tuple[int, ...],
                                          point_batch: tuple[int, ...]) -> None:
    rng = np.random.default_rng(11)
    body = standing_body()
    elements = SurfaceElements.from_body(body)
    pose = random_pose(body, rng, batch=pose_batch)
    # points all around the body, some on the bones' axes and centres (the fallback directions)
    points = rng.normal(scale=0.4, size=(*point_batch, 12, 3)) + np.array([0.0, 0.0, 1.0])
    first = elements.at_pose(pose if not pose_batch else pose[0])
    points[..., 0, :] = first.capsule_heads[3] + 0.3 * first.capsule_axes[3]
    points[..., 1, :] = first.sphere_centers[0]

    def query(path: SimpleNamespace) -> tuple[np.ndarray, ...]:
        posed = path.at_pose(elements, pose)
        res = path.closest(posed, points)
        v = points[..., :, None, :] - res.points
        return (posed.rotations, posed.capsule_heads, posed.capsule_axes,
                posed.capsule_lengths, posed.sphere_centers, posed.triangles,
                res.points, res.distances, res.parameters, res.normals,
                path.points_from_parameters(posed, res.parameters),
                path.raw_weights(elements.kinds, v, np.broadcast_to(res.normals, v.shape)))

    for compiled, reference in zip(*both_paths(query), strict=True):
        assert_same(compiled, reference)


def test_closest_points_of_some_triangles_only_agree() -> None:
    rng = np.random.default_rng(12)
    body = standing_body()
    elements = SurfaceElements.from_body(body)
    pose = random_pose(body, rng, batch=(3,))
    points = rng.normal(scale=0.3, size=(3, 7, 3)) + np.array([0.0, 0.0, 1.2])
    some = np.array([0, 4, 5], dtype=np.int64)

    def query(path: SimpleNamespace) -> tuple[np.ndarray, ...]:
        res = path.closest(path.at_pose(elements, pose), points, some, full=False)
        return res.points, res.distances, res.parameters, res.normals

    for compiled, reference in zip(*both_paths(query), strict=True):
        assert_same(compiled, reference)


@pytest.mark.parametrize("given", [True, False])
@pytest.mark.parametrize("batch", ["frames", "one pose", "one point set"])
def test_torso_penetration_agrees(given: bool, batch: str) -> None:
    # points scattered around the torso, some inside: the winding number, the depth to the
    # nearest face or cap and that point, from the faces' closest points or computed anew
    elements, shell, pose, points = shell_and_points(4, 50)
    torso = np.array([m == "torso" for m in elements.meshes])
    if batch == "one pose":
        pose, points = pose[1], points[1]
    elif batch == "one point set":
        points = points[2]

    def depths(path: SimpleNamespace) -> tuple[np.ndarray, np.ndarray]:
        posed = path.at_pose(elements, pose)
        if not given:
            return path.penetration(shell, posed, points)
        res = path.closest(posed, points)
        return path.penetration(shell, posed, points, res.distances[..., torso],
                                res.points[..., torso, :])

    (depth, nearest), (ref_depth, ref_nearest) = both_paths(depths)
    assert np.count_nonzero(ref_depth) > 3
    assert_same(depth, ref_depth)
    assert_same(nearest, ref_nearest)


def test_raw_weights_near_and_behind_faces_agree() -> None:
    # offsets at every regime: touching, just behind a face, deep behind, below the floor
    rng = np.random.default_rng(13)
    kinds = np.array([KIND_CAPSULE, KIND_SPHERE, KIND_TRIANGLE, KIND_TRIANGLE, KIND_FLOOR])
    normals = np.broadcast_to(np.array([0.0, 0.0, 1.0]), (200, 5, 3))
    scale = np.exp(rng.uniform(np.log(1e-6), np.log(0.3), size=(200, 5, 1)))
    offsets = rng.normal(size=(200, 5, 3)) * scale
    compiled, reference = both_paths(lambda path: path.raw_weights(kinds, offsets, normals))
    assert_same(compiled, reference)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
@pytest.mark.parametrize("batch", [(), (6,)])
def test_encoding_and_decoding_agree_on_random_bodies(seed: int, batch: tuple[int, ...]) -> None:
    rng = np.random.default_rng(seed)
    source = random_body(rng)
    destination = random_body(rng, vertebrae=int(rng.integers(2, 9)))
    ego = EgocentricMap.build(source, destination)
    pose = random_pose(source, rng, batch=batch, spread=0.8)
    raw = random_pose(destination, rng, batch=batch, spread=0.8)

    def retarget(path: SimpleNamespace) -> tuple[Any, np.ndarray, np.ndarray]:
        enc = path.encode(ego, pose)
        # the decoding takes the directions from the encoding, or again from the offsets
        return (enc, path.decode(ego, enc, raw),
                path.decode(ego, dataclasses.replace(enc, directions=None), raw))

    (enc, dec, dec_again), (ref_enc, ref_dec, ref_dec_again) = both_paths(retarget)
    for field in dataclasses.fields(enc):
        assert_same(np.asarray(getattr(enc, field.name)), np.asarray(getattr(ref_enc,
                                                                              field.name)))
    assert type(enc.support) is type(ref_enc.support)
    assert_same(dec, ref_dec)
    assert_same(dec_again, ref_dec_again)


def test_a_pose_with_nan_gives_nan_where_numpy_does() -> None:
    # a lost tracker can leave NaN in a pose: the solver holds the frames whose results are not
    # finite, so the kernels must put NaN exactly where numpy does (and agree elsewhere)
    rng = np.random.default_rng(21)
    source, destination = random_body(rng), random_body(rng, vertebrae=4)
    ego = EgocentricMap.build(source, destination)
    pose = random_pose(source, rng, batch=(4,))
    raw = random_pose(destination, rng, batch=(4,))
    frames = pose.frames.copy()
    frames[1, 5, 0, 3] = np.nan  # one bone's position
    frames[2] = np.nan  # a whole frame
    pose = BodyPose(pose.topology, frames, pose.lengths)
    shell = ego.source_elements.torso_shell
    assert shell is not None

    def retarget(path: SimpleNamespace) -> tuple[np.ndarray, ...]:
        posed = path.at_pose(ego.source_elements, pose)
        points = path.positions(ego.source_targets, pose)
        res = path.closest(posed, points)
        enc = path.encode(ego, pose)
        depth, nearest = path.penetration(shell, posed, points)
        return (res.points, res.distances, res.parameters, enc.lam, enc.lam_g, enc.tau,
                path.decode(ego, enc, raw), depth, nearest)

    with np.errstate(invalid="ignore"):
        both = both_paths(retarget)
    assert np.isnan(both[1][3]).any()
    for compiled, reference in zip(*both, strict=True):
        assert_same(compiled, reference)


def test_inputs_of_the_wrong_shape_are_refused() -> None:
    # the kernels do not check their indices: a wrong input is refused before it reaches them,
    # saying what was expected, rather than a compiled loop reading past an array
    rng = np.random.default_rng(22)
    source, destination = random_body(rng), random_body(rng, vertebrae=4)
    ego = EgocentricMap.build(source, destination)
    pose = random_pose(source, rng, batch=(2,))
    raw = random_pose(destination, rng, batch=(2,))
    posed = ego.destination_elements.at_pose(raw)
    enc = encode(ego, pose)
    wrong_support = dataclasses.replace(enc, support=np.array([0, 2]))
    few_elements = np.zeros((2, 3, len(ego.names) - 1, 4))
    few_bones = SimpleNamespace(frames=raw.frames[:, :3], lengths=raw.lengths[:, :3])
    for compute, expected in ((lambda: decode(ego, wrong_support, raw), "supporting ankle"),
                              (lambda: posed.points_from_parameters(few_elements),
                               "element parameters"),
                              (lambda: posed.closest(np.zeros((2, 4))), "points"),
                              (lambda: ego.destination_elements.at_pose(few_bones),
                               "bone frames"),
                              (lambda: ego.destination_targets.positions(few_bones),
                               "bone frames")):
        with pytest.raises(ValueError, match=expected):
            compute()


def test_the_benchmark_take_encodes_and_decodes_the_same() -> None:
    # the benchmark's performer, avatar and motion (tests/core/test_solver_fixtures)
    from scripts.bench import setup
    from selfcontact_retarget.core.retarget.solver import RetargetSolver

    user, target, data = setup(48)
    solver = RetargetSolver(user, target)

    _, details = solver.solve_with_detail(data)
    detail = details[0]
    ego = solver.ego

    def retarget(path: SimpleNamespace) -> tuple[np.ndarray, ...]:
        enc = path.encode(ego, detail.user)
        return (enc.lam, enc.tau, path.decode(ego, enc, detail.raw),
                path.decode(ego, path.encode(ego, detail.user[5]), detail.raw[5]))

    for compiled, reference in zip(*both_paths(retarget), strict=True):
        assert_same(compiled, reference)
