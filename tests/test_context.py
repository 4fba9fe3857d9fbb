"""Context-aware deformation against a dense float64 reference written here
(numpy blends and inverses, scipy Rotation for pose distances and log/exp),
on random example shapes of the demo arm and on the shared context-aware character."""

import warnings

import numpy as np
import pytest
from conftest import load_shared, random_quaternions
from scipy.spatial.transform import Rotation

from warpskin import ContextDeformer, Example, Mesh, demo_character, forward_kinematics, harmonic_weights
from warpskin.context import deformation_gradients, polar_decomposition
from warpskin.pose_space import PoseSpaceWeights, pose_distance
from warpskin.weights import prune_influences


# ---------------------------------------------------------------- references
def reference_distance(a, b):
    """sqrt(sum_k angle(a_k^-1 b_k)^2) through scipy."""
    rel = Rotation.from_quat(a.reshape(-1, 4)).inv() * Rotation.from_quat(b.reshape(-1, 4))
    return np.sqrt(np.sum(rel.magnitude().reshape(a.shape[:-1]) ** 2, axis=-1))


def reference_pose_weights(example_poses, poses, phi, scale):
    J = len(example_poses)
    D = np.array([[reference_distance(example_poses[i], example_poses[j]) for j in range(J)] for i in range(J)])
    C = np.linalg.inv(phi(D / scale))
    d = np.array([[reference_distance(p, e) for e in example_poses] for p in poses])
    a = phi(d / scale) @ C
    return a / a.sum(axis=1, keepdims=True)


def dense_pruned(W, k=4):
    ids, w = prune_influences(W, k)
    Wp = np.zeros_like(W)
    np.put_along_axis(Wp, ids.astype(np.int64), w.astype(np.float64), axis=1)
    return Wp


def blended(Wp, R, t):
    """Per frame and vertex, the LBS 3x4 as (linear (L, n, 3, 3), offset (L, n, 3))."""
    return np.einsum("nk,lkij->lnij", Wp, R), np.einsum("nk,lkd->lnd", Wp, t)


def reference_vertex_context(V0, Wp, skeleton, examples, poses, phi, scale):
    E = np.stack([e.rotations for e in examples])
    Rq, t = forward_kinematics(skeleton, E)
    M, o = blended(Wp, Rotation.from_quat(Rq.reshape(-1, 4)).as_matrix().reshape(Rq.shape[:2] + (3, 3)), t)
    Vj = np.stack([e.mesh.vertices for e in examples])
    d = np.einsum("jnab,jnb->jna", np.linalg.inv(M), Vj - o) - V0
    a = reference_pose_weights(E, poses, phi, scale)
    Rq, t = forward_kinematics(skeleton, poses)
    M, o = blended(Wp, Rotation.from_quat(Rq.reshape(-1, 4)).as_matrix().reshape(Rq.shape[:2] + (3, 3)), t)
    corrected = V0 + np.einsum("lj,jnd->lnd", a, d)
    return np.einsum("lnab,lnb->lna", M, corrected) + o


def random_pose(rng, K, max_angle=1.2):
    axes = rng.normal(size=(K, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    return Rotation.from_rotvec(axes * rng.uniform(0, max_angle, size=(K, 1))).as_quat()


def arm_with_examples(rng, J=3, bump=0.05):
    """The demo arm with J examples: LBS at random poses plus a smooth bulge."""
    c = demo_character(segments=12, rings=20)
    W = harmonic_weights(c.mesh, c.handles, num_bones=3)
    poses = np.stack([random_pose(rng, 3) for _ in range(J)])
    poses[rng.uniform(size=poses.shape[:2]) < 0.5] *= -1  # q and -q mixed, as in real files
    R, t = forward_kinematics(c.skeleton, poses)
    from warpskin import Skinner

    shapes = Skinner(c.mesh, W, max_influences=None).lbs(R, t)
    x = c.mesh.vertices[:, 0]
    examples = []
    for j in range(J):
        phase = rng.uniform(0, 2 * np.pi)
        bulge = bump * np.sin(2 * x + phase)[:, None] * rng.normal(size=3)
        examples.append(Example(Mesh(shapes[j] + bulge, c.mesh.faces), poses[j], name=f"eg{j}"))
    return c, W, examples


IMQ = lambda r: 1 / np.sqrt(1 + r**2)  # noqa: E731
GAUSS = lambda r: np.exp(-(r**2))  # noqa: E731


# ---------------------------------------------------------------- pose space
def test_pose_distance_against_scipy_and_sign(rng):
    a, b = random_quaternions(rng, (50, 7)), random_quaternions(rng, (50, 7))
    np.testing.assert_allclose(pose_distance(a, b), reference_distance(a, b), atol=1e-9)
    flips = np.where(rng.uniform(size=(50, 7, 1)) < 0.5, -1, 1)
    np.testing.assert_allclose(pose_distance(a * flips, b), pose_distance(a, b), atol=1e-12)
    tiny = Rotation.from_rotvec(rng.normal(size=(50, 7, 3)).reshape(-1, 3) * 1e-7).as_quat().reshape(50, 7, 4)
    close = (Rotation.from_quat(a.reshape(-1, 4)) * Rotation.from_quat(tiny.reshape(-1, 4))).as_quat().reshape(a.shape)
    np.testing.assert_allclose(pose_distance(a, close), reference_distance(a, close), rtol=1e-6)


@pytest.mark.parametrize("kernel,phi", [("inverse_multiquadric", IMQ), ("gaussian", GAUSS)])
def test_pose_weights_interpolate_and_sum_to_one(rng, kernel, phi):
    E = random_quaternions(rng, (5, 6))
    pw = PoseSpaceWeights(E, kernel=kernel, scale=0.8)
    np.testing.assert_allclose(pw(E), np.eye(5), atol=1e-9)
    P = random_quaternions(rng, (20, 6))
    a = pw(P)
    np.testing.assert_allclose(a.sum(axis=1), 1, atol=1e-12)
    np.testing.assert_allclose(a, reference_pose_weights(E, P, phi, 0.8), atol=1e-9)
    np.testing.assert_allclose(pw(P * np.where(rng.uniform(size=(20, 6, 1)) < 0.5, -1, 1)), a, atol=1e-12)


def test_pose_weights_far_from_every_example_warn(rng):
    E = random_quaternions(rng, (3, 4))
    pw = PoseSpaceWeights(E, kernel="gaussian", scale=1e-3)
    far = (Rotation.from_rotvec([0.5, 0, 0]) * Rotation.from_quat(E[0])).as_quat()[None]  # 0.5 rad from E[0]
    with pytest.warns(UserWarning, match="too far from every example pose"):
        a = pw(far)
    np.testing.assert_array_equal(a, 0)


def test_pose_weights_bad_input(rng):
    E = random_quaternions(rng, (3, 4))
    with pytest.raises(ValueError, match="ex1 and ex2 have the same pose"):
        PoseSpaceWeights(np.stack([E[0], E[1], -E[1]]), names=["ex0", "ex1", "ex2"])
    with pytest.raises(ValueError, match="kernel must be one of"):
        PoseSpaceWeights(E, kernel="cubic")
    with pytest.raises(ValueError, match=r"expected \(L, 4, 4\)"):
        PoseSpaceWeights(E)(random_quaternions(rng, (2, 5)))
    bad = E.copy()
    bad[1, 2] = 0
    with pytest.raises(ValueError, match="zero"):
        PoseSpaceWeights(bad)


# ---------------------------------------------------------------- per vertex
@pytest.mark.parametrize("frames", [1, 4, 19])
def test_vertex_context_against_reference(device, rng, frames):
    """One frame (one thread per vertex), one partial tile of frames, and 19 frames
    (two whole tiles of 8 and a partial one) against the float64 reference."""
    c, W, examples = arm_with_examples(rng)
    cd = ContextDeformer(c.mesh, W, c.skeleton, examples, device=device)
    poses = np.stack([random_pose(rng, 3) for _ in range(frames)])
    got = cd.deform(poses)
    want = reference_vertex_context(
        c.mesh.vertices, dense_pruned(W), c.skeleton, examples, poses, IMQ, cd.pose_weights.scale
    )
    err = np.abs(got - want).max() / c.mesh.size
    print(f"per-vertex context vs float64 reference: max error {err:.2e} of the mesh size")
    assert err < 1e-5


def test_vertex_context_reproduces_examples(device, rng):
    c, W, examples = arm_with_examples(rng)
    cd = ContextDeformer(c.mesh, W, c.skeleton, examples, device=device)
    got = cd.deform(np.stack([e.rotations for e in examples]))
    err = max(np.abs(got[j] - e.mesh.vertices).max() for j, e in enumerate(examples)) / c.mesh.size
    print(f"demo arm: reproduction error {err:.2e} of the mesh size")
    assert err < 1e-4


def test_vertex_context_reproduces_shared_examples(device):
    c = load_shared("context-aware")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # bones without handles
        W = harmonic_weights(c.mesh, c.handles, skeleton=c.skeleton)
    cd = ContextDeformer(c.mesh, W, c.skeleton, c.examples, device=device)
    got = cd.deform(np.stack([e.rotations for e in c.examples]))
    errors = [np.abs(got[j] - e.mesh.vertices).max() / c.mesh.size for j, e in enumerate(c.examples)]
    print("context-aware: per-vertex reproduction error (of the mesh size):", ", ".join(f"{e:.2e}" for e in errors))
    assert max(errors) < 1e-4
    a = cd.weights_for(c.animation.rotations)
    np.testing.assert_allclose(a.sum(axis=1), 1, atol=1e-9)


def test_small_pose_change_small_change(device, rng):
    c, W, examples = arm_with_examples(rng)
    cd = ContextDeformer(c.mesh, W, c.skeleton, examples, device=device)
    base = random_pose(rng, 3)
    axis = rng.normal(size=(3, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    change = []
    for eps in (1e-2, 1e-3):
        nudged = (Rotation.from_rotvec(axis * eps) * Rotation.from_quat(base)).as_quat()
        out = cd.deform(np.stack([base, nudged]))
        change.append(np.abs(out[1] - out[0]).max() / c.mesh.size)
    print(f"pose nudged by 1e-2 / 1e-3 rad: shape moves {change[0]:.2e} / {change[1]:.2e} of the mesh size")
    assert change[0] < 0.05 and change[1] < 0.25 * change[0]


def test_no_examples_and_lbs_examples_give_lbs(device, rng):
    from warpskin import Skinner

    c, W, _ = arm_with_examples(rng)
    poses = np.stack([random_pose(rng, 3) for _ in range(3)])
    lbs = Skinner(c.mesh, W, device=device).lbs(*forward_kinematics(c.skeleton, poses))
    np.testing.assert_allclose(ContextDeformer(c.mesh, W, c.skeleton, [], device=device).deform(poses), lbs, atol=1e-6)
    # examples that are themselves LBS shapes carry no correction
    ex_poses = np.stack([random_pose(rng, 3) for _ in range(3)])
    shapes = Skinner(c.mesh, W, device=device).lbs(*forward_kinematics(c.skeleton, ex_poses))
    examples = [Example(Mesh(shapes[j], c.mesh.faces), ex_poses[j]) for j in range(3)]
    cd = ContextDeformer(c.mesh, W, c.skeleton, examples, device=device)
    assert np.abs(cd.displacements).max() < 1e-5 * c.mesh.size
    np.testing.assert_allclose(cd.deform(poses), lbs, atol=1e-5 * c.mesh.size)


def test_include_rest_fades_to_rest(device, rng):
    c, W, examples = arm_with_examples(rng)
    cd = ContextDeformer(c.mesh, W, c.skeleton, examples, include_rest=True, device=device)
    assert cd.num_examples == len(examples) + 1
    identity = np.tile([0, 0, 0, 1.0], (3, 1))
    np.testing.assert_allclose(cd.deform(identity)[0], c.mesh.vertices, atol=1e-6)


def test_context_bad_input(rng):
    c, W, examples = arm_with_examples(rng)
    short = Example(Mesh(examples[0].mesh.vertices[:-2], c.mesh.faces[:-40]), examples[0].rotations, name="short")
    with pytest.raises(ValueError, match="short: an example must share the rest mesh's"):
        ContextDeformer(c.mesh, W, c.skeleton, [short])
    wrong = Example(examples[0].mesh, examples[0].rotations[:2], name="two-bones")
    with pytest.raises(ValueError, match=r"two-bones: expected a pose of \(3, 4\)"):
        ContextDeformer(c.mesh, W, c.skeleton, [wrong])
    spoiled = Mesh(examples[0].mesh.vertices.copy(), c.mesh.faces)
    spoiled.vertices[5] = np.nan  # arrays stay writable after the Mesh checked them
    with pytest.raises(ValueError, match="nan-shape: vertices contain NaN"):
        ContextDeformer(c.mesh, W, c.skeleton, [Example(spoiled, examples[0].rotations, name="nan-shape")])
    # bone 1 folded by 180 degrees: where bones 0 and 1 share a vertex half and half, 1/2 (R0 + R1) is singular
    folded = np.tile([0, 0, 0, 1.0], (3, 1))
    folded[1] = [0, 0, 1.0, 0]
    half = W.copy()
    half[7] = [0.5, 0.5, 0.0]
    with pytest.raises(
        ValueError, match=r"folded: the blended LBS transform is singular at 1 vertices \(first: vertex 7"
    ):
        ContextDeformer(c.mesh, half, c.skeleton, [Example(c.mesh, folded, name="folded")], max_influences=None)
    cd = ContextDeformer(c.mesh, W, c.skeleton, examples)
    with pytest.raises(ValueError, match="method must be"):
        cd.deform(examples[0].rotations, method="edge")


# ---------------------------------------------------------------- per face
def test_deformation_gradients_and_polar_factors(rng):
    V0 = rng.normal(size=(30, 3))
    F = rng.integers(0, 30, size=(40, 3))
    F = F[(F[:, 0] != F[:, 1]) & (F[:, 1] != F[:, 2]) & (F[:, 0] != F[:, 2])]
    A = rng.normal(size=(3, 3))
    D = deformation_gradients(V0, V0 @ A.T + 1.0, F)
    e1 = V0[F[:, 1]] - V0[F[:, 0]]
    np.testing.assert_allclose(np.einsum("fij,fj->fi", D, e1), e1 @ A.T, atol=1e-9)
    T = rng.normal(size=(200, 3, 3))
    Q, S = polar_decomposition(T)
    np.testing.assert_allclose(Q @ S, T, atol=1e-12)
    np.testing.assert_allclose(np.swapaxes(Q, 1, 2) @ Q, np.broadcast_to(np.eye(3), Q.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(Q), 1, atol=1e-12)
    np.testing.assert_allclose(S, np.swapaxes(S, 1, 2), atol=1e-12)


def reference_face_matrices(face_q, a, T, blend):
    R_f = Rotation.from_quat(face_q.reshape(-1, 4)).as_matrix().reshape(face_q.shape[:2] + (3, 3))
    if blend == "linear":
        return R_f @ np.einsum("lj,jfab->lfab", a, T)
    Q, S = polar_decomposition(T)
    logs = Rotation.from_matrix(Q.reshape(-1, 3, 3)).as_rotvec().reshape(T.shape[:2] + (3,))
    Qb = Rotation.from_rotvec(np.einsum("lj,jfd->lfd", a, logs).reshape(-1, 3)).as_matrix().reshape(R_f.shape)
    return R_f @ Qb @ np.einsum("lj,jfab->lfab", a, S)


def _face_setup(device, rng, J=3):
    import warp as wp

    c, W, examples = arm_with_examples(rng, J=J)
    cd = ContextDeformer(c.mesh, W, c.skeleton, examples, device=device)
    m, L = c.mesh.num_faces, 2
    face_q = random_quaternions(rng, (L, m))
    a = rng.dirichlet(np.ones(J), size=L)
    q_dev = wp.array(face_q.reshape(-1, 4).astype(np.float32), dtype=wp.quat, device=device)
    return cd, face_q, a, q_dev


@pytest.mark.parametrize("blend", ["linear", "polar"])
def test_face_blend_against_reference(device, rng, blend):
    cd, face_q, a, q_dev = _face_setup(device, rng)
    J, m = a.shape[1], face_q.shape[1]
    T = np.eye(3) + 0.4 * rng.normal(size=(J, m, 3, 3))
    got = cd.face_matrices_device(q_dev, a, face_blend=blend, gradients=T).numpy().reshape(face_q.shape[:2] + (3, 3))
    np.testing.assert_allclose(got, reference_face_matrices(face_q, a, T, blend), atol=2e-5)


def test_eq9_and_eq10_agree_without_rotation(device, rng):
    cd, face_q, a, q_dev = _face_setup(device, rng)
    J, m = a.shape[1], face_q.shape[1]
    B = 0.3 * rng.normal(size=(J, m, 3, 3))
    T = np.eye(3) + B @ np.swapaxes(B, -1, -2)  # symmetric positive definite: no rotation
    linear = cd.face_matrices_device(q_dev, a, face_blend="linear", gradients=T).numpy()
    polar = cd.face_matrices_device(q_dev, a, face_blend="polar", gradients=T).numpy()
    np.testing.assert_allclose(polar, linear, atol=2e-5)


def test_face_context_approaches_examples(device, rng):
    c, W, examples = arm_with_examples(rng)
    cd = ContextDeformer(c.mesh, W, c.skeleton, examples, device=device)
    poses = np.stack([e.rotations for e in examples])
    plain = cd.skinner.faces(*forward_kinematics(c.skeleton, poses))
    for blend in ("polar", "linear"):
        got = cd.deform(poses, method="face", face_blend=blend)
        err = (
            np.mean([np.linalg.norm(got[j] - e.mesh.vertices, axis=1).mean() for j, e in enumerate(examples)])
            / c.mesh.size
        )
        base = (
            np.mean([np.linalg.norm(plain[j] - e.mesh.vertices, axis=1).mean() for j, e in enumerate(examples)])
            / c.mesh.size
        )
        print(
            f"demo arm, per-face context ({blend}) at the example poses: mean error {err:.2e} of the size "
            f"(plain per-face {base:.2e})"
        )
        assert err < 0.25 * base


def test_face_context_shared(device):
    c = load_shared("context-aware")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        W = harmonic_weights(c.mesh, c.handles, skeleton=c.skeleton)
    cd = ContextDeformer(c.mesh, W, c.skeleton, c.examples, device=device)
    poses = np.stack([e.rotations for e in c.examples])
    got = cd.deform(poses, method="face")
    plain = cd.skinner.faces(*forward_kinematics(c.skeleton, poses))
    err = np.array([np.linalg.norm(got[j] - e.mesh.vertices, axis=1) for j, e in enumerate(c.examples)]) / c.mesh.size
    base = (
        np.array([np.linalg.norm(plain[j] - e.mesh.vertices, axis=1) for j, e in enumerate(c.examples)]) / c.mesh.size
    )
    print(
        f"context-aware, per-face context at the examples: mean {err.mean():.2e} max {err.max():.2e} of the size "
        f"(plain per-face mean {base.mean():.2e} max {base.max():.2e})"
    )
    assert err.mean() < 0.3 * base.mean() and err.max() < base.max()


def test_face_context_without_examples_is_per_face(device, rng):
    c, W, _ = arm_with_examples(rng)
    poses = np.stack([random_pose(rng, 3) for _ in range(2)])
    cd = ContextDeformer(c.mesh, W, c.skeleton, [], device=device)
    np.testing.assert_allclose(
        cd.deform(poses, method="face"), cd.skinner.faces(*forward_kinematics(c.skeleton, poses)), atol=1e-9
    )


def test_context_on_a_multi_piece_character(device, rng):
    from test_weights import multi_piece_character

    mesh, skeleton, handles, sphere = multi_piece_character()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        W = harmonic_weights(mesh, handles, skeleton=skeleton, unhandled="nearest")
    poses = np.stack([random_pose(rng, 3) for _ in range(2)])
    from warpskin import Skinner

    shapes = Skinner(mesh, W).lbs(*forward_kinematics(skeleton, poses))
    examples = [
        Example(Mesh(shapes[j] + 0.01 * rng.normal(size=shapes[j].shape), mesh.faces), poses[j], name=f"eg{j}")
        for j in range(2)
    ]
    cd = ContextDeformer(mesh, W, skeleton, examples, device=device)
    for method in ("vertex", "face"):
        out = cd.deform(np.stack([random_pose(rng, 3) for _ in range(2)]), method=method)
        assert np.all(np.isfinite(out))
    got = cd.deform(poses)
    np.testing.assert_allclose(got, np.stack([e.mesh.vertices for e in examples]), atol=1e-4 * mesh.size)


@pytest.mark.parametrize("engine", ["dense", "cholespy"])
def test_face_context_device_path_matches_host_path(device, rng, engine):
    """Context-aware per-face with a device engine (corrected anchors placed by a
    kernel, solve on the device) against the SuperLU engine (anchors in NumPy, host
    solve), at the examples' poses and at random ones; faces_device gives the same
    frames as a device array."""
    import importlib.util

    import warp as wp

    if engine == "cholespy" and importlib.util.find_spec("cholespy") is None:
        pytest.skip("cholespy is not installed")
    c, W, examples = arm_with_examples(rng)
    poses = np.concatenate(
        [np.stack([e.rotations for e in examples]), np.stack([random_pose(rng, 3) for _ in range(2)])]
    )
    got = {}
    for name in (engine, "superlu"):
        cd = ContextDeformer(c.mesh, W, c.skeleton, examples, device=device, stitch_engine=name)
        assert cd.skinner.face_blender.stitcher.engine == name
        got[name] = cd.deform(poses, method="face")
    np.testing.assert_allclose(got[engine], got["superlu"], atol=1e-5 * c.mesh.size)
    with pytest.raises(ValueError, match="device stitch engine"):
        cd.faces_device(None, None)
    cd = ContextDeformer(c.mesh, W, c.skeleton, examples, device=device, stitch_engine=engine)
    R, t = forward_kinematics(c.skeleton, poses)
    a = wp.array(cd.weights_for(poses).astype(np.float32), dtype=wp.float32, device=cd.device)
    on_device = cd.faces_device(cd.skinner.pose(R, t), a).numpy().reshape(len(poses), -1, 3)
    np.testing.assert_allclose(on_device, got["superlu"], atol=1e-5 * c.mesh.size)
