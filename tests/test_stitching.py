"""Poisson stitching (warpskin.stitching) against a dense least-squares reference written
here, every engine on every device, and the anchors it fixes."""

import importlib.util

import numpy as np
import pytest
from conftest import load_shared, random_quaternions
from scipy.spatial.transform import Rotation

from warpskin import Skinner, demo_character, forward_kinematics, harmonic_weights


def dense_stitch(mesh, face_q, anchors, anchor_pos, screening=None, targets=None):
    """Dense least squares: sum_f A_f |G_f x - G_f v0 R_f^T|^2 (libigl's grad), plus
    sum_i mu_i K_ii |x_i - p_i|^2 with K = G^T A G when screening mu (n,) is given."""
    igl = pytest.importorskip("igl")
    V0, F = mesh.vertices, mesh.faces
    n, m = len(V0), len(F)
    G = igl.grad(V0, F).toarray()
    A = 0.5 * np.linalg.norm(np.cross(V0[F[:, 1]] - V0[F[:, 0]], V0[F[:, 2]] - V0[F[:, 0]]), axis=1)
    GV0 = G @ V0  # (3m, 3): rows f + d m
    T = np.zeros((3 * m, 3))
    R = Rotation.from_quat(face_q).as_matrix()
    for f in range(m):
        rows = [f, f + m, f + 2 * m]
        T[rows] = GV0[rows] @ R[f].T
    sqrtA = np.sqrt(np.tile(A, 3))[:, None]
    free = np.setdiff1d(np.arange(n), anchors)
    lhs = sqrtA * G[:, free]
    rhs = sqrtA * (T - G[:, anchors] @ anchor_pos)
    if screening is not None:
        K_diag = np.einsum("ri,r,ri->i", G, np.tile(A, 3), G)
        root = np.sqrt(screening[free] * K_diag[free])
        lhs = np.vstack([lhs, np.diag(root)])
        rhs = np.vstack([rhs, root[:, None] * targets[free]])
    X = np.zeros((n, 3))
    X[anchors] = anchor_pos
    X[free] = np.linalg.lstsq(lhs, rhs, rcond=None)[0]
    return X


ENGINES = ["superlu", "dense"] + (["cholespy"] if importlib.util.find_spec("cholespy") else [])


DEVICE_ENGINES = [e for e in ENGINES if e != "superlu"]


def test_auto_stitch_engine_by_device_and_size(device):
    """ "auto": SuperLU for small systems on the CPU, cholespy from CHOLESPY_MIN_FREE on;
    on CUDA the dense inverse up to DENSE_AUTO_MAX_FREE free vertices, then cholespy."""
    import types

    import warpskin.stitching as stitching
    from warpskin.stitching import PoissonStitcher

    cpu, cuda = types.SimpleNamespace(is_cpu=True), types.SimpleNamespace(is_cpu=False)
    assert stitching._auto_engine(cpu, stitching.CHOLESPY_MIN_FREE - 1) == "superlu"
    assert stitching._auto_engine(cpu, stitching.CHOLESPY_MIN_FREE) == "cholespy"
    assert stitching._auto_engine(cuda, stitching.DENSE_AUTO_MAX_FREE) == "dense"
    assert stitching._auto_engine(cuda, stitching.DENSE_AUTO_MAX_FREE + 1) == "cholespy"
    c = demo_character(segments=8, rings=8)
    stitcher = PoissonStitcher(c.mesh, np.array([0, 5, 40]), device=device)
    assert stitcher.engine == ("superlu" if device == "cpu" else "dense")


@pytest.mark.parametrize("engine", ENGINES)
def test_stitch_matches_dense_least_squares(device, rng, engine):
    from warpskin.stitching import PoissonStitcher

    c = demo_character(segments=8, rings=8)
    face_q = random_quaternions(rng, (1, c.mesh.num_faces)) * 0.1 + np.array([0, 0, 0, 1.0])
    face_q /= np.linalg.norm(face_q, axis=-1, keepdims=True)
    anchors = np.array([0, 5, 40])
    pos = rng.normal(size=(1, 3, 3)) * 0.1 + c.mesh.vertices[anchors]
    stitcher = PoissonStitcher(c.mesh, anchors, device=device, engine=engine)
    assert stitcher.engine == engine
    got = stitcher.stitch(face_q, pos)[0]
    ref = dense_stitch(c.mesh, face_q[0], anchors, pos[0])
    np.testing.assert_allclose(got, ref, atol=1e-5 * c.mesh.size)
    # screened: free vertices pulled toward random targets, some with strength 0
    mu = rng.uniform(0, 2, size=c.mesh.num_vertices) * (rng.uniform(size=c.mesh.num_vertices) < 0.7)
    targets = c.mesh.vertices + rng.normal(size=c.mesh.vertices.shape) * 0.05 * c.mesh.size
    screened = PoissonStitcher(c.mesh, anchors, device=device, engine=engine, screening=mu)
    got = screened.stitch(face_q, pos, targets[None])[0]
    ref = dense_stitch(c.mesh, face_q[0], anchors, pos[0], screening=mu, targets=targets)
    np.testing.assert_allclose(got, ref, atol=1e-5 * c.mesh.size)
    assert np.abs(ref - dense_stitch(c.mesh, face_q[0], anchors, pos[0])).max() > 1e-3 * c.mesh.size  # the pull is felt
    with pytest.raises(ValueError, match="pass targets"):
        screened.stitch(face_q, pos)
    with pytest.raises(ValueError, match="without screening"):
        stitcher.stitch(face_q, pos, targets[None])
    with pytest.raises(ValueError, match="screening must be finite"):
        PoissonStitcher(c.mesh, anchors, device=device, engine=engine, screening=-1.0)


@pytest.mark.parametrize("engine", DEVICE_ENGINES)
def test_device_stitch_engines_agree_on_batches(device, rng, engine):
    """CHOLMOD or the dense inverse on the device against SuperLU on the host: 50
    frames (past one cholespy call's column limit) on the hand, per-face transforms as
    matrices."""
    from warpskin.stitching import PoissonStitcher

    c = load_shared("hand")
    L = 50
    # every bone's handle held (as per-face anchoring does): 1.4k free vertices, a quick dense inverse on the CPU
    anchors = np.flatnonzero(c.handles >= 0)
    maps = (
        Rotation.from_quat(random_quaternions(rng, (L * c.mesh.num_faces,)) * 0.05 + [0, 0, 0, 1])
        .as_matrix()
        .reshape(L, -1, 3, 3)
    )
    pos = c.mesh.vertices[anchors][None] + rng.normal(size=(L, 1, 3)) * 0.1
    a = PoissonStitcher(c.mesh, anchors, device=device, engine=engine).stitch(maps, pos)
    b = PoissonStitcher(c.mesh, anchors, device=device, engine="superlu").stitch(maps, pos)
    np.testing.assert_allclose(a, b, atol=1e-5 * c.mesh.size)
    np.testing.assert_allclose(a[:, anchors], pos, atol=1e-6 * c.mesh.size)


@pytest.mark.parametrize("anchoring", ["bones", "root"])
def test_anchoring_fixes_fully_owned_vertices_at_their_bones(device, rng, anchoring):
    """ "bones": every vertex of weight 1 to some bone is an anchor, placed exactly by
    that bone; "root": only those of the shallowest such bone in each piece."""
    c = load_shared("hand")
    W = harmonic_weights(c.mesh, c.handles, skeleton=c.skeleton)
    sk = Skinner(c.mesh, W, skeleton=c.skeleton, device=device, anchoring=anchoring)
    owned = np.flatnonzero(W.max(1) >= 1 - 1e-9)
    depth = c.skeleton.depths()[W.argmax(1)]
    expected = owned if anchoring == "bones" else owned[depth[owned] == depth[owned].min()]
    np.testing.assert_array_equal(sk.face_blender.anchors, expected)
    q = random_quaternions(rng, (1, c.skeleton.num_bones)) * 0.2 + [0, 0, 0, 1]
    R, t = forward_kinematics(c.skeleton, q / np.linalg.norm(q, axis=-1, keepdims=True))
    out = sk.faces(R, t)[0]
    b = W.argmax(1)[expected]
    rigid = np.einsum("cij,cj->ci", Rotation.from_quat(R[0, b]).as_matrix(), c.mesh.vertices[expected]) + t[0, b]
    np.testing.assert_allclose(out[expected], rigid, atol=1e-6 * c.mesh.size)
