"""Harmonic weights against libigl and a dense solve; handle selection against the
reference handles; pruning, persistence, and multi-piece characters."""

import warnings

import numpy as np
import pytest
import scipy.sparse as sp
from conftest import SHARED_DATA, load_shared

from warpskin import Mesh, demo_character, harmonic_weights, load_weights, save_weights, select_handles
from warpskin.handles import jaccard_per_bone
from warpskin.operators import barycentric_mass, cotangent_laplacian, cotangent_laplacian_blocks
from warpskin.sparse_solve import cholesky, superlu_spd
from warpskin.weights import HarmonicSolver, UnhandledPiecesError, face_weights, prune_influences


def dense_reference(mesh, handles, K, order=1):
    """Dense numpy solve of the constrained (bi)harmonic problem, one bone at a time."""
    L = cotangent_laplacian(mesh.vertices, mesh.faces).toarray()
    Q = -L if order == 1 else L @ np.diag(1 / barycentric_mass(mesh.vertices, mesh.faces).diagonal()) @ L
    c = np.flatnonzero(handles >= 0)
    f = np.flatnonzero(handles < 0)
    W = np.zeros((len(handles), K))
    for k in range(K):
        wc = (handles[c] == k).astype(float)
        W[c, k] = wc
        W[f, k] = np.linalg.solve(Q[np.ix_(f, f)], -Q[np.ix_(f, c)] @ wc)
    return W


@pytest.mark.parametrize("order", [1, 2])
def test_matches_dense_solve(order):
    c = demo_character(segments=10, rings=12)
    W = harmonic_weights(c.mesh, c.handles, num_bones=3, order=order)
    np.testing.assert_allclose(W, dense_reference(c.mesh, c.handles, 3, order), atol=1e-9)
    np.testing.assert_allclose(W.sum(1), 1, atol=1e-10)
    if order == 1:
        assert W.min() > -1e-12 and W.max() < 1 + 1e-12


@pytest.mark.parametrize("name", ["hand", "cylinder", "context-aware"])
def test_shared_against_igl(name):
    igl = pytest.importorskip("igl")
    c = load_shared(name)
    K = c.skeleton.num_bones
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        W = harmonic_weights(c.mesh, c.handles, num_bones=K)
    empty = sorted(set(range(K)) - set(c.handles.tolist()))
    if empty:
        assert any(str(empty) in str(w.message) for w in caught)
        np.testing.assert_array_equal(W[:, empty], 0)
    b = np.flatnonzero(c.handles >= 0)
    bc = np.zeros((b.size, K))
    bc[np.arange(b.size), c.handles[b]] = 1
    ref = igl.harmonic(c.mesh.vertices, c.mesh.faces, b, bc, 1)
    np.testing.assert_allclose(W, ref, atol=1e-8)
    np.testing.assert_allclose(W.sum(1), 1, atol=1e-10)
    assert W.min() > -1e-10 and W.max() < 1 + 1e-10


def test_cotangent_laplacian_matches_igl():
    igl = pytest.importorskip("igl")
    c = demo_character(segments=12, rings=10)
    diff = cotangent_laplacian(c.mesh.vertices, c.mesh.faces) - igl.cotmatrix(c.mesh.vertices, c.mesh.faces)
    assert abs(diff).max() < 1e-10


def test_laplacian_blocks_equal_slices_of_the_whole(rng):
    """The free-rows assembly against slicing the full Laplacian, with a zero-area face."""
    c = demo_character(segments=9, rings=8)
    V, F = c.mesh.vertices, c.mesh.faces
    a, b = F[0, 0], F[0, 1]
    V2 = np.vstack([V, 0.5 * (V[a] + V[b])])
    F2 = np.vstack([F, [[a, b, len(V)]], [[a, len(V), F[0, 2]]]])
    free = rng.random(len(V2)) < 0.6
    L = cotangent_laplacian(V2, F2).toarray()
    L_ff, L_fc = cotangent_laplacian_blocks(V2, F2, free)
    f, k = np.flatnonzero(free), np.flatnonzero(~free)
    np.testing.assert_allclose(L_ff.toarray(), L[np.ix_(f, f)], atol=1e-12)
    np.testing.assert_allclose(L_fc.toarray(), L[np.ix_(f, k)], atol=1e-12)


def _random_spd(rng, n):
    """A sparse SPD matrix: a random graph Laplacian plus a positive diagonal."""
    i, j = rng.integers(0, n, 6 * n), rng.integers(0, n, 6 * n)
    w = rng.random(6 * n)
    Adj = sp.coo_matrix((w, (i, j)), shape=(n, n)).tocsr()
    Adj = Adj + Adj.T
    return (sp.diags(np.asarray(Adj.sum(axis=1)).ravel() + rng.random(n)) - Adj).tocsc()


@pytest.mark.parametrize("engine", ["cholesky", "superlu"])
def test_sparse_engines_against_dense_solve(rng, engine):
    A = _random_spd(rng, 300)
    B = rng.normal(size=(300, 5))
    factor = cholesky(A) if engine == "cholesky" else superlu_spd(A)
    reference = np.linalg.solve(A.toarray(), B)
    np.testing.assert_allclose(factor.solve(B), reference, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(factor.solve(B[:, 0]), reference[:, 0], rtol=1e-9, atol=1e-9)


def test_cholesky_rejects_indefinite():
    pytest.importorskip("igl")
    with pytest.raises(ValueError, match="not positive definite"):
        cholesky(sp.csc_matrix(np.array([[1.0, 2.0], [2.0, 1.0]])))


def test_weights_without_libigl_cholesky(monkeypatch):
    """Where libigl is missing, the weights fall back to SuperLU, with the same result."""
    import sys

    monkeypatch.setitem(sys.modules, "igl", None)  # import igl now raises ImportError
    c = demo_character(segments=10, rings=12)
    solver = HarmonicSolver(c.mesh, c.handles, num_bones=3)
    assert solver.factorization == "SuperLU"
    np.testing.assert_allclose(solver.solve(), dense_reference(c.mesh, c.handles, 3), atol=1e-9)


def test_superlu_engine_by_name():
    """engine="superlu" (what the benchmark compares) solves the same system."""
    c = demo_character(segments=10, rings=12)
    solver = HarmonicSolver(c.mesh, c.handles, num_bones=3, engine="superlu")
    assert solver.factorization == "SuperLU"
    np.testing.assert_allclose(solver.solve(), dense_reference(c.mesh, c.handles, 3), atol=1e-9)
    with pytest.raises(ValueError, match="engine must be one of"):
        HarmonicSolver(c.mesh, c.handles, num_bones=3, engine="lu")


def test_zero_area_triangles_stay_finite():
    c = demo_character(segments=10, rings=12)
    V = c.mesh.vertices
    # add a sliver: a new vertex on an existing edge, and a zero-area face using it
    a, b = c.mesh.faces[0, 0], c.mesh.faces[0, 1]
    V2 = np.vstack([V, 0.5 * (V[a] + V[b])])
    n = len(V)
    F2 = np.vstack([c.mesh.faces, [[a, b, n], [a, n, b]]])
    mesh = Mesh(V2, F2)
    handles = np.append(c.handles, -1)
    with pytest.raises(UnhandledPiecesError, match="1 connected pieces"):
        # joined only through zero-area faces: a piece of its own, named as such
        harmonic_weights(mesh, handles, num_bones=3)
    # with a real face too, the vertex is part of the mesh and gets finite weights
    F3 = np.vstack([F2, [[a, n, c.mesh.faces[0, 2]]]])
    W = harmonic_weights(Mesh(V2, F3), handles, num_bones=3)
    assert np.all(np.isfinite(W))
    np.testing.assert_allclose(W.sum(1), 1, atol=1e-10)


def test_bone_without_handles_warns():
    c = demo_character(segments=10, rings=12)
    h = c.handles.copy()
    h[h == 2] = 1
    with pytest.warns(UserWarning, match=r"bones without handle vertices \(zero weight everywhere\): 1 of 3, \[2\]"):
        W = harmonic_weights(c.mesh, h, num_bones=3)
    np.testing.assert_array_equal(W[:, 2], 0)


@pytest.mark.parametrize("laplacian", ["cotan", "intrinsic"])
def test_solver_takes_the_cotangent_edges_at_hand(laplacian):
    """Edges passed in (as auto_weights shares them) give the same weights; another
    mesh's edges are refused."""
    from warpskin.operators import cotangent_edges

    c = demo_character(segments=10, rings=12)
    own = HarmonicSolver(c.mesh, c.handles, num_bones=3, laplacian=laplacian).solve()
    edges = cotangent_edges(c.mesh.vertices, c.mesh.faces)
    given = HarmonicSolver(c.mesh, c.handles, num_bones=3, laplacian=laplacian, edges=edges).solve()
    np.testing.assert_array_equal(given, own)
    with pytest.raises(ValueError, match="cotangent_edges"):
        HarmonicSolver(c.mesh, c.handles, num_bones=3, edges=cotangent_edges(c.mesh.vertices, c.mesh.faces[:-1]))


def test_resolve_with_other_boundary_values():
    c = demo_character(segments=10, rings=12)
    solver = HarmonicSolver(c.mesh, c.handles, num_bones=3)
    B = solver.boundary_values()
    both = solver.solve(np.hstack([B, B[:, :1] + B[:, 1:2]]))
    np.testing.assert_allclose(both[:, 3], both[:, 0] + both[:, 1], atol=1e-10)


def test_bad_inputs():
    c = demo_character(segments=10, rings=12)
    with pytest.raises(ValueError, match="vertex 0 has bone id 7"):
        harmonic_weights(c.mesh, np.where(np.arange(c.mesh.num_vertices) == 0, 7, c.handles), num_bones=3)
    with pytest.raises(ValueError, match="order must be"):
        harmonic_weights(c.mesh, c.handles, order=3)
    with pytest.raises(ValueError, match=r"expected one bone id per vertex"):
        harmonic_weights(c.mesh, c.handles[:-1], num_bones=3)


# ---------------------------------------------------------------- multi-piece characters
def multi_piece_character():
    """The demo arm, a detached sphere with no handle near bone 2's tail, and a
    second small tube beside bone 0 that has handles of its own."""
    from warpskin.demo import tube_mesh

    c = demo_character(segments=12, rings=16)
    sphere_V, sphere_F = _icosphere(center=(3.6, 0.0, 0.0), radius=0.2)
    tube = tube_mesh(length=0.8, radius=0.1, segments=8, rings=6, center=(0.1, 0.6, 0.0))
    n0, n1 = c.mesh.num_vertices, c.mesh.num_vertices + len(sphere_V)
    V = np.vstack([c.mesh.vertices, sphere_V, tube.vertices])
    F = np.vstack([c.mesh.faces, sphere_F + n0, tube.faces + n1])
    tube_handles = np.full(tube.num_vertices, -1)
    tube_handles[:8] = 0  # one ring of the small tube is a handle of bone 0
    handles = np.concatenate([c.handles, np.full(len(sphere_V), -1), tube_handles])
    return Mesh(V, F), c.skeleton, handles, np.arange(n0, n1)


def _icosphere(center, radius):
    t = (1 + 5**0.5) / 2
    V = np.array(
        [
            [-1, t, 0],
            [1, t, 0],
            [-1, -t, 0],
            [1, -t, 0],
            [0, -1, t],
            [0, 1, t],
            [0, -1, -t],
            [0, 1, -t],
            [t, 0, -1],
            [t, 0, 1],
            [-t, 0, -1],
            [-t, 0, 1],
        ],
        float,
    )
    F = np.array(
        [
            [0, 11, 5],
            [0, 5, 1],
            [0, 1, 7],
            [0, 7, 10],
            [0, 10, 11],
            [1, 5, 9],
            [5, 11, 4],
            [11, 10, 2],
            [10, 7, 6],
            [7, 1, 8],
            [3, 9, 4],
            [3, 4, 2],
            [3, 2, 6],
            [3, 6, 8],
            [3, 8, 9],
            [4, 9, 5],
            [2, 4, 11],
            [6, 2, 10],
            [8, 6, 7],
            [9, 8, 1],
        ]
    )
    V = V / np.linalg.norm(V, axis=1, keepdims=True) * radius + np.asarray(center)
    return V, F


def test_unhandled_piece_error_names_it():
    mesh, skeleton, handles, sphere = multi_piece_character()
    with pytest.raises(UnhandledPiecesError, match=rf"1 connected pieces .* 12 vertices \(e.g. vertex {sphere[0]}\)"):
        harmonic_weights(mesh, handles, skeleton=skeleton, unhandled="error")
    with pytest.raises(UnhandledPiecesError, match="pass the skeleton"):
        harmonic_weights(mesh, handles, num_bones=skeleton.num_bones)  # no skeleton: nothing to attach to
    with pytest.warns(UserWarning, match="attached rigidly to the nearest bone"):
        harmonic_weights(mesh, handles, skeleton=skeleton)  # the default with a skeleton, as the command line does


def test_unhandled_piece_attached_to_nearest_bone():
    mesh, skeleton, handles, sphere = multi_piece_character()
    with pytest.warns(UserWarning, match=rf"12 vertices \(vertex {sphere[0]}\) -> bone 2"):
        W = harmonic_weights(mesh, handles, skeleton=skeleton, unhandled="nearest")
    assert np.all(np.isfinite(W))
    np.testing.assert_allclose(W.sum(1), 1, atol=1e-10)
    np.testing.assert_array_equal(W[sphere], np.tile([0, 0, 1.0], (len(sphere), 1)))
    # the small tube was solved with its own handles: all bone 0
    np.testing.assert_allclose(W[-50:, 0], 1, atol=1e-10)


# ---------------------------------------------------------------- handles, face weights, pruning
@pytest.mark.parametrize(
    "name, min_mean_jaccard, max_mean_weight_diff",
    [("hand", 0.5, 0.03), ("cylinder", 0.95, 0.01), ("context-aware", 0.2, 0.04)],
)
def test_selected_handles_near_reference(name, min_mean_jaccard, max_mean_weight_diff):
    c = load_shared(name)
    K = c.skeleton.num_bones
    selected = select_handles(c.mesh, c.skeleton)
    J = jaccard_per_bone(selected, c.handles, K)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        diff = np.abs(
            harmonic_weights(c.mesh, selected, num_bones=K) - harmonic_weights(c.mesh, c.handles, num_bones=K)
        )
    print(f"{name}: mean Jaccard {np.nanmean(J):.3f}, min {np.nanmin(J):.3f}; weights |diff| mean {diff.mean():.4f}")
    assert np.nanmean(J) >= min_mean_jaccard
    assert diff.mean() <= max_mean_weight_diff


def test_handles_are_nearest_bone_and_disjoint(rng):
    from warpskin.handles import segment_distances

    c = demo_character(segments=10, rings=12)
    h = select_handles(c.mesh, c.skeleton, factor=1.5, margin=1.0)
    d = segment_distances(c.mesh.vertices, c.skeleton.heads, c.skeleton.tails)
    chosen = h >= 0
    np.testing.assert_array_equal(h[chosen], d[chosen].argmin(1))
    assert set(np.unique(h)) <= {-1, 0, 1, 2}
    strict = select_handles(c.mesh, c.skeleton, factor=1.5, margin=1.5)
    assert np.all(strict[strict >= 0] == h[strict >= 0]) and (strict >= 0).sum() < chosen.sum()


def test_segment_distances_against_a_point_by_point_loop(rng):
    """Distances to segments (one of zero length) and projection parameters against
    the closest point found one point and bone at a time, far from the origin too."""
    from warpskin.handles import segment_distances

    for offset in (0.0, 1e3):
        P = rng.normal(size=(200, 3)) + offset
        H = rng.normal(size=(5, 3)) + offset
        T = H + rng.normal(size=(5, 3))
        T[3] = H[3]
        dist, param = segment_distances(P, H, T, with_parameter=True)
        for i in range(len(P)):
            for k in range(len(H)):
                d = T[k] - H[k]
                s = 0.0 if not d.any() else float(np.dot(P[i] - H[k], d) / np.dot(d, d))
                closest = H[k] + min(max(s, 0.0), 1.0) * d
                assert abs(dist[i, k] - np.linalg.norm(P[i] - closest)) <= 1e-9 * (1 + offset)
                assert abs(param[i, k] - s) <= 1e-9 * (1 + offset)


def test_face_weights_and_pruning(rng):
    W = rng.dirichlet(np.ones(7), size=50)
    F = rng.integers(0, 50, size=(30, 3))
    np.testing.assert_allclose(face_weights(F, W), (W[F[:, 0]] + W[F[:, 1]] + W[F[:, 2]]) / 3)
    ids, w = prune_influences(W, 3)
    assert ids.dtype == np.int32 and w.dtype == np.float32 and ids.shape == (50, 3)
    for i in range(50):
        top = np.sort(np.argsort(-W[i])[:3])
        np.testing.assert_array_equal(np.sort(ids[i]), top)
        np.testing.assert_allclose(w[i], W[i, ids[i]] / W[i, top].sum(), rtol=1e-6)
        assert np.all(np.diff(w[i]) <= 0)
    ids_all, w_all = prune_influences(W, 99)
    assert ids_all.shape == (50, 7)
    np.testing.assert_allclose(w_all[np.arange(50)[:, None], np.argsort(ids_all, 1)], W, rtol=1e-6)
    with pytest.raises(ValueError, match="k must be at least 1"):
        prune_influences(W, 0)


@pytest.mark.parametrize("suffix", [".npz", ".dmat"])
def test_save_load_weights(tmp_path, rng, suffix):
    W = rng.dirichlet(np.ones(4), size=20)
    save_weights(tmp_path / f"w{suffix}", W)
    np.testing.assert_allclose(load_weights(tmp_path / f"w{suffix}", num_vertices=20, num_bones=4), W)
    with pytest.raises(ValueError, match="weights have 20 rows, the mesh has 21 vertices"):
        load_weights(tmp_path / f"w{suffix}", num_vertices=21)
    with pytest.raises(ValueError, match="the skeleton has 5 bones"):
        load_weights(tmp_path / f"w{suffix}", num_bones=5)


def test_load_weights_rejects_bad_files(tmp_path):
    (tmp_path / "w.npz").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="not a readable .npz"):
        load_weights(tmp_path / "w.npz")
    np.savez(tmp_path / "x.npz", other=np.zeros(3))
    with pytest.raises(ValueError, match="no 'weights' array"):
        load_weights(tmp_path / "x.npz")
    with pytest.raises(ValueError, match="suffix"):
        save_weights(tmp_path / "w.txt", np.zeros((2, 2)))


def test_folder_without_handles_selects_them_and_says_so(tmp_path):
    import warpskin as ws
    from warpskin.playback import default_weights

    c = demo_character()
    folder = ws.save_character(c, tmp_path / "arm")
    (folder / "handles.dmat").unlink()
    c2 = ws.load_character(folder)
    assert not np.any(c2.handles >= 0)
    with pytest.warns(UserWarning, match="no handle vertices .* selected geometrically"):
        W = default_weights(c2)
    np.testing.assert_allclose(W.sum(1), 1.0, atol=1e-9)
    assert (W.max(1) < 1 - 1e-9).sum() > 0.1 * c.mesh.num_vertices  # blended bands, not a rigid mesh


def test_solve_in_blocks_with_progress_matches_one_solve():
    c = demo_character(segments=10, rings=12)
    solver = HarmonicSolver(c.mesh, c.handles, num_bones=3)
    seen = []
    np.testing.assert_allclose(solver.solve(progress=seen.append), solver.solve(), atol=1e-12)
    assert sum(seen) == 3


@pytest.mark.parametrize("name", ["hand", "Soldier.glb"])
def test_intrinsic_laplacian_weights_against_robust_laplacian_solve(name):
    """laplacian="intrinsic": the harmonic weights equal a direct sparse solve with
    robust_laplacian's own matrix of the whole mesh (L_ff w_f = -L_fc w_c per bone),
    rows sum to 1. The solver retriangulates only the faces near free vertices;
    Soldier with automatic handles is a case where too few rings of them differ."""
    import robust_laplacian
    import scipy.sparse.linalg as spla

    from warpskin.automatic_weights import auto_handles
    from warpskin.mesh import weld

    if name == "hand":
        c = load_shared("hand")
        mesh, handles = c.mesh, c.handles
    else:
        c = load_shared(f"gltf/{name}")
        mesh = weld(c.mesh)[0]
        handles = auto_handles(mesh, c.skeleton)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # Soldier: bones without handles
        solver = HarmonicSolver(mesh, handles, skeleton=c.skeleton, laplacian="intrinsic")
    W = solver.solve()
    L, _ = robust_laplacian.mesh_laplacian(mesh.vertices, mesh.faces)
    L = L.tocsr()
    fixed, free = solver.constrained, solver.free
    boundary = np.eye(c.skeleton.num_bones)[np.argmax(solver.boundary_values(), axis=1)]
    ref = np.zeros_like(W)
    ref[fixed] = boundary
    ref[free] = spla.spsolve(L[free][:, free].tocsc(), -(L[free][:, fixed] @ boundary)).reshape(free.size, -1)
    np.testing.assert_allclose(W, ref, atol=1e-8)
    np.testing.assert_allclose(W.sum(1), 1.0, atol=1e-9)


@pytest.mark.parametrize("name", ["Fox.glb", "Soldier.glb"])
def test_intrinsic_laplacian_keeps_weights_in_unit_interval(name):
    """With geometric handles on the shared glTF characters, cotangent harmonic weights
    leave [0, 1] at obtuse triangles; the intrinsic Delaunay Laplacian's stay inside."""
    from conftest import SHARED_DATA

    import warpskin as ws

    path = SHARED_DATA / "gltf" / name
    if not path.is_file():
        pytest.skip(f"{path} is absent")
    c = ws.load_character(path)
    handles = ws.select_handles(c.mesh, c.skeleton)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        cotan = harmonic_weights(c.mesh, handles, skeleton=c.skeleton, unhandled="nearest")
        intrinsic = harmonic_weights(c.mesh, handles, skeleton=c.skeleton, unhandled="nearest", laplacian="intrinsic")
    print(
        f"{name}: cotan weights in [{cotan.min():.3g}, {cotan.max():.4g}], intrinsic in "
        f"[{intrinsic.min():.3g}, {intrinsic.max():.4g}]"
    )
    assert cotan.min() < -1e-3  # the failure the intrinsic Laplacian fixes is present
    assert intrinsic.min() >= -1e-9 and intrinsic.max() <= 1 + 1e-9
    np.testing.assert_allclose(intrinsic.sum(1), 1.0, atol=1e-9)
    with pytest.raises(ValueError, match="laplacian must be one of"):
        harmonic_weights(c.mesh, handles, skeleton=c.skeleton, laplacian="belkin")


def test_weld_equals_numpy_unique_rows(rng):
    """weld's sort against np.unique(axis=0): the same welded vertices, map and first
    occurrences, on random duplicates (with -0.0 next to 0.0) and on a split glTF mesh."""
    from warpskin.mesh import weld

    base = rng.integers(-3, 4, size=(60, 3)).astype(np.float64)
    base[0] = (0.0, 0.0, 0.0)
    V = base[rng.integers(0, 60, size=400)]
    V[rng.random(V.shape) < 0.05] *= -1.0  # -0.0 must weld with 0.0
    meshes = [Mesh(V, rng.integers(0, 400, size=(300, 3)))]
    if (SHARED_DATA / "gltf" / "Fox.glb").exists():
        meshes.append(load_shared("gltf/Fox.glb").mesh)
    for mesh in meshes:
        unique, first, inverse = np.unique(mesh.vertices, axis=0, return_index=True, return_inverse=True)
        welded, vertex_map, representatives = weld(mesh)
        np.testing.assert_array_equal(welded.vertices, unique)
        np.testing.assert_array_equal(vertex_map, inverse.reshape(-1))
        np.testing.assert_array_equal(representatives, first)
        np.testing.assert_array_equal(welded.faces, inverse.reshape(-1)[mesh.faces])
    distinct = Mesh(base[:4] + np.arange(4)[:, None] * 10.0, np.array([[0, 1, 2], [0, 2, 3]]))
    assert weld(distinct)[0] is distinct
