"""The kinematic chains of Eq. 2 as index arrays: the normalisation skeleton (every bone but
the pelvis and the vertebrae, which the shortcut bones replace), each element's root joint, and
the chains from each element's root to each target's bone (:class:`BodyChains`, one set per
body of an :class:`egocentric.EgocentricMap`)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import NDArray

from ..kernels.arrays import contiguous
from ..model.humanoid import BoneKind, Topology
from ..model.surface import SurfaceElements
from .targets import TargetSpec

Array = NDArray[np.float64]
IntArray = NDArray[np.int64]


def chain_graph(topology: Topology) -> tuple[tuple[str, str], ...]:
    """Edges (head joint, tail joint) of the normalisation skeleton: every bone except the
    pelvis and the vertebrae, which the shortcut bones replace (pelvis -> hips, pelvis ->
    clavicle root, clavicle root -> skull base). It is a tree over joints that exist, by name,
    in every topology but for the clavicle root."""
    edges = [(b.head, b.tail) for b in topology.bones
             if b.kind not in (BoneKind.PELVIS, BoneKind.SPINE)]
    edges += [(s.head, s.tail) for s in topology.shortcut_bones]
    return tuple(edges)


def element_root_joint(topology: Topology, bone: str) -> str:
    """The root r_i of an element carried by ``bone``: the bone's head joint, except for the
    trunk (pelvis, vertebrae), whose elements are rooted at the pelvis so that bodies with
    different vertebra counts share the same chains."""
    b = topology.bone(bone)
    if b.kind in (BoneKind.PELVIS, BoneKind.SPINE):
        return "pelvis"
    return b.head


def chain_path(edges: Sequence[tuple[str, str]], start: str, end: str) -> list[int]:
    """Indices of the edges on the tree path from joint ``start`` to joint ``end``."""
    neighbours: dict[str, list[tuple[str, int]]] = {}
    for k, (a, b) in enumerate(edges):
        neighbours.setdefault(a, []).append((b, k))
        neighbours.setdefault(b, []).append((a, k))
    if start not in neighbours or end not in neighbours:
        raise KeyError(f"no chain from '{start}' to '{end}': not joints of the chain graph")
    previous: dict[str, tuple[str, int] | None] = {start: None}
    queue = [start]
    while queue:
        node = queue.pop(0)
        if node == end:
            break
        for other, k in neighbours[node]:
            if other not in previous:
                previous[other] = (node, k)
                queue.append(other)
    if end not in previous:
        raise KeyError(f"joints '{start}' and '{end}' are not connected in the chain graph")
    path: list[int] = []
    node = end
    while (step := previous[node]) is not None:
        node, k = step
        path.append(k)
    return path[::-1]


@dataclass(frozen=True, eq=False)
class BodyChains:
    """One body's tau chains as index arrays (K the longest chain).

    ``edge_heads``, ``edge_tails`` (N,) joint indices (into ``topology.joint_names``) of the
    chain graph's edges; ``chains`` (P, E, K) edge indices per (target, element), padded with N
    (a zero vector); ``floor_chains`` (P, 2, K) from the left and right ankles; ``roots`` (E,)
    joint index of each element's root (-1 for the floor); ``target_roots`` (P,) joint index of
    each target bone's head; ``ankles`` (2,) joint indices of the ankles (l, r)."""

    edge_heads: IntArray
    edge_tails: IntArray
    chains: IntArray
    floor_chains: IntArray
    roots: IntArray
    target_roots: IntArray
    ankles: IntArray
    flat_edges: IntArray
    flat_directions: IntArray
    segment_starts: IntArray
    segment_pairs: IntArray

    @classmethod
    def build(cls, topology: Topology, elements: SurfaceElements,
              targets: Sequence[TargetSpec], active: NDArray[np.bool_]) -> BodyChains:
        edges = chain_graph(topology)
        joint_index = {j: k for k, j in enumerate(topology.joint_names)}
        bone_names = topology.bone_names
        roots = [element_root_joint(topology, bone_names[b]) if b >= 0 else None
                 for b in elements.bones]
        starts = [topology.bone(t.bone).head for t in targets]
        paths: dict[tuple[str, str], list[int]] = {}

        def path(a: str, b: str) -> list[int]:
            if (a, b) not in paths:
                paths[(a, b)] = chain_path(edges, a, b)
            return paths[(a, b)]

        chains: list[list[list[int]]] = []
        for j, start in enumerate(starts):
            row = []
            for i, root in enumerate(roots):
                # Only pairs that can ever carry weight get a chain (excluded pairs never do).
                row.append(path(root, start) if root is not None and active[j, i] else [])
            chains.append(row)
        ankles = ["ankle_l", "ankle_r"]
        floor = [[path(a, start) for a in ankles] for start in starts]
        n = len(edges)
        longest = max([len(c) for row in chains for c in row]
                      + [len(c) for row in floor for c in row] + [1])

        def pad(rows: list[list[list[int]]]) -> IntArray:
            out = np.full((len(rows), len(rows[0]) if rows else 0, longest), n, dtype=np.int64)
            for j, row in enumerate(rows):
                for i, c in enumerate(row):
                    out[j, i, :len(c)] = c
            return out

        # The same chains unpadded, for the hot path: one entry per (pair, edge) of every
        # active body pair, grouped by pair; ``segment_starts`` where each pair with edges
        # begins and ``segment_pairs`` its flat (target * E + element) index.
        e = len(roots)
        flat_pairs, flat_edges, flat_dirs, bounds = [], [], [], [0]
        for j in range(len(starts)):
            for i in range(e - 1):
                if roots[i] is None or not active[j, i]:
                    continue
                flat_pairs.append(j * e + i)
                flat_edges += chains[j][i]
                flat_dirs += [j * e + i] * len(chains[j][i])
                bounds.append(len(flat_edges))
        bounds_ = np.array(bounds, dtype=np.int64)
        nonempty = bounds_[1:] > bounds_[:-1]
        return cls(
            flat_edges=np.array(flat_edges, dtype=np.int64),
            flat_directions=np.array(flat_dirs, dtype=np.int64),
            segment_starts=bounds_[:-1][nonempty],
            segment_pairs=np.array(flat_pairs, dtype=np.int64)[nonempty],
            edge_heads=np.array([joint_index[a] for a, _ in edges], dtype=np.int64),
            edge_tails=np.array([joint_index[b] for _, b in edges], dtype=np.int64),
            chains=pad(chains), floor_chains=pad(floor),
            roots=np.array([joint_index[r] if r is not None else -1 for r in roots],
                           dtype=np.int64),
            target_roots=np.array([joint_index[s] for s in starts], dtype=np.int64),
            ankles=np.array([joint_index[a] for a in ankles], dtype=np.int64),
        )

    @cached_property
    def joints_read(self) -> int:
        """How many joints (a prefix of ``topology.joint_names``) these chains read: the
        compiled kernels take joint arrays at least this long."""
        return 1 + max(int(a.max(initial=0)) for a in (
            self.edge_heads, self.edge_tails, self.roots, self.target_roots, self.ankles))

    @cached_property
    def kernel_arguments(self) -> tuple[IntArray, ...]:
        """These chains as the compiled kernels take them (contiguous, taken once): edge heads
        and tails, padded chains, floor chains, element roots, target roots, ankles."""
        return tuple(contiguous(a) for a in (
            self.edge_heads, self.edge_tails, self.chains, self.floor_chains, self.roots,
            self.target_roots, self.ankles))

    def edge_vectors(self, joints: Array) -> Array:
        """Edge vectors (..., N + 1, 3) from joint positions (..., J, 3); the last is zero
        (the padding of shorter chains)."""
        vec = joints[..., self.edge_tails, :] - joints[..., self.edge_heads, :]
        return np.concatenate([vec, np.zeros((*vec.shape[:-2], 1, 3))], axis=-2)
