"""The skin measures on analytic meshes: linear-blend skinning against hand-computed motions,
winding numbers, distances, penetration depths, region gaps and the inside share on a box, a
UV sphere, a capsule and two spheres touching, by the kernels and by their numpy reference
(tests/core/reference/skin.py); the kernels against that reference on random points, and run
as plain Python (as where numba is missing) against themselves compiled."""

from types import SimpleNamespace

import numpy as np
import pytest

from selfcontact_retarget.core import compiled as compiled_kernels
from selfcontact_retarget.core.geometry.closest import normals_of
from selfcontact_retarget.core.geometry.skin import (
    Skin,
    SurfaceClusters,
    inside_share,
    penetration_depths,
    region_gap,
    triangle_labels,
)
from tests.core.reference import skin as reference
from tests.core.reference.closest import closest_triangles
from tests.core.reference.winding import winding_numbers

from .meshes import box, capsule, uv_sphere

KERNELS = SimpleNamespace(
    at=lambda clusters, v: clusters.at(v),
    winding_numbers=lambda posed, p, labels=None: posed.winding_numbers(p, labels),
    distances=lambda posed, p, labels=None: posed.distances(p, labels),
    penetration_depths=penetration_depths, region_gap=region_gap)
"""The production measures, in the shape of :mod:`tests.core.reference.skin`."""



@pytest.fixture(params=["kernels", "reference"])
def path(request):
    """The measures by one path: the kernels (compiled where numba is there) or the
    reference."""
    return KERNELS if request.param == "kernels" else reference


def rigid(rotation_z: float, translation) -> np.ndarray:
    c, s = np.cos(rotation_z), np.sin(rotation_z)
    m = np.eye(4)
    m[:2, :2] = [[c, -s], [s, c]]
    m[:3, 3] = translation
    return m


def posed_body(path, vertices, triangles, labels=None, cell=0.06):
    labels = np.zeros(len(triangles), dtype=np.int64) if labels is None else labels
    return path.at(SurfaceClusters.of(vertices, triangles, labels, cell), vertices)


def exact_distances(points, vertices, triangles):
    """Brute force: every point against every triangle."""
    tri = vertices[triangles]
    _, d, _, _ = closest_triangles(np.asarray(points, float), tri, normals_of(tri), full=False)
    return np.abs(d).min(axis=-1)


# --------------------------------------------------------------------------------- skinning


def test_skinning_blends_the_bones_motions_by_weight():
    rest = np.array([[1.0, 0.0, 0.0], [0.0, 2.0, 0.0], [0.5, 0.5, 1.0]])
    bones = np.array([[0, 1, 0, 0], [1, 0, 0, 0], [0, 1, 2, 0]])
    weights = np.array([[0.25, 0.75, 0, 0], [1, 0, 0, 0], [0.5, 0.25, 0.25, 0]])
    skin = Skin(rest, bones, weights, np.array([[0, 1, 2]]), np.zeros(3, dtype=np.int64))
    m = np.stack([np.stack([np.eye(4), rigid(np.pi / 2, (0, 0, 1)), rigid(0, (1, 2, 3))]),
                  np.stack([np.eye(4)] * 3)])
    out = skin.posed(m)
    assert out.shape == (2, 3, 3)
    # vertex 0: a quarter stays, three quarters turn 90 degrees about z and rise 1
    np.testing.assert_allclose(out[0, 0], 0.25 * rest[0] + 0.75 * np.array([0, 1, 1]),
                               atol=1e-12)
    np.testing.assert_allclose(out[0, 1], [-2, 0, 1], atol=1e-12)
    np.testing.assert_allclose(out[0, 2], 0.5 * rest[2] + 0.25 * np.array([-0.5, 0.5, 2])
                               + 0.25 * (rest[2] + [1, 2, 3]), atol=1e-12)
    np.testing.assert_allclose(out[1], rest, atol=1e-12)


def test_skinning_a_batch_matches_one_frame_at_a_time_and_the_reference(monkeypatch):
    rng = np.random.default_rng(3)
    v, t = uv_sphere(0.1, rings=6, segments=8)
    bones = rng.integers(0, 5, size=(len(v), 4))
    weights = rng.random((len(v), 4))
    weights /= weights.sum(axis=1, keepdims=True)
    skin = Skin(v, bones, weights, t, np.zeros(len(v), dtype=np.int64))
    m = np.stack([[rigid(a, rng.normal(size=3)) for a in rng.normal(size=5)] for _ in range(7)])
    whole = skin.posed(m)
    for f in range(7):
        np.testing.assert_allclose(whole[f], skin.posed(m[f]), atol=1e-12)
    # the reference blends in chunks of frames
    monkeypatch.setattr(reference, "FRAME_CHUNK", 3)
    np.testing.assert_allclose(whole, reference.posed(skin, m), rtol=0, atol=1e-12)


@pytest.mark.parametrize("change, message", [
    (dict(weights=np.full((3, 4), 0.3)), "summing to 1"),
    (dict(bones=np.zeros((3, 3), dtype=np.int64)), "Skin.bones"),
    (dict(triangles=np.array([[0, 1, 3]])), "vertex indices in"),
    (dict(rest=np.full((3, 3), np.nan)), "finite"),
])
def test_a_bad_skin_says_what_was_expected(change, message):
    fields = dict(rest=np.eye(3), bones=np.zeros((3, 4), dtype=np.int64),
                  weights=np.tile([1.0, 0, 0, 0], (3, 1)), triangles=np.array([[0, 1, 2]]),
                  labels=np.zeros(3, dtype=np.int64))
    fields.update(change)
    with pytest.raises(ValueError, match=message):
        Skin(**fields)


def test_skinning_refuses_too_few_bones():
    skin = Skin(np.eye(3), np.full((3, 4), 2), np.tile([1.0, 0, 0, 0], (3, 1)),
                np.array([[0, 1, 2]]), np.zeros(3, dtype=np.int64))
    with pytest.raises(ValueError, match="uses bone 2, the matrices have 2"):
        skin.posed(np.stack([np.eye(4)] * 2))


# ------------------------------------------------------------------------- inside and depth


def test_box_winding_numbers_and_depths_are_exact(path):
    v, t = box([0, 0, 0], [0.4, 0.3, 0.2])
    posed = posed_body(path, v, t, cell=0.05)
    inside = np.array([[0.2, 0.15, 0.1], [0.01, 0.15, 0.1], [0.3, 0.28, 0.05],
                       [0.39, 0.29, 0.19]])
    outside = np.array([[0.5, 0.15, 0.1], [-0.1, -0.1, -0.1], [0.2, 0.15, 0.3]])
    depth, within = path.penetration_depths(posed, np.concatenate([inside, outside]),
                                            np.array([True]))
    np.testing.assert_array_equal(within, [True] * 4 + [False] * 3)
    np.testing.assert_allclose(depth, [0.1, 0.01, 0.02, 0.01, 0, 0, 0], atol=1e-12)
    # outside: to a face, an edge and a corner
    np.testing.assert_allclose(path.distances(posed, outside), [0.1, np.sqrt(0.03), 0.1],
                               atol=1e-12)


def test_sphere_inside_test_and_depths(path):
    radius = 0.15
    v, t = uv_sphere(radius, rings=24, segments=40)
    posed = posed_body(path, v, t)
    rng = np.random.default_rng(5)
    p = rng.normal(size=(300, 3)) * 0.12
    r = np.linalg.norm(p, axis=1)
    p = p[np.abs(r - radius) > 2e-3]  # away from the sphere-to-mesh difference
    r = np.linalg.norm(p, axis=1)
    w = path.winding_numbers(posed, p)
    # the far clusters' dipoles against every triangle's exact solid angle
    np.testing.assert_allclose(w, winding_numbers(p, v[t]), atol=0.02)
    depth, inside = path.penetration_depths(posed, p, np.array([True]))
    np.testing.assert_array_equal(inside, r < radius)
    # exact on the mesh; on the sphere within the mesh's sagitta
    np.testing.assert_allclose(depth[inside], exact_distances(p[inside], v, t), atol=1e-12)
    sagitta = radius * (1 - np.cos(np.pi / 24))
    np.testing.assert_allclose(depth[inside], radius - r[inside], atol=sagitta)


def test_capsule_depths_follow_the_distance_to_its_axis(path):
    radius, half = 0.05, 0.2
    v, t = capsule(radius, half, rings=10, segments=48)
    posed = posed_body(path, v, t, cell=0.04)
    z = np.linspace(-0.15, 0.15, 7)
    rho = np.linspace(0.0, 0.04, 5)
    angle = np.pi / 48  # halfway between two of the mesh's meridians: a flat face's middle
    p = np.array([[q * np.cos(angle), q * np.sin(angle), h] for h in z for q in rho])
    depth, inside = path.penetration_depths(posed, p, np.array([True]))
    assert inside.all()
    inradius = radius * np.cos(np.pi / 48)
    np.testing.assert_allclose(depth, inradius - np.repeat(rho[None], 7, 0).ravel(),
                               atol=1e-9)
    ends = np.array([[0, 0, half + radius + 0.02], [0, 0, -half - radius - 0.01], [0.06, 0, 0]])
    d, within = path.penetration_depths(posed, ends, np.array([True]))
    assert not within.any() and (d == 0).all()
    np.testing.assert_allclose(path.distances(posed, ends), [0.02, 0.01, 0.06 - radius],
                               atol=1e-3)


# ------------------------------------------------------------------------- two spheres


def two_spheres(separation: float, radius: float = 0.1):
    """Sphere 0 at the origin and sphere 1 above it, ``separation`` between their poles."""
    a, ta = uv_sphere(radius, rings=16, segments=24)
    b, tb = uv_sphere(radius, (0, 0, 2 * radius + separation), rings=16, segments=24)
    v = np.concatenate([a, b])
    t = np.concatenate([ta, tb + len(a)])
    labels = np.repeat([0, 1], [len(a), len(b)])
    return v, t, labels


@pytest.mark.parametrize("separation", [0.0, 0.003, 0.05])
def test_gap_between_two_spheres_is_the_gap_between_their_poles(path, separation):
    v, t, labels = two_spheres(separation)
    skin = Skin(v, np.zeros((len(v), 4), dtype=np.int64), np.tile([1.0, 0, 0, 0], (len(v), 1)),
                t, labels)
    tri_labels = triangle_labels(skin, [0, 1])
    posed = path.at(SurfaceClusters.of(v, t, tri_labels), v)
    lower = v[labels == 0]
    gap = path.region_gap(posed, lower, np.array([False, True]))
    assert gap == pytest.approx(separation, abs=1e-12)
    # and against itself nothing: it is the other sphere that is touched
    assert path.region_gap(posed, lower, np.array([True, False])) == 0.0


def test_spheres_overlapping_sink_by_the_overlap(path):
    overlap = 0.02
    v, t, labels = two_spheres(-overlap)
    tri_labels = labels[t[:, 0]]
    posed = path.at(SurfaceClusters.of(v, t, tri_labels), v)
    lower = v[labels == 0]
    depth, inside = path.penetration_depths(posed, lower, np.array([False, True]))
    # the lower sphere's top pole is the deepest point, ``overlap`` into the upper sphere
    # (on the mesh: its distance to the upper sphere's facets)
    top = np.argmax(lower[:, 2])
    assert depth.max() == depth[top]
    assert depth[top] == pytest.approx(exact_distances(lower[top:top + 1], v, t[tri_labels == 1])
                                       [0], abs=1e-12)
    assert depth[top] == pytest.approx(overlap, abs=1e-3)
    # the inside share: the lower sphere's vertices within the upper sphere's ball
    centre = np.array([0, 0, 0.2 - overlap])
    analytic = np.linalg.norm(lower - centre, axis=1) < 0.1
    np.testing.assert_array_equal(inside, analytic)
    assert inside_share(inside) == pytest.approx(analytic.mean())
    assert inside_share(np.zeros((0, 3), dtype=bool)) == 0.0


def test_the_reference_in_small_chunks_gives_the_same_answers(monkeypatch):
    v, t, labels = two_spheres(-0.01)
    posed = reference.at(SurfaceClusters.of(v, t, labels[t[:, 0]]), v)
    p = v[labels == 0]
    wide = reference.winding_numbers(posed, p), reference.distances(posed, p)
    monkeypatch.setattr(reference, "PAIR_CHUNK", 4097)
    small = reference.winding_numbers(posed, p), reference.distances(posed, p)
    np.testing.assert_allclose(wide[0], small[0], atol=1e-12)
    np.testing.assert_allclose(wide[1], small[1], atol=1e-12)


def test_the_kernels_agree_with_the_reference():
    v, t, labels = two_spheres(-0.01)
    clusters = SurfaceClusters.of(v, t, labels[t[:, 0]])
    posed, numpy_posed = clusters.at(v), reference.at(clusters, v)
    for name in ("corners", "centre", "radius", "moment", "group_centre", "group_radius",
                 "group_moment"):
        np.testing.assert_allclose(getattr(posed, name), getattr(numpy_posed, name), rtol=0,
                                   atol=1e-12, err_msg=name)
    p = np.random.default_rng(9).normal(size=(300, 3)) * 0.1 + [0, 0, 0.1]
    both = [(path.winding_numbers(posed, p, np.array([True, True])),
             path.distances(posed, p, np.array([False, True])),
             path.region_gap(posed, p, np.array([True, False])),
             path.penetration_depths(posed, p, np.array([False, True]))[0])
            for path in (KERNELS, reference)]
    (winding, distance, gap, depth), (ref_winding, ref_distance, ref_gap, ref_depth) = both
    # the two group the far triangles differently (the kernels on two levels)
    np.testing.assert_allclose(winding, ref_winding, atol=0.02)
    assert np.abs(winding - ref_winding).max() > 0  # the dipoles are taken, not every triangle
    np.testing.assert_allclose(distance, ref_distance, rtol=0, atol=1e-12)
    assert gap == pytest.approx(ref_gap, abs=1e-12)
    np.testing.assert_allclose(depth, ref_depth, rtol=0, atol=1e-12)


@pytest.mark.skipif(not compiled_kernels.AVAILABLE, reason="numba is not importable")
def test_the_kernels_run_as_plain_python_alike():
    v, t, labels = two_spheres(-0.01)
    rng = np.random.default_rng(4)
    bones = rng.integers(0, 3, size=(len(v), 4))
    weights = rng.random((len(v), 4))
    skin = Skin(v, bones, weights / weights.sum(axis=1, keepdims=True), t, labels)
    m = np.stack([[rigid(a, rng.normal(size=3) * 0.01) for a in rng.normal(size=3) * 0.1]
                  for _ in range(2)])
    clusters = SurfaceClusters.of(v, t, labels[t[:, 0]])
    p = rng.normal(size=(40, 3)) * 0.1 + [0, 0, 0.1]

    def measure():
        posed = clusters.at(skin.posed(m)[1])
        return (skin.posed(m), posed.centre, posed.group_radius,
                posed.winding_numbers(p, np.array([True, True])),
                posed.distances(p, np.array([False, True])),
                region_gap(posed, p, np.array([True, False])))

    compiled = measure()
    compiled_kernels.use_kernels(False)
    try:
        plain = measure()
    finally:
        compiled_kernels.use_kernels(True)
    for a, b in zip(plain, compiled, strict=True):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)
