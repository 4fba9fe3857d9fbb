"""Geometric bone-handle selection."""

from __future__ import annotations

import numpy as np

from .mesh import Mesh
from .skeleton import Skeleton

#: Vertices per block when computing (n, K) distances, to bound memory.
_BLOCK = 65536


def segment_distances(points, heads, tails, *, with_parameter: bool = False):
    """Distances (n, K) from each point to each bone segment [head, tail].

    with_parameter: also return (n, K) the unclamped projection parameter
    (0 at the head, 1 at the tail).
    """
    P = np.asarray(points, dtype=np.float64)
    H = np.asarray(heads, dtype=np.float64)
    D = np.asarray(tails, dtype=np.float64) - H
    # about the points' centre, so the expanded squares below lose no digits to an offset
    centre = P.mean(axis=0) if P.size else np.zeros(3)
    P, H = P - centre, H - centre
    length2 = np.sum(D * D, axis=1)
    h_dot_d = np.sum(H * D, axis=1)
    h2 = np.sum(H * H, axis=1)
    dist = np.empty((P.shape[0], H.shape[0]))
    param = np.empty_like(dist) if with_parameter else None
    for lo in range(0, P.shape[0], _BLOCK):
        block = P[lo : lo + _BLOCK]
        # (p - h).d and |p - h|^2 as matrix products: (b, K) arrays only, no (b, K, 3)
        rel_dot_d = block @ D.T - h_dot_d
        rel2 = np.sum(block * block, axis=1)[:, None] - 2.0 * (block @ H.T) + h2
        s = np.divide(rel_dot_d, length2, out=np.zeros_like(rel_dot_d), where=length2 > 0)
        c = np.clip(s, 0.0, 1.0)
        # |(p - h) - c d|^2 = |p - h|^2 - 2 c (p - h).d + c^2 |d|^2
        dist[lo : lo + _BLOCK] = np.sqrt(np.maximum(rel2 - c * (2.0 * rel_dot_d - c * length2), 0.0))
        if with_parameter:
            param[lo : lo + _BLOCK] = s
    return (dist, param) if with_parameter else dist


def select_handles(
    mesh: Mesh,
    skeleton: Skeleton,
    *,
    factor: float = 1.25,
    margin: float = 1.1,
    within_bone: bool = False,
    bones=None,
    ensure_every_bone: bool = False,
) -> np.ndarray:
    """Bone handles chosen by distance: (n,) int64 bone id per vertex, -1 for free.

    Vertex i joins bone k's handle when k is its nearest bone, and
    dist(i, k) <= factor * r_k, with r_k the bone's radius: the median distance
    to bone k of the vertices nearest to it that project inside it (the
    distance to the single closest vertex is 0 wherever a vertex sits on the
    bone, e.g. a cap centre on the cylinder's axis, so the median is used).
    margin >= 1: the second-nearest bone must be at least ``margin`` times as
    far, which frees a band at each joint. within_bone: also require the
    vertex to project inside the bone (a cylinder without caps). bones: ids of
    the bones that may take handles (default all; the others are ignored, as if
    absent). ensure_every_bone: a candidate bone left without a handle gets the
    vertices nearest to it within its radius, margin or not. Handles are disjoint
    by construction. The defaults are compared with the reference
    handles of the shared characters in tests/test_weights.py.
    """
    dist, param = segment_distances(mesh.vertices, skeleton.heads, skeleton.tails, with_parameter=True)
    return handles_by_distance(
        dist,
        param,
        factor=factor,
        margin=margin,
        within_bone=within_bone,
        bones=bones,
        ensure_every_bone=ensure_every_bone,
    )


def handles_by_distance(
    dist,
    param,
    *,
    factor: float = 1.25,
    margin: float = 1.1,
    within_bone: bool = False,
    bones=None,
    ensure_every_bone: bool = False,
    unlimited=None,
) -> np.ndarray:
    """The rule of :func:`select_handles` on given distances: (n,) int64 bone id per
    vertex, -1 for free.

    dist, param : (n, K) distances from each vertex to each bone and the projection
        parameters (:func:`segment_distances` with ``with_parameter=True``, or
        distances changed by a rule of its own, as automatic weights do)
    unlimited : None or (K,) bool, bones whose handle has no radius limit (every
        vertex nearest to them that passes the margin test)
    the other arguments as for :func:`select_handles`.
    """
    if not factor > 0:
        raise ValueError(f"factor must be positive, found {factor}")
    if not margin >= 1.0:
        raise ValueError(f"margin must be >= 1, found {margin}")
    num_bones = dist.shape[1]
    candidates = np.arange(num_bones) if bones is None else np.unique(np.asarray(bones, dtype=np.int64))
    if candidates.size == 0 or candidates.min() < 0 or candidates.max() >= num_bones:
        raise ValueError(
            f"bones must be a non-empty list of bone ids in [0, {num_bones}), found {candidates.tolist()[:8]}"
        )
    ignored = np.setdiff1d(np.arange(num_bones), candidates)
    dist = np.array(dist, dtype=np.float64)  # a copy: the ignored bones' columns are overwritten
    dist[:, ignored] = np.inf
    rows = np.arange(dist.shape[0])
    nearest = dist.argmin(axis=1)  # the lowest id among equally near bones
    d_near = dist[rows, nearest]
    s_near = param[rows, nearest]
    inside = (s_near > 0) & (s_near < 1)
    radius = np.zeros(num_bones)
    for k in range(num_bones):
        mine = (nearest == k) & np.isfinite(d_near)
        if np.any(mine & inside):
            radius[k] = np.median(d_near[mine & inside])
        elif np.any(mine):
            radius[k] = np.median(d_near[mine])
    chosen = d_near <= factor * radius[nearest]
    if unlimited is not None:
        chosen |= np.asarray(unlimited, dtype=bool)[nearest] & np.isfinite(d_near)
    if candidates.size > 1 and margin > 1.0:
        second = np.partition(dist, 1, axis=1)[:, 1]  # the second-nearest distance (a tie: the same)
        chosen &= second >= margin * d_near
    if within_bone:
        chosen &= inside
    if ensure_every_bone:
        # a short bone between two others fails the margin test everywhere (every vertex
        # near it is about as near a neighbour): give it its nearest vertices without the test
        for k in np.setdiff1d(candidates, nearest[chosen]):
            chosen |= (nearest == k) & (d_near <= factor * radius[k])
    return np.where(chosen, nearest, -1).astype(np.int64)


def jaccard_per_bone(selected, reference, num_bones: int) -> np.ndarray:
    """(K,) |A_k & B_k| / |A_k | B_k| of two handle assignments (NaN where both are empty)."""
    a, b = np.asarray(selected), np.asarray(reference)
    out = np.full(num_bones, np.nan)
    for k in range(num_bones):
        union = np.sum((a == k) | (b == k))
        if union:
            out[k] = np.sum((a == k) & (b == k)) / union
    return out
