"""The callers' arrays as the kernels take them: contiguous, writable float64 with one leading
batch axis (numba compiles a kernel once for each array type it meets, so a read-only or strided
array would compile every kernel it reaches a second time)."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


def rows(values: Any, batch: tuple[int, ...], tail: tuple[int, ...]) -> Array:
    """``values`` broadcast to ``batch + tail`` as a contiguous float64 array (N, *tail)."""
    shape = batch + tail
    if type(values) is np.ndarray and values.shape == shape and values.dtype == np.float64:
        # the callers' cases, without broadcast_to's set-up (it costs more than the kernels)
        flags = values.flags
        if flags.c_contiguous and flags.writeable:
            return values if len(batch) == 1 else values.reshape((-1, *tail))
        return values.copy().reshape((-1, *tail))
    # a fresh writable copy: the kernels are compiled for writable C-ordered arrays only (a
    # read-only one would compile them again for its own type)
    return np.array(np.broadcast_to(np.asarray(values, dtype=np.float64), shape)
                    .reshape((-1, *tail)), order="C")


def batch_shape(*shapes: tuple[int, ...]) -> tuple[int, ...]:
    """``np.broadcast_shapes(*shapes)``, at once where each shape is a trailing part of the
    longest (the callers' case: per-limb lengths against per-frame limbs)."""
    longest = max(shapes, key=len)
    for shape in shapes:
        if shape != longest[len(longest) - len(shape):]:
            return np.broadcast_shapes(*shapes)
    return longest


def elementwise(kernel: Any, *values: Any) -> Array:
    """``kernel`` (its (N,) inputs, then ``out``) of ``values`` broadcast together, in their
    broadcast shape."""
    arrays = [np.asarray(v, dtype=np.float64) for v in values]
    shape = batch_shape(*(a.shape for a in arrays))
    out = np.empty(shape)
    kernel(*(rows(a, shape, ()).reshape(-1) for a in arrays), out.reshape(-1))
    return out


def writable(values: Array, dtype: type = np.float64) -> Array:
    """``values`` as the compiled kernels take them: a C-ordered writable array of ``dtype``
    (itself where it is one already; a read-only or strided array would compile the kernel
    again for its own type)."""
    if (type(values) is np.ndarray and values.dtype == dtype and values.flags.c_contiguous
            and values.flags.writeable):
        return values
    return np.array(values, dtype=dtype, order="C")


def contiguous(x: np.ndarray) -> np.ndarray:
    """``x`` C-contiguous and writable, as every kernel takes its arrays: a read-only view (as
    np.broadcast_to gives) is another array type to numba, which would compile every kernel it
    reaches a second time."""
    a = np.ascontiguousarray(x)
    return a if a.flags.writeable else a.copy()
