"""The compiled IK kernels against the numpy code they mirror: the same results to 1e-9 on
seeded random inputs, one frame and batches, the degenerate cases included, and the whole
solver (live steps and a batch solve) the same on either path."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import pytest

from selfcontact_retarget.core.geometry import transforms as tf
from selfcontact_retarget.core.kernels import ik as ik_kernels
from selfcontact_retarget.core.retarget import ik
from selfcontact_retarget.core.retarget.reconstruction import (
    TrackerArrays,
    UserRig,
    finger_chains_of,
    join_spine,
    reconstruct,
    usable_poses,
)
from selfcontact_retarget.core.retarget.solver import RetargetSolver

pytestmark = pytest.mark.skipif(not ik_kernels.AVAILABLE, reason="numba is not installed")

TOL = 1e-9


@pytest.fixture(autouse=True)
def _restore_switch() -> Iterator[None]:
    before = ik_kernels.compiled()
    yield
    ik_kernels.use_compiled(before)


def on_both(function: Callable[..., Any], *args: Any) -> tuple[Any, Any]:
    """``function(*args)`` compiled, then with the numpy code (inputs copied for each)."""
    out = []
    for on in (True, False):
        ik_kernels.use_compiled(on)
        out.append(function(*(np.copy(a) if isinstance(a, np.ndarray) else a for a in args)))
    return out[0], out[1]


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


def test_the_switch_runs_one_path_or_the_other(monkeypatch) -> None:
    calls = []
    monkeypatch.setattr(ik_kernels, "rigid_fit", lambda *a: calls.append(a) or (0, 0))
    local = np.random.default_rng(0).normal(size=(3, 3))
    ik_kernels.use_compiled(True)
    ik.rigid_fit(local, local)
    ik_kernels.use_compiled(False)
    ik.rigid_fit(local, local)
    assert len(calls) == 1 and not ik_kernels.compiled()


def test_asking_for_the_kernels_without_numba_raises(monkeypatch) -> None:
    monkeypatch.setattr(ik_kernels, "AVAILABLE", False)
    with pytest.raises(RuntimeError, match="numba"):
        ik_kernels.use_compiled(True)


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


def test_usable_poses_match() -> None:
    rng = np.random.default_rng(18)
    poses = tf.rigid_from_rotation_translation(rotations(rng, 4, 6), rng.normal(size=(4, 6, 3)))
    poses[0, 1, 2, 3] = np.nan
    poses[1, 2, 0, 0] = np.inf
    poses[1, 3, 3, 1] = 1e-6                   # a bottom row that is not 0 0 0 1
    poses[2, 0, :3, :3] *= 1.01                # a scaled rotation
    poses[2, 1, :3, 0] *= -1.0                 # a reflection
    poses[3, 2, :3, :3] += 1e-5                # orthonormal within 1e-3: usable
    valid = rng.uniform(size=(4, 6)) > 0.2
    compiled, numpy = on_both(usable_poses, poses, valid)
    np.testing.assert_array_equal(compiled, numpy)
    assert compiled.shape == (4, 6) and compiled[3, 2] == valid[3, 2] and not compiled[2, 1]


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
def test_bent_and_joined_spine_match(frames: int) -> None:
    rng = np.random.default_rng(16)
    rest, lengths, delta, root, bend = spine_case(rng, frames)
    assert_same(*on_both(ik.bent_spine, delta, root, rest, lengths, bend))
    per_frame = np.broadcast_to(lengths, (frames, len(lengths))) * rng.uniform(0.9, 1.1)
    world, joints = ik.bent_spine(delta, root, rest, per_frame, bend)
    assert_same(*on_both(ik.bent_spine, delta, root, rest, per_frame, bend))
    end = joints[:, -1] + rng.normal(scale=0.05, size=(frames, 3))
    end[0] = joints[0, 0] - (joints[0, -1] - joints[0, 0])  # straight back: a half turn
    assert_same(*on_both(join_spine, world, joints, end))


@pytest.fixture(scope="module")
def messy() -> tuple[Any, Any, TrackerArrays]:
    from tests.core.test_reconstruction_fade import calibrated, messy_take
    from tests.core.test_solver_fixtures import avatar, performer

    user, offsets = performer(np.random.default_rng(5))
    data = messy_take(user, offsets)
    return calibrated(user, skip=("ring_r",)), avatar(1.3, vertebrae=4, clavicle=3), data


def test_reconstruction_matches(messy) -> None:
    user, _, data = messy
    rig = UserRig.build(user)
    compiled, numpy = on_both(lambda: reconstruct(rig, data))
    assert_same(compiled.pose.frames, numpy.pose.frames)
    assert_same(compiled.pose.lengths, numpy.pose.lengths)
    assert_same(compiled.spine_bend, numpy.spine_bend)


def test_solver_matches_live_and_batch(messy) -> None:
    user, target, data = messy

    def batch():
        return RetargetSolver(user, target, chunk=8).solve(data)

    def live():
        from selfcontact_retarget.core.retarget.solver import _LiveState

        solver, state = RetargetSolver(user, target), _LiveState()
        return [solver._solve_arrays(TrackerArrays(
            data.times[k:k + 1], data.poses[k:k + 1], data.pose_valid[k:k + 1],
            data.markers[k:k + 1], data.marker_valid[k:k + 1], data.curls[k:k + 1]), state)
            for k in range(len(data))]

    compiled, numpy = on_both(batch)
    assert_same(compiled.local_quats, numpy.local_quats)
    assert_same(compiled.root, numpy.root)
    compiled, numpy = on_both(live)
    for a, b in zip(compiled, numpy, strict=True):
        assert_same(a.local_quats, b.local_quats)
        assert_same(a.root, b.root)
