"""Sparse operators on triangle meshes: cotangent Laplacian, mass, gradient.

Written here (rather than igl.cotmatrix) so that zero-area triangles add
nothing instead of inf/NaN; on meshes without them the result equals libigl's
to rounding (tests/test_weights.py checks it).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import scipy.sparse as sp

#: A face whose doubled area is below this fraction of the mean is degenerate.
DEGENERATE_AREA = 1e-12


def _face_geometry(V, F):
    """Per face: edge vectors d_c = p_(c+1) - p_c as (3 xyz, 3 corners, m), the
    normals d_0 x d_1 (3 xyz, m) of length the doubled area, the (m,) doubled
    areas and the (m,) mask of non-degenerate faces (the one degeneracy test).

    Gathered one coordinate at a time into contiguous rows, which streams through
    memory better than working on V[F] (m, 3, 3) on large meshes.
    """
    Vt = np.ascontiguousarray(np.asarray(V, dtype=np.float64).T)
    Ft = np.ascontiguousarray(np.asarray(F, dtype=np.int64).T)
    P = np.stack([Vt[k][Ft] for k in range(3)])  # (3 xyz, 3 corners, m)
    d = P[:, [1, 2, 0]] - P
    (ax, ay, az), (bx, by, bz) = d[:, 0], d[:, 1]
    cross = np.stack([ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx])
    double_area = np.sqrt((cross * cross).sum(axis=0))
    scale = double_area.mean() if double_area.size else 0.0
    return d, cross, double_area, double_area > DEGENERATE_AREA * scale


def double_areas(V, F):
    """(m,) doubled triangle areas and the (m,) mask of non-degenerate faces."""
    _, _, double_area, good = _face_geometry(V, F)
    return double_area, good


def _corner_cotangents(V, F):
    """(3, m) cotangent of the angle at each corner (row c: corner c), 0 for
    degenerate faces, and the (m,) non-degenerate mask."""
    d, _, double_area, good = _face_geometry(V, F)
    minus_inverse = np.zeros_like(double_area)
    np.divide(-1.0, double_area, out=minus_inverse, where=good)
    cot = np.empty((3, F.shape[0]))
    for c in range(3):
        # the corner's edges are d_c and -d_(c+2): cot = (d_c . -d_(c+2)) / |cross|
        a, b = d[:, c], d[:, (c + 2) % 3]
        cot[c] = (a[0] * b[0] + a[1] * b[1] + a[2] * b[2]) * minus_inverse
    return cot, good


class CotangentEdges(NamedTuple):
    """Off-diagonal entries of the cotangent Laplacian, one per face edge:
    L_ij sums ``weights`` over both orientations of (rows, cols) = (i, j).
    rows, cols, weights: (3m,); nondegenerate: (m,) bool, the faces of nonzero area."""

    rows: np.ndarray
    cols: np.ndarray
    weights: np.ndarray
    nondegenerate: np.ndarray


def cotangent_edges(vertices, faces) -> CotangentEdges:
    """The (3m,) edge entries of the cotangent Laplacian, 1/2 cot of the corner
    opposite each face edge (0 for degenerate faces); see :class:`CotangentEdges`."""
    V = np.asarray(vertices, dtype=np.float64)
    F = np.asarray(faces, dtype=np.int64)
    cot, good = _corner_cotangents(V, F)
    # the corner c is opposite the edge (c+1, c+2)
    i = np.concatenate([F[:, 1], F[:, 2], F[:, 0]])
    j = np.concatenate([F[:, 2], F[:, 0], F[:, 1]])
    return CotangentEdges(i, j, 0.5 * cot.reshape(-1), good)


#: Rings of faces (see rings_around) around the needed rows that intrinsic_delaunay_edges
#: retriangulates. Its edge flips reach past the first rings: with 2 rings the harmonic
#: weights moved by up to 8e-3 on the 306k-vertex hand and 7e-4 on Soldier (automatic
#: handles); 3 rings gave the whole mesh's weights exactly on hand, its 306k upsampling,
#: Fox and Soldier; one more ring for margin.
INTRINSIC_RINGS = 4


def rings_around(faces, seed, rings: int) -> np.ndarray:
    """(m,) bool the faces within ``rings`` rings of the vertices ``seed`` (n,) bool:
    ring 1 is the faces touching a seed vertex, ring k + 1 those touching ring k."""
    F = np.asarray(faces, dtype=np.int64)
    reached = np.asarray(seed, dtype=bool).copy()
    for _ in range(rings - 1):
        reached[F[reached[F].any(axis=1)]] = True
    return reached[F].any(axis=1)


def intrinsic_delaunay_edges(vertices, faces, nondegenerate, *, rows=None) -> CotangentEdges:
    """The off-diagonal entries of the intrinsic Delaunay Laplacian (Sharp and Crane
    2020): cotangent weights on an intrinsic Delaunay retriangulation of the same
    surface, never negative, so harmonic functions keep the maximum principle (weights
    stay in [0, 1]); the cotangent Laplacian loses it at obtuse triangles. Built by
    :mod:`warpskin.intrinsic` (the robust-laplacian package's construction, faster), or
    by robust-laplacian itself where an edge has three or more faces. Faces that repeat
    a vertex are left out (they have no area). ``nondegenerate`` (m,) is passed through
    from :func:`cotangent_edges` (which faces count for the pieces of the mesh).

    rows : None (every entry), or (n,) bool the vertices whose rows are needed (the
        free vertices of a harmonic solve): only the faces within INTRINSIC_RINGS rings
        of them are retriangulated (on the 306k-vertex hand with automatic handles,
        30% of the faces); entries between two vertices outside
        ``rows`` may then be missing or differ.
    """
    from .intrinsic import intrinsic_delaunay_weights

    V = np.asarray(vertices, dtype=np.float64)
    F = np.asarray(faces, dtype=np.int64)
    F = F[(F[:, 0] != F[:, 1]) & (F[:, 1] != F[:, 2]) & (F[:, 2] != F[:, 0])]
    used = None
    if rows is not None:
        F = F[rings_around(F, rows, INTRINSIC_RINGS)]
        # renumber the vertices these faces use (a lookup: np.unique would sort 3m ids)
        in_faces = np.zeros(len(V), dtype=bool)
        in_faces[F] = True
        used = np.flatnonzero(in_faces)
        renumbered = np.empty(len(V), dtype=np.int64)
        renumbered[used] = np.arange(used.size)
        F, V = renumbered[F], V[used]
    i, j, w = [], [], []
    if F.size:
        entries = intrinsic_delaunay_weights(V, F)
        if entries is None:
            import robust_laplacian  # the tufted cover around edges of three or more faces

            upper = sp.triu(robust_laplacian.mesh_laplacian(V, F)[0], k=1).tocoo()
            # robust_laplacian's L is positive semi-definite: its off-diagonals are -w_ij
            entries = upper.row, upper.col, -upper.data
        i, j, w = (np.asarray(a) for a in entries)
        if used is not None:
            i, j = used[i], used[j]
    return CotangentEdges(
        np.asarray(i, dtype=np.int64),
        np.asarray(j, dtype=np.int64),
        np.asarray(w, dtype=np.float64),
        np.asarray(nondegenerate, dtype=bool),
    )


def cotangent_laplacian(vertices, faces, *, edges: CotangentEdges | None = None) -> sp.csr_matrix:
    """(n, n) cotangent Laplacian L, negative semi-definite (libigl's sign):
    L_ij = 1/2 (cot alpha_ij + cot beta_ij), L_ii = -sum_j L_ij.
    ``edges``: :func:`cotangent_edges` of the same mesh, if already at hand."""
    n = len(vertices)
    i, j, w, _ = cotangent_edges(vertices, faces) if edges is None else edges
    diagonal = -(np.bincount(i, weights=w, minlength=n) + np.bincount(j, weights=w, minlength=n))
    everything = np.arange(n)
    rows = np.concatenate([i, j, everything])
    cols = np.concatenate([j, i, everything])
    return sp.csr_matrix((np.concatenate([w, w, diagonal]), (rows, cols)), shape=(n, n))


def cotangent_laplacian_blocks(
    vertices, faces, free, *, edges: CotangentEdges | None = None
) -> tuple[sp.csc_matrix, sp.csr_matrix]:
    """The free rows of the cotangent Laplacian, split by column:
    L[free][:, free] (f, f) as CSC and L[free][:, ~free] (f, c) as CSR.

    free : (n,) bool. Rows and columns follow np.flatnonzero order of free and
    of ~free. Equal to slicing :func:`cotangent_laplacian`, without assembling
    the constrained rows (on the 306k-vertex hand, 64% of them).
    """
    free = np.asarray(free, dtype=bool)
    n = free.size
    i, j, w, _ = cotangent_edges(vertices, faces) if edges is None else edges
    # both orientations of each edge, keeping those that start at a free vertex
    from_i, from_j = free[i], free[j]
    rows = np.concatenate([i[from_i], j[from_j]])
    cols = np.concatenate([j[from_i], i[from_j]])
    vals = np.concatenate([w[from_i], w[from_j]])
    free_ids, fixed_ids = np.flatnonzero(free), np.flatnonzero(~free)
    position = np.empty(n, dtype=np.int64)  # index within the free or the constrained list
    position[free_ids] = np.arange(free_ids.size)
    position[fixed_ids] = np.arange(fixed_ids.size)
    diagonal = -np.bincount(rows, weights=vals, minlength=n)[free_ids]
    to_free = free[cols]
    rows, cols = position[rows], position[cols]
    nf, nc = free_ids.size, fixed_ids.size
    everything = np.arange(nf)
    L_ff = sp.csc_matrix(
        (
            np.concatenate([vals[to_free], diagonal]),
            (np.concatenate([rows[to_free], everything]), np.concatenate([cols[to_free], everything])),
        ),
        shape=(nf, nf),
    )
    to_fixed = ~to_free
    L_fc = sp.csr_matrix((vals[to_fixed], (rows[to_fixed], cols[to_fixed])), shape=(nf, nc))
    return L_ff, L_fc


def barycentric_mass(vertices, faces) -> sp.dia_matrix:
    """(n, n) lumped mass: a third of the incident triangle areas per vertex."""
    V = np.asarray(vertices, dtype=np.float64)
    F = np.asarray(faces, dtype=np.int64)
    double_area, _ = double_areas(V, F)
    mass = np.zeros(V.shape[0])
    for c in range(3):
        np.add.at(mass, F[:, c], double_area / 6.0)
    return sp.diags(mass)


def hat_gradients(vertices, faces):
    """Gradients of the three hat functions of each face, (m, 3, 3) (corner, xyz),
    and face areas (m,); zero for degenerate faces.

    grad phi_c = n x e_c / (2 A), e_c the edge opposite corner c, counter-clockwise.
    """
    V = np.asarray(vertices, dtype=np.float64)
    F = np.asarray(faces, dtype=np.int64)
    d, normal, double_area, good = _face_geometry(V, F)
    cross = np.ascontiguousarray(normal.T)  # (m, 3)
    grads = np.zeros((F.shape[0], 3, 3))
    unit_n = np.zeros_like(cross)
    unit_n[good] = cross[good] / double_area[good, None]
    for c in range(3):
        edge = d[:, (c + 1) % 3].T  # p_(c+2) - p_(c+1), the edge opposite corner c
        grads[good, c] = np.cross(unit_n[good], edge[good]) / double_area[good, None]
    return grads, 0.5 * double_area * good


def face_pieces(num_vertices: int, faces, vertices=None, *, edges: CotangentEdges | None = None) -> np.ndarray:
    """(n,) piece id per vertex, joining vertices through faces (of nonzero area
    when ``vertices`` or ``edges``, a :func:`cotangent_edges` of the same mesh,
    is given); a vertex in no such face is a piece of its own."""
    from .mesh import connected_pieces

    F = np.asarray(faces, dtype=np.int64)
    if edges is not None:
        F = F[edges.nondegenerate]
    elif vertices is not None:
        _, good = double_areas(np.asarray(vertices, dtype=np.float64), F)
        F = F[good]
    return connected_pieces(num_vertices, F)
