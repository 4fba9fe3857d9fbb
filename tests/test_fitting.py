"""Pose fitting: the taped gradients and the closed-form Gauss-Newton matrix against
central differences of a float64 NumPy reference (scipy's Rotation), and recovery of
known poses on random rigs and the shared characters."""

import numpy as np
import pytest
from conftest import load_shared, random_forest, random_quaternions
from scipy.spatial.transform import Rotation

import warpskin as ws
from warpskin.fitting import fit_pose
from warpskin.pose_fitter import FitState, PoseFitter


# ---------------------------------------------------------------- the reference
def reference_globals(skeleton, local, increments, offset):
    """Global (R (K, 3, 3), t (K, 3)) in float64: G_k = exp(w_k) G_p L_k, the head
    following the parent, offset added to every root (docs/math.md)."""
    K = skeleton.num_bones
    R, t = np.zeros((K, 3, 3)), np.zeros((K, 3))
    for k in skeleton.order:
        h = skeleton.heads[k]
        rel = Rotation.from_rotvec(increments[k]).as_matrix() @ Rotation.from_quat(local[k]).as_matrix()
        p = skeleton.parents[k]
        if p < 0:
            R[k] = rel
            t[k] = h - R[k] @ h + offset
        else:
            R[k] = Rotation.from_rotvec(increments[k]).as_matrix() @ R[p] @ Rotation.from_quat(local[k]).as_matrix()
            t[k] = R[p] @ h + t[p] - R[k] @ h
    return R, t


def reference_lbs(rest, ids, weights, R, t):
    return np.einsum("nk,nkij,nj->ni", weights, R[ids], rest) + np.einsum("nk,nki->ni", weights, t[ids])


def reference_dqs(rest, ids, weights, R, t):
    """DQS with the hemisphere check against column 0, from the formulas of MATH.md 1 and 5."""
    q = Rotation.from_matrix(R).as_quat()  # (K, 4) xyzw

    def mul(a, b):  # Hamilton product, xyzw, broadcasting
        av, aw, bv, bw = a[..., :3], a[..., 3:], b[..., :3], b[..., 3:]
        return np.concatenate([aw * bv + bw * av + np.cross(av, bv), aw * bw - np.sum(av * bv, -1, keepdims=True)], -1)

    dual = 0.5 * mul(np.concatenate([t, np.zeros((len(t), 1))], 1), q)
    real_i, dual_i = q[ids], dual[ids]  # (n, k, 4)
    sign = np.sign(np.sum(real_i * real_i[:, :1], -1))
    a = np.einsum("nk,nkc->nc", weights * sign, real_i)
    b = np.einsum("nk,nkc->nc", weights * sign, dual_i)
    norm2 = np.sum(a * a, -1, keepdims=True)
    conj = a * np.array([-1, -1, -1, 1.0])
    trans = 2 * mul(b, conj)[:, :3] / norm2
    rot = Rotation.from_quat(a).apply(rest)
    return rot + trans


def reference_objective(rig, state_local, offset, x, method):
    skeleton, rest, ids, weights, target = rig
    K = skeleton.num_bones
    R, t = reference_globals(skeleton, state_local, x[: 3 * K].reshape(K, 3), offset + x[3 * K :])
    v = (reference_lbs if method == "lbs" else reference_dqs)(rest, ids, weights, R, t)
    return v - target


def random_rig(rng, K=6, n=150, k=3, local=False, roots=2):
    """A random forest, points and k influences per vertex: any k bones, or (local=True)
    a bone and the bones nearest it in the tree, as on a real mesh (then DQS blends
    rotations that differ by one joint, far from the hemisphere boundary)."""
    skeleton = random_forest(rng, K, num_roots=roots)
    rest = rng.normal(size=(n, 3))
    if local:
        hops = tree_distances(skeleton.parents)
        ids = np.stack([np.argsort(hops[b] + rng.uniform(0, 0.5, K))[:k] for b in rng.integers(0, K, n)])
    else:
        ids = np.stack([rng.choice(K, size=k, replace=False) for _ in range(n)])
    w = rng.uniform(0.05, 1, size=(n, k))
    w = -np.sort(-w, axis=1)
    w /= w.sum(1, keepdims=True)
    return skeleton, rest, ids, w


def tree_distances(parents):
    """(K, K) number of joints between two bones along the forest (K + 1 across trees)."""
    K = len(parents)
    hops = np.full((K, K), K + 1.0)
    for a in range(K):
        hops[a, a] = 0
    for b, p in enumerate(parents):
        if p >= 0:
            hops[b, p] = hops[p, b] = 1
    for m in range(K):  # Floyd-Warshall on a tiny graph
        hops = np.minimum(hops, hops[:, m : m + 1] + hops[m : m + 1, :])
    return hops


def fitter_for(rig, method, device):
    skeleton, rest, ids, w = rig[:4]
    mesh = ws.Mesh(rest, np.zeros((0, 3), dtype=np.int64))
    sk = ws.Skinner(mesh, None, influences=(ids, w, skeleton.num_bones), skeleton=skeleton, device=device)
    return PoseFitter(sk, method)


def device_state(local, offset, device):
    import warp as wp

    return FitState(
        wp.array(local[None].astype(np.float32), dtype=wp.quat, device=device),
        wp.array(offset[None].astype(np.float32), dtype=wp.vec3, device=device),
    )


# ---------------------------------------------------------------- gradients
def random_problem(rng, method, device):
    """A random rig at a random pose, its target another pose plus noise, and the
    fitter's device state there: (rig, local, offset, fitter, state, targets)."""
    import warp as wp

    skeleton, rest, ids, w = random_rig(rng)
    K = skeleton.num_bones
    local = random_quaternions(rng, (K,))
    offset = rng.normal(size=3)
    R2, t2 = reference_globals(skeleton, random_quaternions(rng, (K,)), np.zeros((K, 3)), rng.normal(size=3))
    target = reference_lbs(rest, ids, w, R2, t2) + 0.1 * rng.normal(size=rest.shape)
    rig = (skeleton, rest, ids, w, target)
    targets = wp.array(target[None].astype(np.float32), dtype=wp.vec3, device=device)
    return rig, local, offset, fitter_for(rig, method, device), device_state(local, offset, device), targets


@pytest.mark.parametrize("method", ["lbs", "dqs"])
def test_taped_gradient_matches_central_differences(device, rng, method):
    rig, local, offset, fitter, state, targets = random_problem(rng, method, device)
    K = rig[0].num_bones
    value, grad = fitter.gradient(state, targets)

    P = 3 * K + 3
    r0 = reference_objective(rig, local, offset, np.zeros(P), method)
    assert value[0] == pytest.approx(0.5 * np.sum(r0**2), rel=1e-4)
    fd = np.zeros(P)
    h = 1e-6
    for c in range(P):
        e = np.zeros(P)
        e[c] = h
        fd[c] = (
            0.5 * np.sum(reference_objective(rig, local, offset, e, method) ** 2)
            - 0.5 * np.sum(reference_objective(rig, local, offset, -e, method) ** 2)
        ) / (2 * h)
    assert np.linalg.norm(grad[0] - fd) <= 1e-3 * np.linalg.norm(fd)
    np.testing.assert_allclose(grad[0], fd, rtol=1e-3, atol=1e-3 * np.abs(fd).max())


@pytest.mark.parametrize("method", ["lbs", "dqs"])
def test_gauss_newton_matrix_matches_central_differences(device, rng, method):
    """J^T J and J^T r in closed form against J from central differences."""
    import warp as wp

    rig, local, offset, fitter, state, targets = random_problem(rng, method, device)
    rest, K = rig[1], rig[0].num_bones
    _, taped = fitter.gradient(state, targets)
    residuals = wp.empty((1, len(rest)), dtype=wp.vec3, device=device)
    fitter.residuals(state.rotations, state.translations, targets, residuals)
    hessian, gradient = fitter.normal_equations(state.rotations, state.translations, residuals)

    P = 3 * K + 3
    J = np.zeros((3 * len(rest), P))
    for c in range(P):
        e = np.zeros(P)
        e[c] = 1e-6
        J[:, c] = (
            reference_objective(rig, local, offset, e, method) - reference_objective(rig, local, offset, -e, method)
        ).ravel() / 2e-6
    r = reference_objective(rig, local, offset, np.zeros(P), method).ravel()
    np.testing.assert_allclose(hessian[0], J.T @ J, rtol=1e-3, atol=1e-4 * np.abs(J.T @ J).max())
    np.testing.assert_allclose(gradient[0], J.T @ r, rtol=1e-3, atol=1e-4 * np.abs(J.T @ r).max())
    # the closed form and the tape agree on the gradient
    np.testing.assert_allclose(taped[0], gradient[0], rtol=1e-3, atol=1e-4 * np.abs(gradient[0]).max())


# ---------------------------------------------------------------- recovery
def random_pose(rng, K, max_angle):
    axis = rng.normal(size=(K, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    return Rotation.from_rotvec(axis * rng.uniform(0, max_angle, size=(K, 1))).as_quat()


def angle_errors(skeleton, q_fit, root_fit, q_true, root_true):
    """Per-bone angle (rad) between the fitted and true global rotations."""
    Rf, _ = ws.forward_kinematics(skeleton, q_fit, root_fit, root_motion="root_head")
    Rt, _ = ws.forward_kinematics(skeleton, q_true, root_true, root_motion="root_head")
    return (
        (Rotation.from_quat(Rf.reshape(-1, 4)) * Rotation.from_quat(Rt.reshape(-1, 4)).inv())
        .magnitude()
        .reshape(Rf.shape[:2])
    )


@pytest.mark.parametrize("method", ["lbs", "dqs"])
@pytest.mark.parametrize("gradient", ["closed-form", "tape"])
def test_random_rig_recovered_from_rest(device, rng, method, gradient):
    # one tree: influences from two trees would blend unrelated rotations (up to 180
    # degrees apart), which no mesh does; context-aware's three roots are tested below
    skeleton, rest, ids, w = random_rig(rng, K=8, n=400, k=4, local=True, roots=1)
    q_true = random_pose(rng, 8, np.pi / 2)
    root_true = skeleton.heads[skeleton.roots[0]] + 0.3 * rng.normal(size=3)
    R, t = ws.forward_kinematics(skeleton, q_true, root_true, root_motion="root_head")
    mesh = ws.Mesh(rest, np.zeros((0, 3), dtype=np.int64))
    sk = ws.Skinner(mesh, None, influences=(ids, w, 8), skeleton=skeleton, device=device)
    target = (sk.lbs(R, t) if method == "lbs" else sk.dqs(R, t))[0]
    fit = fit_pose(sk, target, method=method, gradient=gradient)
    size = skeleton.size
    assert fit.residual <= 1e-5 * size
    assert np.abs(fit.history[-1] - fit.residual) == 0 and fit.history[0] > fit.residual
    # every bone moves vertices here (random influences), so every rotation is determined
    assert angle_errors(skeleton, fit.rotations, fit.root_position, q_true, root_true).max() <= 1e-3
    np.testing.assert_allclose(fit.root_position, root_true, atol=1e-5 * size)


def weighted_bones(W):
    return W.max(axis=0) > 0


def min_hemisphere_dot(sk, global_rotations):
    """Smallest |q_j . q_pivot| over every vertex's influences (L = 1 frame): DQS's shape
    jumps where it crosses 0 (two influences 180 degrees apart)."""
    _, ids, w = (a.numpy() for a in sk.device_arrays())
    q = global_rotations[0][ids.astype(int)]  # (n, k, 4)
    dots = np.abs(np.einsum("nkd,nd->nk", q, q[:, 0]))
    return float(np.where(w > 0, dots, 1.0).min())


#: Random poses per case of test_character_pose_recovered_from_rest, of which all but one
#: must be recovered exactly: LM from the estimate stops in a local minimum on about 1
#: in 100 random context-aware DQS poses (measured: 1 of 100, at 4e-3 of the size), so
#: one miss is allowed and bounded (1e-2 of the size) rather than made impossible.
RECOVERY_TRIES = 3


@pytest.mark.parametrize("name", ["hand", "context-aware"])
@pytest.mark.parametrize("method", ["lbs", "dqs"])
def test_character_pose_recovered_from_rest(device, rng, name, method):
    """Random poses (every bone up to 90 degrees) of a shared character, recovered with no
    start given (fit_pose's Procrustes estimate, then LM). Bones that move no vertex
    (context-aware 1, 2, 12, 13) are determined only up to a twist about the line to
    their child's head; the others to 1e-3 rad. For DQS the pose is drawn again while
    two influences of some vertex are within ~6 degrees of 180 apart (|q_j . q_pivot| <
    0.05): there the DQS shape jumps with the pose, and of 60 random context-aware poses
    the one that no start recovered (the rest pose and four Procrustes weightings all
    stopped at 6e-4 of the size) had |q_j . q_pivot| = 0.003."""
    c = load_shared(name)
    from warpskin.playback import default_weights

    W = default_weights(c)
    sk = ws.Skinner(c.mesh, W, skeleton=c.skeleton, device=device)
    K = c.skeleton.num_bones
    size = c.skeleton.size
    recovered = []
    for _ in range(RECOVERY_TRIES):
        while True:
            q_true = random_pose(rng, K, np.pi / 2)
            root_true = c.skeleton.heads[c.skeleton.roots[0]] + 0.05 * c.skeleton.size * rng.normal(size=3)
            R, t = ws.forward_kinematics(c.skeleton, q_true, root_true, root_motion="root_head")
            if method == "lbs" or min_hemisphere_dot(sk, R) >= 0.05:
                break
        target = (sk.lbs(R, t) if method == "lbs" else sk.dqs(R, t))[0]
        fit = fit_pose(sk, target, method=method)
        print(f"{name} {method}: RMS {fit.residual / size:.2e} of the size after {fit.iterations} steps")
        assert fit.residual <= 1e-2 * size  # a local minimum, if any, still lies close
        if fit.residual > 1e-5 * size:
            continue
        errors = angle_errors(c.skeleton, fit.rotations, fit.root_position, q_true, root_true)[0]
        assert errors[weighted_bones(W)].max() <= 1e-3
        heads_fit, _ = ws.kinematics.posed_bones(
            c.skeleton, *ws.forward_kinematics(c.skeleton, fit.rotations, fit.root_position, root_motion="root_head")
        )
        heads_true, _ = ws.kinematics.posed_bones(c.skeleton, R, t)
        assert np.abs(heads_fit - heads_true).max() <= 1e-4 * size
        recovered.append(fit.residual)
    assert len(recovered) >= RECOVERY_TRIES - 1


def test_context_aware_animation_from_perturbed_start(device, rng):
    """All 394 frames of the context-aware animation, from the file's pose perturbed by
    up to 0.3 rad per bone, in one batched fit."""
    c = load_shared("context-aware")
    from warpskin.playback import default_weights

    W = default_weights(c)
    sk = ws.Skinner(c.mesh, W, skeleton=c.skeleton, device=device)
    q_true = c.animation.rotations
    root_true = c.animation.root_positions
    R, t = ws.forward_kinematics(c.skeleton, q_true, root_true, root_motion="root_head")
    targets = sk.lbs(R, t)
    L, K = q_true.shape[:2]
    noise = Rotation.from_rotvec(rng.normal(size=(L * K, 3)) * 0.3 / np.sqrt(3))
    start = (noise * Rotation.from_quat(q_true.reshape(-1, 4))).as_quat().reshape(L, K, 4)
    start_root = root_true + 0.02 * c.skeleton.size * rng.normal(size=root_true.shape)
    fit = fit_pose(sk, targets, init=start, init_root_position=start_root)
    size = c.skeleton.size
    assert fit.rotations.shape == (L, K, 4) and fit.history.shape[1] == L
    assert fit.residual.max() <= 1e-5 * size
    errors = angle_errors(c.skeleton, fit.rotations, fit.root_position, q_true, root_true)
    assert errors[:, weighted_bones(W)].max() <= 1e-3


def test_context_aware_examples(device):
    """The sculpted examples eg0..eg3: the fitted LBS shape is closer to each example than
    LBS of the example's own pose, and the fitted pose stays near the file's."""
    c = load_shared("context-aware")
    from warpskin.playback import default_weights

    W = default_weights(c)
    sk = ws.Skinner(c.mesh, W, skeleton=c.skeleton, device=device)
    size = c.skeleton.size
    weighted = weighted_bones(W)
    for example in c.examples:
        R, t = ws.forward_kinematics(c.skeleton, example.rotations)
        file_rms = np.sqrt(np.mean(np.sum((sk.lbs(R, t)[0] - example.mesh.vertices) ** 2, axis=1)))
        fit = fit_pose(sk, example.mesh.vertices, root_translation=False)
        assert fit.residual < file_rms
        fitted = sk.lbs(*ws.forward_kinematics(c.skeleton, fit.rotations, fit.root_position, root_motion="root_head"))[
            0
        ]
        assert np.sqrt(np.mean(np.sum((fitted - example.mesh.vertices) ** 2, axis=1))) == pytest.approx(
            fit.residual, rel=1e-3
        )
        errors = angle_errors(c.skeleton, fit.rotations, fit.root_position, example.rotations, c.skeleton.heads[0])[0]
        print(
            f"{example.name}: RMS fit {fit.residual / size:.3%} vs file pose {file_rms / size:.3%} of the size; "
            f"angle error vs the file's pose: median {np.median(errors[weighted]):.3f}, max "
            f"{errors[weighted].max():.3f} rad"
        )
        assert np.median(errors[weighted]) < 0.2


def test_sequence_warm_start(device, rng):
    """A short sequence without per-frame starts: each frame starts from the last fit,
    and needs fewer steps than the same frames fitted from the rest pose."""
    c = load_shared("hand")
    from warpskin.playback import default_weights

    sk = ws.Skinner(c.mesh, default_weights(c), skeleton=c.skeleton, device=device)
    K = c.skeleton.num_bones
    base = random_pose(rng, K, 1.5)
    frames = [(Rotation.from_quat(base) * Rotation.from_rotvec(np.full((K, 3), 0.02 * s))).as_quat() for s in range(4)]
    q_true = np.stack(frames)
    R, t = ws.forward_kinematics(c.skeleton, q_true)
    targets = sk.lbs(R, t)
    warm = fit_pose(sk, targets)
    cold = fit_pose(sk, targets, init="rest", warm_start=False)
    assert warm.rotations.shape == (4, K, 4)
    assert warm.residual.max() <= 1e-5 * c.skeleton.size and cold.residual.max() <= 1e-5 * c.skeleton.size
    assert warm.iterations[1:].sum() < cold.iterations[1:].sum()


def test_procrustes_start_against_scipy_align_vectors(rng):
    """Each bone's global start rotation is the weighted Kabsch rotation of its vertices
    (weights w_ik ** PROCRUSTES_POWER), checked with scipy's Rotation.align_vectors; on
    an LBS target the owning bones' rotations come out near the true ones, and fitting
    from this start takes fewer steps than from the rest pose."""
    from warpskin.fitting import PROCRUSTES_POWER, procrustes_start
    from warpskin.playback import default_weights

    c = load_shared("hand")
    sk = ws.Skinner(c.mesh, default_weights(c), skeleton=c.skeleton, device="cpu")
    K = c.skeleton.num_bones
    q_true = random_pose(rng, K, np.pi / 2)
    R_true, t_true = ws.forward_kinematics(c.skeleton, q_true)
    target = sk.lbs(R_true, t_true)
    local, root = procrustes_start(sk, target)
    R_start, _ = ws.forward_kinematics(c.skeleton, local, root, root_motion="root_head")
    rest, ids, w = (a.numpy().astype(np.float64) for a in sk.device_arrays())
    checked = 0
    for k in range(K):
        a = np.where(ids.astype(int) == k, w, 0).sum(axis=1) ** PROCRUSTES_POWER
        if (a > 1e-12).sum() < 10:
            continue
        a = a / a.sum()
        X, Y = rest - a @ rest, target[0] - a @ target[0]
        reference, _ = Rotation.align_vectors(Y, X, weights=a)
        assert (Rotation.from_quat(R_start[0, k]) * reference.inv()).magnitude() <= 1e-6
        if a.max() < 0.2:  # many vertices decide: the fit is near the bone's true rotation
            # (blended vertices pull it off a little: over 60 random poses at most 0.087 rad)
            assert (Rotation.from_quat(R_start[0, k]) * Rotation.from_quat(R_true[0, k]).inv()).magnitude() <= 0.2
        checked += 1
    assert checked >= K // 2
    from_rest = fit_pose(sk, target[0], init="rest")
    estimated = fit_pose(sk, target[0])
    assert estimated.residual <= 1e-5 * c.skeleton.size
    assert estimated.iterations < from_rest.iterations


def test_bad_inputs(rng):
    c = load_shared("hand")
    from warpskin.playback import default_weights

    sk = ws.Skinner(c.mesh, default_weights(c), skeleton=c.skeleton, device="cpu")
    n = c.mesh.num_vertices
    with pytest.raises(ValueError, match=r"target_vertices: expected \(n, 3\)"):
        fit_pose(sk, np.zeros((n - 1, 3)))
    bad = c.mesh.vertices.copy()
    bad[7, 1] = np.nan
    with pytest.raises(ValueError, match=r"NaN or infinite value at \(0, 7, 1\)"):
        fit_pose(sk, bad)
    with pytest.raises(ValueError, match="zero length"):
        fit_pose(sk, c.mesh.vertices, init=np.zeros((c.skeleton.num_bones, 4)))
    with pytest.raises(ValueError, match="init must be None, 'rest' or rotations"):
        fit_pose(sk, c.mesh.vertices, init="zero")
    with pytest.raises(ValueError, match="method must be one of"):
        fit_pose(sk, c.mesh.vertices, method="faces")
    no_skeleton = ws.Skinner(c.mesh, default_weights(c), device="cpu")
    with pytest.raises(ValueError, match="needs the Skinner's skeleton"):
        fit_pose(no_skeleton, c.mesh.vertices)


@pytest.mark.parametrize("name", ["Fox.glb", "Soldier.glb"])
def test_gltf_rig_frame_recovered(device, name):
    """A frame of a glTF character's own animation (LBS with the file's weights), fitted
    from the bind pose through the course skeleton model of its joints."""
    from conftest import SHARED_DATA

    path = SHARED_DATA / "gltf" / name
    if not path.is_file():
        pytest.skip(f"{path} is absent")
    c = ws.load_character(path)
    target = ws.animate(c, method="lbs", times=[0.7], device=device)[0]
    sk = ws.Skinner(c.mesh, c.weights, skeleton=c.skeleton, device=device)
    fit = fit_pose(sk, target, iterations=100)
    assert fit.residual <= 1e-5 * c.skeleton.size
    fitted = sk.lbs(*ws.forward_kinematics(c.skeleton, fit.rotations, fit.root_position, root_motion="root_head"))[0]
    assert np.abs(fitted - target).max() <= 1e-4 * c.skeleton.size


def test_a_fit_that_ends_far_from_its_target_warns():
    """A target no pose reaches (the rest mesh stretched to twice its size) ends far from it,
    and fit_pose says so instead of returning quietly."""
    c = ws.demo_character()
    with pytest.warns(UserWarning, match="stopped at an RMS distance of"):
        fit = ws.fit_pose(c, c.mesh.vertices * 2.0, method="lbs", iterations=10, device="cpu")
    assert fit.residual > 0.01 * c.skeleton.size
