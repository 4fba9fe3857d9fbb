"""LBS, DQS and their batched kernels (warpskin.skinning, kernels/skinning.py and
kernels/packed.py) against dense references written here (numpy, scipy Rotation)."""

import importlib.util
import warnings
from pathlib import Path

import numpy as np
import pytest
from conftest import load_shared, random_quaternions
from scipy.spatial.transform import Rotation

from warpskin import Mesh, Skinner, demo_character, forward_kinematics, harmonic_weights
from warpskin.weights import prune_influences


def random_rig(rng, n=300, K=6, L=3, spread=1.0):
    V = rng.normal(size=(n, 3))
    W = rng.dirichlet(np.ones(K) * 0.5, size=n)
    q = random_quaternions(rng, (L, K))
    q[rng.uniform(size=(L, K)) < 0.5] *= -1
    t = rng.normal(size=(L, K, 3)) * spread
    return V, W, q, t


def dense_lbs(V, W, q, t):
    R = Rotation.from_quat(q.reshape(-1, 4)).as_matrix().reshape(q.shape[:-1] + (3, 3))
    per_bone = np.einsum("lkij,nj->lnki", R, V) + t[:, None]
    return np.einsum("nk,lnki->lni", W, per_bone)


def dense_dqs(V, W, q, t, check=True):
    """Per vertex: dual quaternions of the bones, sign-aligned to the heaviest, blended."""

    def qmul(a, b):
        return np.concatenate(
            [
                a[..., 3:] * b[..., :3] + b[..., 3:] * a[..., :3] + np.cross(a[..., :3], b[..., :3]),
                a[..., 3:] * b[..., 3:] - np.sum(a[..., :3] * b[..., :3], -1, keepdims=True),
            ],
            -1,
        )

    L, K = q.shape[:2]
    out = np.zeros((L, len(V), 3))
    for l in range(L):
        real = q[l]
        dual = 0.5 * qmul(np.concatenate([t[l], np.zeros((K, 1))], 1), real)
        pivot = W.argmax(1)
        sign = np.sign(real @ real.T)[pivot] if check else np.ones((len(V), K))
        sign[sign == 0] = 1
        a = (W * sign) @ real
        b = (W * sign) @ dual
        na = np.linalg.norm(a, axis=1, keepdims=True)
        rot = Rotation.from_quat(a / na)
        trans = 2 * qmul(b, a * [-1, -1, -1, 1])[:, :3] / na**2
        out[l] = rot.apply(V) + trans
    return out


def mesh_of(V):
    return Mesh(V, np.array([[0, 1, 2]]))


def test_lbs_dense_and_pruned(device, rng):
    V, W, q, t = random_rig(rng)
    dense = Skinner(mesh_of(V), W, max_influences=None, device=device).lbs(q, t)
    np.testing.assert_allclose(dense, dense_lbs(V, W, q, t), atol=1e-5 * (1 + np.abs(V).max()))
    ids, w = prune_influences(W, 3)
    Wp = np.zeros_like(W)
    np.put_along_axis(Wp, ids.astype(int), w.astype(float), axis=1)
    pruned = Skinner(mesh_of(V), W, max_influences=3, device=device).lbs(q, t)
    np.testing.assert_allclose(pruned, dense_lbs(V, Wp, q, t), atol=1e-5 * (1 + np.abs(V).max()))


@pytest.mark.parametrize("method", ["lbs", "dqs"])
def test_four_influences_over_many_frames_against_dense(device, rng, method):
    """The batched 4-influence path (frame tiles; 11 frames, not a multiple of the
    tile) against the dense reference with the same pruned weights."""
    V, W, q, t = random_rig(rng, n=500, K=7, L=11)
    ids, w = prune_influences(W, 4)
    Wp = np.zeros_like(W)
    np.put_along_axis(Wp, ids.astype(int), w.astype(float), axis=1)
    skinner = Skinner(mesh_of(V), W, max_influences=4, device=device)
    out = skinner.lbs(q, t) if method == "lbs" else skinner.dqs(q, t)
    reference = dense_lbs(V, Wp, q, t) if method == "lbs" else dense_dqs(V, Wp, q, t)
    np.testing.assert_allclose(out, reference, atol=2e-5 * (1 + np.abs(V).max()))


def test_lbs_normals(device, rng):
    c = demo_character(segments=10, rings=12)
    W = harmonic_weights(c.mesh, c.handles, num_bones=3)
    R, t = forward_kinematics(c.skeleton, c.animation.rotations[[0, 30]], device=device)
    pos, nrm = Skinner(c.mesh, W, device=device).lbs(R, t, normals=True)
    from warpskin.mesh import vertex_normals

    np.testing.assert_allclose(nrm[0], vertex_normals(c.mesh.vertices, c.mesh.faces), atol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(nrm, axis=-1), 1, atol=1e-5)
    # the skinned normal follows the bone of a fully owned vertex
    owned = np.flatnonzero(W[:, 2] == 1)
    rotated = Rotation.from_quat(R[1, 2]).apply(vertex_normals(c.mesh.vertices, c.mesh.faces)[owned])
    np.testing.assert_allclose(nrm[1, owned], rotated, atol=1e-5)


@pytest.mark.parametrize("check", [True, False])
@pytest.mark.parametrize("num_bones", [4, 6])  # 4: the unrolled kernel on a GPU; 6: the general loop
def test_dqs_against_dense(device, rng, check, num_bones):
    V, W, q, t = random_rig(rng, K=num_bones)
    out = Skinner(mesh_of(V), W, max_influences=None, device=device).dqs(q, t, hemisphere_check=check)
    np.testing.assert_allclose(out, dense_dqs(V, W, q, t, check), atol=2e-5 * (1 + np.abs(V).max()))


@pytest.mark.parametrize("check", [1, 0])
def test_unrolled_dqs_kernel_matches_the_loop(device, rng, check):
    """The 4-influence DQS kernel of one frame (the GPU's default; its influences in
    registers, the blend in another order than the loop's) against the general loop,
    launched directly on every device, so the CPU-only CI runs it too."""
    import warp as wp

    from warpskin.kernels import skinning as ks

    V, W, q, t = random_rig(rng, K=7)
    sk = Skinner(mesh_of(V), W, max_influences=4, device=device)
    pose = sk.pose(q, t)
    outs = []
    for kernel in (ks.skin_dqs, ks.skin_dqs4):
        out = wp.empty(pose.num_frames * len(V), dtype=wp.vec3, device=device)
        wp.launch(
            kernel, out.shape[0], [*sk.device_arrays(), pose.dual_real, pose.dual_dual, check, 1, 0, out], device=device
        )
        outs.append(out.numpy())
    # float32 rounding scales with the output: without the check, a blend whose rotations
    # nearly cancel lands far from the rest points (the case the check exists for), so
    # there the tolerance is taken from the output's size, with the check from the rest points'
    size = np.abs(V).max() if check else np.abs(outs[0]).max()
    np.testing.assert_allclose(outs[1], outs[0], atol=1e-6 * (1 + size))
    # and the Skinner's own choice matches the loop too
    np.testing.assert_allclose(
        sk.dqs(q, t, hemisphere_check=bool(check)).reshape(-1, 3), outs[0], atol=1e-5 * (1 + np.abs(V).max())
    )


def test_dqs_sign_invariance_and_special_cases(device, rng):
    V, W, q, t = random_rig(rng)
    sk = Skinner(mesh_of(V), W, max_influences=None, device=device)
    flipped = q * np.where(rng.uniform(size=q.shape[:2] + (1,)) < 0.5, -1, 1)
    np.testing.assert_allclose(sk.dqs(flipped, t), sk.dqs(q, t), atol=1e-5)
    # one rigid motion for every bone: exact rigid motion, for LBS and DQS
    one_q = np.repeat(q[:, :1], q.shape[1], axis=1)
    one_t = np.repeat(t[:, :1], q.shape[1], axis=1)
    rigid = Rotation.from_quat(q[0, 0]).apply(V) + t[0, 0]
    np.testing.assert_allclose(sk.dqs(one_q, one_t)[0], rigid, atol=1e-5)
    np.testing.assert_allclose(sk.lbs(one_q, one_t)[0], rigid, atol=1e-5)
    # equal rotations, different translations: DQS equals LBS
    np.testing.assert_allclose(sk.dqs(one_q, t), sk.lbs(one_q, t), atol=1e-5)


def edge_distortion(V0, V, F):
    """Mean |log(edge length / rest edge length)| over all edges."""
    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    r = np.linalg.norm(V[e[:, 0]] - V[e[:, 1]], axis=1) / np.linalg.norm(V0[e[:, 0]] - V0[e[:, 1]], axis=1)
    return np.abs(np.log(r)).mean()


def cylinder_fold(device):
    c = load_shared("cylinder")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        W = harmonic_weights(c.mesh, c.handles, num_bones=2)
    R, t = forward_kinematics(c.skeleton, c.animation.rotations, c.animation.root_positions, device=device)
    return c, Skinner(c.mesh, W, skeleton=c.skeleton, device=device), R[1:], t[1:]


def testcylinder_fold_hemisphere_check(device):
    """Frame 1 folds bone 1 by ~170 degrees with w < 0: without the check the joint
    takes the 190-degree way round; measured as edge-length distortion."""
    c, sk, R, t = cylinder_fold(device)
    V0, F = c.mesh.vertices, c.mesh.faces
    good, bad = sk.dqs(R, t)[0], sk.dqs(R, t, hemisphere_check=False)[0]
    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    rest = np.linalg.norm(V0[e[:, 0]] - V0[e[:, 1]], axis=1)
    p99 = [
        np.quantile(np.abs(np.log(np.linalg.norm(V[e[:, 0]] - V[e[:, 1]], axis=1) / rest)), 0.99) for V in (good, bad)
    ]
    moved = np.abs(good - bad).max() / c.mesh.size
    print(
        f"cylinder fold: p99 |log edge ratio| with check {p99[0]:.3f}, without {p99[1]:.3f}; joint moved "
        f"{moved:.3f} of the size"
    )
    assert p99[1] > 1.1 * p99[0] and moved > 0.02


def test_hemisphere_check_on_a_sign_flip(device):
    """The demo arm with bone 1's quaternion negated (same rotation): with the check
    nothing changes; without it the joint's blend nearly cancels and collapses."""
    c = demo_character(segments=16, rings=30)
    W = harmonic_weights(c.mesh, c.handles, num_bones=3)
    R, t = forward_kinematics(c.skeleton, c.animation.rotations[[15]], device=device)
    flipped = R.copy()
    flipped[:, 1] *= -1
    sk = Skinner(c.mesh, W, device=device)
    np.testing.assert_allclose(sk.dqs(flipped, t), sk.dqs(R, t), atol=1e-5)
    good = edge_distortion(c.mesh.vertices, sk.dqs(flipped, t)[0], c.mesh.faces)
    bad = edge_distortion(c.mesh.vertices, sk.dqs(flipped, t, hemisphere_check=False)[0], c.mesh.faces)
    print(f"sign flip: mean |log edge ratio| with check {good:.4f}, without {bad:.4f}")
    assert bad > 1.3 * good


def testcylinder_fold_faces_connected_fewest_flips(device):
    """Per-face blending + stitching at the 170-degree fold: less edge distortion
    than LBS, and fewer faces flipped than LBS or DQS, all in the joint band.
    (With both roots' handles anchored, the inner side of so tight a fold
    cannot avoid some flips: measured 44 of 19994 faces, LBS 67, DQS 225.)"""
    from warpskin.mesh import face_normals_and_areas

    c, sk, R, t = cylinder_fold(device)
    V0, F = c.mesh.vertices, c.mesh.faces
    expected = Rotation.from_quat(sk.face_rotations(R)[0]).apply(face_normals_and_areas(V0, F)[0])

    def flips(V):
        return np.sum(face_normals_and_areas(V, F)[0] * expected, axis=1) < 0

    posed = sk.faces(R, t)[0]
    face_flips = flips(posed)
    counts = {"face": face_flips.sum(), "lbs": flips(sk.lbs(R, t)[0]).sum(), "dqs": flips(sk.dqs(R, t)[0]).sum()}
    print("cylinder fold flipped faces:", counts)
    assert counts["face"] < counts["lbs"] and counts["face"] < counts["dqs"]
    assert face_flips.mean() < 0.005
    band = c.handles[F[face_flips]] < 0
    assert np.all(band.any(axis=1)), "flips touch only the free joint band"
    assert edge_distortion(V0, posed, F) < edge_distortion(V0, sk.lbs(R, t)[0], F)


def test_skinner_errors(rng):
    V, W, q, t = random_rig(rng, n=10, K=3)
    with pytest.raises(ValueError, match=r"expected \(10, K\)"):
        Skinner(mesh_of(V), W[:5])
    sk = Skinner(mesh_of(V), W)
    with pytest.raises(ValueError, match="have 2 bones, the weights 3"):
        sk.lbs(q[:, :2], t[:, :2])
    bad = q.copy()
    bad[0, 1] = 0
    with pytest.raises(ValueError, match=r"bone rotation \(0, 1\) has zero length"):
        sk.dqs(bad, t)
    with pytest.raises(ValueError, match="needs the skeleton"):
        sk.faces(q, t)


def kernel_inputs(device, rng, V, influences, q, t, per_frame_rest):
    """What a kernel test launches on: the Skinner's pose and device arrays for rest
    points V (n, 3) and influences (ids, weights (n, k), K), the rest points one per
    frame (perturbed) or shared, and dense(reference, **kw): the reference's (L, n, 3)
    on those same rest shapes. Returns (pose, rest, bone_ids, weights, dense)."""
    import warp as wp

    from warpskin import device as dev

    ids, w, K = influences
    L = len(q)
    Wk = np.zeros((len(V), K))
    np.put_along_axis(Wk, ids, w, axis=1)
    sk = Skinner(mesh_of(V), None, influences=influences, device=device)
    pose = sk.pose(q, t)
    shared_rest, bone_ids, weights = sk.device_arrays()
    rest_frames = V[None] + rng.normal(size=(L,) + V.shape) * 0.1 if per_frame_rest else np.repeat(V[None], L, 0)
    rest = dev.to_warp(rest_frames.reshape(-1, 3), wp.vec3, device=device) if per_frame_rest else shared_rest

    def dense(reference, **kw):
        return np.concatenate([reference(rest_frames[f], Wk, q[f : f + 1], t[f : f + 1], **kw) for f in range(L)])

    return pose, rest, bone_ids, weights, dense


@pytest.mark.parametrize("per_frame_rest", [False, True])
def test_every_variant_of_each_factory_against_dense(device, rng, per_frame_rest):
    """Every kernel kernels/skinning.py's factories build (LBS: frame loop or not, 4 or k
    influences, affine or rigid rows; DQS: frame loop or not, 4 or k, with and without the
    hemisphere check; LBS with normals), launched directly on this device against the dense
    references, with frame counts that are not a multiple of the tile, k = 3, 4 and 6, one
    rest shape per frame, and the tiled variants into a strided output array."""
    import warp as wp

    from warpskin import device as dev
    from warpskin.kernels import skinning as ks

    L, n, K = 11, 257, 7
    for k in (3, 4, 6):
        V, W, q, t = random_rig(rng, n=n, K=K, L=L)
        ids, w = prune_influences(W, k)
        pose, rest, bone_ids, weights, dense = kernel_inputs(device, rng, V, (ids, w, K), q, t, per_frame_rest)
        expected = {"lbs": dense(dense_lbs), "dqs": dense(dense_dqs), "dqs0": dense(dense_dqs, check=False)}
        tolerance = 2e-5 * (1 + np.abs(V).max())
        checked = []
        cases = [
            (kernel, "lbs", [pose.rigid_rows if rigid else pose.lbs_rows])
            for (_, four, rigid), kernel in ks.LBS_KERNELS.items()
            if four == (k == 4)
        ]
        cases += [
            (kernel, "dqs", [pose.dual_real, pose.dual_dual, 1])
            for (_, four), kernel in ks.DQS_KERNELS.items()
            if four == (k == 4)
        ]
        cases += [
            (kernel, "dqs0", [pose.dual_real, pose.dual_dual, 0])
            for (_, four), kernel in ks.DQS_KERNELS.items()
            if four == (k == 4)
        ]
        for kernel, method, bones in cases:
            for T in (1, 3, 16):
                out = wp.zeros(L * n, dtype=wp.vec3, device=device)
                tiled = "_tiled" in kernel.key
                count = -(-L // T) * n if tiled else L * n
                dev.launch(kernel, count, [rest, bone_ids, weights, *bones, T if tiled else 1], [out], device=device)
                got = out.numpy().reshape(L, n, 3)
                np.testing.assert_allclose(got, expected[method], atol=tolerance, err_msg=f"{kernel.key} T={T}")
                checked.append(kernel.key)
                if tiled and T == 3:  # a strided output (kernels/stores.py) fills its slots, not the gaps
                    both = wp.full(2 * L * n, wp.vec3(np.nan), dtype=wp.vec3, device=device)
                    dev.launch(kernel, count, [rest, bone_ids, weights, *bones, T], [both[1::2]], device=device)
                    both = both.numpy().reshape(L, n, 2, 3)
                    np.testing.assert_allclose(both[:, :, 1], expected[method], atol=tolerance, err_msg=kernel.key)
                    assert np.isnan(both[:, :, 0]).all(), kernel.key
                if not tiled:
                    break
        # every variant but those of the other influence count ran
        assert {key for key in checked} == {
            kernel.key
            for kernel in [*ks.LBS_KERNELS.values(), *ks.DQS_KERNELS.values()]
            if kernel.key.endswith("4") == (k == 4)
        }
        # LBS with normals: positions against dense, normals against the blended linear part
        normals = rng.normal(size=(n, 3))
        R = Rotation.from_quat(q.reshape(-1, 4)).as_matrix().reshape(L, K, 3, 3)
        Wk = np.zeros_like(W)
        np.put_along_axis(Wk, ids, w, axis=1)
        blended = np.einsum("nk,lkij->lnij", Wk, R)
        expected_normals = np.einsum("lnij,nj->lni", blended, normals)
        expected_normals /= np.linalg.norm(expected_normals, axis=-1, keepdims=True)
        for frames_loop, kernel in ks.LBS_NORMALS_KERNELS.items():
            T = 3 if frames_loop else 1
            outs = [wp.zeros(L * n, dtype=wp.vec3, device=device) for _ in range(2)]
            inputs = [rest, dev.to_warp(normals, wp.vec3, device=device), bone_ids, weights, pose.lbs_rows, T]
            dev.launch(kernel, -(-L // T) * n, inputs, outs, device=device)
            np.testing.assert_allclose(outs[0].numpy().reshape(L, n, 3), expected["lbs"], atol=tolerance)
            np.testing.assert_allclose(outs[1].numpy().reshape(L, n, 3), expected_normals, atol=2e-5)


def packed_kernel_case(device, rng, V, ids, w, q, t, per_frame_rest):
    """What kernels/packed.py's kernels read for influences ids, w (n, 4) over K = q.shape[1]
    bones, and what dense LBS/DQS compare them with: (pose, rest, bone_ids, weights, rows,
    rest_frames, W). rest: the Skinner's (n,) rest points, or with per_frame_rest one
    perturbed rest shape per frame (L*n,); rest_frames (L, n, 3) the same on the host;
    rows (L, 3K) vec4 from pack_lbs_rows; W (n, K) the dense weights."""
    import warp as wp

    from warpskin import device as dev

    (L, K), n = q.shape[:2], len(V)
    W = np.zeros((n, K))
    np.put_along_axis(W, ids, w, axis=1)
    sk = Skinner(mesh_of(V), None, influences=(ids.astype(np.int32), w.astype(np.float32), K), device=device)
    pose = sk.pose(q, t)
    shared_rest, bone_ids, weights = sk.device_arrays()
    rest_frames = V[None] + rng.normal(size=(L, n, 3)) * 0.1 if per_frame_rest else np.repeat(V[None], L, axis=0)
    rest = dev.to_warp(rest_frames.reshape(-1, 3), wp.vec3, device=device) if per_frame_rest else shared_rest
    return pose, rest, bone_ids, weights, pose.lbs_rows, rest_frames, W


@pytest.mark.parametrize("per_frame_rest", [False, True])
def test_packed_lbs_skips_zero_weight_slots(device, rng, per_frame_rest):
    """The 4-influence LBS variants (affine and rigid rows) load a vertex's bones only up
    to its last nonzero weight: against dense LBS on vertices using 1, 2, 3 or 4 slots (and a zero weight
    between two nonzero ones), over 11 frames. Every padding slot names a bone whose
    transform is NaN in every frame, so a zero-weight slot that were loaded (0 * NaN)
    would show as NaN; a zero weight between nonzero ones is loaded and names a finite bone.
    Every fifth vertex's weights sum to 0.7, not 1."""
    import warp as wp

    from warpskin import device as dev
    from warpskin.kernels import skinning as ks

    n, K, L = 203, 8, 11
    nan_bone = K - 1
    V = rng.normal(size=(n, 3))
    ids = np.array([rng.permutation(K - 1)[:4] for _ in range(n)])
    w = -np.sort(-rng.dirichlet(np.ones(4), size=n), axis=1)
    used = np.arange(n) % 4 + 1  # 1..4 slots
    for i in range(n):
        w[i, used[i] :] = 0
        ids[i, used[i] :] = nan_bone
        w[i] /= w[i].sum()
    gap = np.flatnonzero(used == 4)[::2]  # [w0, 0, w2, w3]: a zero weight before the last nonzero one
    w[gap, 1] = 0
    w[gap] /= w[gap].sum(1, keepdims=True)
    w[::5] *= 0.7  # weights that do not sum to 1: the rigid sum's (sum_j w_j) v term must follow them
    q = random_quaternions(rng, (L, K))
    t = rng.normal(size=(L, K, 3))
    # padding slots put weight 0 in W's column nan_bone
    pose, rest, bone_ids, weights, rows, rest_frames, W = packed_kernel_case(
        device, rng, V, ids, w, q, t, per_frame_rest
    )
    expected = np.concatenate([dense_lbs(rest_frames[f], W, q[f : f + 1], t[f : f + 1]) for f in range(L)])
    for kernel, rows, per_bone in ((ks.skin_lbs_tiled4, rows, 3), (ks.skin_lbs_tiled_rigid4, pose.rigid_rows, 2)):
        rows_host = rows.numpy().copy()
        rows_host[:, per_bone * nan_bone : per_bone * nan_bone + per_bone] = np.nan
        rows = wp.array(rows_host, dtype=wp.vec4, device=device)
        for T in (1, 3, 16):
            out = wp.zeros(L * n, dtype=wp.vec3, device=device)
            dev.launch(kernel, -(-L // T) * n, [rest, bone_ids, weights, rows, T], [out], device=device)
            np.testing.assert_allclose(
                out.numpy().reshape(L, n, 3), expected, atol=2e-5 * (1 + np.abs(V).max()), err_msg=kernel.key
            )


def test_packed_lbs_on_soldier_against_dense(device, rng):
    """Soldier's own influences (most vertices use fewer than 4 bones) through
    Skinner.lbs over 5 frames (the table's kernel) and through the 4-influence tiled LBS
    variants (affine and rigid rows) launched directly, against dense LBS of the file's weights."""
    import warp as wp
    from conftest import SHARED_DATA

    from warpskin import device as dev
    from warpskin.character import load_gltf_character
    from warpskin.kernels import skinning as ks

    path = SHARED_DATA / "gltf" / "Soldier.glb"
    if not path.is_file():
        pytest.skip(f"{path} not present")
    c = load_gltf_character(path)
    V, K, L = c.mesh.vertices, c.skeleton.num_bones, 5
    sk = Skinner(c.mesh, c.weights, max_influences=4, device=device)
    rest, ids, w = sk.device_arrays()
    slots_used = (w.numpy() != 0).sum(1)
    assert slots_used.mean() < 3.5  # the case this test is for: zero-weight slots
    W = np.zeros((len(V), K))
    np.put_along_axis(W, ids.numpy().astype(np.int64), w.numpy().astype(np.float64), axis=1)
    q = random_quaternions(rng, (L, K))
    t = rng.normal(size=(L, K, 3)) * c.mesh.size * 0.1
    expected = dense_lbs(V, W, q, t)
    tolerance = 2e-6 * (c.mesh.size + np.abs(V).max() + np.abs(t).max())
    np.testing.assert_allclose(sk.lbs(q, t), expected, atol=tolerance)
    pose = sk.pose(q, t)
    T = 3
    for kernel, rows in ((ks.skin_lbs_tiled4, pose.lbs_rows), (ks.skin_lbs_tiled_rigid4, pose.rigid_rows)):
        out = wp.zeros(L * len(V), dtype=wp.vec3, device=device)
        dev.launch(kernel, -(-L // T) * len(V), [rest, ids, w, rows, T], [out], device=device)
        np.testing.assert_allclose(out.numpy().reshape(L, -1, 3), expected, atol=tolerance, err_msg=kernel.key)


def bench_module(name):
    """bench/<name>.py, a research module: as installed (warpskin.bench), or from the
    source tree beside tests/ when it is imported without installing."""
    try:
        return importlib.import_module(f"warpskin.bench.{name}")
    except ModuleNotFoundError:
        spec = importlib.util.spec_from_file_location(
            name, Path(__file__).resolve().parent.parent / "bench" / f"{name}.py"
        )
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        return module


@pytest.mark.parametrize("per_frame_rest", [False, True])
def test_vertex_pair_kernels_against_dense(device, rng, per_frame_rest):
    """bench/pair_kernels.skin_*_pairs4 (two consecutive vertices a thread, a shared bone's
    rows loaded once) against the dense references, on an odd vertex count whose pairs
    share all four bones, the first two, or none, over 11 frames (not a multiple of T)."""
    import warp as wp

    from warpskin import device as dev

    pk = bench_module("pair_kernels")

    n, K, L = 257, 9, 11
    V = rng.normal(size=(n, 3))
    ids = np.array([rng.permutation(K)[:4] for _ in range(n)])
    for p in range(n // 2):
        shared = p % 3  # 0: all four bones, 1: the first two, 2: none
        if shared == 0:
            ids[2 * p + 1] = ids[2 * p]
        elif shared == 1:
            rest_of = [b for b in rng.permutation(K) if b not in ids[2 * p, :2]]
            ids[2 * p + 1] = [*ids[2 * p, :2], *rest_of[:2]]
    w = -np.sort(-rng.dirichlet(np.ones(4), size=n), axis=1)
    q = random_quaternions(rng, (L, K))
    q[rng.uniform(size=(L, K)) < 0.5] *= -1
    t = rng.normal(size=(L, K, 3))
    pose, rest, bone_ids, weights, rows, rest_frames, W = packed_kernel_case(
        device, rng, V, ids, w, q, t, per_frame_rest
    )
    expected_lbs = np.concatenate([dense_lbs(rest_frames[f], W, q[f : f + 1], t[f : f + 1]) for f in range(L)])
    expected_dqs = np.concatenate([dense_dqs(rest_frames[f], W, q[f : f + 1], t[f : f + 1]) for f in range(L)])
    for T in (1, 3, 16):
        threads = -(-L // T) * ((n + 1) // 2)
        out = wp.zeros(L * n, dtype=wp.vec3, device=device)
        dev.launch(pk.skin_lbs_pairs4, threads, [rest, bone_ids, weights, rows, T], [out], device=device)
        np.testing.assert_allclose(out.numpy().reshape(L, n, 3), expected_lbs, atol=2e-5 * (1 + np.abs(V).max()))
        out.zero_()
        dev.launch(
            pk.skin_dqs_pairs4,
            threads,
            [rest, bone_ids, weights, pose.dual_real, pose.dual_dual, 1, T],
            [out],
            device=device,
        )
        np.testing.assert_allclose(out.numpy().reshape(L, n, 3), expected_dqs, atol=2e-5 * (1 + np.abs(V).max()))


def test_chunked_cpu_launch_aligns_to_whole_frames(monkeypatch):
    """device.launch(align=n) splits a frames x n range only between frames, so kernels
    that add into per-frame sums (the fitting's normal equations) never share a frame
    across threads; the chunks cover the range once."""
    from types import SimpleNamespace

    from warpskin import device as dev

    kernel = SimpleNamespace(module=None)  # launches are recorded, not run
    calls = []
    monkeypatch.setattr(dev.wp, "load_module", lambda *args, **kwargs: None)
    monkeypatch.setattr(dev.wp, "launch", lambda kernel, dim, inputs, outputs, device: calls.append((inputs[-1], dim)))
    for count, align, threads in ((70, 7, 3), (7 * 1000, 1000, 2), (13, 13, 4), (100, 1, 3)):
        calls.clear()
        dev.launch(kernel, count, [], [], device="cpu", threads=threads, min_items=1, align=align)
        spans = sorted(calls)
        assert spans[0][0] == 0 and sum(d for _, d in spans) == count
        assert all(a + d == b for (a, d), (b, _) in zip(spans, spans[1:]))
        assert all(start % align == 0 for start, _ in spans)


def test_batched_lbs_reuses_its_rows_across_poses(device, rng):
    """Successive batched LBS calls of one frame count on one Skinner (the GPU path keeps its
    packed bone rows between them) each give their own pose's frames, against the dense
    reference, and so does a call of another frame count between them."""
    V, W, q, t = random_rig(rng, n=600, K=8, L=20)
    ids, w = prune_influences(W, 4)
    Wp = np.zeros_like(W)
    np.put_along_axis(Wp, ids.astype(int), w.astype(float), axis=1)
    skinner = Skinner(mesh_of(V), W, max_influences=4, device=device)
    tolerance = 2e-5 * (1 + np.abs(V).max())
    for frames in (slice(0, 10), slice(10, 20), slice(0, 7), slice(3, 13)):
        out = skinner.lbs(q[frames], t[frames])
        np.testing.assert_allclose(out, dense_lbs(V, Wp, q[frames], t[frames]), atol=tolerance)
