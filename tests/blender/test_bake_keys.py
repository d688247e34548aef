"""Key channels and key reduction (bpy-free numpy): every rotation mode round-trips, channels
stay continuous, and reduced keys keep their error bound."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from selfcontact_retarget.core import compiled as kernels
from selfcontact_retarget.core.geometry import transforms as tf
from selfcontact_retarget.production.keys import (
    EULER_ORDERS,
    ROTATION_MODES,
    continuous_quats,
    reduce_keys,
    rotation_channels,
    rotations_from_channels,
    unwrapped,
)


def _smooth_rotations(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 1, n)[:, None]
    axes = rng.normal(size=(1, 3))
    rotvec = np.sin(2 * np.pi * (t * rng.uniform(0.5, 2.0) + rng.uniform())) * axes * 1.2
    return Rotation.from_rotvec(rotvec).as_matrix()


@pytest.mark.parametrize("mode", ROTATION_MODES)
def test_channels_give_the_rotations_back_in_every_mode(mode):
    rot = Rotation.random(200, random_state=3).as_matrix()
    values = rotation_channels(rot, mode)
    assert np.abs(rotations_from_channels(values, mode) - rot).max() < 1e-9


@pytest.mark.parametrize("mode", EULER_ORDERS)
def test_euler_channels_are_scipys_extrinsic_sequence(mode):
    """Blender's 'YZX' applies Y first: scipy's extrinsic 'yzx' with the angles taken in that
    sequence (Blender stores them as X, Y, Z)."""
    angles = np.random.default_rng(7).uniform(-3, 3, size=(100, 3))
    want = Rotation.from_euler(mode.lower(), angles[:, ["XYZ".index(c) for c in mode]])
    assert np.abs(rotations_from_channels(angles, mode) - want.as_matrix()).max() < 1e-12


@pytest.mark.parametrize("mode", ("QUATERNION", *EULER_ORDERS))
def test_channels_are_continuous_along_time(mode):
    rot = _smooth_rotations(400, 1)
    values = rotation_channels(rot, mode)
    # a smooth motion sampled finely never jumps between frames (no sign flips, no wraps)
    assert np.abs(np.diff(values, axis=0)).max() < 0.2


def test_quaternion_signs_follow_the_previous_frame():
    q = tf.quat_wxyz_from_matrix(_smooth_rotations(50, 2))
    flipped = q * np.where(np.arange(50) % 3 == 0, -1.0, 1.0)[:, None]
    out = continuous_quats(flipped)
    assert np.all(np.sum(out[1:] * out[:-1], axis=-1) > 0)
    assert np.allclose(np.abs(np.sum(out * q, axis=-1)), 1.0)


@pytest.mark.parametrize("compiled", [True, False])
@pytest.mark.parametrize(("mode", "degrees"), [("QUATERNION", 0.5), ("XYZ", 1.0),
                                               ("ZXY", 2.0), ("AXIS_ANGLE", 1.0)])
def test_reduction_keeps_its_error_bound_and_drops_keys(mode, degrees, compiled):
    """The kernel, compiled and as plain Python, keeps the bound, measured here by Blender's
    own interpolation of the kept keys."""
    if compiled and not kernels.AVAILABLE:
        pytest.skip("numba is not importable")
    kernels.use_kernels(compiled)
    try:
        _reduction_keeps_its_error_bound(mode, degrees)
    finally:
        kernels.use_kernels(kernels.AVAILABLE)


def _reduction_keeps_its_error_bound(mode, degrees):
    rot = _smooth_rotations(300, 4)
    frames = np.arange(300, dtype=np.float64)
    values = rotation_channels(rot, mode)
    loc = np.stack([np.sin(frames / 40), np.cos(frames / 30), frames / 300], -1) * 0.1
    keep = reduce_keys(frames, values, mode, degrees, loc, 1e-3)
    assert keep[0] and keep[-1] and keep.sum() < 150
    kept = np.flatnonzero(keep)
    interp = np.stack([np.interp(frames, frames[kept], values[kept, c])
                       for c in range(values.shape[1])], -1)
    rel = np.swapaxes(rotations_from_channels(interp, mode), -1, -2) @ rot
    angle = np.degrees(np.arccos(np.clip((np.trace(rel, axis1=-2, axis2=-1) - 1) / 2, -1, 1)))
    assert angle.max() <= degrees + 1e-9
    loc_interp = np.stack([np.interp(frames, frames[kept], loc[kept, c]) for c in range(3)],
                          -1)
    assert np.linalg.norm(loc_interp - loc, axis=-1).max() <= 1e-3 + 1e-12


def test_no_reduction_keeps_every_key():
    frames = np.arange(10.0)
    values = rotation_channels(_smooth_rotations(10, 5), "QUATERNION")
    assert reduce_keys(frames, values, "QUATERNION", 0.0).all()


def test_an_unknown_rotation_mode_is_refused():
    with pytest.raises(ValueError, match="expected one of"):
        rotation_channels(np.eye(3)[None], "EULER")


def test_unwrapped_gives_numpys_unwrap():
    rng = np.random.default_rng(11)
    walk = np.cumsum(rng.normal(scale=0.8, size=(500, 7, 3)), axis=0)
    wrapped = np.mod(walk + np.pi, 2 * np.pi) - np.pi  # jumps of about 2 pi
    wrapped[40, 2, 1] = wrapped[39, 2, 1] + np.pi  # a jump of exactly pi either way
    wrapped[90, 3, 0] = wrapped[89, 3, 0] - np.pi
    wrapped[:, 5] = 0.1 * np.sin(np.arange(500) / 30)[:, None]  # channels without a jump
    for angles in (wrapped, wrapped[:, 5], wrapped[:, 2, 1], wrapped[:1], np.zeros((0, 3))):
        got = unwrapped(angles)
        assert got.shape == angles.shape
        assert np.array_equal(got, np.unwrap(angles, axis=0))
    assert np.abs(np.diff(unwrapped(wrapped), axis=0)).max() < np.pi + 1e-12
