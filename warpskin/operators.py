"""Sparse operators on triangle meshes: cotangent Laplacian, mass, gradient.

Written here (rather than igl.cotmatrix) so that zero-area triangles add
nothing instead of inf/NaN; on meshes without them the result equals libigl's
to rounding (tests/test_weights.py checks it).
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp

#: A face whose doubled area is below this fraction of the mean is degenerate.
DEGENERATE_AREA = 1e-12


def double_areas(V, F):
    """(m,) doubled triangle areas and the (m,) mask of non-degenerate faces."""
    cross = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    double_area = np.sqrt(np.einsum("ij,ij->i", cross, cross))
    scale = double_area.mean() if double_area.size else 0.0
    return double_area, double_area > DEGENERATE_AREA * scale


def _corner_cotangents(V, F):
    """(m, 3) cotangent of the angle at each corner, 0 for degenerate faces, and
    the (m,) doubled areas."""
    P = V[F]  # (m, 3 corners, 3): one gather
    cross = np.cross(P[:, 1] - P[:, 0], P[:, 2] - P[:, 0])
    double_area = np.sqrt(np.einsum("ij,ij->i", cross, cross))
    good = double_area > DEGENERATE_AREA * (double_area.mean() if double_area.size else 0.0)
    inverse = np.zeros_like(double_area)
    np.divide(1.0, double_area, out=inverse, where=good)
    cot = np.empty(F.shape, dtype=np.float64)
    for c in range(3):
        # cot of the angle at corner c: (a . b) / |a x b| with a, b its two edges
        a = P[:, (c + 1) % 3] - P[:, c]
        b = P[:, (c + 2) % 3] - P[:, c]
        cot[:, c] = np.einsum("ij,ij->i", a, b) * inverse
    return cot, double_area, good


def cotangent_laplacian(vertices, faces) -> sp.csr_matrix:
    """(n, n) cotangent Laplacian L, negative semi-definite (libigl's sign):
    L_ij = 1/2 (cot alpha_ij + cot beta_ij), L_ii = -sum_j L_ij."""
    V = np.asarray(vertices, dtype=np.float64)
    F = np.asarray(faces, dtype=np.int64)
    n = V.shape[0]
    cot, _, _ = _corner_cotangents(V, F)
    # the corner c is opposite the edge (c+1, c+2)
    i = np.concatenate([F[:, 1], F[:, 2], F[:, 0]])
    j = np.concatenate([F[:, 2], F[:, 0], F[:, 1]])
    w = 0.5 * np.concatenate([cot[:, 0], cot[:, 1], cot[:, 2]])
    diagonal = -(np.bincount(i, weights=w, minlength=n) + np.bincount(j, weights=w, minlength=n))
    everything = np.arange(n)
    rows = np.concatenate([i, j, everything])
    cols = np.concatenate([j, i, everything])
    return sp.coo_matrix((np.concatenate([w, w, diagonal]), (rows, cols)), shape=(n, n)).tocsr()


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
    P = V[F]
    cross = np.cross(P[:, 1] - P[:, 0], P[:, 2] - P[:, 0])
    double_area = np.linalg.norm(cross, axis=1)
    _, good = double_areas(V, F)
    grads = np.zeros((F.shape[0], 3, 3))
    unit_n = np.zeros_like(cross)
    unit_n[good] = cross[good] / double_area[good, None]
    for c in range(3):
        edge = P[:, (c + 2) % 3] - P[:, (c + 1) % 3]
        grads[good, c] = np.cross(unit_n[good], edge[good]) / double_area[good, None]
    return grads, 0.5 * double_area * good


def face_pieces(num_vertices: int, faces, vertices=None) -> np.ndarray:
    """(n,) piece id per vertex, joining vertices through faces (of nonzero area
    when ``vertices`` is given); a vertex in no such face is a piece of its own."""
    from .mesh import connected_pieces

    F = np.asarray(faces, dtype=np.int64)
    if vertices is not None:
        _, good = double_areas(np.asarray(vertices, dtype=np.float64), F)
        F = F[good]
    return connected_pieces(num_vertices, F)
