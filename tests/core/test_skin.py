"""The skin measures on analytic meshes: linear-blend skinning against hand-computed motions,
winding numbers, distances, penetration depths, region gaps and the inside share on a box, a
UV sphere, a capsule and two spheres touching, by both the compiled and the numpy path."""

import numpy as np
import pytest

from selfcontact_retarget.core.compiled import AVAILABLE
from selfcontact_retarget.core.geometry import skin as skin_module
from selfcontact_retarget.core.geometry.skin import (
    Skin,
    SurfaceClusters,
    inside_share,
    penetration_depths,
    region_gap,
    triangle_labels,
)
from selfcontact_retarget.core.geometry.triangles import (
    closest_on_triangles,
    triangle_normals,
    winding_numbers,
)
from selfcontact_retarget.core.kernels import skin as skin_kernels

from .meshes import box, capsule, uv_sphere

PATHS = [False, True] if AVAILABLE else [False]


@pytest.fixture(params=PATHS, ids=lambda on: "compiled" if on else "numpy")
def compiled(request, monkeypatch):
    monkeypatch.setattr(skin_kernels, "active", lambda: request.param)
    return request.param


def rigid(rotation_z: float, translation) -> np.ndarray:
    c, s = np.cos(rotation_z), np.sin(rotation_z)
    m = np.eye(4)
    m[:2, :2] = [[c, -s], [s, c]]
    m[:3, 3] = translation
    return m


def posed_body(vertices, triangles, labels=None, cell=0.06):
    labels = np.zeros(len(triangles), dtype=np.int64) if labels is None else labels
    return SurfaceClusters.of(vertices, triangles, labels, cell).at(vertices)


def exact_distances(points, vertices, triangles):
    """Brute force: every point against every triangle."""
    tri = vertices[triangles]
    _, d, _, _ = closest_on_triangles(np.asarray(points, float), tri, triangle_normals(tri),
                                      full=False)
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


def test_skinning_in_chunks_matches_one_frame_at_a_time(monkeypatch):
    rng = np.random.default_rng(3)
    v, t = uv_sphere(0.1, rings=6, segments=8)
    bones = rng.integers(0, 5, size=(len(v), 4))
    weights = rng.random((len(v), 4))
    weights /= weights.sum(axis=1, keepdims=True)
    skin = Skin(v, bones, weights, t, np.zeros(len(v), dtype=np.int64))
    m = np.stack([[rigid(a, rng.normal(size=3)) for a in rng.normal(size=5)] for _ in range(7)])
    monkeypatch.setattr(skin_module, "FRAME_CHUNK", 3)
    whole = skin.posed(m)
    for f in range(7):
        np.testing.assert_allclose(whole[f], skin.posed(m[f]), atol=1e-12)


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


def test_box_winding_numbers_and_depths_are_exact(compiled):
    v, t = box([0, 0, 0], [0.4, 0.3, 0.2])
    posed = posed_body(v, t, cell=0.05)
    inside = np.array([[0.2, 0.15, 0.1], [0.01, 0.15, 0.1], [0.3, 0.28, 0.05],
                       [0.39, 0.29, 0.19]])
    outside = np.array([[0.5, 0.15, 0.1], [-0.1, -0.1, -0.1], [0.2, 0.15, 0.3]])
    depth, within = penetration_depths(posed, np.concatenate([inside, outside]),
                                       np.array([True]))
    np.testing.assert_array_equal(within, [True] * 4 + [False] * 3)
    np.testing.assert_allclose(depth, [0.1, 0.01, 0.02, 0.01, 0, 0, 0], atol=1e-12)
    # outside: to a face, an edge and a corner
    np.testing.assert_allclose(posed.distances(outside), [0.1, np.sqrt(0.03), 0.1],
                               atol=1e-12)


def test_sphere_inside_test_and_depths(compiled):
    radius = 0.15
    v, t = uv_sphere(radius, rings=24, segments=40)
    posed = posed_body(v, t)
    rng = np.random.default_rng(5)
    p = rng.normal(size=(300, 3)) * 0.12
    r = np.linalg.norm(p, axis=1)
    p = p[np.abs(r - radius) > 2e-3]  # away from the sphere-to-mesh difference
    r = np.linalg.norm(p, axis=1)
    w = posed.winding_numbers(p)
    # the far clusters' dipoles against every triangle's exact solid angle
    np.testing.assert_allclose(w, winding_numbers(p, v[t]), atol=0.02)
    depth, inside = penetration_depths(posed, p, np.array([True]))
    np.testing.assert_array_equal(inside, r < radius)
    # exact on the mesh; on the sphere within the mesh's sagitta
    np.testing.assert_allclose(depth[inside], exact_distances(p[inside], v, t), atol=1e-12)
    sagitta = radius * (1 - np.cos(np.pi / 24))
    np.testing.assert_allclose(depth[inside], radius - r[inside], atol=sagitta)


def test_capsule_depths_follow_the_distance_to_its_axis(compiled):
    radius, half = 0.05, 0.2
    v, t = capsule(radius, half, rings=10, segments=48)
    posed = posed_body(v, t, cell=0.04)
    z = np.linspace(-0.15, 0.15, 7)
    rho = np.linspace(0.0, 0.04, 5)
    angle = np.pi / 48  # halfway between two of the mesh's meridians: a flat face's middle
    p = np.array([[q * np.cos(angle), q * np.sin(angle), h] for h in z for q in rho])
    depth, inside = penetration_depths(posed, p, np.array([True]))
    assert inside.all()
    inradius = radius * np.cos(np.pi / 48)
    np.testing.assert_allclose(depth, inradius - np.repeat(rho[None], 7, 0).ravel(),
                               atol=1e-9)
    ends = np.array([[0, 0, half + radius + 0.02], [0, 0, -half - radius - 0.01], [0.06, 0, 0]])
    d, within = penetration_depths(posed, ends, np.array([True]))
    assert not within.any() and (d == 0).all()
    np.testing.assert_allclose(posed.distances(ends), [0.02, 0.01, 0.06 - radius], atol=1e-3)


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
def test_gap_between_two_spheres_is_the_gap_between_their_poles(compiled, separation):
    v, t, labels = two_spheres(separation)
    skin = Skin(v, np.zeros((len(v), 4), dtype=np.int64), np.tile([1.0, 0, 0, 0], (len(v), 1)),
                t, labels)
    tri_labels = triangle_labels(skin, [0, 1])
    posed = SurfaceClusters.of(v, t, tri_labels).at(v)
    lower = v[labels == 0]
    assert region_gap(posed, lower, np.array([False, True])) == pytest.approx(separation,
                                                                             abs=1e-12)
    # and against itself nothing: it is the other sphere that is touched
    assert region_gap(posed, lower, np.array([True, False])) == 0.0


def test_spheres_overlapping_sink_by_the_overlap(compiled):
    overlap = 0.02
    v, t, labels = two_spheres(-overlap)
    tri_labels = labels[t[:, 0]]
    posed = SurfaceClusters.of(v, t, tri_labels).at(v)
    lower = v[labels == 0]
    depth, inside = penetration_depths(posed, lower, np.array([False, True]))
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


def test_small_chunks_give_the_same_answers(monkeypatch):
    monkeypatch.setattr(skin_kernels, "active", lambda: False)
    v, t, labels = two_spheres(-0.01)
    posed = SurfaceClusters.of(v, t, labels[t[:, 0]]).at(v)
    p = v[labels == 0]
    wide = posed.winding_numbers(p), posed.distances(p)
    monkeypatch.setattr(skin_module, "PAIR_CHUNK", 4097)
    small = posed.winding_numbers(p), posed.distances(p)
    np.testing.assert_allclose(wide[0], small[0], atol=1e-12)
    np.testing.assert_allclose(wide[1], small[1], atol=1e-12)


@pytest.mark.skipif(not AVAILABLE, reason="numba is not importable")
def test_compiled_and_numpy_paths_agree(monkeypatch):
    v, t, labels = two_spheres(-0.01)
    posed = SurfaceClusters.of(v, t, labels[t[:, 0]]).at(v)
    p = np.random.default_rng(9).normal(size=(300, 3)) * 0.1 + [0, 0, 0.1]
    out = []
    for on in (True, False):
        monkeypatch.setattr(skin_kernels, "active", lambda on=on: on)
        out.append((posed.winding_numbers(p, np.array([True, True])),
                    posed.distances(p, np.array([False, True])),
                    region_gap(posed, p, np.array([True, False]))))
    # the two paths group the far triangles differently (the compiled one on two levels)
    np.testing.assert_allclose(out[0][0], out[1][0], atol=0.02)
    np.testing.assert_allclose(out[0][1], out[1][1], atol=1e-12)
    assert out[0][2] == pytest.approx(out[1][2], abs=1e-12)
