"""The torso's inside test: the open crude mesh closed over its boundary loops, the generalised
winding number, and the depth to the nearest point of the closed surface."""

from collections import Counter

import numpy as np
import pytest

from selfcontact_retarget.core.geometry import transforms as tf
from selfcontact_retarget.core.geometry.winding import boundary_loops, consistently_wound, loop_caps
from selfcontact_retarget.core.model.body_model import BodyModel
from selfcontact_retarget.core.model.pose import BodyPose, rest_pose, world_from_local
from selfcontact_retarget.core.model.surface import ClosedShell, PosedSurface, SurfaceElements
from selfcontact_retarget.core.retarget.egocentric import EgocentricMap
from selfcontact_retarget.core.retarget.solid import SolidElements, pushed_out
from selfcontact_retarget.simulation import bodies
from tests.core.reference.winding import winding_numbers

RNG = np.random.default_rng(7)

# A unit cube [0, 1]^3, every face wound counter-clockwise seen from outside.
CUBE_POINTS = np.array([[x, y, z] for z in (0.0, 1.0) for y in (0.0, 1.0) for x in (0.0, 1.0)])
CUBE_FACES = np.array([
    [0, 2, 1], [1, 2, 3],  # z = 0
    [4, 5, 6], [5, 7, 6],  # z = 1
    [0, 1, 4], [1, 5, 4],  # y = 0
    [2, 6, 3], [3, 6, 7],  # y = 1
    [0, 4, 2], [2, 4, 6],  # x = 0
    [1, 3, 5], [3, 7, 5],  # x = 1
])


def directed_edges(triangles: np.ndarray) -> Counter:
    return Counter((int(a), int(b)) for t in triangles
                   for a, b in ((t[0], t[1]), (t[1], t[2]), (t[2], t[0])))


def is_closed_and_consistent(triangles: np.ndarray) -> bool:
    """Every edge used by exactly two triangles, once each way."""
    edges = directed_edges(triangles)
    return all(n == 1 and edges[(b, a)] == 1 for (a, b), n in edges.items())


def test_winding_number_of_a_closed_cube_is_one_inside_and_zero_outside() -> None:
    triangles = CUBE_POINTS[CUBE_FACES]
    inside = RNG.uniform(0.02, 0.98, size=(200, 3))
    outside = RNG.uniform(-2.0, 3.0, size=(2000, 3))
    outside = outside[np.any((outside < -0.02) | (outside > 1.02), axis=-1)]
    np.testing.assert_allclose(winding_numbers(inside, triangles), 1.0, atol=1e-12)
    np.testing.assert_allclose(winding_numbers(outside, triangles), 0.0, atol=1e-12)
    # wound the other way round, the inside counts -1
    np.testing.assert_allclose(winding_numbers(inside, triangles[:, [0, 2, 1]]), -1.0,
                               atol=1e-12)


def test_an_open_cube_is_capped_over_its_hole_with_one_winding() -> None:
    open_box = CUBE_FACES[[0, 1, 4, 5, 6, 7, 8, 9, 10, 11]]  # the top (z = 1) is missing
    loops = boundary_loops(open_box)
    assert len(loops) == 1 and sorted(loops[0].tolist()) == [4, 5, 6, 7]
    caps = loop_caps(open_box)
    assert caps.shape == (2, 3)
    closed = np.concatenate([open_box, caps])
    assert is_closed_and_consistent(closed)
    inside = RNG.uniform(0.02, 0.98, size=(100, 3))
    np.testing.assert_allclose(winding_numbers(inside, CUBE_POINTS[closed]), 1.0, atol=1e-12)
    # without the cap the winding number is not an integer: the hole's solid angle is missing
    assert np.all(winding_numbers(inside, CUBE_POINTS[open_box]) < 1.0 - 1e-3)


def test_faces_wound_against_their_neighbours_are_rewound() -> None:
    scrambled = CUBE_FACES.copy()
    flipped = [1, 4, 7, 10]
    scrambled[flipped] = scrambled[flipped][:, [0, 2, 1]]
    assert not is_closed_and_consistent(scrambled)
    wound = consistently_wound(scrambled)
    assert is_closed_and_consistent(wound)
    # the majority's winding (outward) is kept: the flipped four are turned back
    np.testing.assert_array_equal(wound, CUBE_FACES)


# The true bodies of the virtual performer: their torso points lie on a plausible trunk (the
# test body's are scattered at random around one, which is no shape to be inside of).
BODIES = [(name, bodies.performer_body(name).body) for name in sorted(bodies.PRESETS)]


def torso_points(elements: SurfaceElements, posed: PosedSurface) -> dict[str, np.ndarray]:
    """World position (3,) of every torso point, by name, at ``posed``."""
    shell = elements.torso_shell
    assert shell is not None
    out = {}
    for face in shell.faces:
        for k, name in enumerate(elements.triangle_points[face]):
            out[name] = posed.triangles[face, k]
    return out


def inside_depths(body: BodyModel, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(winding numbers (N,), depths (N,)) of world points (N, 3) on ``body`` at rest."""
    elements = SurfaceElements.from_body(body)
    posed = elements.at_pose(rest_pose(body.skeleton))
    shell = elements.torso_shell
    assert shell is not None
    res = posed.closest(points)
    torso = np.array([m == "torso" for m in elements.meshes])
    depth, _ = shell.penetration(posed, points, res.distances[..., torso],
                                 res.points[..., torso, :])
    return winding_numbers(points, shell.at_pose(posed)), depth


@pytest.mark.parametrize(("name", "body"), BODIES, ids=[n for n, _ in BODIES])
def test_torso_inside_against_the_body(name: str, body: BodyModel) -> None:
    elements = SurfaceElements.from_body(body)
    posed = elements.at_pose(rest_pose(body.skeleton))
    shell = elements.torso_shell
    assert shell is not None
    # two holes capped (the neck's five-point loop, the waist's triangle), one closed shell
    assert len(shell.triangles) - len(shell.faces) == 3 + 1
    assert is_closed_and_consistent(shell.triangles)
    p = torso_points(elements, posed)
    j = body.skeleton.joint_positions()
    spine = [j[n] for n in j if n.startswith("vertebra_")]
    chest_spine = min(spine, key=lambda x: abs(x[2] - p["sternum"][2]))
    back_upper = 0.5 * (p["back_upper_l"] + p["back_upper_r"])
    belly = np.mean([p[n] for n in p if n.startswith("belly_centre")], axis=0)
    inside = np.array([
        0.5 * (chest_spine + p["sternum"]),
        np.mean(list(p.values()), axis=0),
        0.5 * (p["sternum"] + back_upper),
        0.5 * (belly + p["back_lower"]),
    ])
    half_width = max(abs(x[0]) for x in p.values())
    outside = np.array([
        belly + np.array([0.0, -0.06, 0.0]),            # in front of the belly
        j["shoulder_l"] + np.array([0.0, 0.0, 0.10]),   # above the shoulders
        j["shoulder_r"] + np.array([0.0, 0.0, 0.10]),
        j["skull_base"],                                # above the neck's hole
        j["toe_l"], j["toe_r"], j["ankle_l"], j["ankle_r"],  # at the feet
        j["hip_l"] + np.array([half_width, 0.0, 0.0]),  # beside the hips
        j["hip_r"] - np.array([half_width, 0.0, 0.0]),
        j["pelvis"] - np.array([0.0, 0.0, 0.15]),        # below the waist's hole
    ])
    w_in, d_in = inside_depths(body, inside)
    w_out, d_out = inside_depths(body, outside)
    np.testing.assert_allclose(w_in, 1.0, atol=1e-9)
    np.testing.assert_allclose(w_out, 0.0, atol=1e-9)
    assert np.all(d_in > 0.01) and np.all(d_out == 0.0)


def random_pose(body: BodyModel, frames: int, spread: float = 0.4) -> BodyPose:
    n = len(body.topology.bones)
    axis = RNG.normal(size=(frames, n, 3))
    angle = RNG.uniform(-spread, spread, size=(frames, n))
    quats = tf.quat_wxyz_from_matrix(tf.axis_angle_matrix(axis, angle))
    root = np.broadcast_to(body.skeleton.rest_frames[0, :3, 3], (frames, 3))
    return world_from_local(body.skeleton, quats, root)


def shell_and_points(frames: int, count: int
                     ) -> tuple[SurfaceElements, ClosedShell, BodyPose, np.ndarray]:
    """The default performer's elements and torso shell, a random pose (frames) and points
    (frames, count, 3) scattered around the torso, some inside, most outside."""
    body = bodies.performer_body("default").body
    elements = SurfaceElements.from_body(body)
    shell = elements.torso_shell
    assert shell is not None
    pose = random_pose(body, frames)
    posed = elements.at_pose(pose)
    centre = posed.triangles[:, shell.faces].mean(axis=(1, 2))
    points = centre[:, None, :] + RNG.normal(scale=0.12, size=(frames, count, 3))
    return elements, shell, pose, points


def torso_columns(elements: SurfaceElements) -> np.ndarray:
    return np.array([m == "torso" for m in elements.meshes])


def test_batch_agrees_with_a_per_point_loop() -> None:
    elements, shell, pose, points = shell_and_points(3, 40)
    torso = torso_columns(elements)
    posed = elements.at_pose(pose)
    res = posed.closest(points)
    depth, nearest = shell.penetration(posed, points, res.distances[..., torso],
                                       res.points[..., torso, :])
    winding = winding_numbers(points, shell.at_pose(posed))
    assert 0 < np.count_nonzero(depth) < depth.size
    for f in range(points.shape[0]):
        one = elements.at_pose(BodyPose(pose.topology, pose.frames[f], pose.lengths[f]))
        closed = shell.at_pose(one)
        for k in range(points.shape[1]):
            q = points[f, k]
            total = 0.0
            for a, b, c in closed - q:
                la, lb, lc = np.linalg.norm(a), np.linalg.norm(b), np.linalg.norm(c)
                den = la * lb * lc + (a @ b) * lc + (a @ c) * lb + (b @ c) * la
                total += 2.0 * np.arctan2(a @ np.cross(b, c), den)
            assert winding[f, k] == pytest.approx(total / (4.0 * np.pi), abs=1e-12)
            single = one.closest(q[None])
            d_one, p_one = shell.penetration(one, q[None], single.distances[:, torso],
                                             single.points[:, torso])
            assert d_one[0] == pytest.approx(depth[f, k], abs=1e-15)
            np.testing.assert_allclose(p_one[0], nearest[f, k], atol=1e-15)


def test_depth_is_the_distance_to_the_nearest_point_of_the_closed_surface() -> None:
    elements, shell, pose, points = shell_and_points(2, 60)
    torso = torso_columns(elements)
    posed = elements.at_pose(pose)
    res = posed.closest(points)
    depth, nearest = shell.penetration(posed, points, res.distances[..., torso],
                                       res.points[..., torso, :])
    closed = shell.at_pose(posed)
    # the closed surface sampled densely: barycentric grid of step 1/n on every triangle
    n = 60
    u, v = np.meshgrid(np.arange(n + 1) / n, np.arange(n + 1) / n, indexing="ij")
    keep = u + v <= 1.0
    bary = np.stack([1.0 - u[keep] - v[keep], u[keep], v[keep]], axis=-1)  # (S, 3)
    inside = depth > 0
    assert inside.sum() >= 5
    for f, k in zip(*np.nonzero(inside), strict=True):
        samples = np.einsum("sk,tkd->tsd", bary, closed[f]).reshape(-1, 3)
        sampled = np.min(np.linalg.norm(samples - points[f, k], axis=-1))
        longest = np.max(np.linalg.norm(closed[f] - np.roll(closed[f], 1, axis=-2), axis=-1))
        assert depth[f, k] <= sampled + 1e-12
        assert sampled - depth[f, k] <= longest / n
        assert np.linalg.norm(nearest[f, k] - points[f, k]) == pytest.approx(depth[f, k],
                                                                             abs=1e-12)
        # the nearest point is where the target leaves the shell: just short of it the point
        # is still inside, just past it outside
        out = (nearest[f, k] - points[f, k]) / depth[f, k]
        near = nearest[f, k] + np.array([[-1e-6], [1e-6]]) * out
        np.testing.assert_allclose(winding_numbers(near, closed[f]), [1.0, 0.0], atol=1e-9)


def test_push_out_moves_a_target_inside_the_trunk_to_the_nearest_surface_point() -> None:
    body = bodies.performer_body("default").body
    ego = EgocentricMap.build(body, body)
    rest = rest_pose(body.skeleton)
    pose = BodyPose(rest.topology, rest.frames[None], rest.lengths[None])
    names = [t.name for t in ego.targets]
    points = ego.destination_targets.positions(pose).copy()  # (1, P, 3)
    posed = ego.destination_elements.at_pose(pose)
    p = torso_points(ego.destination_elements, ego.destination_elements.at_pose(rest))
    hand = names.index("hand_side_l")
    points[0, hand] = 0.6 * p["sternum"] + 0.4 * p["back_lower"]  # inside, well clear of limbs
    solid = SolidElements.of(ego)
    # the closest points on every element, the torso's faces among them (the push-out's own
    # query leaves them to the shell, for the targets inside only)
    res = posed.closest(points)
    torso = ego.torso_faces
    depth, nearest = solid.shell.penetration(posed, points, res.distances[..., torso],
                                             res.points[..., torso, :])
    lazy_depth, lazy_nearest = solid.shell.penetration(posed, points)
    np.testing.assert_array_equal(lazy_depth, depth)
    np.testing.assert_array_equal(lazy_nearest, nearest)
    assert depth[0, hand] > 0.02
    moved = pushed_out(ego, solid, points, pose, np.zeros(points.shape[:2]))
    np.testing.assert_allclose(moved[0, hand], nearest[0, hand], atol=1e-12)
    # the feet are nowhere near the trunk: only the floor may push them
    for toe in ("toe_l", "toe_r"):
        k = names.index(toe)
        assert depth[0, k] == 0.0
        assert moved[0, k, 2] >= points[0, k, 2] and np.allclose(moved[0, k, :2],
                                                                 points[0, k, :2])

