"""Walks of a rig's bone tree given as parent indices (-1 for a root): depths, ancestries,
the path between two bones through their common ancestor, and whether frames are rigid."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


def all_rigid(frames: Array) -> bool:
    """Whether every frame (N, 4, 4) is a rigid motion, to float32 rounding (Blender's)."""
    r = frames[:, :3, :3]
    return bool(np.allclose(np.swapaxes(r, -1, -2) @ r, np.eye(3), atol=1e-6)
                and np.all(np.linalg.det(r) > 0) and np.allclose(frames[:, 3], (0, 0, 0, 1)))


def ancestry(parents: Sequence[int], bone: int) -> list[int]:
    """``bone`` and its ancestors up to the root, bone first."""
    out = [bone]
    while parents[out[-1]] >= 0:
        out.append(parents[out[-1]])
    return out


def canonical_path(parents: Sequence[int], start: int, end: int) -> tuple[list[int], list[int]]:
    """The bones from ``start`` up to (not including) the common ancestor of ``start`` and
    ``end``, start first, and those from below that ancestor down to ``end``, end last."""
    from_start = ancestry(parents, start)
    from_end = ancestry(parents, end)
    common = set(from_start) & set(from_end)
    above = [b for b in from_start if b not in common]
    below = [b for b in from_end if b not in common]
    return above, below[::-1]


def alternating(chain: list[Array | int]) -> tuple[list[Array], list[int]]:
    """A product of constant matrices and factor indices -> constants ``C_0 .. C_n`` and
    factors ``V_1 .. V_n`` with the product ``C_0 V_1 C_1 ... V_n C_n`` (adjacent constants
    multiplied together)."""
    constants: list[Array] = [np.eye(4)]
    factors: list[int] = []
    for item in chain:
        if isinstance(item, np.ndarray):
            constants[-1] = constants[-1] @ item
        else:
            factors.append(int(item))
            constants.append(np.eye(4))
    return constants, factors


def depths(parents: NDArray[np.int64]) -> NDArray[np.int64]:
    """Depth of every bone below its root (0 for roots); ValueError on a cycle."""
    depth = np.zeros(len(parents), dtype=np.int64)
    for i in range(len(parents)):
        k, d = i, 0
        while parents[k] >= 0:
            k = parents[k]
            d += 1
            if d > len(parents):
                raise ValueError("the armature's bone parents form a cycle")
        depth[i] = d
    return depth
