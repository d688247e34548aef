"""Plane, circle and sphere fits: exact synthetic data recovered to 1e-9, the 2-sigma second
pass, and refusal of degenerate input with messages that name it."""

from __future__ import annotations

import numpy as np
import pytest

from selfcontact_retarget.core.geometry import fitting, transforms
from selfcontact_retarget.core.geometry.fitting import FitError


def _random_rotation(rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=4)
    return transforms.matrix_from_quat_wxyz(q / np.linalg.norm(q))


def _circle_points(rng, centre, radius, rotation, angles):
    local = np.column_stack([radius * np.cos(angles), radius * np.sin(angles),
                             np.zeros_like(angles)])
    return centre + local @ rotation.T


@pytest.mark.parametrize("seed", range(5))
def test_plane_recovers_exact_plane(seed):
    rng = np.random.default_rng(seed)
    rot = _random_rotation(rng)
    origin = rng.normal(size=3)
    uv = rng.uniform(-0.3, 0.3, size=(20, 2))
    points = origin + uv @ rot[:, :2].T
    fit = fitting.fit_plane(points)
    normal = rot[:, 2]
    assert abs(abs(fit.normal @ normal) - 1.0) < 1e-9
    assert np.allclose(fit.origin, points.mean(axis=0), atol=1e-12)
    assert abs((fit.origin - origin) @ normal) < 1e-9
    assert fit.rms < 1e-9 and fit.max_residual < 1e-9
    assert fit.count == 20
    assert np.allclose(np.cross(fit.axes[0], fit.axes[1]), fit.normal, atol=1e-12)
    assert np.allclose(fit.project(origin + 0.2 * normal), origin, atol=1e-9)
    assert abs(abs(fit.signed_distances(origin + 0.2 * normal)) - 0.2) < 1e-9


def test_plane_axes_ordered_by_spread():
    points = np.array([[x, y, 0.0] for x in np.linspace(-1, 1, 5) for y in (-0.1, 0.1)])
    fit = fitting.fit_plane(points)
    assert abs(abs(fit.axes[0] @ [1, 0, 0]) - 1) < 1e-12
    assert abs(abs(fit.normal @ [0, 0, 1]) - 1) < 1e-12


def test_plane_residual_of_noisy_points():
    rng = np.random.default_rng(3)
    points = np.column_stack([rng.uniform(-1, 1, (500, 2)), rng.normal(0, 0.01, 500)])
    fit = fitting.fit_plane(points)
    assert 0.008 < fit.rms < 0.012
    assert fit.max_residual >= fit.rms


@pytest.mark.parametrize("seed", range(5))
def test_circle_recovers_exact_circle(seed):
    rng = np.random.default_rng(seed)
    rot = _random_rotation(rng)
    centre = rng.normal(size=3)
    radius = rng.uniform(0.05, 0.5)
    angles = rng.uniform(0.2, 2.0, size=40)  # a partial arc, as a flexing elbow gives
    points = _circle_points(rng, centre, radius, rot, angles)
    fit = fitting.fit_circle(points, min_points=30, min_spread_deg=60)
    assert np.linalg.norm(fit.center - centre) < 1e-9
    assert abs(fit.radius - radius) < 1e-9
    assert abs(abs(fit.normal @ rot[:, 2]) - 1.0) < 1e-9
    assert fit.rms < 1e-9
    assert fit.inliers.all()
    expected_spread = np.degrees(angles.max() - angles.min())
    assert abs(fit.spread_deg - expected_spread) < 1e-6


def test_circle_second_pass_removes_outliers():
    rng = np.random.default_rng(7)
    rot = _random_rotation(rng)
    centre = np.array([0.1, -0.2, 1.0])
    angles = np.linspace(0.0, 2.5, 200)
    points = _circle_points(rng, centre, 0.25, rot, angles)
    points += rng.normal(0, 0.0005, points.shape)
    bad = rng.choice(200, 8, replace=False)
    radial = points[bad] - centre
    points[bad] = centre + radial * 1.4  # tracker slips: points far off the circle
    with_pass = fitting.fit_circle(points)
    without = fitting.fit_circle(points, second_pass=False)
    assert not with_pass.inliers[bad].any()
    assert with_pass.inliers.sum() >= 180
    assert np.linalg.norm(with_pass.center - centre) < 0.002
    assert np.linalg.norm(without.center - centre) > 3 * np.linalg.norm(with_pass.center - centre)
    assert abs(with_pass.radius - 0.25) < 0.002


@pytest.mark.parametrize("seed", range(5))
def test_sphere_recovers_exact_sphere(seed):
    rng = np.random.default_rng(seed)
    centre = rng.normal(size=3)
    radius = rng.uniform(0.05, 0.6)
    directions = transforms.normalized(rng.normal(size=(30, 3)) + np.array([0, 0, 1.5]))  # a cap
    points = centre + radius * directions
    fit = fitting.fit_sphere(points, min_points=20)
    assert np.linalg.norm(fit.center - centre) < 1e-9
    assert abs(fit.radius - radius) < 1e-9
    assert fit.rms < 1e-9
    assert fit.inliers.all()


def test_sphere_from_four_points():
    centre = np.array([0.0, 0.03, 0.1])
    radius = 0.09
    points = centre + radius * np.array([[0, 0, 1], [1, 0, 0], [-1, 0, 0], [0, 1, 0.0]])
    fit = fitting.fit_sphere(points)
    assert np.linalg.norm(fit.center - centre) < 1e-12
    assert abs(fit.radius - radius) < 1e-12
    assert abs(fit.spread_deg - 180.0) < 1e-6


def test_sphere_second_pass_removes_outliers():
    rng = np.random.default_rng(11)
    centre = np.array([0.2, 0.0, 1.4])
    directions = transforms.normalized(rng.normal(size=(300, 3)) * [1, 1, 0.5] + [0, 0, -1])
    points = centre + 0.3 * directions + rng.normal(0, 0.001, (300, 3))
    bad = rng.choice(300, 10, replace=False)
    points[bad] = centre + 0.3 * directions[bad] * 1.3
    fit = fitting.fit_sphere(points)
    assert not fit.inliers[bad].any()
    assert np.linalg.norm(fit.center - centre) < 0.003
    assert abs(fit.radius - 0.3) < 0.002
    rough = fitting.fit_sphere(points, second_pass=False)
    assert np.linalg.norm(rough.center - centre) > np.linalg.norm(fit.center - centre)


def test_circle_2d_exact():
    angles = np.linspace(0, 1.0, 7)
    pts = np.column_stack([3 + 2 * np.cos(angles), -1 + 2 * np.sin(angles)])
    centre, radius = fitting.fit_circle_2d(pts)
    assert np.allclose(centre, [3, -1], atol=1e-9)
    assert abs(radius - 2) < 1e-9


def test_arc_spread_wraps_around():
    assert abs(fitting.arc_spread_deg(np.radians([350, 10, 20])) - 30) < 1e-9
    assert abs(fitting.arc_spread_deg(np.radians([0, 90, 180, 270])) - 270) < 1e-9


# --------------------------------------------------------------------- degenerate input


def test_too_few_points_named():
    with pytest.raises(FitError, match=r"capture 'elbow_flex_l': 12 samples; a circle fit "
                                       r"needs at least 30"):
        fitting.fit_circle(np.random.default_rng(0).normal(size=(12, 3)),
                           "capture 'elbow_flex_l'", min_points=30)
    with pytest.raises(FitError, match="3 samples; a sphere fit needs at least 4"):
        fitting.fit_sphere(np.eye(3))
    with pytest.raises(FitError, match="2 samples; a plane fit needs at least 3"):
        fitting.fit_plane(np.eye(3)[:2])


def test_nan_samples_refused():
    points = np.random.default_rng(0).normal(size=(50, 3))
    points[17, 1] = np.nan
    with pytest.raises(FitError, match=r"1 of 50 samples are NaN.*first at sample 17"):
        fitting.fit_sphere(points, "capture 'hip_swing_l'")


def test_collinear_points_refused():
    t = np.linspace(0, 1, 20)[:, None]
    line = np.array([0.1, 0.2, 0.3]) + t * np.array([1.0, -2.0, 0.5])
    for fit in (fitting.fit_plane, fitting.fit_circle, fitting.fit_sphere):
        with pytest.raises(FitError, match="collinear"):
            fit(line, "capture 'x'")
    with pytest.raises(FitError, match="same point"):
        fitting.fit_plane(np.ones((5, 3)))


def test_coplanar_points_refused_by_sphere():
    rng = np.random.default_rng(1)
    points = _circle_points(rng, np.zeros(3), 0.3, np.eye(3), np.linspace(0, 3, 40))
    with pytest.raises(FitError, match="coplanar"):
        fitting.fit_sphere(points, "capture 'shoulder_swing_r'")


def test_too_little_arc_refused():
    rng = np.random.default_rng(2)
    points = _circle_points(rng, np.zeros(3), 0.3, np.eye(3), np.radians(np.linspace(0, 20, 40)))
    with pytest.raises(FitError, match=r"cover 20 degrees of arc; a circle fit needs at least "
                                       r"60 degrees"):
        fitting.fit_circle(points, "capture 'knee_flex_r'", min_spread_deg=60)


def test_too_little_sphere_spread_refused():
    rng = np.random.default_rng(4)
    directions = transforms.normalized(rng.normal(size=(60, 3)) * 0.05 + [0, 0, 1])
    with pytest.raises(FitError, match="a sphere fit needs at least 40 degrees"):
        fitting.fit_sphere(0.3 * directions, "capture 's'", min_spread_deg=40)


def test_bad_shape_refused():
    with pytest.raises(FitError, match=r"shaped \(N, 3\), got \(10, 2\)"):
        fitting.fit_plane(np.zeros((10, 2)))


# --------------------------------------------------------------------- centre of rotation


def _ball_joint_frames(rng, count, centre_in_a, centre_in_b, max_angle):
    """World frames of body a (moving freely) and body b turning about the shared centre."""
    frames_a, frames_b = [], []
    for _ in range(count):
        a = np.eye(4)
        a[:3, :3] = _random_rotation(rng)
        a[:3, 3] = rng.normal(scale=0.2, size=3)
        axis = transforms.normalized(rng.normal(size=3))
        turn = transforms.axis_angle_matrix(axis, rng.uniform(0, max_angle))
        # b's rotation in a's frame, then b's origin so its centre lands on a's centre.
        rel = np.eye(4)
        rel[:3, :3] = turn
        rel[:3, 3] = centre_in_a - turn @ centre_in_b
        frames_a.append(a)
        frames_b.append(a @ rel)
    return np.array(frames_a), np.array(frames_b)


@pytest.mark.parametrize("seed", range(5))
def test_rotation_centre_recovers_exact_centre(seed):
    rng = np.random.default_rng(seed)
    ca, cb = rng.normal(scale=0.2, size=3), rng.normal(scale=0.2, size=3)
    fa, fb = _ball_joint_frames(rng, 40, ca, cb, 0.8)
    fit = fitting.fit_rotation_centre(fa, fb, min_spread_deg=20)
    assert np.linalg.norm(fit.center_in_a - ca) < 1e-9
    assert np.linalg.norm(fit.center_in_b - cb) < 1e-9
    assert fit.rms < 1e-9 and fit.inliers.all()
    assert 20 < fit.spread_deg <= 2 * np.degrees(0.8) + 1e-6


def test_rotation_centre_second_pass_and_short_arc_with_wobble():
    """A 30-degree swing, trackers off by ~3 mm: the rotation centre stays within a few mm,
    the sphere through one traced point does not."""
    rng = np.random.default_rng(8)
    ca, cb = np.array([0.0, 0.05, 0.12]), np.array([0.08, -0.1, -0.02])
    fa, fb = _ball_joint_frames(rng, 200, ca, cb, np.radians(30))
    fb[:, :3, 3] += rng.normal(scale=0.003, size=(200, 3))
    bad = rng.choice(200, 6, replace=False)
    fb[bad, :3, 3] += 0.05  # a tracker glitch
    fit = fitting.fit_rotation_centre(fa, fb)
    assert not fit.inliers[bad].any()
    assert np.linalg.norm(fit.center_in_a - ca) < 0.004
    traced = transforms.transform_points(transforms.rigid_inverse(fa) @ fb, np.zeros(3))
    sphere = fitting.fit_sphere(traced)
    assert np.linalg.norm(sphere.center - ca) > 2 * np.linalg.norm(fit.center_in_a - ca)


def test_rotation_centre_refuses_a_hinge():
    rng = np.random.default_rng(9)
    fa, fb = [], []
    for angle in np.linspace(0, 2.0, 50):
        a = np.eye(4)
        a[:3, 3] = rng.normal(size=3)
        rel = np.eye(4)
        rel[:3, :3] = transforms.axis_angle_matrix(np.array([1.0, 0, 0]), angle)
        fa.append(a)
        fb.append(a @ rel)
    with pytest.raises(FitError, match=r"step 'x': the motion turns about one axis only"):
        fitting.fit_rotation_centre(np.array(fa), np.array(fb), "step 'x'")


def test_rotation_centre_refuses_no_motion_narrow_motion_nan_and_few():
    rng = np.random.default_rng(10)
    fa, fb = _ball_joint_frames(rng, 30, np.zeros(3), np.ones(3) * 0.1, np.radians(10))
    with pytest.raises(FitError, match=r"turned 1?[0-9] degrees; a centre-of-rotation fit needs "
                                       r"at least 40"):
        fitting.fit_rotation_centre(fa, fb, "step 's'", min_spread_deg=40)
    with pytest.raises(FitError, match="never turn relative"):
        fitting.fit_rotation_centre(fa, fa.copy())
    fb_nan = fb.copy()
    fb_nan[3, 0, 3] = np.nan
    with pytest.raises(FitError, match="1 of 30 samples are NaN"):
        fitting.fit_rotation_centre(fa, fb_nan)
    with pytest.raises(FitError, match="3 samples; a centre-of-rotation fit needs at least 4"):
        fitting.fit_rotation_centre(fa[:3], fb[:3])
    with pytest.raises(FitError, match=r"shaped \(N, 4, 4\)"):
        fitting.fit_rotation_centre(fa, fb[:5])
