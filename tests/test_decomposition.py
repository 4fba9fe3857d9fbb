"""Weights fitted to example shapes (warpskin.decomposition) against known weights and
against a dense float64 reference solved with scipy's SLSQP."""

import numpy as np
import pytest
from conftest import load_shared, random_forest
from scipy.optimize import minimize
from scipy.spatial.transform import Rotation

import warpskin as ws
from warpskin.decomposition import fit_weights, nearest_bones


def random_poses(rng, L, K, scale=0.6):
    return Rotation.from_rotvec(rng.normal(size=(L * K, 3)) * scale).as_quat().reshape(L, K, 4)


def sparse_weights(rng, near, K, k):
    n = near.shape[0]
    W = np.zeros((n, K))
    w = rng.uniform(0.05, 1, size=(n, k))
    w /= w.sum(1, keepdims=True)
    np.put_along_axis(W, near[:, :k], w, 1)
    return W


def smallest_spread(V, W, R, t):
    """Per vertex, the smallest singular value of how its weighted bones move it apart
    over the frames: columns (R_b v + t_b) - (R_a v + t_a) over the frames, b its other
    bones, a its first. 0 where two bones move it alike (its weights not determined)."""
    spread = np.full(len(V), np.inf)
    for i, (v, w) in enumerate(zip(V, W)):
        bones = np.nonzero(w)[0]
        if len(bones) > 1:
            moved = np.einsum("lkij,j->lki", R[:, bones], v) + t[:, bones]  # (L, k, 3)
            columns = (moved[:, 1:] - moved[:, :1]).transpose(1, 0, 2).reshape(len(bones) - 1, -1)
            spread[i] = np.linalg.svd(columns, compute_uv=False).min()
    return spread


def test_random_rig_weights_recovered(device, rng):
    skeleton = random_forest(rng, 7)
    n = 300
    mesh = ws.Mesh(rng.normal(size=(n, 3)), np.zeros((0, 3), dtype=np.int64))
    near = nearest_bones(mesh, skeleton, 7)
    W_true = sparse_weights(rng, near, 7, 3)
    q = random_poses(rng, 12, 7)
    R, t = ws.forward_kinematics(skeleton, q)
    targets = ws.Skinner(mesh, W_true, max_influences=3, device=device).lbs(R, t)
    fit = fit_weights(mesh, skeleton, q, targets, max_influences=3, candidates=5, device=device)
    assert np.all(fit.weights >= 0) and np.allclose(fit.weights.sum(1), 1)
    assert (np.count_nonzero(fit.weights, axis=1) <= 3).all()
    # the weights are determined only where the vertex's bones move it apart: where two
    # of them move it almost alike, float32 targets leave their split loose (the fit
    # still matches the targets, the residual check below); such vertices are rare
    posed = Rotation.from_quat(R.reshape(-1, 4)).as_matrix().reshape(R.shape[:2] + (3, 3))
    determined = smallest_spread(mesh.vertices, W_true, posed, t) >= 0.5
    assert determined.mean() > 0.95
    np.testing.assert_allclose(fit.weights[determined], W_true[determined], atol=1e-4)
    assert fit.residual.max() <= 1e-5 * skeleton.size


def test_against_a_dense_reference(device, rng):
    """Noisy targets: per vertex, the same candidates, the objective written out densely in
    float64 (FK through scipy's Rotation) and minimized over the simplex by SLSQP."""
    skeleton = random_forest(rng, 5)
    n = 40
    mesh = ws.Mesh(rng.normal(size=(n, 3)), np.zeros((0, 3), dtype=np.int64))
    q = random_poses(rng, 6, 5)
    R, t = ws.forward_kinematics(skeleton, q)
    near = nearest_bones(mesh, skeleton, 5)
    W_true = sparse_weights(rng, near, 5, 2)
    targets = ws.Skinner(mesh, W_true, max_influences=2, device=device).lbs(R, t) + 0.05 * rng.normal(size=(6, n, 3))
    fit = fit_weights(mesh, skeleton, q, targets, max_influences=5, candidates=5, device=device)
    Rm = Rotation.from_quat(R.reshape(-1, 4)).as_matrix().reshape(6, 5, 3, 3)
    for i in range(n):
        A = (np.einsum("lkij,j->lki", Rm, mesh.vertices[i]) + t).transpose(0, 2, 1).reshape(-1, 5)  # (3L, K)
        b = targets[:, i].reshape(-1)
        res = minimize(
            lambda w: np.sum((A @ w - b) ** 2),
            np.full(5, 0.2),
            jac=lambda w: 2 * A.T @ (A @ w - b),
            bounds=[(0, 1)] * 5,
            constraints=[{"type": "eq", "fun": lambda w: w.sum() - 1}],
            method="SLSQP",
            options={"ftol": 1e-14, "maxiter": 500},
        )
        ours = np.sum((A @ fit.weights[i] - b) ** 2)
        assert ours <= res.fun * (1 + 1e-4) + 1e-9
        np.testing.assert_allclose(fit.weights[i], res.x, atol=2e-3)


def test_context_aware_weights_recovered(device, rng):
    """The character's harmonic weights, pruned to 4 per vertex, recovered from 30 random
    poses of its LBS shapes (the harmonic weights name the candidates)."""
    c = load_shared("context-aware")
    from warpskin.playback import default_weights

    W0 = default_weights(c)
    ids, w = ws.weights.prune_influences(W0, 4)
    W_true = np.zeros_like(W0)
    np.put_along_axis(W_true, ids.astype(np.int64), w, 1)
    q = random_poses(rng, 30, c.skeleton.num_bones, scale=0.5)
    R, t = ws.forward_kinematics(c.skeleton, q)
    targets = ws.Skinner(c.mesh, W_true, device=device).lbs(R, t)
    fit = fit_weights(c.mesh, c.skeleton, q, targets, init_weights=W0, device=device)
    # bones 1, 2, 12, 13 weigh nothing, so every true bone is among the 8 candidates
    assert np.abs(fit.weights - W_true).max() <= 1e-4
    assert fit.residual.max() <= 1e-6 * c.skeleton.size


def test_context_aware_examples_fit_better_than_harmonic(device):
    """Weights fitted to the rest shape and the four sculpted examples (with the file's
    poses) reproduce them better than the harmonic weights do."""
    c = load_shared("context-aware")
    from warpskin.playback import default_weights

    W0 = default_weights(c)
    K = c.skeleton.num_bones
    identity = np.tile([0.0, 0, 0, 1], (1, K, 1))
    q = np.concatenate([identity] + [e.rotations[None] for e in c.examples])
    targets = np.stack([c.mesh.vertices] + [e.mesh.vertices for e in c.examples])
    fit = fit_weights(c.mesh, c.skeleton, q, targets, init_weights=W0, device=device)
    R, t = ws.forward_kinematics(c.skeleton, q)
    harmonic = ws.Skinner(c.mesh, W0, device=device).lbs(R, t)
    harmonic_rms = np.sqrt(np.mean(np.sum((harmonic - targets) ** 2, axis=-1), axis=1))
    size = c.skeleton.size
    print(
        f"RMS per shape, % of the size: fitted {np.round(100 * fit.residual / size, 3)}, harmonic "
        f"{np.round(100 * harmonic_rms / size, 3)}"
    )
    assert np.all(fit.residual[1:] < harmonic_rms[1:])


def test_bad_inputs(rng):
    skeleton = random_forest(rng, 3)
    mesh = ws.Mesh(rng.normal(size=(10, 3)), np.zeros((0, 3), dtype=np.int64))
    q = random_poses(rng, 2, 3)
    with pytest.raises(ValueError, match=r"targets: expected \(L, 10, 3\)"):
        fit_weights(mesh, skeleton, q, np.zeros((2, 9, 3)))
    bad = np.zeros((2, 10, 3))
    bad[1, 4, 2] = np.inf
    with pytest.raises(ValueError, match=r"NaN or infinite value at \(1, 4, 2\)"):
        fit_weights(mesh, skeleton, q, bad)
    with pytest.raises(ValueError, match="one pose per target"):
        fit_weights(mesh, skeleton, q[:1], np.zeros((2, 10, 3)))
    with pytest.raises(ValueError, match="max_influences must lie in"):
        fit_weights(mesh, skeleton, q, np.zeros((2, 10, 3)), max_influences=9)
