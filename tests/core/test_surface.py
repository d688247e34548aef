"""Surface elements: closest points, parameters, signed distances, raw weights, batching."""

import numpy as np
import pytest

from selfcontact_retarget.core.conventions import DISTANCE_EPSILON
from selfcontact_retarget.core.geometry import transforms as tf
from selfcontact_retarget.core.model.body_model import BodyModel, Capsule
from selfcontact_retarget.core.model.pose import BodyPose, rest_pose, world_from_local
from selfcontact_retarget.core.model.surface import (
    FLOOR,
    KIND_CAPSULE,
    KIND_FLOOR,
    KIND_SPHERE,
    KIND_TRIANGLE,
    SurfaceElements,
    raw_weights,
)
from tests.core.bodies import standing_body

RNG = np.random.default_rng(2023)


def random_pose(body: BodyModel, rng: np.random.Generator, batch: tuple[int, ...] = (),
                spread: float = 0.6) -> BodyPose:
    """A random pose (rest lengths): small random local rotations everywhere."""
    n = len(body.topology.bones)
    axis = rng.normal(size=(*batch, n, 3))
    angle = rng.uniform(-spread, spread, size=(*batch, n))
    quats = tf.quat_wxyz_from_matrix(tf.axis_angle_matrix(axis, angle))
    root = body.skeleton.rest_frames[0, :3, 3] + rng.normal(scale=0.2, size=(*batch, 3))
    return world_from_local(body.skeleton, quats, root)


@pytest.fixture(scope="module")
def body() -> BodyModel:
    return standing_body()


@pytest.fixture(scope="module")
def elements(body: BodyModel) -> SurfaceElements:
    return SurfaceElements.from_body(body)


def test_element_order_names_and_bones(body: BodyModel, elements: SurfaceElements) -> None:
    c, s, t = elements.counts
    assert (c, s) == (len(body.capsules), len(body.spheres))
    assert t == sum(len(m.triangles) for m in body.meshes)
    assert len(elements) == c + s + t + 1
    assert elements.names[-1] == FLOOR and elements.kinds[-1] == KIND_FLOOR
    assert elements.bones[-1] == -1
    assert list(elements.kinds[:c]) == [KIND_CAPSULE] * c
    assert list(elements.kinds[c:c + s]) == [KIND_SPHERE] * s
    assert list(elements.kinds[c + s:-1]) == [KIND_TRIANGLE] * t
    index = body.topology.bone_index
    assert elements.bones[elements.index["forearm_l"]] == index["forearm_l"]
    assert elements.bones[elements.index["skull"]] == index["head"]
    assert elements.meshes[elements.index["palm_l[0]"]] == "palm_l"
    assert elements.bones[elements.index["palm_l[0]"]] == index["hand_l"]


def test_only_keeps_a_subset_in_element_order(body: BodyModel) -> None:
    subset = SurfaceElements.from_body(body, only=["floor", "torso[2]", "skull", "thigh_l"])
    assert subset.names == ("thigh_l", "skull", "torso[2]", "floor")
    with pytest.raises(KeyError, match="no surface elements"):
        SurfaceElements.from_body(body, only=["tail"])


def test_sphere_closest_point_and_parameters(body: BodyModel,
                                             elements: SurfaceElements) -> None:
    pose = random_pose(body, RNG)
    posed = elements.at_pose(pose)
    k = elements.index["skull"]
    sphere = body.sphere("skull")
    head = pose.bone_frame("head")
    centre = tf.transform_points(head, sphere.center)
    points = centre + RNG.normal(scale=0.2, size=(20, 3))
    res = posed.closest(points)
    d = points - centre
    dist = np.linalg.norm(d, axis=-1)
    np.testing.assert_allclose(res.distances[:, k], dist - sphere.radius, atol=1e-12)
    np.testing.assert_allclose(res.points[:, k], centre + sphere.radius * d / dist[:, None],
                               atol=1e-12)
    local_dir = (d / dist[:, None]) @ head[:3, :3]
    np.testing.assert_allclose(res.parameters[:, k, :3], local_dir, atol=1e-12)
    assert np.all(res.parameters[:, k, 3] == 0)


def test_capsule_of_equal_radii_is_exact(body: BodyModel) -> None:
    # Equal radii: the closest point is the segment distance minus the radius, exactly.
    cylinder = BodyModel(body.skeleton, (Capsule("thigh_l", 0.06, 0.06),))
    elements = SurfaceElements.from_body(cylinder)
    pose = random_pose(body, RNG)
    frame = pose.bone_frame("thigh_l")
    head, axis = frame[:3, 3], frame[:3, 2]
    length = pose.lengths[body.topology.bone_index["thigh_l"]]
    points = head + RNG.normal(scale=0.3, size=(200, 3)) + 0.5 * length * axis
    res = elements.at_pose(pose).closest(points)
    # brute force over the axis segment
    s = np.linspace(0.0, 1.0, 20001)
    axis_points = head + (s * length)[:, None] * axis
    brute = np.min(np.linalg.norm(points[:, None] - axis_points[None], axis=-1), axis=1)
    np.testing.assert_allclose(res.distances[:, 0], brute - 0.06, atol=1e-4 * length)
    np.testing.assert_allclose(np.linalg.norm(res.points[:, 0] - points, axis=-1),
                               np.abs(brute - 0.06), atol=1e-4 * length)


def test_tapered_capsule_points_lie_on_the_surface_with_signed_distance(
        body: BodyModel, elements: SurfaceElements) -> None:
    pose = random_pose(body, RNG)
    posed = elements.at_pose(pose)
    k = elements.index["forearm_r"]
    cap = body.capsule("forearm_r")
    frame = pose.bone_frame("forearm_r")
    length = pose.lengths[body.topology.bone_index["forearm_r"]]
    head, axis = frame[:3, 3], frame[:3, 2]
    points = head + RNG.normal(scale=0.15, size=(300, 3)) + 0.5 * length * axis
    res = posed.closest(points)
    t = res.parameters[:, k, 0]
    assert np.all((t >= 0) & (t <= 1))
    expected_t = np.clip((points - head) @ axis / length, 0, 1)
    np.testing.assert_allclose(t, expected_t, atol=1e-12)
    radius = cap.radius_head + t * (cap.radius_tail - cap.radius_head)
    axis_points = head + (t * length)[:, None] * axis
    np.testing.assert_allclose(np.linalg.norm(res.points[:, k] - axis_points, axis=-1), radius,
                               atol=1e-12)
    inside = np.linalg.norm(points - axis_points, axis=-1) < radius
    assert inside.any() and (~inside).any()
    assert np.all(res.distances[inside, k] < 0) and np.all(res.distances[~inside, k] > 0)
    # the radial direction is stored in the bone frame and is orthogonal to the axis in it
    # except on the end caps
    radial = res.parameters[:, k, 1:]
    np.testing.assert_allclose(np.linalg.norm(radial, axis=-1), 1.0, atol=1e-12)
    middle = (t > 0) & (t < 1)
    np.testing.assert_allclose(radial[middle, 2], 0.0, atol=1e-12)


def test_triangle_closest_points_match_brute_force(body: BodyModel,
                                                   elements: SurfaceElements) -> None:
    pose = random_pose(body, RNG)
    posed = elements.at_pose(pose)
    c, s, _ = elements.counts
    ks = [elements.index[n] for n in ("torso[0]", "jaw[2]", "palm_l[3]", "sole_r[1]")]
    # dense barycentric sampling of each triangle
    n = 300
    i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
    keep = i + j <= n
    bary = np.stack([i[keep], j[keep], n - i[keep] - j[keep]], axis=-1) / n
    for k in ks:
        tri = posed.triangles[k - c - s]
        centroid = tri.mean(axis=0)
        points = centroid + RNG.normal(scale=0.1, size=(40, 3))
        res = posed.closest(points)
        samples = bary @ tri
        brute = np.min(np.linalg.norm(points[:, None] - samples[None], axis=-1), axis=1)
        ours = np.abs(res.distances[:, k])
        edge = np.max(np.linalg.norm(tri - np.roll(tri, 1, axis=0), axis=-1))
        assert np.all(ours <= brute + 1e-12)
        assert np.all(ours >= brute - 2.0 * edge / n)
        w = res.parameters[:, k, :3]
        assert np.all(w >= -1e-12) and np.allclose(w.sum(axis=-1), 1.0)
        np.testing.assert_allclose(w @ tri, res.points[:, k], atol=1e-12)
        normal = np.cross(tri[1] - tri[0], tri[2] - tri[0])
        side = np.sign((points - res.points[:, k]) @ normal)
        np.testing.assert_array_equal(np.sign(res.distances[:, k]), side)


def test_triangle_normals_point_outward_of_their_winding(body: BodyModel,
                                                         elements: SurfaceElements) -> None:
    posed = elements.at_pose(rest_pose(body.skeleton))
    tri = posed.triangles
    expected = tf.normalized(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]))
    np.testing.assert_allclose(posed.triangle_normals, expected, atol=1e-12)


def test_floor_element(body: BodyModel, elements: SurfaceElements) -> None:
    posed = elements.at_pose(rest_pose(body.skeleton))
    points = RNG.normal(size=(10, 3))
    res = posed.closest(points)
    np.testing.assert_allclose(res.points[:, -1], points * [1, 1, 0], atol=0)
    np.testing.assert_allclose(res.distances[:, -1], points[:, 2])
    np.testing.assert_allclose(res.parameters[:, -1, :2], points[:, :2])


def test_parameters_name_the_same_point_and_survive_rigid_motion(
        body: BodyModel, elements: SurfaceElements) -> None:
    pose = random_pose(body, RNG)
    points = pose.joint_positions()[::3] + RNG.normal(scale=0.05, size=(1, 3))
    res = elements.at_pose(pose).closest(points)
    np.testing.assert_allclose(elements.at_pose(pose).points_from_parameters(res.parameters),
                               res.points, atol=1e-12)
    # Moving the whole body rigidly moves every element point with it; the parameters of the
    # body-attached elements stay the same (the floor's do not: it does not move).
    motion = tf.rigid_from_rotation_translation(tf.axis_angle_matrix([0, 0, 1], 0.7),
                                                [0.3, -0.2, 0.0])
    moved = BodyPose(body.topology, motion @ pose.frames, pose.lengths)
    res_moved = elements.at_pose(moved).closest(tf.transform_points(motion, points))
    np.testing.assert_allclose(res_moved.parameters[:, :-1], res.parameters[:, :-1], atol=1e-9)
    np.testing.assert_allclose(res_moved.distances[:, :-1], res.distances[:, :-1], atol=1e-9)


def test_batch_agrees_with_single_frames(body: BodyModel, elements: SurfaceElements) -> None:
    poses = random_pose(body, RNG, batch=(4,))
    points = RNG.normal(scale=0.4, size=(4, 9, 3)) + np.array([0.0, 0.0, 1.0])
    batch = elements.at_pose(poses).closest(points)
    decoded = elements.at_pose(poses).points_from_parameters(batch.parameters)
    for f in range(4):
        single = elements.at_pose(poses[f]).closest(points[f])
        for got, want in ((batch.points[f], single.points),
                          (batch.distances[f], single.distances),
                          (batch.parameters[f], single.parameters),
                          (batch.normals[f], single.normals)):
            np.testing.assert_allclose(got, want, atol=1e-12, rtol=0)
        np.testing.assert_allclose(decoded[f], single.points, atol=1e-12)
    # one set of points against a batch of poses broadcasts
    shared = elements.at_pose(poses).closest(points[0])
    np.testing.assert_allclose(shared.points[2], elements.at_pose(poses[2]).closest(
        points[0]).points, atol=1e-12)


def test_body_without_spheres_or_meshes(body: BodyModel) -> None:
    bare = BodyModel(body.skeleton, body.capsules[:2])
    elements = SurfaceElements.from_body(bare)
    assert elements.counts == (2, 0, 0)
    res = elements.at_pose(rest_pose(body.skeleton)).closest(np.zeros((3, 3)))
    assert res.points.shape == (3, 3, 3)
    assert np.all(np.isfinite(res.parameters))


def test_raw_weights_by_kind() -> None:
    kinds = np.array([KIND_SPHERE, KIND_CAPSULE, KIND_TRIANGLE, KIND_TRIANGLE, KIND_FLOOR])
    v = np.array([[0.0, 0.0, 0.2], [0.1, 0.0, 0.1], [0.0, 0.1, 0.1], [0.0, 0.0, -0.1],
                  [0.0, 0.0, 0.5]])
    normals = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0], [0.0, 0.0, 1.0], [0.0, 0.0, 1.0],
                        [0.0, 0.0, 1.0]])
    w = raw_weights(kinds, v, normals)
    np.testing.assert_allclose(w, [1 / 0.04, np.sin(np.pi / 4) / 0.02, np.cos(np.pi / 4) / 0.02,
                                   0.0, 1 / 0.25])
    # touching and below-floor offsets give the clamped weight, never inf or NaN
    touch = raw_weights(kinds, np.zeros((5, 3)), normals)
    assert np.all(np.isfinite(touch))
    np.testing.assert_allclose(touch, 1.0 / DISTANCE_EPSILON**2)
    below = raw_weights(np.array([KIND_FLOOR]), np.array([[0.0, 0.0, -0.3]]),
                        np.array([[0.0, 0.0, 1.0]]))
    np.testing.assert_allclose(below, 1.0 / DISTANCE_EPSILON**2)


def test_batched_joint_positions_agree_with_single_frames(body: BodyModel) -> None:
    # BodyPose.joint_positions over a batch of poses (the solver's batch path relies on it).
    poses = random_pose(body, RNG, batch=(3,))
    batch = poses.joint_positions()
    assert batch.shape == (3, len(body.topology.joint_names), 3)
    for f in range(3):
        np.testing.assert_allclose(batch[f], poses[f].joint_positions(), atol=1e-15)


def test_touching_offsets_weigh_fully_whatever_their_direction() -> None:
    # within epsilon the offset's direction is rounding noise: behind a triangle or along a
    # capsule's axis, a touching element still gets the full weight
    kinds = np.array([KIND_TRIANGLE, KIND_CAPSULE])
    v = np.array([[0.0, 0.0, -1e-6], [0.0, 0.0, 1e-6]])
    n = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0]])
    np.testing.assert_allclose(raw_weights(kinds, v, n), 1.0 / DISTANCE_EPSILON**2)
