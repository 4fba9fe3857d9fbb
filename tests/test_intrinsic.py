"""The intrinsic Delaunay Laplacian (warpskin.intrinsic) against two references: in the
plane, the cotangent Laplacian of scipy's Delaunay triangulation of the same points
(Lawson's flips of any triangulation end there); on real and random surfaces, the
robust-laplacian package's matrix."""

import numpy as np
import pytest
import scipy.sparse as sp
from conftest import load_shared
from scipy.spatial import ConvexHull, Delaunay

from warpskin.intrinsic import DELAUNAY_TOLERANCE, intrinsic_delaunay_weights
from warpskin.mesh import weld
from warpskin.operators import cotangent_edges, cotangent_laplacian, intrinsic_delaunay_edges


def laplacian_of(weights, n):
    """(n, n) L from (i, j, w) entries, repeated pairs summed, L_ii = -sum_j L_ij."""
    i, j, w = weights
    A = sp.coo_matrix((w, (i, j)), shape=(n, n)).tocsr()
    A = A + A.T
    return (A - sp.diags(np.asarray(A.sum(axis=1)).ravel())).tocsr()


def robust_laplacian_of(V, F):
    """robust-laplacian's matrix with libigl's sign (its own is positive semi-definite)."""
    import robust_laplacian

    return -robust_laplacian.mesh_laplacian(np.asarray(V, dtype=np.float64), np.asarray(F, dtype=np.int64))[0].tocsr()


def off_diagonal(L):
    return (L - sp.diags(L.diagonal())).tocoo().data


def disk_points(rng, interior=200, rim=24):
    """(interior + rim, 2) random points in the disk of radius 0.8 and evenly spaced on
    the unit circle: every rim edge of their Delaunay triangulation faces an acute angle,
    so the tufted cover (which may flip rim edges) keeps them."""
    r, t = 0.8 * np.sqrt(rng.random(interior)), 2 * np.pi * rng.random(interior)
    b = 2 * np.pi * np.arange(rim) / rim
    return np.concatenate([np.c_[r * np.cos(t), r * np.sin(t)], np.c_[np.cos(b), np.sin(b)]])


def regular_triangulation(P, rng, spread=0.01):
    """A triangulation of (some of) the points P that is not Delaunay: the lower hull
    of the points lifted to |p|^2 minus a random weight. Returns (used point ids, faces
    into them); the faces' orientation is whatever the hull gives (mixed)."""
    lifted = np.c_[P, (P * P).sum(axis=1) - spread * rng.random(len(P))]
    hull = ConvexHull(lifted)
    lower = hull.simplices[hull.equations[:, 2] < 0]
    used, faces = np.unique(lower, return_inverse=True)
    return used, faces.reshape(-1, 3)


def test_planar_flips_end_at_scipy_delaunay(rng):
    points = disk_points(rng)
    used, F = regular_triangulation(points, rng)
    V = np.c_[points[used], np.zeros(used.size)]
    start = cotangent_laplacian(V, F)
    assert off_diagonal(start).min() < -0.01  # the start has non-Delaunay edges to flip
    ours = laplacian_of(intrinsic_delaunay_weights(V, F, mollify_factor=0.0), used.size)
    reference = cotangent_laplacian(V, Delaunay(points[used]).simplices)
    np.testing.assert_allclose(ours.toarray(), reference.toarray(), atol=1e-10)
    assert off_diagonal(ours).min() >= -DELAUNAY_TOLERANCE


def test_orientation_and_face_order_do_not_matter(rng):
    """Reversing some faces' winding (a mesh the hull orients at random) or shuffling
    the faces changes neither the retriangulation nor its weights."""
    points = disk_points(rng)
    used, F = regular_triangulation(points, rng)
    V = np.c_[points[used], 0.1 * rng.standard_normal(used.size)]  # a bumpy surface, not a plane
    reference = laplacian_of(intrinsic_delaunay_weights(V, F), used.size)
    reversed_some = F.copy()
    flip = rng.random(len(F)) < 0.5
    reversed_some[flip] = reversed_some[flip][:, ::-1]
    shuffled = reversed_some[rng.permutation(len(F))]
    np.testing.assert_allclose(
        laplacian_of(intrinsic_delaunay_weights(V, shuffled), used.size).toarray(), reference.toarray(), atol=1e-10
    )


def test_random_bumpy_surface_against_robust_laplacian(rng):
    """An open surface with random heights: boundary edges facing obtuse angles flip in
    the tufted cover, as in robust-laplacian (mollified as there)."""
    points = disk_points(rng)
    used, F = regular_triangulation(points, rng, spread=0.02)
    V = np.c_[points[used], 0.2 * rng.standard_normal(used.size)]
    ours = laplacian_of(intrinsic_delaunay_weights(V, F), used.size)
    # robust-laplacian stops flipping at weights of -1e-6; we go on to -1e-12
    np.testing.assert_allclose(ours.toarray(), robust_laplacian_of(V, F).toarray(), atol=1e-5)
    assert off_diagonal(ours).min() >= -DELAUNAY_TOLERANCE
    assert off_diagonal(cotangent_laplacian(V, F)).min() < -0.01


@pytest.mark.parametrize("name", ["hand", "context-aware", "gltf/Fox.glb", "gltf/Soldier.glb"])
def test_real_meshes_against_robust_laplacian(name):
    c = load_shared(name)
    mesh = weld(c.mesh)[0]
    V, F = mesh.vertices, mesh.faces
    ours = laplacian_of(intrinsic_delaunay_weights(V, F), len(V))
    L = robust_laplacian_of(V, F)
    used = np.unique(F)  # robust-laplacian puts a 1 on the diagonal of a vertex in no face
    assert abs(ours[used][:, used] - L[used][:, used]).max() < 1e-5
    assert off_diagonal(ours).min() >= -DELAUNAY_TOLERANCE


def test_edge_of_three_faces_falls_back_to_robust_laplacian():
    """A fin on a square (an edge with three faces) has no tufted cover here: the
    weights come from robust-laplacian, which glues around such edges by angle."""
    V = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0.5, 0.5, 1.0]], dtype=np.float64)
    F = np.array([[0, 1, 2], [0, 2, 3], [0, 2, 4]])
    assert intrinsic_delaunay_weights(V, F) is None
    i, j, w, _ = intrinsic_delaunay_edges(V, F, cotangent_edges(V, F).nondegenerate)
    ours = laplacian_of((i, j, w), len(V))
    np.testing.assert_allclose(ours.toarray(), robust_laplacian_of(V, F).toarray(), atol=1e-12)
