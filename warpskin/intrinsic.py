"""The intrinsic Delaunay Laplacian of an edge-manifold triangle mesh.

The cotangent Laplacian has negative weights at edges opposite obtuse angles, and
harmonic functions with it leave [0, 1]. Flipping edges intrinsically (on the same
surface, measured by edge lengths alone) until every edge is Delaunay gives cotangent
weights that are never negative (Bobenko and Springborn 2007; Sharp and Crane 2020).

This module builds what the robust-laplacian package builds for such meshes, faster
(bench/auto_weights.py times both): the edge lengths, mollified as there (every length grows by the least
amount that makes each triangle's inequality hold with a margin of
``mollify_factor`` x the mean edge length), and its *tufted cover*: every face doubled
into a front and a back copy, so a boundary edge lies between a face and its own back
and may flip as well (its weight would otherwise stay negative opposite an obtuse
angle). The flips run in one Warp kernel thread on the CPU
(:func:`warpskin.kernels.intrinsic.flip_to_delaunay`); the weights, summed over both
copies, are halved. robust-laplacian stops flipping at weights of -1e-6, this module
at -1e-12 (DELAUNAY_TOLERANCE): the two agree to 1e-13 on the hand, 1.1e-6 on Soldier
(tests/test_intrinsic.py).

Meshes with an edge shared by three or more faces need the tufted cover's angular
gluing around that edge; :func:`intrinsic_delaunay_weights` returns None for them and the
caller falls back to robust-laplacian.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from warpskin.kernels import intrinsic as ki

from . import device as dev

#: robust-laplacian's default mollification (relative to the mean edge length)
MOLLIFY_FACTOR = 1e-5
#: an edge is flipped while its cotangent weight is below -DELAUNAY_TOLERANCE
#: (weights are dimensionless: 1/2 (cot alpha + cot beta))
DELAUNAY_TOLERANCE = 1e-12
#: flips allowed per halfedge of the cover before the kernel gives up (Lawson's flips
#: terminate; the shared meshes need 0.0015 (context-aware) to 0.11 (Fox), the 306k-vertex
#: hand 0.09)
MAX_FLIPS_PER_HALFEDGE = 20


def _halfedge_twins(F: np.ndarray):
    """Twins (3m,) of the faces' halfedges (halfedge 3f + c: corner c -> c + 1), -1 on
    boundary edges, whether each twin runs the same way (an orientation flip between
    the two faces, (3m,) bool), and whether every edge has at most two faces."""
    m = F.shape[0]
    start = F.reshape(-1)
    end = F[:, [1, 2, 0]].reshape(-1)
    low, high = np.minimum(start, end), np.maximum(start, end)
    key = low * (int(F.max(initial=0)) + 1) + high
    order = np.argsort(key, kind="stable")
    sorted_key = key[order]
    first = np.ones(order.size, dtype=bool)
    first[1:] = sorted_key[1:] != sorted_key[:-1]
    group = np.cumsum(first) - 1
    sizes = np.bincount(group)
    if sizes.size and sizes.max() > 2:
        return None, None, False
    twins = np.full(3 * m, -1, dtype=np.int64)
    pair = np.flatnonzero(sizes[group[:-1]] == 2)
    pair = pair[first[pair]]  # the first of each two
    a, b = order[pair], order[pair + 1]
    twins[a], twins[b] = b, a
    same_way = np.zeros(3 * m, dtype=bool)
    same_way[a] = same_way[b] = start[a] == start[b]
    return twins, same_way, True


def _tufted_cover(F: np.ndarray, twins: np.ndarray, same_way: np.ndarray, lengths: np.ndarray):
    """The tufted cover of a mesh whose edges have one or two faces (twins, same_way
    from :func:`_halfedge_twins`, halfedge lengths (3m,)): corners (6m,), twins (6m,) and
    halfedge lengths (6m,) of the m front faces and, after them, their m reversed back
    copies (module docstring)."""
    m = F.shape[0]
    # back face m + f = (v0, v2, v1): its slots (2, 1, 0) reverse the front's (0, 1, 2)
    back = 3 * (m + np.arange(m))[:, None] + np.array([2, 1, 0])
    back = back.reshape(-1)
    corners = np.concatenate([F.reshape(-1), F[:, [0, 2, 1]].reshape(-1)])
    cover_lengths = np.empty(6 * m)
    cover_lengths[: 3 * m] = lengths
    cover_lengths[back] = lengths
    cover_twins = np.empty(6 * m, dtype=np.int64)
    front = np.arange(3 * m)
    boundary = twins < 0
    # a boundary edge glues the face to its own back
    cover_twins[front[boundary]] = back[boundary]
    cover_twins[back[boundary]] = front[boundary]
    # two faces oriented alike (they run the edge opposite ways): front meets front, back meets back
    inner = ~boundary
    opposite = inner & ~same_way
    cover_twins[front[opposite]] = twins[opposite]
    cover_twins[back[opposite]] = back[twins[opposite]]
    # two faces run the edge the same way (an orientation flip): the front of one meets the back of the other
    crossed = inner & same_way
    cover_twins[front[crossed]] = back[twins[crossed]]
    cover_twins[back[crossed]] = twins[crossed]
    return corners, cover_twins, cover_lengths


def mollified_lengths(V: np.ndarray, F: np.ndarray, twins: np.ndarray, factor: float = MOLLIFY_FACTOR) -> np.ndarray:
    """(3m,) length of each face's halfedge 3f + c (corner c -> c + 1), all grown by the
    least amount that makes every triangle inequality hold by ``factor`` x the mean edge
    length (0: none); ``twins`` (3m,) from :func:`_halfedge_twins` tell the edges."""
    edge = V[F[:, [1, 2, 0]]] - V[F]
    lengths = np.sqrt((edge * edge).sum(axis=2))  # (m, 3)
    if factor > 0 and lengths.size:
        once = (twins < 0) | (np.arange(twins.size) < twins)
        delta = factor * lengths.reshape(-1)[once].mean()
        # each side against the other two: l_c - l_(c+1) - l_(c+2) + delta <= 0
        excess = lengths - lengths[:, [1, 2, 0]] - lengths[:, [2, 0, 1]] + delta
        lengths = lengths + max(0.0, float(excess.max()))
    return lengths.reshape(-1)


def intrinsic_delaunay_weights(vertices, faces, *, mollify_factor: float = MOLLIFY_FACTOR):
    """The off-diagonal weights of the intrinsic Delaunay Laplacian, or None when an
    edge has three or more faces (module docstring).

    vertices : (n, 3) float64; faces : (m, 3) int, no face repeating a vertex
    Returns (i, j, w): (e,) int64 vertex pairs and (e,) float64 weights, one per edge of
    the retriangulation; a pair may repeat (two edges between the same vertices), its
    weights then add: L_ij = L_ji = sum of w over (i, j) and (j, i), L_ii = -sum_j L_ij
    (libigl's sign). Weights are >= -DELAUNAY_TOLERANCE.
    """
    V = np.asarray(vertices, dtype=np.float64)
    F = np.asarray(faces, dtype=np.int64)
    empty = np.zeros(0, dtype=np.int64)
    if F.shape[0] == 0:
        return empty, empty, np.zeros(0)
    twins, same_way, manifold = _halfedge_twins(F)
    if not manifold:
        return None
    corners, twins, lengths = _tufted_cover(F, twins, same_way, mollified_lengths(V, F, twins, mollify_factor))
    count = corners.size
    halfedges = np.arange(count)
    # one halfedge per edge starts on the stack
    stack = np.zeros(count, dtype=np.int32)
    start = halfedges[halfedges < twins]
    stack[: start.size] = start
    queued = np.zeros(count, dtype=np.int32)
    queued[start] = 1
    device = dev.get_device("cpu")
    arrays = [
        wp.array(a, dtype=dtype, device=device)
        for a, dtype in (
            (corners.astype(np.int32), wp.int32),
            (twins.astype(np.int32), wp.int32),
            (lengths, wp.float64),
            (stack, wp.int32),
            (queued, wp.int32),
            (np.array([start.size, 0], dtype=np.int32), wp.int32),
        )
    ]
    max_flips = min(MAX_FLIPS_PER_HALFEDGE * count, 2**31 - 1)  # the kernel counts in int32
    wp.launch(
        ki.flip_to_delaunay, dim=1, inputs=[wp.float64(DELAUNAY_TOLERANCE), max_flips], outputs=arrays, device=device
    )
    corners, twins, lengths, _, _, counts = (a.numpy() for a in arrays)
    if counts[1]:
        raise RuntimeError(
            f"intrinsic Delaunay flips did not finish after {counts[0]} flips on a mesh of "
            f"{F.shape[0]} faces (degenerate triangles?)"
        )
    # cot of the corner opposite each halfedge; an edge's weight 1/2 (cot alpha + cot beta)
    # is halved again below, since the cover holds each edge of the surface twice
    L = lengths.reshape(-1, 3)
    cot = np.empty_like(L)
    for c in range(3):
        o, a, b = L[:, c], L[:, (c + 1) % 3], L[:, (c + 2) % 3]
        area4 = np.sqrt(np.maximum((o + a + b) * (-o + a + b) * (o - a + b) * (o + a - b), 1e-300))
        cot[:, c] = (a * a + b * b - o * o) / area4
    cot = cot.reshape(-1)
    start_vertex = corners.astype(np.int64)
    end_vertex = start_vertex.reshape(-1, 3)[:, [1, 2, 0]].reshape(-1)
    # each edge once (the cover has no boundary: every halfedge has a twin), and an
    # edge from a vertex to itself couples nothing
    h = np.flatnonzero((halfedges < twins) & (start_vertex != end_vertex))
    return start_vertex[h], end_vertex[h], 0.25 * (cot[h] + cot[twins[h]])
