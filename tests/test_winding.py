"""Generalized winding numbers (warpskin.winding) against libigl's exact ones, on real
meshes, an open mesh and two pieces, at random points and along the bones."""

import numpy as np
import pytest
from conftest import load_shared

from warpskin.mesh import weld
from warpskin.winding import winding_numbers

#: the clustered far field is first order: its error stays well under the 0.5 threshold
TOLERANCE = 0.03


def exact(V, F, Q):
    import igl

    return igl.winding_number(
        np.asarray(V, dtype=np.float64), np.asarray(F, dtype=np.int64), np.asarray(Q, dtype=np.float64)
    )


def box_points(V, rng, count):
    """(count, 3) uniform random points in the mesh's bounding box, grown by 10%."""
    low, high = V.min(axis=0), V.max(axis=0)
    pad = 0.1 * (high - low)
    return low - pad + (high - low + 2 * pad) * rng.random((count, 3))


def bone_samples(skeleton, samples=33):
    s = np.linspace(0.0, 1.0, samples)
    H, T = skeleton.heads, skeleton.tails
    return (H[:, None] + s[None, :, None] * (T - H)[:, None]).reshape(-1, 3)


@pytest.mark.parametrize("name", ["hand", "context-aware", "gltf/Fox.glb", "gltf/Soldier.glb"])
def test_real_meshes_against_libigl_exact(name, rng):
    c = load_shared(name)
    mesh = weld(c.mesh)[0]
    Q = np.concatenate([box_points(mesh.vertices, rng, 1500), bone_samples(c.skeleton)])
    ours, reference = winding_numbers(mesh.vertices, mesh.faces, Q), exact(mesh.vertices, mesh.faces, Q)
    assert np.abs(ours - reference).max() < TOLERANCE
    clear = np.abs(np.abs(reference) - 0.5) > TOLERANCE  # not at the surface itself
    np.testing.assert_array_equal(np.abs(ours[clear]) > 0.5, np.abs(reference[clear]) > 0.5)
    assert (np.abs(reference) > 0.5).any() and (np.abs(reference) < 0.5).any()  # the points lie both sides


def random_sphere(rng, count=3000, center=(0.0, 0.0, 0.0), radius=1.0):
    """A closed, outward-oriented random triangulation of a sphere (convex hull)."""
    from scipy.spatial import ConvexHull

    P = rng.standard_normal((count, 3))
    P /= np.linalg.norm(P, axis=1, keepdims=True)
    F = ConvexHull(P).simplices
    normals = np.cross(P[F[:, 1]] - P[F[:, 0]], P[F[:, 2]] - P[F[:, 0]])
    inward = (normals * P[F].mean(axis=1)).sum(axis=1) < 0
    F[inward] = F[inward][:, ::-1]
    return radius * P + np.asarray(center), F


def test_two_spheres_one_with_a_hole(rng):
    """Two pieces (the second with a cap cut off: an open mesh, where the winding number
    falls smoothly from 1 to 0 across the hole) against libigl and against the solid
    angles by hand: 1 inside the closed one, 1 minus the hole's share inside the open one,
    0 far away, -1 inside the closed one turned inside out."""
    V1, F1 = random_sphere(rng)
    V2, F2 = random_sphere(rng, center=(3.0, 0.0, 0.0), radius=0.7)
    keep = V2[F2].mean(axis=1)[:, 2] < 0.5  # drop the top cap
    V = np.concatenate([V1, V2])
    F = np.concatenate([F1, F2[keep] + len(V1)])
    Q = np.concatenate([box_points(V, rng, 2000), [[0, 0, 0], [3, 0, 0], [10, 0, 0]]])
    ours = winding_numbers(V, F, Q)
    assert np.abs(ours - exact(V, F, Q)).max() < TOLERANCE
    assert abs(ours[-3] - 1.0) < TOLERANCE
    # the open sphere's center sees all but the hole: 1 - (1 - cos theta) / 2, cos theta = 0.5 / 0.7
    assert abs(ours[-2] - (1 - (1 - 0.5 / 0.7) / 2)) < TOLERANCE
    assert abs(ours[-1]) < 1e-3
    np.testing.assert_allclose(winding_numbers(V1, F1[:, ::-1], [[0.1, 0.2, 0.0]]), -1.0, atol=TOLERANCE)


def test_no_faces_no_points_or_no_area():
    V = np.eye(3)
    assert winding_numbers(V, np.zeros((0, 3), dtype=int), [[0, 0, 0]]).tolist() == [0.0]
    assert winding_numbers(V, [[0, 1, 2]], np.zeros((0, 3))).shape == (0,)
    flat = np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0]])  # one triangle of zero area subtends nothing
    assert winding_numbers(flat, [[0, 1, 2]], [[0.5, 1.0, 0.0], [3.0, 0.0, 0.0]]).tolist() == [0.0, 0.0]
