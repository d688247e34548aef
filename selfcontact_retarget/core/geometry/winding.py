"""Closing a triangle mesh: triangles wound consistently, their boundary loops and the caps
that close them (``model.surface.ClosedShell`` closes a crude mesh with these; the compiled
kernels take the closed mesh's winding numbers)."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]
IntArray = NDArray[np.int64]


def consistently_wound(triangles: ArrayLike) -> IntArray:
    """Triangles (T, 3) (vertex indices) rewound so that every edge two of them share runs
    opposite ways in the two: each connected piece takes the winding most of its triangles
    already have. Raises ``ValueError`` for an edge of more than two triangles or a piece that
    cannot be wound consistently (a Moebius strip)."""
    tri = np.array(triangles, dtype=np.int64).reshape(-1, 3)
    by_edge: dict[tuple[int, int], list[int]] = {}
    for f, (a, b, c) in enumerate(tri.tolist()):
        for edge in ((a, b), (b, c), (c, a)):
            by_edge.setdefault((min(edge), max(edge)), []).append(f)
    if any(len(faces) > 2 for faces in by_edge.values()):
        raise ValueError("expected a manifold mesh (each edge in at most two triangles)")

    def runs_forward(f: int, edge: tuple[int, int]) -> bool:
        """Whether triangle f, as it is wound so far, runs ``edge`` from its first vertex."""
        a, b, c = tri[f].tolist()
        return (edge in ((a, b), (b, c), (c, a))) != bool(flip[f])

    flip = np.zeros(len(tri), dtype=bool)
    seen = np.zeros(len(tri), dtype=bool)
    for start in range(len(tri)):
        if seen[start]:
            continue
        piece, queue = [start], [start]
        seen[start] = True
        while queue:
            f = queue.pop()
            a, b, c = tri[f].tolist()
            for edge in ((a, b), (b, c), (c, a)):
                for g in by_edge[(min(edge), max(edge))]:
                    if g == f:
                        continue
                    if not seen[g]:
                        # wound so that g runs the shared edge against f
                        flip[g] = runs_forward(g, edge) == runs_forward(f, edge)
                        seen[g] = True
                        piece.append(g)
                        queue.append(g)
                    elif runs_forward(g, edge) == runs_forward(f, edge):
                        raise ValueError("the mesh cannot be wound consistently")
        if 2 * int(flip[piece].sum()) > len(piece):
            flip[piece] = ~flip[piece]
    out = tri.copy()
    out[flip] = out[flip][:, [0, 2, 1]]
    return out


def boundary_loops(triangles: ArrayLike) -> list[IntArray]:
    """The boundary loops of consistently wound triangles (T, 3): the edges only one triangle
    uses, chained head to tail in the direction those triangles run them, each loop (n,) its
    vertex indices starting at its lowest. Raises ``ValueError`` where two boundary edges leave
    one vertex (two loops touching there)."""
    tri = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
    directed = {(int(a), int(b)) for t in tri for a, b in ((t[0], t[1]), (t[1], t[2]),
                                                            (t[2], t[0]))}
    following: dict[int, int] = {}
    for a, b in directed:
        if (b, a) in directed:
            continue
        if a in following:
            raise ValueError(f"expected boundary loops that do not touch; vertex {a} starts "
                             "two boundary edges")
        following[a] = b
    loops: list[IntArray] = []
    while following:
        start = min(following)
        loop = [start]
        nxt = following.pop(start)
        while nxt != start:
            loop.append(nxt)
            nxt = following.pop(nxt)
        loops.append(np.array(loop, dtype=np.int64))
    return loops


def loop_caps(triangles: ArrayLike) -> IntArray:
    """Cap triangles (K, 3) that close consistently wound triangles (T, 3): a fan over each
    boundary loop from its first vertex, wound against the loop's edges (as a neighbouring
    face would run them), so that the closed surface keeps one winding."""
    caps = [(loop[0], loop[k + 1], loop[k]) for loop in boundary_loops(triangles)
            for k in range(1, len(loop) - 1)]
    return np.array(caps, dtype=np.int64).reshape(-1, 3)
