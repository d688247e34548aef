"""The IK kernels (the production code) against the numpy reference in tests/core/reference:
the same results to 1e-9 on seeded random inputs, one frame and batches, the degenerate cases
included; and the kernels run as plain Python (as where numba is not installed) the same as
compiled."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import pytest

from selfcontact_retarget.core import compiled as compiled_kernels
from selfcontact_retarget.core.geometry import transforms as tf
from selfcontact_retarget.core.retarget import ik
from selfcontact_retarget.core.retarget.reconstruction import finger_chains_of
from tests.core.reference import ik as reference

TOL = 1e-9


def on_both(function: Callable[..., Any], *args: Any) -> tuple[Any, Any]:
    """``function`` of ``ik`` (the kernels), then the reference's of the same name, on the same
    ``args`` (copied for each)."""
    out = []
    for module in (ik, reference):
        own = getattr(module, function.__name__)
        out.append(own(*(np.copy(a) if isinstance(a, np.ndarray) else a for a in args)))
    return out[0], out[1]


@pytest.fixture
def uncompiled() -> Iterator[None]:
    """The kernels run as plain Python for the test (numba's compiled ones back after)."""
    before = compiled_kernels.running_compiled()
    compiled_kernels.use_kernels(False)
    try:
        yield
    finally:
        compiled_kernels.use_kernels(before)


def assert_same(compiled: Any, numpy: Any) -> None:
    if isinstance(compiled, tuple | list):
        assert len(compiled) == len(numpy)
        for a, b in zip(compiled, numpy, strict=True):
            assert_same(a, b)
        return
    if isinstance(compiled, ik.LimbSolution):
        for name in ("upper", "lower", "middle", "effector"):
            assert_same(getattr(compiled, name), getattr(numpy, name))
        return
    assert np.shape(compiled) == np.shape(numpy)
    np.testing.assert_allclose(compiled, numpy, rtol=0, atol=TOL)


def rotations(rng: np.random.Generator, *shape: int) -> np.ndarray:
    return tf.axis_angle_matrix(rng.normal(size=(*shape, 3)), rng.uniform(0, np.pi, size=shape))


@pytest.mark.parametrize("shape", [(), (7,), (5, 3)])
def test_two_bone_matches(shape: tuple[int, ...]) -> None:
    rng = np.random.default_rng(11)
    root = rng.normal(size=(*shape, 3))
    upper = rotations(rng, *shape)
    # per-limb lengths along the last axis (as the solver's stacked limbs have them)
    l1 = rng.uniform(0.2, 0.35, size=shape[-1:])
    l2 = rng.uniform(0.2, 0.35, size=shape[-1:])
    # Targets from folded flat (nearer than |l1 - l2|) through bent to twice the reach (the
    # softened reach straight to e-12 of the length): the swivel is taken from the hinge, not
    # from the middle joint's vanishing offset from the axis, so both paths agree throughout.
    reach = rng.uniform(0.0, 2.0, size=shape) * (l1 + l2)
    target = root + reach[..., None] * tf.normalized(rng.normal(size=(*shape, 3)))
    pole = root + rng.normal(scale=0.3, size=(*shape, 3))
    reference = rng.normal(size=(*shape, 3))
    assert_same(*on_both(ik.solve_two_bone, root, upper, l1, l2, target, pole, reference))
    shorter = root + 0.9 * (target - root)
    assert_same(*on_both(ik.solve_two_bone, root, upper, 0.3, 0.25, shorter, pole, reference))


def test_two_bone_matches_in_degenerate_cases() -> None:
    rng = np.random.default_rng(12)
    root = np.zeros((6, 3))
    upper = rotations(rng, 6)
    target = np.stack([
        np.zeros(3),                       # the target on the root
        upper[1, :, 2] * 2.0,              # far out of reach along the upper bone
        upper[2, :, 2] * 0.55,             # exactly straight
        -upper[3, :, 2] * 0.1,             # behind the root
        rng.normal(scale=0.3, size=3),
        tf.normalized(rng.normal(size=3)) * 0.03])  # nearer than |l1 - l2|: folded flat
    pole = np.stack([np.zeros(3), target[1] * 0.5, np.zeros(3), rng.normal(size=3),
                     target[4], rng.normal(size=3)])  # poles on the root-target axis
    reference = np.stack([upper[0, :, 0], np.zeros(3), upper[2, :, 2], rng.normal(size=3),
                          target[4], rng.normal(size=3)])
    compiled, numpy = on_both(ik.solve_two_bone, root, upper, 0.3, 0.25, target, pole,
                              reference)
    assert_same(compiled, numpy)
    assert tf.is_rotation(compiled.upper).all() and tf.is_rotation(compiled.lower).all()


@pytest.mark.parametrize("shape", [(), (6,), (4, 2)])
def test_rigid_fit_matches(shape: tuple[int, ...]) -> None:
    rng = np.random.default_rng(13)
    local = rng.normal(size=(3, 3))
    world = (np.einsum("...ij,kj->...ki", rotations(rng, *shape), local)
             + rng.normal(size=(*shape, 1, 3)) + rng.normal(scale=0.01, size=(*shape, 3, 3)))
    assert_same(*on_both(ik.rigid_fit, np.broadcast_to(local, world.shape), world))
    # a mirrored point set: the reflection is refused on both paths
    assert_same(*on_both(ik.rigid_fit, local, local * np.array([-1.0, 1.0, 1.0])))


@pytest.mark.parametrize("shape", [(), (8,), (3, 4)])
def test_bone_frames_match(shape: tuple[int, ...]) -> None:
    rng = np.random.default_rng(17)
    z = rng.normal(size=(*shape, 3))
    hint = rng.normal(size=(*shape, 3))
    assert_same(*on_both(ik.rotation_from_axes_zx, z, hint))
    assert_same(*on_both(ik.rotation_from_axes_zx, z, np.array([1.0, 0.0, 0.0])))


@pytest.fixture(scope="module")
def hands() -> tuple[ik.FingerChains, ik.FingerChains]:
    from tests.core.test_solver_fixtures import performer

    user, _ = performer(np.random.default_rng(3))
    skeleton = user.body.skeleton
    rest = np.stack([skeleton.frame(b.name) for b in skeleton.topology.bones])
    return tuple(finger_chains_of(skeleton.topology, rest, skeleton.lengths, s)
                 for s in ("l", "r"))


@pytest.mark.parametrize("batch", [(), (1,), (6,), (2, 3)])
@pytest.mark.parametrize("side", [0, 1])
def test_fingers_match(hands, batch: tuple[int, ...], side: int) -> None:
    chains = hands[side]
    rng = np.random.default_rng(14 + side)
    meta = rotations(rng, *batch, 5)
    bases = rng.normal(scale=0.1, size=(*batch, 5, 3))
    # targets near and far, inside the caps and beyond them, and one on its base
    targets = bases + rng.normal(scale=0.07, size=(*batch, 5, 3))
    targets[..., 0, :] = bases[..., 0, :]
    assert_same(*on_both(ik.solve_fingers, chains, meta, bases, targets))
    assert_same(*on_both(ik.finger_rotations, chains, meta, bases, targets))
    alpha = rng.uniform(0.0, 1.5, size=(*batch, 5))
    pitch = rng.uniform(-0.2, 1.0, size=(*batch, 5))
    assert_same(*on_both(ik.finger_tips_from_flexion, chains, meta, bases, alpha))
    assert_same(*on_both(ik.finger_tips_from_flexion, chains, meta, bases, alpha, pitch))


def spine_case(rng: np.random.Generator, frames: int, n: int = 12):
    rest = tf.axis_angle_matrix(np.tile([1.0, 0.0, 0.0], (n, 1)),
                                0.3 * np.sin(np.linspace(-np.pi, np.pi, n)))
    lengths = rng.uniform(0.035, 0.05, size=n)
    delta = rotations(rng, frames)
    root = rng.normal(size=(frames, 3))
    truth = rng.normal(scale=0.3, size=(frames, 3))
    truth[0] = 0.0  # one frame with no bend at all
    return rest, lengths, delta, root, truth


@pytest.mark.parametrize("frames", [1, 9])
@pytest.mark.parametrize("clavicle", [5, 14])
def test_spine_bend_matches(frames: int, clavicle: int) -> None:
    rng = np.random.default_rng(15)
    rest, lengths, delta, root, truth = spine_case(rng, frames)
    _, joints = ik.bent_spine(delta, root, rest, lengths, truth)
    rest_line = np.array([1.0, 0.0, 0.0])
    turn = tf.axis_angle_matrix(truth, np.linalg.norm(truth, axis=-1) * clavicle / 12)
    line = np.einsum("fij,fjk,k->fi", delta, turn, rest_line)
    assert_same(*on_both(ik.solve_spine_bend, delta, root, rest, lengths, joints[:, -1], line,
                         rest_line, clavicle))
    per_frame = np.broadcast_to(lengths, (frames, len(lengths))) * rng.uniform(0.9, 1.1)
    assert_same(*on_both(ik.solve_spine_bend, delta, root, rest, per_frame, joints[:, -1],
                         line, rest_line, clavicle, 3))


def test_spine_bend_matches_where_no_bend_fits() -> None:
    """An end out of the spine's reach and a shoulder line no bend carries: the least-squares
    bend from finite differences (h = 1e-6) is determined to a few 1e-9 only (the numpy code's
    own bend moves by that much when its end moves by one unit in the last place), so the two
    paths agree to that, not to rounding."""
    rng = np.random.default_rng(16)
    rest, lengths, delta, root, truth = spine_case(rng, 9)
    _, joints = ik.bent_spine(delta, root, rest, lengths, truth)
    end = joints[:, -1] + rng.normal(scale=0.02, size=(9, 3))
    line = tf.normalized(rng.normal(size=(9, 3)))
    rest_line = np.array([1.0, 0.0, 0.0])
    compiled, numpy = on_both(ik.solve_spine_bend, delta, root, rest, lengths, end, line,
                              rest_line, 5)
    _, nudged = on_both(ik.solve_spine_bend, delta, root, rest, lengths,
                        np.nextafter(end, np.inf), line, rest_line, 5)
    own = np.abs(nudged - numpy).max()
    assert 1e-10 < own < 1e-7
    np.testing.assert_allclose(compiled, numpy, rtol=0, atol=20 * own)


@pytest.mark.parametrize("frames", [1, 9])
def test_bent_spine_matches(frames: int) -> None:
    rng = np.random.default_rng(16)
    rest, lengths, delta, root, bend = spine_case(rng, frames)
    assert_same(*on_both(ik.bent_spine, delta, root, rest, lengths, bend))
    per_frame = np.broadcast_to(lengths, (frames, len(lengths))) * rng.uniform(0.9, 1.1)
    assert_same(*on_both(ik.bent_spine, delta, root, rest, per_frame, bend))


@pytest.mark.parametrize("shape", [(), (6,), (2, 3)])
def test_the_limbs_formulas_match(shape: tuple[int, ...]) -> None:
    rng = np.random.default_rng(19)
    l1, l2 = rng.uniform(0.1, 0.4, size=shape), rng.uniform(0.1, 0.4, size=shape)
    d = rng.uniform(0.0, 1.2, size=shape) * (l1 + l2)
    assert_same(*on_both(ik.two_bone_flexion, l1, l2, d))
    assert_same(*on_both(ik.soft_reach, d, l1 + l2))
    assert_same(*on_both(ik.soft_reach, d, l1 + l2, 1.0 / 3.0))
    assert_same(*on_both(ik.swivel_blend, rng.uniform(0.0, 0.3, size=shape)))
    l3 = rng.uniform(0.01, 0.03, size=shape)
    assert_same(*on_both(ik.finger_flexion_from_distance, l1 / 10, l2 / 10, l3,
                         d / 10 * (1 + l3)))


@pytest.mark.skipif(not compiled_kernels.AVAILABLE, reason="numba is not installed")
def test_the_kernels_run_as_plain_python_alike(uncompiled, hands) -> None:
    """As where numba is not installed: every kernel the IK calls is its Python function, and
    gives the compiled kernels' results."""
    from selfcontact_retarget.core.kernels import ik as ik_kernels

    assert not ik_kernels.compiled()
    assert not hasattr(ik_kernels.solve_two_bone_kernel, "py_func")
    rng = np.random.default_rng(20)
    root, upper = rng.normal(size=(3, 3)), rotations(rng, 3)
    target, pole = root + rng.normal(scale=0.3, size=(3, 3)), rng.normal(size=(3, 3))
    reference_axis = rng.normal(size=(3, 3))
    meta, bases = rotations(rng, 2, 5), rng.normal(scale=0.1, size=(2, 5, 3))
    targets = bases + rng.normal(scale=0.07, size=(2, 5, 3))
    rest, lengths, delta, spine_root, bend = spine_case(rng, 2)
    calls = (lambda: ik.solve_two_bone(root, upper, 0.3, 0.25, target, pole, reference_axis),
             lambda: ik.solve_fingers(hands[0], meta, bases, targets),
             lambda: ik.bent_spine(delta, spine_root, rest, lengths, bend),
             lambda: ik.rigid_fit(bases[0], targets[0]),
             lambda: tf.rotation_between(target, pole))
    python = [call() for call in calls]
    compiled_kernels.use_kernels(True)
    assert hasattr(ik_kernels.solve_two_bone_kernel, "py_func")
    for call, plain in zip(calls, python, strict=True):
        assert_same(call(), plain)


@pytest.mark.parametrize("shape", [(), (7,), (3, 4)])
def test_rotations_about_match(shape: tuple[int, ...]) -> None:
    rng = np.random.default_rng(21)
    axes = rng.normal(size=(*shape, 3))
    angles = rng.uniform(-4, 4, size=shape)
    if shape:
        axes.reshape(-1, 3)[0] = 0.0  # a zero axis: the identity
    assert_same(*on_both(ik.rotation_about, axes, angles))
    assert_same(*on_both(ik.rotation_about, np.array([0.0, 0.0, 2.0]), angles))


@pytest.mark.parametrize("shape", [(), (7,), (3, 4)])
def test_rotations_between_match(shape: tuple[int, ...]) -> None:
    rng = np.random.default_rng(22)
    a = rng.normal(size=(*shape, 3))
    b = rng.normal(size=(*shape, 3))
    if shape:
        flat_a, flat_b = a.reshape(-1, 3), b.reshape(-1, 3)
        flat_b[0] = -3.0 * flat_a[0]  # opposite
        flat_a[-1] = 0.0  # no direction: the identity
    assert_same(tf.rotation_between(a, b), reference.rotation_between(a, b))
    assert_same(tf.rotation_between(a, np.array([0.0, 0.0, 2.0])),
                reference.rotation_between(a, np.array([0.0, 0.0, 2.0])))
