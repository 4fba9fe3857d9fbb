"""Per-face blending (warpskin.face_blending): face rotations against numpy.linalg.eigh,
the stitched frames against the dense least squares of test_stitching, the device
path against the host path, welded glTF meshes."""

import numpy as np
import pytest
from conftest import load_shared, random_quaternions
from scipy.spatial.transform import Rotation
from test_skinning import dense_dqs
from test_stitching import DEVICE_ENGINES, dense_stitch

from warpskin import Mesh, Skinner, demo_character, forward_kinematics, harmonic_weights
from warpskin.weights import face_weights


def test_face_rotations_against_eigh(device, rng):
    m, K = 400, 5
    V = rng.normal(size=(m * 3, 3))
    F = np.arange(m * 3).reshape(m, 3)
    W = rng.dirichlet(np.ones(K) * 0.3, size=m * 3)
    q = random_quaternions(rng, (2, K))
    # near-ties: frame 1 uses two bones almost opposite on S^3 with equal weights
    q[1, 1] = q[1, 0] + 1e-3 * rng.normal(size=4)
    q[1, 1] /= np.linalg.norm(q[1, 1])
    sk = Skinner(Mesh(V, F), W, max_influences=None, device=device)
    got = sk.face_rotations(q)
    H = face_weights(F, W)
    for l in range(2):
        M = np.einsum("fk,ki,kj->fij", H, q[l], q[l])
        vals, vecs = np.linalg.eigh(M)
        rayleigh = np.einsum("fi,fij,fj->f", got[l], M, got[l])
        print(f"frame {l}: max |lambda_max - q^T M q| = {np.abs(rayleigh - vals[:, -1]).max():.2e}")
        np.testing.assert_allclose(rayleigh, vals[:, -1], atol=2e-6)
        gap = vals[:, -1] - vals[:, -2]
        well = gap > 1e-2
        np.testing.assert_allclose(np.abs(np.sum(got[l][well] * vecs[well, :, -1], -1)), 1, atol=1e-4)
    flipped = q * np.where(rng.uniform(size=(2, K, 1)) < 0.5, -1, 1)
    again = sk.face_rotations(flipped)
    np.testing.assert_allclose(np.abs(np.sum(again * got, -1)), 1, atol=1e-5)


def test_face_rotations_gap_sweep(device, rng):
    """Two orthogonal quaternions weighted (1+g)/2 and (1-g)/2 plus a light third bone:
    eigenvalue gaps from 0.3 down to 1e-7, where a fixed number of power steps fails."""
    gaps = np.logspace(-0.5, -7, 200)
    m = len(gaps)
    V = rng.normal(size=(3 * m, 3))
    F = np.arange(3 * m).reshape(m, 3)
    a, b, c = random_quaternions(rng, (3,))
    b = b - (b @ a) * a
    b /= np.linalg.norm(b)
    q = np.stack([a, b, c])[None]
    light = 1e-3
    face_h = np.stack([(1 + gaps) / 2, (1 - gaps) / 2, np.full(m, light)], 1)
    face_h[:, :2] *= 1 - light
    W = np.repeat(face_h, 3, axis=0)  # every corner carries its face's weights
    got = Skinner(Mesh(V, F), W, max_influences=None, device=device).face_rotations(q)[0]
    M = np.einsum("fk,ki,kj->fij", face_h, q[0], q[0])
    top = np.linalg.eigvalsh(M)[:, -1]
    rayleigh = np.einsum("fi,fij,fj->f", got, M, got)
    print(f"gap sweep: max |lambda_max - q^T M q| = {np.abs(rayleigh - top).max():.2e}")
    np.testing.assert_allclose(rayleigh, top, atol=1e-6)


def test_face_rotations_exact_ties(device):
    V = np.eye(3)
    q = np.array([[[0, 0, 0, 1.0], [1.0, 0, 0, 0]]])  # 180 degrees apart: a 2-D top eigenspace
    W = np.full((3, 2), 0.5)
    got = Skinner(Mesh(V, [[0, 1, 2]]), W, device=device).face_rotations(q)
    M = 0.5 * np.outer(q[0, 0], q[0, 0]) + 0.5 * np.outer(q[0, 1], q[0, 1])
    np.testing.assert_allclose(got[0, 0] @ M @ got[0, 0], 0.5, atol=1e-6)


def test_faces_rigid_motion_and_identity(device, rng):
    c = demo_character(segments=12, rings=16)
    W = harmonic_weights(c.mesh, c.handles, num_bones=3)
    sk = Skinner(c.mesh, W, skeleton=c.skeleton, device=device)
    q = np.repeat(random_quaternions(rng, (1, 1)), 3, axis=1)
    t = np.repeat(rng.normal(size=(1, 1, 3)), 3, axis=1)
    rigid = Rotation.from_quat(q[0, 0]).apply(c.mesh.vertices) + t[0, 0]
    np.testing.assert_allclose(sk.faces(q, t)[0], rigid, atol=1e-6 * c.mesh.size * 10)
    err = np.abs(sk.faces(q, t)[0] - rigid).max() / c.mesh.size
    print(f"per-face rigid motion error: {err:.2e} of the mesh size")
    assert err < 1e-6


@pytest.mark.parametrize("screening", [0.0, 0.3])
def test_screened_per_face_against_dense_least_squares(device, rng, screening):
    """Skinner.faces with screening: the dense least squares of the stitch plus each
    vertex pulled toward its DQS position (dense reference) with mu_i K_ii, mu_i =
    screening * clip(2 w_max - 1, 0, 1); screening 0 is the plain stitch."""
    c = demo_character(segments=8, rings=30)
    W = harmonic_weights(c.mesh, c.handles, num_bones=3)
    assert np.sum((W.max(axis=1) < 1) & (W.max(axis=1) > 0.55)) >= 30  # free vertices that feel the pull
    q = random_quaternions(rng, (1, 3)) * 0.3 + np.array([0, 0, 0, 1.0])
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    t = rng.normal(size=(1, 3, 3)) * 0.05
    sk = Skinner(c.mesh, W, skeleton=c.skeleton, max_influences=None, device=device, screening=screening)
    got = sk.faces(q, t)[0]
    mu = screening * np.clip(2 * W.max(axis=1) - 1, 0, 1)
    targets = dense_dqs(c.mesh.vertices, W, q, t)[0]
    ref = dense_stitch(
        c.mesh,
        sk.face_rotations(q)[0],
        sk.face_blender.anchors,
        sk.face_blender.anchor_positions(sk.pose(q, t))[0],
        screening=mu if screening else None,
        targets=targets,
    )
    np.testing.assert_allclose(got, ref, atol=1e-5 * c.mesh.size)
    if screening:
        plain = Skinner(c.mesh, W, skeleton=c.skeleton, max_influences=None, device=device, screening=0.0).faces(q, t)[
            0
        ]
        assert np.linalg.norm(got - targets, axis=1).mean() < np.linalg.norm(plain - targets, axis=1).mean()


def test_per_face_welds_split_vertices():
    """A glTF mesh split at seams (Fox is a triangle soup) is stitched as one surface:
    coincident vertices get one position, and the result stays connected."""
    from conftest import SHARED_DATA

    path = SHARED_DATA / "gltf" / "Fox.glb"
    if not path.is_file():
        pytest.skip(f"{path} is absent")
    import warpskin as ws

    c = ws.load_character(path)
    welded, vertex_map, _ = ws.mesh.weld(c.mesh)
    assert welded.num_vertices < c.mesh.num_vertices / 2
    frames = ws.animate(c, method="face", times=[1.0, 3.0], device="cpu")
    first = np.unique(vertex_map, return_index=True)[1]
    np.testing.assert_array_equal(frames, frames[:, first[vertex_map]])
    lbs = ws.animate(c, method="lbs", times=[1.0, 3.0], device="cpu")
    assert np.linalg.norm(frames - lbs, axis=-1).mean() < 0.01 * c.mesh.size


@pytest.mark.parametrize("engine", DEVICE_ENGINES)
@pytest.mark.parametrize("anchoring", ["bones", "root"])
def test_device_per_face_path_matches_host_path(device, rng, anchoring, engine):
    """Skinner.faces with a device engine (anchors placed by a kernel; solve and
    result stay on the device) against the SuperLU engine (anchors in float64 NumPy,
    host solve), 3 random frames of the hand."""
    c = load_shared("hand")
    W = harmonic_weights(c.mesh, c.handles, skeleton=c.skeleton)
    q = random_quaternions(rng, (3, c.skeleton.num_bones)) * 0.3 + [0, 0, 0, 1]
    R, t = forward_kinematics(c.skeleton, q / np.linalg.norm(q, axis=-1, keepdims=True))
    on_device = Skinner(c.mesh, W, skeleton=c.skeleton, device=device, anchoring=anchoring, stitch_engine=engine)
    on_host = Skinner(c.mesh, W, skeleton=c.skeleton, device=device, anchoring=anchoring, stitch_engine="superlu")
    assert on_device.face_blender.stitcher.engine == engine and on_host.face_blender.stitcher.engine == "superlu"
    a, b = on_device.faces(R, t), on_host.faces(R, t)
    assert a.shape == b.shape == (3, c.mesh.num_vertices, 3)
    np.testing.assert_allclose(a, b, atol=1e-5 * c.mesh.size)
    device_result = on_device.faces_device(R, t)
    assert device_result.shape == (3 * c.mesh.num_vertices,) and str(device_result.device) == str(on_device.device)


def test_anchor_positions_device_against_numpy(device, rng):
    """The anchor kernels against scipy's rotations in float64, with and without
    pose-space corrections (sum_j a_j d_j added to each anchor's rest position)."""
    import warp as wp

    c = load_shared("hand")
    W = harmonic_weights(c.mesh, c.handles, skeleton=c.skeleton)
    sk = Skinner(c.mesh, W, skeleton=c.skeleton, device=device)
    L, J, n = 4, 3, c.mesh.num_vertices
    q = random_quaternions(rng, (L, c.skeleton.num_bones))
    R, t = forward_kinematics(c.skeleton, q)
    pose = sk.pose(R, t)
    ids, bones = sk.face_blender.anchors, W.argmax(1)[sk.face_blender.anchors]
    d = 0.01 * c.mesh.size * rng.normal(size=(J, n, 3))
    a = rng.uniform(size=(L, J))
    for corrected in (False, True):
        rest = c.mesh.vertices[ids][None] + (np.einsum("lj,jcd->lcd", a, d[:, ids]) if corrected else 0.0)
        ref = np.stack(
            [Rotation.from_quat(R[f, bones]).apply(rest[f if corrected else 0]) + t[f, bones] for f in range(L)]
        )
        if corrected:
            got = sk.face_blender.anchor_positions_device(
                pose,
                wp.array(d.astype(np.float32), dtype=wp.vec3, device=sk.device),
                wp.array(a.astype(np.float32), dtype=wp.float32, device=sk.device),
            )
        else:
            got = sk.face_blender.anchor_positions_device(pose)
        np.testing.assert_allclose(got.numpy().reshape(L, -1, 3), ref, atol=2e-6 * c.mesh.size)
        np.testing.assert_allclose(
            sk.face_blender.anchor_positions(pose, np.einsum("lj,jcd->lcd", a, d[:, ids]) if corrected else None),
            ref,
            atol=1e-9 * c.mesh.size,
        )


@pytest.mark.parametrize("engine", DEVICE_ENGINES)
def test_device_per_face_on_a_welded_gltf_mesh(device, engine):
    """Fox is split at its seams: the device path solves on the welded surface and
    copies each welded vertex to its split copies in a kernel; the host path indexes
    in NumPy. Both agree, with the file's own skinning matrices (from_matrices poses)."""
    from conftest import SHARED_DATA

    path = SHARED_DATA / "gltf" / "Fox.glb"
    if not path.is_file():
        pytest.skip(f"{path} is absent")
    import warpskin as ws
    from warpskin.playback import bone_pose

    c = ws.load_character(path)
    clip = c.clip()
    W = c.weights
    out = []
    for name in (engine, "superlu"):
        sk = Skinner(c.mesh, W, skeleton=c.skeleton, device=device, stitch_engine=name)
        out.append(sk.faces(bone_pose(c, clip, [0.5, 1.5], device=sk.device)))
    assert sk.face_blender.stitch_mesh[0].num_vertices < c.mesh.num_vertices
    np.testing.assert_allclose(out[0], out[1], atol=1e-5 * c.mesh.size)
