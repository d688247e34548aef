"""Compiled kernels for the per-frame inverse kinematics, and the callers' shapes in and out:
the spine (``ik_spine``), two-bone limbs (``ik_limbs``), fingers (``ik_fingers``), rigid
three-point fits, bone frames from an axis and a hint, rotations about an axis and between two
directions (``geometry.transforms`` takes these for all its callers), and which tracker poses
are usable.

A live frame works on a handful of tiny arrays, where numpy's set-up per call costs far more
than the arithmetic; these loops do the arithmetic frame by frame, compiled by numba (cached on
disk, so only the first run on a machine compiles). They are the only implementation: where
numba cannot be imported they run as plain Python, the same code (see ``core.compiled``). The
readable numpy references the tests hold them to are in ``tests/core/reference``.

Kernels take contiguous float64 arrays with one leading batch axis N and write into output
arrays; the wrappers below take whatever leading axes, dtypes and strides the callers have,
bring them to that layout and give the results back in the callers' shapes.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..compiled import jit, running_compiled
from .arrays import batch_shape as _batch_shape
from .arrays import elementwise
from .arrays import rows as _rows
from .ik_fingers import (
    EQ3_CLAMP,
    FINGER_FLEXION_CAP,
    YAW_POLE_FADE,
    eq3_flexion_kernel,
    finger_chain_kernel,
    finger_rotations_kernel,
)
from .ik_limbs import (
    SOFT_REACH,
    SWIVEL_NEAR,
    soft_reach_kernel,
    solve_two_bone_kernel,
    swivel_blend_kernel,
    two_bone_flexion_kernel,
)
from .ik_spine import bent_spine_kernel, join_spine_kernel, solve_spine_bend_kernel
from .linalg import _det33, _matmul33, _rotation_about33, _rotation_between33, _unit3, frame_zx33

__all__ = ["EQ3_CLAMP", "FINGER_FLEXION_CAP", "SOFT_REACH", "SWIVEL_NEAR", "YAW_POLE_FADE",
           "_matmul33", "bent_spine_kernel", "finger_chain_kernel", "finger_rotations_kernel",
           "join_spine_kernel", "solve_spine_bend_kernel", "solve_two_bone_kernel"]
"""The stages' kernels and constants, named here too for the callers that take them from
this module (the solver's kernels, the reconstruction)."""

Array = NDArray[np.float64]


def compiled() -> bool:
    """Whether the kernels run compiled now (``core.compiled.use_kernels``)."""
    return running_compiled()


_jit = jit


# ------------------------------------------------------------------------ rigid frames


@_jit
def rigid_fit_kernel(local: Array, world: Array, rotations: Array, translations: Array) -> None:
    """``ik.rigid_fit`` (Kabsch, reflections refused): ``local``, ``world`` (N, K, 3);
    rotations (N, 3, 3) into ``rotations``, translations (N, 3) into ``translations``."""
    k_count = local.shape[1]
    h = np.empty((3, 3))
    lc = np.empty(3)
    wc = np.empty(3)
    for n in range(local.shape[0]):
        for i in range(3):
            ls, ws = 0.0, 0.0
            for k in range(k_count):
                ls += local[n, k, i]
                ws += world[n, k, i]
            lc[i] = ls / k_count
            wc[i] = ws / k_count
        for i in range(3):
            for j in range(3):
                acc = 0.0
                for k in range(k_count):
                    acc += (local[n, k, i] - lc[i]) * (world[n, k, j] - wc[j])
                h[i, j] = acc
        u, _, vt = np.linalg.svd(h)
        # det(vt^T u^T) = det(vt) det(u)
        det = (_det33(vt) * _det33(u))
        fix = (1.0 if det > 0 else (-1.0 if det < 0 else 1.0))
        r = rotations[n]
        for i in range(3):
            for j in range(3):
                r[i, j] = vt[0, i] * u[j, 0] + vt[1, i] * u[j, 1] + vt[2, i] * (fix * u[j, 2])
        for i in range(3):
            translations[n, i] = wc[i] - (r[i, 0] * lc[0] + r[i, 1] * lc[1] + r[i, 2] * lc[2])



@_jit
def rotation_from_axes_zx_kernel(z_axis: Array, x_hint: Array, out: Array) -> None:
    """``ik.rotation_from_axes_zx``: rotations (N, 3, 3) into ``out`` whose Z column is
    ``z_axis`` (N, 3) normalised and whose X column is ``x_hint`` (N, 3) made orthogonal to
    it, Y = Z x X."""
    z = np.empty(3)
    x = np.empty(3)
    for n in range(z_axis.shape[0]):
        for i in range(3):
            z[i] = z_axis[n, i]
        frame_zx33(z, x_hint[n], x, out[n])


@_jit
def rotation_about_kernel(axes: Array, angles: Array, out: Array) -> None:
    """Rotations (N, 3, 3) into ``out`` by ``angles`` (N,) about ``axes`` (N, 3) (normalised
    here; a zero axis gives the identity), right-hand rule (Rodrigues)."""
    for n in range(axes.shape[0]):
        _rotation_about33(axes[n, 0], axes[n, 1], axes[n, 2], angles[n], out[n])


@_jit
def rotation_between_kernel(from_vectors: Array, to_vectors: Array, out: Array) -> None:
    """The smallest rotations (N, 3, 3) into ``out`` taking directions ``from_vectors`` onto
    ``to_vectors`` (N, 3) (both normalised here; opposite ones turn by pi about an axis
    orthogonal to the first)."""
    a = np.empty(3)
    b = np.empty(3)
    for n in range(from_vectors.shape[0]):
        for i in range(3):
            a[i] = from_vectors[n, i]
            b[i] = to_vectors[n, i]
        _unit3(a)
        _unit3(b)
        _rotation_between33(a, b, out[n])


@_jit
def usable_poses_kernel(poses: Array, valid: NDArray[np.bool_], out: NDArray[np.bool_]
                        ) -> None:
    """``reconstruction.usable_poses``: ``out`` (N,) whether each of ``poses`` (N, 4, 4) is
    ``valid`` (N,) and a proper rigid transform (finite, last row 0 0 0 1 within 1e-9, its
    rotation orthonormal within 1e-3 and not a reflection)."""
    for n in range(poses.shape[0]):
        p = poses[n]
        finite = True
        for i in range(4):
            for j in range(4):
                if not math.isfinite(p[i, j]):
                    finite = False
        if not (valid[n] and finite):
            out[n] = False
            continue
        ok = (abs(p[3, 0]) < 1e-9 and abs(p[3, 1]) < 1e-9 and abs(p[3, 2]) < 1e-9
              and abs(p[3, 3] - 1.0) < 1e-9)
        for i in range(3):
            for j in range(3):
                gram = p[0, i] * p[0, j] + p[1, i] * p[1, j] + p[2, i] * p[2, j]
                if not abs(gram - (1.0 if i == j else 0.0)) < 1e-3:
                    ok = False
        out[n] = ok and _det33(p[:3, :3]) > 0



# ----------------------------------------------------------- the callers' shapes in and out


def solve_spine_bend(pelvis_delta: Array, spine_root: Array, rest_rot: Array, lengths: Array,
                     end: Array, shoulder_line: Array, rest_line: Array, clavicle_vertebra: int,
                     iterations: int) -> Array:
    """``ik.solve_spine_bend`` compiled (same arguments and shapes; the bend (F, 3))."""
    f, n = spine_root.shape[0], rest_rot.shape[0]
    bend = np.empty((f, 3))
    solve_spine_bend_kernel(_rows(pelvis_delta, (f,), (3, 3)), _rows(spine_root, (f,), (3,)),
                            _rows(rest_rot, (n,), (3, 3)), _spine_lengths(lengths, f, n),
                            _rows(end, (f,), (3,)), _rows(shoulder_line, (f,), (3,)),
                            _rows(rest_line, (), (3,))[0], int(clavicle_vertebra),
                            int(iterations), bend)
    return bend


def _spine_lengths(lengths: Any, frames: int, n: int) -> Array:
    """Vertebra lengths (N,) or (F, N) as the spine kernels take them: (1, N) or (F, N)."""
    lengths = np.asarray(lengths, dtype=np.float64)
    if lengths.ndim == 1:
        return _rows(lengths.reshape(1, n), (1,), (n,))
    return _rows(lengths, (frames,), (n,))


def bent_spine(pelvis_delta: Array, spine_root: Array, rest_rot: Array, lengths: Array,
               bend: Array) -> tuple[Array, Array]:
    """``ik.bent_spine`` compiled: world rotations (F, N, 3, 3) and joints (F, N + 1, 3)."""
    f, n = spine_root.shape[0], rest_rot.shape[0]
    world = np.empty((f, n, 3, 3))
    joints = np.empty((f, n + 1, 3))
    bent_spine_kernel(_rows(pelvis_delta, (f,), (3, 3)), _rows(spine_root, (f,), (3,)),
                      _rows(rest_rot, (n,), (3, 3)), _spine_lengths(lengths, f, n),
                      _rows(bend, (f,), (3,)), world, joints)
    return world, joints


def join_spine(rotations: Array, joints: Array, end: Array) -> tuple[Array, Array]:
    """``reconstruction.join_spine`` compiled: rotations (F, N, 3, 3), joints (F, N + 1, 3)."""
    f, n = rotations.shape[:2]
    out_rotations = np.empty((f, n, 3, 3))
    out_joints = np.empty((f, n + 1, 3))
    join_spine_kernel(_rows(rotations, (f, n), (3, 3)).reshape(f, n, 3, 3),
                      _rows(joints, (f, n + 1), (3,)).reshape(f, n + 1, 3),
                      _rows(end, (f,), (3,)), out_rotations, out_joints)
    return out_rotations, out_joints


def solve_two_bone(root: Array, upper: Array, l1: Any, l2: Any, target: Array, pole: Array,
                   reference: Array) -> tuple[Array, Array, Array, Array]:
    """``ik.solve_two_bone`` compiled: upper and lower rotations (..., 3, 3), middle joint and
    effector (..., 3), the batch shape broadcast from every argument's."""
    l1 = np.asarray(l1, dtype=np.float64)
    l2 = np.asarray(l2, dtype=np.float64)
    batch = _batch_shape(root.shape[:-1], upper.shape[:-2], l1.shape, l2.shape,
                         target.shape[:-1], pole.shape[:-1], reference.shape[:-1])
    m = math.prod(batch)
    out_upper, out_lower = np.empty((*batch, 3, 3)), np.empty((*batch, 3, 3))
    middle, effector = np.empty((*batch, 3)), np.empty((*batch, 3))
    solve_two_bone_kernel(_rows(root, batch, (3,)), _rows(upper, batch, (3, 3)),
                          _cycled(l1, batch), _cycled(l2, batch), _rows(target, batch, (3,)),
                          _rows(pole, batch, (3,)), _rows(reference, batch, (3,)),
                          out_upper.reshape(m, 3, 3), out_lower.reshape(m, 3, 3),
                          middle.reshape(m, 3), effector.reshape(m, 3))
    return out_upper, out_lower, middle, effector


def _cycled(values: Array, batch: tuple[int, ...]) -> Array:
    """Per-row scalars ``values`` as a contiguous (M,) array whose row n % M is batch row n's:
    the values themselves where their shape is a trailing part of ``batch`` (per-limb lengths
    for every frame), else broadcast to the whole batch."""
    if values.shape == batch[len(batch) - values.ndim:]:
        return _rows(values, values.shape, ())
    return _rows(values, batch, ())


def _finger_batch(metacarpals: Array, points: list[Array], angles: list[Array]
                  ) -> tuple[int, ...]:
    """The leading batch shape of fingers' metacarpals (..., F, 3, 3), ``points``
    (..., F, 3) and ``angles`` (..., F)."""
    return _batch_shape(np.shape(metacarpals)[:-3], *(np.shape(p)[:-2] for p in points),
                        *(np.shape(a)[:-1] for a in angles))


def chain_arrays(rest_local: Array, lengths: Array, measure: Array, yaw_sign: Array,
                 limits: Array, eq3_terms: tuple[Array, ...], through_pole: NDArray[np.bool_]
                 ) -> tuple[Array, ...]:
    """F finger chains' arrays as the finger kernels take them (contiguous float64):
    ``rest_local`` (F, 3, 3, 3), ``lengths`` (F, 3), ``measure`` (F, 3, 3), ``yaw_sign``
    (F,), ``limits`` (F, 4), Eq. 3's five length terms stacked (5, F) and ``through_pole``
    (F,) as 1.0 or 0.0."""
    return tuple(np.ascontiguousarray(a, dtype=np.float64)
                 for a in (rest_local, lengths, measure, yaw_sign, limits, np.stack(eq3_terms),
                           through_pole))


def finger_tips_from_flexion(chains: tuple[Array, ...], metacarpals: Array, bases: Array,
                             alpha: Array, base_pitch: Array | None) -> tuple[Array, Array]:
    """``ik.finger_tips_from_flexion`` compiled: phalanx rotations (..., F, 3, 3, 3), tips
    (..., F, 3); ``chains`` from :func:`chain_arrays`."""
    rest_local, lengths = chains[0], chains[1]
    nf = rest_local.shape[0]
    batch = _finger_batch(metacarpals, [bases],
                          [alpha] if base_pitch is None else [alpha, base_pitch])
    m = math.prod(batch)
    rots, tips = np.empty((m, nf, 3, 3, 3)), np.empty((m, nf, 3))
    alpha_rows = _rows(alpha, batch, (nf,))
    pitch_rows = alpha_rows if base_pitch is None else _rows(base_pitch, batch, (nf,))
    finger_chain_kernel(rest_local, lengths, _rows(metacarpals, batch, (nf, 3, 3)),
                        _rows(bases, batch, (nf, 3)), alpha_rows, pitch_rows,
                        base_pitch is not None, rots, tips)
    return rots.reshape(*batch, nf, 3, 3, 3), tips.reshape(*batch, nf, 3)


def solve_fingers(chains: tuple[Array, ...], metacarpals: Array, bases: Array,
                  targets: Array) -> tuple[Array, Array]:
    """``ik.solve_fingers`` compiled: phalanx rotations (..., F, 3, 3, 3) and the tips they
    reach (..., F, 3); ``chains`` from :func:`chain_arrays`."""
    nf = chains[0].shape[0]
    batch = _finger_batch(metacarpals, [bases, targets], [])
    m = math.prod(batch)
    rots, tips = np.empty((m, nf, 3, 3, 3)), np.empty((m, nf, 3))
    finger_rotations_kernel(*chains, _rows(metacarpals, batch, (nf, 3, 3)),
                            _rows(bases, batch, (nf, 3)), _rows(targets, batch, (nf, 3)),
                            rots, tips)
    return rots.reshape(*batch, nf, 3, 3, 3), tips.reshape(*batch, nf, 3)


def rigid_fit(local: Array, world: Array) -> tuple[Array, Array]:
    """``ik.rigid_fit`` compiled: rotations (..., 3, 3) and translations (..., 3) from
    ``local`` and ``world`` points (..., K, 3)."""
    k = np.shape(world)[-2]
    batch = _batch_shape(np.shape(local)[:-2], np.shape(world)[:-2])
    m = math.prod(batch)
    rotations, translations = np.empty((m, 3, 3)), np.empty((m, 3))
    rigid_fit_kernel(_rows(local, batch, (k, 3)), _rows(world, batch, (k, 3)), rotations,
                     translations)
    return rotations.reshape(*batch, 3, 3), translations.reshape(*batch, 3)


def rotation_about(axis: Any, angle: Any) -> Array:
    """``ik.rotation_about`` compiled: rotations (..., 3, 3) by ``angle`` (...) about
    ``axis`` (..., 3)."""
    axis = np.asarray(axis)
    angle = np.asarray(angle)
    batch = _batch_shape(axis.shape[:-1], angle.shape)
    out = np.empty((*batch, 3, 3))
    rotation_about_kernel(_rows(axis, batch, (3,)), _rows(angle, batch, ()).reshape(-1),
                          out.reshape(-1, 3, 3))
    return out


def rotation_from_axes_zx(z_axis: Array, x_hint: Array) -> Array:
    """``ik.rotation_from_axes_zx`` compiled: (..., 3) in, (..., 3, 3) out."""
    return _rotations_of_pairs(rotation_from_axes_zx_kernel, z_axis, x_hint)


def _rotations_of_pairs(kernel: Any, a: Any, b: Any) -> Array:
    """``kernel`` (two (N, 3) inputs, then rotations (N, 3, 3) out) of vectors ``a`` and ``b``
    (..., 3) broadcast together: rotations (..., 3, 3)."""
    batch = _batch_shape(np.shape(a)[:-1], np.shape(b)[:-1])
    out = np.empty((*batch, 3, 3))
    kernel(_rows(a, batch, (3,)), _rows(b, batch, (3,)), out.reshape(-1, 3, 3))
    return out


def rotation_between(from_vectors: Any, to_vectors: Any) -> Array:
    """``transforms.rotation_between`` compiled: (..., 3) in, (..., 3, 3) out."""
    return _rotations_of_pairs(rotation_between_kernel, from_vectors, to_vectors)


def usable_poses(poses: Array, valid: NDArray[np.bool_]) -> NDArray[np.bool_]:
    """``reconstruction.usable_poses`` compiled: (F, R) from poses (F, R, 4, 4), valid (F, R)."""
    batch = valid.shape
    out = np.empty(batch, dtype=bool)
    flags = np.ascontiguousarray(valid, dtype=bool).reshape(-1)
    usable_poses_kernel(_rows(poses, batch, (4, 4)), flags, out.reshape(-1))
    return out


def soft_reach(d: Any, length: Any, softness: Any) -> Array:
    """``ik.soft_reach`` compiled: the softened reach (...) of distances ``d``."""
    return elementwise(soft_reach_kernel, d, length, softness)


def two_bone_flexion(l1: Any, l2: Any, d: Any) -> Array:
    """``ik.two_bone_flexion`` compiled: Eq. 5 / 6's flexion (...)."""
    return elementwise(two_bone_flexion_kernel, l1, l2, d)


def swivel_blend(r: Any) -> Array:
    """``ik.swivel_blend`` compiled: Eq. 7's t (...)."""
    return elementwise(swivel_blend_kernel, r)


def eq3_flexion(terms: tuple[Array, ...], d: Any) -> Array:
    """``ik.finger_flexion_from_distance`` compiled, from Eq. 3's five length terms (each
    (...)) and distances ``d`` (...): the flexion (...)."""
    arrays = [np.asarray(v, dtype=np.float64) for v in (*terms, d)]
    shape = _batch_shape(*(a.shape for a in arrays))
    out = np.empty(shape)
    stacked = np.stack([_rows(a, shape, ()).reshape(-1) for a in arrays[:5]])
    eq3_flexion_kernel(stacked, _rows(arrays[5], shape, ()).reshape(-1), out.reshape(-1))
    return out
