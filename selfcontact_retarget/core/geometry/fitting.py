"""Plane, circle and sphere regression with the 2-sigma second pass (Appendix B).

- Plane: origin = mean; the two eigenvectors of ``X^T X`` (centred points) with the largest
  eigenvalues span it, the third is the normal.
- Circle: the points are projected onto their plane and an algebraic (Kasa) least-squares circle
  gives centre and radius; a second pass refits without the points whose distance to the centre
  is more than two standard deviations from the mean distance.
- Sphere: linear least squares ``|p|^2 = 2 c.p + k``, radius = mean distance to the centre, the
  same second pass.
- Centre of rotation of one tracked body relative to another (a ball joint): the point fixed in
  both frames, by linear least squares over both frames' rotations and translations, the same
  second pass. Every point rigid on the moving body traces a sphere about it, so this is the
  sphere fit of all those points at once; it stays accurate on short arcs with wobbling trackers
  where the sphere through one traced point does not.

Every fit reports its residual and refuses degenerate input (too few points, NaN, too little
angular spread, collinear or coplanar points) with a :class:`FitError` whose message starts with
the ``what`` label the caller gives (``"capture 'elbow_flex_l'"``), says what was expected and
what came.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from . import transforms

Array = NDArray[np.float64]

OUTLIER_SIGMAS = 2.0
"""The second pass drops points whose distance residual exceeds this many standard deviations."""

DEGENERATE_RATIO = 1e-6
"""A spread (singular value) below this fraction of the largest one counts as zero: points whose
second singular value is that small are collinear, whose third is that small are coplanar."""


class FitError(ValueError):
    """Input that a fit cannot use; the message names it and says what is wrong."""


@dataclass(frozen=True, eq=False)
class PlaneFit:
    """A plane through ``origin`` (3,) with unit ``normal`` (3,) and in-plane unit ``axes``
    (2, 3) (largest spread first; ``axes[0] x axes[1] == normal``). ``rms`` and ``max_residual``
    are the points' distances to the plane (metres); ``count`` how many points were used."""

    origin: Array
    normal: Array
    axes: Array
    rms: float
    max_residual: float
    count: int

    def signed_distances(self, points: ArrayLike) -> Array:
        """Signed distances (...,) of ``points`` (..., 3) to the plane, positive on the normal's
        side."""
        return (np.asarray(points, dtype=np.float64) - self.origin) @ self.normal

    def project(self, points: ArrayLike) -> Array:
        """``points`` (..., 3) projected onto the plane."""
        p = np.asarray(points, dtype=np.float64)
        return p - self.signed_distances(p)[..., None] * self.normal


@dataclass(frozen=True, eq=False)
class CircleFit:
    """A circle in 3D: ``center`` (3,), ``radius``, unit ``normal`` (3,) of its plane.

    ``rms`` is the RMS of the kept points' distance-to-circle residuals (in-plane radial error
    and out-of-plane distance together), ``inliers`` (N,) which input points the second pass
    kept, ``spread_deg`` the arc the kept points cover around the centre, ``plane`` the plane of
    the kept points."""

    center: Array
    radius: float
    normal: Array
    rms: float
    inliers: NDArray[np.bool_]
    spread_deg: float
    plane: PlaneFit


@dataclass(frozen=True, eq=False)
class SphereFit:
    """A sphere: ``center`` (3,), ``radius`` (the kept points' mean distance to the centre),
    ``rms`` of the kept points' distance residuals, ``inliers`` (N,) the points the second pass
    kept, ``spread_deg`` the largest angle between two kept points seen from the centre."""

    center: Array
    radius: float
    rms: float
    inliers: NDArray[np.bool_]
    spread_deg: float


# ------------------------------------------------------------------------------- helpers


def _points(points: ArrayLike, what: str, minimum: int, fit: str) -> Array:
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise FitError(f"{what}: a {fit} fit needs points shaped (N, 3), got {p.shape}")
    bad = ~np.all(np.isfinite(p), axis=1)
    if np.any(bad):
        raise FitError(f"{what}: {int(bad.sum())} of {len(p)} samples are NaN or infinite "
                       f"(first at sample {int(np.flatnonzero(bad)[0])}); the tracker or marker "
                       "was lost during the capture")
    if len(p) < minimum:
        raise FitError(f"{what}: {len(p)} samples; a {fit} fit needs at least {minimum}")
    return p


def _singular_values(centred: Array) -> tuple[Array, Array]:
    """Singular values (3,) descending and right singular vectors (3, 3) (rows) of centred
    points (N >= 3, 3): the eigen-decomposition of ``X^T X`` without squaring its
    conditioning."""
    _, s, vt = np.linalg.svd(centred, full_matrices=False)
    return s, vt


def _check_not_collinear(s: Array, what: str, fit: str) -> None:
    if s[0] == 0.0:
        raise FitError(f"{what}: all samples are the same point; a {fit} fit needs them spread "
                       "out (move while capturing)")
    if s[1] <= DEGENERATE_RATIO * s[0]:
        raise FitError(f"{what}: the samples are collinear (they lie on one line, spread ratio "
                       f"{s[1] / s[0]:.2e}); a {fit} fit needs them spread over a surface")


def _second_pass_mask(distances: Array) -> NDArray[np.bool_]:
    """Points whose distance is within OUTLIER_SIGMAS standard deviations of the mean."""
    deviation = np.abs(distances - distances.mean())
    sigma = distances.std()
    # A tiny absolute margin keeps exact data (sigma ~ rounding) from losing points to noise.
    return deviation <= OUTLIER_SIGMAS * sigma + 1e-12 * max(1.0, float(np.abs(distances).max()))


def arc_spread_deg(angles: ArrayLike) -> float:
    """The arc (degrees) covered by ``angles`` (N,) (radians, around a circle): 360 minus the
    largest gap between neighbouring angles."""
    a = np.sort(np.mod(np.asarray(angles, dtype=np.float64), 2.0 * np.pi))
    if len(a) < 2:
        return 0.0
    gaps = np.diff(np.concatenate([a, [a[0] + 2.0 * np.pi]]))
    return float(np.degrees(2.0 * np.pi - gaps.max()))


def direction_spread_deg(directions: ArrayLike, max_points: int = 400) -> float:
    """The largest angle (degrees) between two of ``directions`` (N, 3) (any length, non-zero).
    Long inputs are subsampled evenly to ``max_points``."""
    d = np.asarray(directions, dtype=np.float64)
    if len(d) > max_points:
        d = d[np.linspace(0, len(d) - 1, max_points).astype(np.int64)]
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    cos = np.clip(d @ d.T, -1.0, 1.0)
    return float(np.degrees(np.arccos(cos.min())))


# ------------------------------------------------------------------------------- plane


def fit_plane(points: ArrayLike, what: str = "points", min_points: int = 3) -> PlaneFit:
    """Least-squares plane of ``points`` (N, 3). Refuses fewer than ``min_points`` (at least 3),
    NaN and collinear points."""
    p = _points(points, what, max(3, min_points), "plane")
    origin = p.mean(axis=0)
    centred = p - origin
    s, vt = _singular_values(centred)
    _check_not_collinear(s, what, "plane")
    axes = vt[:2].copy()
    normal = np.cross(axes[0], axes[1])
    normal /= np.linalg.norm(normal)
    residuals = centred @ normal
    return PlaneFit(origin, normal, axes, float(np.sqrt(np.mean(residuals**2))),
                    float(np.abs(residuals).max()), len(p))


# ------------------------------------------------------------------------------- circle


def fit_circle_2d(points: ArrayLike) -> tuple[Array, float]:
    """Algebraic (Kasa) least-squares circle of 2D ``points`` (N, 2): centre (2,) and radius.

    Solves ``x^2 + y^2 = 2 a x + 2 b y + k`` about the points' mean (for conditioning); the
    radius is ``sqrt(k + |c|^2)``. No checks: callers check degeneracy."""
    p = np.asarray(points, dtype=np.float64)
    mean = p.mean(axis=0)
    q = p - mean
    a = np.column_stack([2.0 * q, np.ones(len(q))])
    b = np.sum(q**2, axis=1)
    sol, *_ = np.linalg.lstsq(a, b, rcond=None)
    centre = sol[:2]
    radius = float(np.sqrt(max(sol[2] + centre @ centre, 0.0)))
    return centre + mean, radius


def _circle_once(p: Array, what: str) -> tuple[Array, float, PlaneFit, Array]:
    plane = fit_plane(p, what)
    uv = (p - plane.origin) @ plane.axes.T
    centre_uv, radius = fit_circle_2d(uv)
    centre = plane.origin + centre_uv @ plane.axes
    return centre, radius, plane, uv - centre_uv


def fit_circle(points: ArrayLike, what: str = "points", min_points: int = 3,
               min_spread_deg: float = 0.0, second_pass: bool = True) -> CircleFit:
    """Circle through ``points`` (N, 3): plane fit, projection, algebraic circle, then (with
    ``second_pass``) a refit without points whose in-plane distance to the centre lies more than
    2 standard deviations from the mean distance.

    Refuses fewer than ``min_points`` samples, NaN, collinear points and an arc narrower than
    ``min_spread_deg`` degrees (measured on the kept points)."""
    p = _points(points, what, max(3, min_points), "circle")
    inliers = np.ones(len(p), dtype=bool)
    centre, radius, plane, offsets = _circle_once(p, what)
    if second_pass:
        keep = _second_pass_mask(np.linalg.norm(offsets, axis=1))
        if not np.all(keep) and keep.sum() >= max(3, min_points // 2):
            inliers = keep
            centre, radius, plane, offsets = _circle_once(p[keep], what)
    spread = arc_spread_deg(np.arctan2(offsets[:, 1], offsets[:, 0]))
    if spread < min_spread_deg:
        raise FitError(f"{what}: the samples cover {spread:.0f} degrees of arc; a circle fit "
                       f"needs at least {min_spread_deg:.0f} degrees (flex and extend the joint "
                       "fully while capturing)")
    kept = p[inliers]
    radial = np.linalg.norm(offsets, axis=1) - radius
    height = (kept - plane.origin) @ plane.normal
    rms = float(np.sqrt(np.mean(radial**2 + height**2)))
    return CircleFit(centre, radius, plane.normal, rms, inliers, spread, plane)


# ------------------------------------------------------------------------------- sphere


def _sphere_once(p: Array) -> tuple[Array, Array]:
    mean = p.mean(axis=0)
    q = p - mean
    a = np.column_stack([2.0 * q, np.ones(len(q))])
    b = np.sum(q**2, axis=1)
    sol, *_ = np.linalg.lstsq(a, b, rcond=None)
    centre = sol[:3] + mean
    return centre, np.linalg.norm(p - centre, axis=1)


def fit_sphere(points: ArrayLike, what: str = "points", min_points: int = 4,
               min_spread_deg: float = 0.0, second_pass: bool = True) -> SphereFit:
    """Sphere through ``points`` (N, 3) by linear least squares; radius = mean distance to the
    centre; with ``second_pass`` a refit without points whose distance lies more than 2
    standard deviations from the mean.

    Refuses fewer than ``min_points`` (at least 4) samples, NaN, collinear or coplanar points
    (a plane of points does not fix a sphere) and a spread narrower than ``min_spread_deg``."""
    p = _points(points, what, max(4, min_points), "sphere")
    s, _ = _singular_values(p - p.mean(axis=0))
    _check_not_collinear(s, what, "sphere")
    if s[2] <= DEGENERATE_RATIO * s[0]:
        raise FitError(f"{what}: the samples are coplanar (spread ratio {s[2] / s[0]:.2e}); a "
                       "sphere fit needs them spread in all three directions (swing the limb "
                       "forward, sideways and back, not only in one plane)")
    inliers = np.ones(len(p), dtype=bool)
    centre, distances = _sphere_once(p)
    if second_pass:
        keep = _second_pass_mask(distances)
        if not np.all(keep) and keep.sum() >= max(4, min_points // 2):
            inliers = keep
            centre, distances = _sphere_once(p[keep])
    radius = float(distances.mean())
    spread = direction_spread_deg(p[inliers] - centre)
    if spread < min_spread_deg:
        raise FitError(f"{what}: the samples span {spread:.0f} degrees seen from the fitted "
                       f"centre; a sphere fit needs at least {min_spread_deg:.0f} degrees (swing "
                       "the limb wider while capturing)")
    rms = float(np.sqrt(np.mean((distances - radius) ** 2)))
    return SphereFit(centre, radius, rms, inliers, spread)


# --------------------------------------------------------------------- centre of rotation


@dataclass(frozen=True, eq=False)
class RotationCentreFit:
    """The point two rigid bodies turn about: ``center_in_a`` (3,) in body a's frame and
    ``center_in_b`` (3,) in body b's, the same world point at every sample up to ``rms``
    (metres, the kept samples' distance between the two); ``inliers`` (N,) the samples the
    second pass kept; ``spread_deg`` the largest turn between two kept samples."""

    center_in_a: Array
    center_in_b: Array
    rms: float
    inliers: NDArray[np.bool_]
    spread_deg: float


def _rotation_centre_once(frames_a: Array, frames_b: Array) -> tuple[Array, Array, Array, Array]:
    # World position of the centre seen from a and from b: R_a c_a + t_a = R_b c_b + t_b,
    # linear in (c_a, c_b). Solved about the mean translation for conditioning.
    n = len(frames_a)
    a = np.concatenate([frames_a[:, :3, :3], -frames_b[:, :3, :3]], axis=2).reshape(3 * n, 6)
    y = (frames_b[:, :3, 3] - frames_a[:, :3, 3]).reshape(3 * n)
    sol, *_ = np.linalg.lstsq(a, y, rcond=None)
    s = np.linalg.svd(a, compute_uv=False)
    world_a = transforms.transform_points(frames_a, sol[:3])
    world_b = transforms.transform_points(frames_b, sol[3:])
    return sol[:3], sol[3:], np.linalg.norm(world_a - world_b, axis=1), s


def rotation_spread_deg(rotations: ArrayLike, max_samples: int = 200) -> float:
    """The largest turn (degrees) between two of ``rotations`` (N, 3, 3); long inputs are
    subsampled evenly to ``max_samples``."""
    relative = np.asarray(rotations, dtype=np.float64)
    if len(relative) > max_samples:
        relative = relative[np.linspace(0, len(relative) - 1, max_samples).astype(np.int64)]
    q = transforms.quat_wxyz_from_matrix(relative)
    return float(np.degrees(transforms.quat_wxyz_angle(q[:, None], q[None]).max()))


def fit_rotation_centre(frames_a: ArrayLike, frames_b: ArrayLike, what: str = "samples",
                        min_points: int = 4, min_spread_deg: float = 0.0,
                        second_pass: bool = True) -> RotationCentreFit:
    """The centre of rotation of body b relative to body a from their world frames (N, 4, 4)
    each: the point fixed in both (a ball joint between a limb and the trunk).

    Every point rigid on b traces a sphere about that centre in a's frame; solving for the
    centre with both frames' rotations uses all of them at once, so it stays accurate when the
    recorded arc is short and the trackers wobble, where a sphere fit of one traced point does
    not. The second pass drops samples whose two estimates of the centre lie further apart than
    2 standard deviations above their mean and solves again.

    Refuses fewer than ``min_points`` samples, NaN, a motion that turns about one axis only (a
    hinge fixes an axis, not a centre) and a turn narrower than ``min_spread_deg``."""
    fa = np.asarray(frames_a, dtype=np.float64)
    fb = np.asarray(frames_b, dtype=np.float64)
    if fa.shape != fb.shape or fa.ndim != 3 or fa.shape[1:] != (4, 4):
        raise FitError(f"{what}: a centre-of-rotation fit needs two sets of frames shaped "
                       f"(N, 4, 4), got {fa.shape} and {fb.shape}")
    flat = np.concatenate([fa.reshape(len(fa), -1), fb.reshape(len(fb), -1)], axis=1)
    bad = ~np.all(np.isfinite(flat), axis=1)
    if np.any(bad):
        raise FitError(f"{what}: {int(bad.sum())} of {len(fa)} samples are NaN or infinite "
                       f"(first at sample {int(np.flatnonzero(bad)[0])}); the tracker was lost "
                       "during the capture")
    need = max(4, min_points)
    if len(fa) < need:
        raise FitError(f"{what}: {len(fa)} samples; a centre-of-rotation fit needs at least "
                       f"{need}")
    relative = np.swapaxes(fa[:, :3, :3], -1, -2) @ fb[:, :3, :3]
    spread = rotation_spread_deg(relative)
    if spread < 1e-6:
        raise FitError(f"{what}: the two bodies never turn relative to each other; a "
                       "centre-of-rotation fit needs the joint moved while capturing")
    inliers = np.ones(len(fa), dtype=bool)
    ca, cb, gaps, s = _rotation_centre_once(fa, fb)
    # A hinge leaves the centre free along its axis: the system loses a rank.
    if s[-1] <= 1e3 * DEGENERATE_RATIO * s[0]:
        raise FitError(f"{what}: the motion turns about one axis only (spread ratio "
                       f"{s[-1] / s[0]:.2e}); a centre-of-rotation fit needs turns about "
                       "several axes (swing the limb forward, sideways and back)")
    if second_pass:
        keep = gaps <= gaps.mean() + OUTLIER_SIGMAS * gaps.std() + 1e-12
        if not np.all(keep) and keep.sum() >= max(4, need // 2):
            inliers = keep
            ca, cb, gaps, _ = _rotation_centre_once(fa[keep], fb[keep])
            spread = rotation_spread_deg(relative[keep])
    if spread < min_spread_deg:
        raise FitError(f"{what}: the limb turned {spread:.0f} degrees; a centre-of-rotation fit "
                       f"needs at least {min_spread_deg:.0f} degrees (swing the limb wider while "
                       "capturing)")
    return RotationCentreFit(ca, cb, float(np.sqrt(np.mean(gaps**2))), inliers, spread)
