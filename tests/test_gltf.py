"""glTF 2.0 characters: the reader and every deformation method against the
independent spec reference in gltf_spec.py, on the shared files and on synthetic
files covering what those lack; the unified rig against today's course path;
and the bad inputs the reader must name."""

import json
import struct

import numpy as np
import pytest
from conftest import SHARED_DATA, load_shared, random_quaternions
from gltf_spec import GltfWriter, SpecGltf
from scipy.spatial.transform import Rotation

import warpskin as ws
from warpskin.playback import bone_pose

GLTF_FILES = ["SimpleSkin.gltf", "Fox.glb", "Soldier.glb"]


def shared_gltf(name):
    path = SHARED_DATA / "gltf" / name
    if not path.is_file():
        pytest.skip(f"{path} is absent (the shared glTF files are not in this checkout)")
    return path


_characters = {}


def gltf_character(name):
    if name not in _characters:
        _characters[name] = ws.load_character(shared_gltf(name))
    return _characters[name]


# ---------------------------------------------------------------- shared files
@pytest.mark.parametrize("name", GLTF_FILES)
def test_shared_files_lbs_matches_the_spec_reference(name, device):
    """LBS of every animation at several times, within 1e-5 of the model size."""
    c = gltf_character(name)
    ref = SpecGltf(shared_gltf(name))
    bind = [
        ref.accessor(p["attributes"]["POSITION"])
        for k in ref.scene_mesh_nodes()
        for p in ref.doc["meshes"][ref.nodes[k]["mesh"]]["primitives"]
    ]
    np.testing.assert_array_equal(c.mesh.vertices, np.concatenate(bind))
    assert len(c.animations) == len(ref.doc.get("animations", []))
    for a, (anim_name, clip) in enumerate(c.animations.items()):
        times = np.concatenate([np.linspace(clip.start, clip.end, 6), [clip.start - 1.0, clip.end + 1.0]])
        frames = ws.animate(c, method="lbs", animation=anim_name, times=times, device=device)
        for frame, t in zip(frames, times):
            err = np.abs(frame - ref.deform(a, t)).max() / c.mesh.size
            assert err < 1e-5, (anim_name, t, err)


def test_shared_file_contents():
    fox, soldier = gltf_character("Fox.glb"), gltf_character("Soldier.glb")
    assert (fox.mesh.num_vertices, fox.skeleton.num_bones) == (1728, 23)
    assert (soldier.mesh.num_vertices, soldier.skeleton.num_bones) == (7434, 49)
    assert list(soldier.animations) == ["Idle", "Run", "TPose", "Walk"]
    assert [p.mesh for p in soldier.primitives] == ["vanguard_Mesh", "vanguard_visor"]
    assert soldier.primitives[1].stop == 7434
    for c in (fox, soldier):
        np.testing.assert_allclose(c.weights.sum(1), 1.0, atol=1e-12)
        assert c.weights.min() >= 0
        assert c.mesh.uvs is not None


@pytest.mark.parametrize("name", ["Fox.glb", "Soldier.glb"])
def test_dqs_and_face_on_glb(name, device):
    """DQS equals LBS where each vertex has one influence (Fox's scale channels
    stay within 1e-6 of 1, so its bones count as rigid); DQS and per-face stay
    close to LBS with the file's weights."""
    c = gltf_character(name)
    clip = c.clip()
    times = np.linspace(clip.start, clip.end, 5)
    one_hot = np.eye(c.skeleton.num_bones)[c.weights.argmax(1)]
    lbs1 = ws.animate(c, method="lbs", times=times, weights=one_hot, device=device)
    dqs1 = ws.animate(c, method="dqs", times=times, weights=one_hot, device=device)
    assert np.abs(dqs1 - lbs1).max() < 2e-6 * c.mesh.size
    lbs = ws.animate(c, method="lbs", times=times, device=device)
    for method in ("dqs", "face"):
        frames = ws.animate(c, method=method, times=times, device=device)
        assert frames.shape == lbs.shape and np.all(np.isfinite(frames))
        assert np.abs(frames - lbs).mean() < 0.02 * c.mesh.size, method


# ---------------------------------------------------------------- unified rig
@pytest.mark.parametrize("name", ["hand", "context-aware", "cylinder"])
def test_course_character_through_the_rig_matches_todays_path(name, device):
    """One FK kernel for both kinds: the rig path gives today's LBS, DQS and per-face."""
    c = load_shared(name)
    W = ws.harmonic_weights(c.mesh, c.handles, skeleton=c.skeleton, unhandled="nearest")
    anim = c.animation
    times = np.linspace(0, anim.duration, min(anim.num_frames, 6))
    q, r = anim.sample(times, device=device)
    R, t = ws.forward_kinematics(c.skeleton, q, r, device=device)
    sk = ws.Skinner(c.mesh, W, skeleton=c.skeleton, device=device)
    pose = bone_pose(c, anim, times, device=device)
    assert not pose.scaled
    tol = 2e-6 * c.mesh.size
    np.testing.assert_allclose(sk.lbs(pose), sk.lbs(R, t), atol=tol)
    np.testing.assert_allclose(sk.dqs(pose), sk.dqs(R, t), atol=tol)
    np.testing.assert_allclose(
        ws.animate(c, method="lbs", times=times, weights=W, device=device), sk.lbs(R, t), atol=tol
    )
    if name != "context-aware":  # the stitch is slow there; hand and cylinder cover it
        np.testing.assert_allclose(sk.faces(pose), sk.faces(R, t), atol=1e-5 * c.mesh.size)


def dense_scaled_dqs(V, W, M, pivots):
    """Reference DQS for affine bone matrices M (K, 3, 4): A = Q S by SVD, scale about
    each pivot blended linearly, rigid parts as sign-aligned dual quaternions."""
    K = M.shape[0]
    U, sig, Vt = np.linalg.svd(M[:, :, :3])
    Q = U @ Vt
    flip = np.linalg.det(Q) < 0
    Q[flip] *= -1
    S = np.transpose(Q, (0, 2, 1)) @ M[:, :, :3]
    t_rigid = M[:, :, 3] + np.einsum("kij,kj->ki", M[:, :, :3], pivots) - np.einsum("kij,kj->ki", Q, pivots)
    scaled = np.einsum("nk,kij,nj->ni", W, S, V) + W @ (pivots - np.einsum("kij,kj->ki", S, pivots))
    qr = Rotation.from_matrix(Q).as_quat()
    duals = np.array([0.5 * _qmul(np.append(t_rigid[k], 0), qr[k]) for k in range(K)])  # d = 1/2 t q
    out = np.empty_like(V)
    for i in range(len(V)):
        signs = np.sign(qr @ qr[np.argmax(W[i])])
        signs[signs == 0] = 1
        blend_q, blend_d = (W[i] * signs) @ qr, (W[i] * signs) @ duals
        norm = np.linalg.norm(blend_q)
        trans = 2 * _qmul(blend_d, blend_q * [-1, -1, -1, 1])[:3] / norm**2
        out[i] = Rotation.from_quat(blend_q / norm).apply(scaled[i]) + trans
    return out


def _qmul(a, b):
    return np.concatenate([a[3] * b[:3] + b[3] * a[:3] + np.cross(a[:3], b[:3]), [a[3] * b[3] - a[:3] @ b[:3]]])


def test_scaled_dqs_against_a_dense_reference(device, rng):
    n, K = 200, 5
    V = rng.normal(size=(n, 3))
    W = rng.dirichlet(np.ones(K) * 0.6, size=n)
    q = random_quaternions(rng, (K,))
    S = np.einsum(
        "kij,kj,klj->kil",
        Rotation.random(K, random_state=rng.integers(1 << 31)).as_matrix(),
        rng.uniform(0.5, 2.0, (K, 3)),
        Rotation.random(K, random_state=rng.integers(1 << 31)).as_matrix(),
    )
    A = Rotation.from_quat(q).as_matrix() @ S
    A[0] = -A[0]  # a reflection: det < 0
    M = np.concatenate([A, rng.normal(size=(K, 3, 1))], axis=2)
    pivots = rng.normal(size=(K, 3))
    sk = ws.Skinner(ws.Mesh(V, np.array([[0, 1, 2]])), W, max_influences=None, device=device)
    pose = ws.BonePose.from_matrices(M[None], pivots, device=device)
    assert pose.scaled
    np.testing.assert_allclose(sk.dqs(pose)[0], dense_scaled_dqs(V, W, M, pivots), atol=1e-4 * (1 + np.abs(V).max()))
    # one influence per vertex: exactly the bone's affine map, i.e. LBS
    one = np.eye(K)[W.argmax(1)]
    sk1 = ws.Skinner(ws.Mesh(V, np.array([[0, 1, 2]])), one, max_influences=1, device=device)
    np.testing.assert_allclose(sk1.dqs(pose), sk1.lbs(pose), atol=1e-5 * (1 + np.abs(V).max()))
    # rigid matrices forced through the scaled kernel give plain DQS
    rigid = np.concatenate([Rotation.from_quat(q).as_matrix(), M[:, :, 3:]], axis=2)
    forced = ws.BonePose.from_matrices(rigid[None], pivots, device=device, rigid_tolerance=-1.0)
    assert forced.scaled
    np.testing.assert_allclose(sk.dqs(forced), sk.dqs(q[None], M[None, :, :, 3]), atol=1e-5 * (1 + np.abs(V).max()))


# ---------------------------------------------------------------- synthetic files
def synthetic_rig(tmp_path, rng, *, glb):
    """A rig with what the shared files lack: a scaled non-joint ancestor, a matrix
    node, two skins sharing joints (one with another bind), 8 influences (JOINTS_1),
    normalized uint8 weights in a byteStride-interleaved view, sparse positions,
    strips and fans, STEP and CUBICSPLINE channels, animated morph weights, a rigid
    attachment under a joint, and an animated non-joint ancestor."""
    w = GltfWriter()
    rest = {  # node TRS
        0: dict(translation=[1.0, 2.0, 3.0], scale=[0.01, 0.01, 0.01]),
        1: dict(translation=[0.0, 50.0, 0.0], rotation=Rotation.from_euler("z", 10, degrees=True).as_quat().tolist()),
        3: dict(
            translation=[0.0, 40.0, 0.0],
            rotation=Rotation.from_euler("x", 20, degrees=True).as_quat().tolist(),
            scale=[1.0, 1.2, 1.0],
        ),
        4: dict(translation=[5.0, 10.0, 0.0]),
    }
    spine = np.eye(4)
    spine[:3, :3] = Rotation.from_euler("y", 30, degrees=True).as_matrix() * 1.5
    spine[:3, 3] = [0.0, 30.0, 2.0]
    nodes = [
        dict(name="world", children=[1], **rest[0]),
        dict(name="hips", children=[2], **rest[1]),
        dict(name="spine", children=[3], matrix=spine.T.reshape(-1).tolist()),
        dict(name="arm", children=[4], **rest[3]),
        dict(name="prop", mesh=2, **rest[4]),
        dict(name="body", mesh=0, skin=0, translation=[100.0, 0.0, 0.0]),  # a skinned node's transform is ignored
        dict(name="cape", mesh=1, skin=1),
    ]
    doc = {"scene": 0, "scenes": [{"nodes": [0, 5, 6]}], "nodes": nodes}
    ref = SpecGltf.__new__(SpecGltf)  # the spec reader's transforms, to make bind matrices
    ref.nodes, ref.parent = nodes, {c: i for i, n in enumerate(nodes) for c in n.get("children", [])}
    world = {k: ref.global_matrix(k) for k in range(4)}
    ibm0 = np.stack([np.linalg.inv(world[k]) for k in (1, 2, 3)])
    other_bind = np.eye(4)
    other_bind[:3, 3] = [0.3, -0.2, 0.1]
    # the cape's skin binds its joints in the same pose as the body's, its mesh stored in a space moved by other_bind
    ibm1 = np.stack([np.linalg.inv(world[3]) @ other_bind, np.linalg.inv(world[2]) @ other_bind])
    ibm0_acc = w.accessor(ibm0.transpose(0, 2, 1).reshape(-1, 16), 5126, "MAT4")
    ibm1_acc = w.accessor(ibm1.transpose(0, 2, 1).reshape(-1, 16), 5126, "MAT4")
    doc["skins"] = [
        {"joints": [1, 2, 3], "inverseBindMatrices": ibm0_acc},
        {"joints": [3, 2], "inverseBindMatrices": ibm1_acc},
    ]

    def points(count):
        return rng.uniform(-0.5, 0.5, (count, 3)) + [1.0, 3.0, 3.0]

    # body primitive 0: indexed triangles, sparse positions, interleaved uint8 joints / normalized uint8
    # weights, JOINTS_1
    n0 = 30
    base = points(n0)
    moved = np.array([3, 7, 20])
    sparse_values = points(moved.size)
    pos = w.accessor(base, 5126, "VEC3", sparse=(moved, sparse_values))
    joints0 = rng.integers(0, 3, (n0, 4)).astype(np.uint8)
    weights0 = rng.integers(0, 256, (n0, 4)).astype(np.uint8)
    weights0[:, 0] = np.maximum(weights0[:, 0], 1)
    inter = np.zeros(n0, dtype=[("j", "u1", 4), ("w", "u1", 4)])
    inter["j"], inter["w"] = joints0, weights0
    view = w.view(inter.tobytes(), stride=8)
    j0 = w.accessor(None, 5121, "VEC4", view=view, offset=0, count=n0)
    w0 = w.accessor(None, 5121, "VEC4", view=view, offset=4, count=n0, normalized=True)
    j1 = w.accessor(rng.integers(0, 3, (n0, 4)), 5123, "VEC4")
    w1 = w.accessor(rng.uniform(0, 0.3, (n0, 4)), 5126, "VEC4")
    idx = w.accessor(rng.integers(0, n0, (24 * 3, 1)), 5123, "SCALAR")
    morph = w.accessor(rng.normal(size=(n0, 3)) * 0.05, 5126, "VEC3")
    prim0 = {
        "attributes": {"POSITION": pos, "JOINTS_0": j0, "WEIGHTS_0": w0, "JOINTS_1": j1, "WEIGHTS_1": w1},
        "indices": idx,
        "targets": [{"POSITION": morph}],
    }
    # body primitive 1: a non-indexed triangle strip with float weights
    n1 = 12
    prim1 = {
        "mode": 5,
        "attributes": {
            "POSITION": w.accessor(points(n1)),
            "JOINTS_0": w.accessor(rng.integers(0, 3, (n1, 4)), 5121, "VEC4"),
            "WEIGHTS_0": w.accessor(rng.dirichlet(np.ones(4), n1), 5126, "VEC4"),
        },
        "targets": [{"POSITION": w.accessor(rng.normal(size=(n1, 3)) * 0.05)}],
    }
    # cape (skin 1): a fan
    n2 = 9
    prim2 = {
        "mode": 6,
        "attributes": {
            "POSITION": w.accessor(points(n2)),
            "JOINTS_0": w.accessor(rng.integers(0, 2, (n2, 4)), 5121, "VEC4"),
            "WEIGHTS_0": w.accessor(rng.dirichlet(np.ones(4), n2), 5126, "VEC4"),
        },
    }
    # prop: a rigid attachment (no skin) under the arm
    prim3 = {
        "attributes": {"POSITION": w.accessor(rng.normal(size=(6, 3)))},
        "indices": w.accessor(np.array([[0], [1], [2], [3], [4], [5]]), 5121, "SCALAR"),
    }
    doc["meshes"] = [
        {"name": "body", "primitives": [prim0, prim1], "weights": [0.25]},
        {"name": "cape", "primitives": [prim2]},
        {"name": "prop", "primitives": [prim3]},
    ]

    def sampler(times, values, interpolation="LINEAR"):
        values = np.asarray(values, dtype=float)
        return {
            "input": w.accessor(np.asarray(times, float)[:, None], 5126, "SCALAR"),
            "output": w.accessor(
                values.reshape(-1, values.shape[-1]) if values.shape[-1] > 1 else values.reshape(-1, 1),
                5126,
                {1: "SCALAR", 3: "VEC3", 4: "VEC4"}[values.shape[-1]],
            ),
            "interpolation": interpolation,
        }

    hips_q = random_quaternions(rng, (4,))
    hips_q[1] *= -1  # hemisphere flips between keys
    arm_q = random_quaternions(rng, (3, 3))
    samplers = [
        sampler([0.0, 0.4, 0.9, 1.5], hips_q),
        sampler([0.0, 0.7, 1.2], rng.normal(size=(3, 3)) * 5 + [0, 50, 0], "STEP"),
        sampler([0.1, 0.8, 1.4], arm_q, "CUBICSPLINE"),
        sampler([0.1, 0.8, 1.4], rng.uniform(0.8, 1.3, (3, 3, 3)), "CUBICSPLINE"),
        sampler([0.0, 0.5, 1.5], rng.uniform(0, 1, (3, 1))),
        sampler([0.0, 1.5], random_quaternions(rng, (2,))),
        # channels keyed at the times of another of their path and interpolation, as
        # exporters write them: the loader samples each such set as one group
        sampler([0.0, 0.4, 0.9, 1.5], random_quaternions(rng, (4,))),
        sampler([0.0, 0.7, 1.2], rng.normal(size=(3, 3)), "STEP"),
        sampler([0.1, 0.8, 1.4], rng.uniform(0.8, 1.3, (3, 3, 3)), "CUBICSPLINE"),
    ]
    channels = [
        {"sampler": 0, "target": {"node": 1, "path": "rotation"}},
        {"sampler": 1, "target": {"node": 1, "path": "translation"}},
        {"sampler": 2, "target": {"node": 3, "path": "rotation"}},
        {"sampler": 3, "target": {"node": 3, "path": "scale"}},
        {"sampler": 4, "target": {"node": 5, "path": "weights"}},
        {"sampler": 5, "target": {"node": 4, "path": "rotation"}},
        {"sampler": 6, "target": {"node": 0, "path": "rotation"}},
        {"sampler": 7, "target": {"node": 4, "path": "translation"}},
        {"sampler": 8, "target": {"node": 1, "path": "scale"}},
    ]
    still = [sampler([0.0, 2.0], [[1.0, 2.0, 3.0], [1.5, 2.5, 2.0]])]
    doc["animations"] = [
        {"name": "move", "samplers": samplers, "channels": channels},
        {
            "name": "slide",
            "samplers": still,
            "channels": [{"sampler": 0, "target": {"node": 0, "path": "translation"}}],
        },
    ]
    return w.save(tmp_path / ("rig.glb" if glb else "rig.gltf"), doc, glb=glb)


@pytest.mark.parametrize("glb", [False, True])
def test_synthetic_rig_against_the_spec_reference(tmp_path, rng, device, glb):
    path = synthetic_rig(tmp_path, rng, glb=glb)
    c = ws.load_character(path)
    ref = SpecGltf(path)
    assert [p.mesh for p in c.primitives] == ["prop", "body", "body", "cape"]  # scene order
    assert c.skeleton.num_bones == 4  # 3 joints (the cape's skin carried into the body's bind space) + the prop
    assert c.morph_targets.shape[0] == 1
    size = c.mesh.size
    assert sorted(len(g.nodes) for g in c.clip("move").track_groups) == [1, 1, 2, 2, 2]
    for a, name in enumerate(["move", "slide"]):
        clip = c.clip(name)
        times = np.linspace(clip.start - 0.2, clip.end + 0.2, 9)
        frames = ws.animate(c, method="lbs", animation=a, times=times, device=device)
        for frame, t in zip(frames, times):
            err = np.abs(frame - ref.deform(a, t)).max() / size
            assert err < 1e-5, (name, t, err)
    # DQS equals LBS with one influence per vertex, through the scaled DQS path
    one = np.eye(c.skeleton.num_bones)[c.weights.argmax(1)]
    times = np.linspace(0, 1.5, 7)
    assert bone_pose(c, c.clip("move"), times, device=device).scaled
    lbs1 = ws.animate(c, method="lbs", times=times, weights=one, device=device)
    np.testing.assert_allclose(
        ws.animate(c, method="dqs", times=times, weights=one, device=device), lbs1, atol=2e-6 * size
    )
    with pytest.raises(ValueError, match="morph targets"):
        ws.animate(c, method="face", times=times, device=device)


def test_animate_playback_options():
    c = gltf_character("SimpleSkin.gltf")
    clip = c.clip(0)
    assert clip is c.clip() is c.clip("animation 0")
    frames = ws.animate(c, fps=10, device="cpu")
    assert frames.shape == (int(round(clip.duration * 10)) + 1, 10, 3)
    assert ws.animate(c, duration=1.0, fps=4, device="cpu").shape[0] == 5
    with pytest.raises(ValueError, match="no animation 'Dance'"):
        c.clip("Dance")
    with pytest.raises(ValueError, match="method must be one of"):
        ws.animate(c, method="xyz")
    # float32 results are the kernels' numbers without the float64 conversion
    for method in ("lbs", "dqs", "face"):
        f64 = ws.animate(c, method=method, fps=10, device="cpu")
        f32 = ws.animate(c, method=method, fps=10, device="cpu", dtype=np.float32)
        assert f64.dtype == np.float64 and f32.dtype == np.float32
        np.testing.assert_allclose(f32, f64, rtol=0, atol=1e-6 * c.mesh.size)
    chunks = list(ws.iter_frames(c, fps=10, device="cpu", chunk=3, dtype=np.float32))
    assert all(chunk.dtype == np.float32 for chunk in chunks)
    np.testing.assert_array_equal(np.concatenate(chunks), ws.animate(c, fps=10, device="cpu", dtype=np.float32))
    with pytest.raises(ValueError, match="dtype must be float32 or float64"):
        ws.animate(c, fps=10, device="cpu", dtype=np.int32)


# ---------------------------------------------------------------- bad input
def small_file(
    tmp_path, name="bad.glb", *, mutate=None, positions=None, weights=None, joints=None, indices=None, mode=None
):
    w = GltfWriter()
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], float) if positions is None else positions
    J = np.zeros((4, 4), np.uint8) if joints is None else joints
    W = np.tile([1.0, 0, 0, 0], (4, 1)) if weights is None else weights
    I = np.array([[0], [1], [2], [2], [1], [3]]) if indices is None else indices
    prim = {
        "attributes": {
            "POSITION": w.accessor(V),
            "JOINTS_0": w.accessor(J, 5121, "VEC4"),
            "WEIGHTS_0": w.accessor(W, 5126, "VEC4"),
        },
        "indices": w.accessor(I, 5123, "SCALAR"),
    }
    if mode is not None:
        prim["mode"] = mode
    doc = {
        "scene": 0,
        "scenes": [{"nodes": [0, 1]}],
        "nodes": [{"name": "root"}, {"mesh": 0, "skin": 0}],
        "meshes": [{"name": "quad", "primitives": [prim]}],
        "skins": [{"joints": [0]}],
    }
    if mutate:
        mutate(doc, w)
    return w.save(tmp_path / name, doc, glb=name.endswith(".glb"))


def expect_error(path, *words):
    with pytest.raises(ValueError) as info:
        ws.load_character(path)
    message = str(info.value)
    assert str(path) in message and "\n" not in message, message
    for word in words:
        assert word in message, message


def test_bad_files_get_one_line_naming_the_part(tmp_path):
    good = small_file(tmp_path, "good.glb")
    assert ws.load_character(good).mesh.num_faces == 2
    data = good.read_bytes()
    for name, content, words in [
        ("truncated.glb", data[:-10], ["truncated"]),
        ("header.glb", data[:8], ["truncated"]),
        ("magic.glb", b"glTX" + data[4:], ["not a GLB"]),
        ("version.glb", data[:4] + struct.pack("<I", 1) + data[8:], ["version 1"]),
        ("broken.gltf", b'{"asset": {"version": "2.0"}, "nodes": [', ["broken JSON at line 1"]),
        ("old.gltf", json.dumps({"asset": {"version": "1.0"}}).encode(), ["glTF 2.0"]),
    ]:
        path = tmp_path / name
        path.write_bytes(content)
        expect_error(path, *words)
    expect_error(
        small_file(tmp_path, "range.glb", indices=np.array([[0], [1], [9]])), "quad", "index 9", "out of range"
    )
    expect_error(
        small_file(tmp_path, "joints.glb", joints=np.array([[0, 0, 0, 0]] * 3 + [[3, 0, 0, 0]], np.uint8)),
        "JOINTS_0 of vertex 3",
        "1 joints",
    )
    nan_v = np.array([[0, 0, 0], [1, 0, 0], [np.nan, 1, 0], [1, 1, 0]])
    expect_error(small_file(tmp_path, "nanpos.glb", positions=nan_v), "POSITION of vertex 2", "NaN")
    nan_w = np.tile([1.0, 0, 0, 0], (4, 1))
    nan_w[1, 0] = np.nan
    expect_error(small_file(tmp_path, "nanw.glb", weights=nan_w), "WEIGHTS_0 of vertex 1")
    zero_w = np.tile([1.0, 0, 0, 0], (4, 1))
    zero_w[2] = 0
    expect_error(small_file(tmp_path, "zero.glb", weights=zero_w), "quad", "vertex 2 sum to 0")
    expect_error(small_file(tmp_path, "lines.glb", mode=1), "mode 1 (lines)")

    def past_view(doc, writer):
        writer.accessors[0]["count"] = 40

    expect_error(small_file(tmp_path, "past.glb", mutate=past_view), "accessor 0", "reaches past its bufferView")

    def empty_output(doc, writer):  # found by test_fuzz_gltf: an animation output with no values
        times = writer.accessor(np.array([[0.0], [1.0]], np.float32), 5126, "SCALAR")
        values = writer.accessor(np.tile(np.array([0, 0, 0, 1], np.float32), (2, 1)), 5126, "VEC4")
        writer.accessors[values]["count"] = 0
        doc["animations"] = [
            {
                "name": "spin",
                "samplers": [{"input": times, "output": values}],
                "channels": [{"sampler": 0, "target": {"node": 0, "path": "rotation"}}],
            }
        ]

    expect_error(
        small_file(tmp_path, "empty.glb", mutate=empty_output), "('spin') channel 0", "output accessor is empty"
    )
    for ext in ("KHR_draco_mesh_compression", "EXT_meshopt_compression"):

        def require(doc, writer, ext=ext):
            doc["extensionsRequired"] = [ext]
            doc["extensionsUsed"] = [ext]

        expect_error(small_file(tmp_path, f"{ext}.gltf", mutate=require), ext)


def test_external_buffer_file(tmp_path):
    """A .gltf whose buffer is a .bin beside it (the third container form)."""
    import base64

    path = small_file(tmp_path, "ext.gltf")
    doc = json.loads(path.read_text())
    blob = base64.b64decode(doc["buffers"][0]["uri"].split(",", 1)[1])
    (tmp_path / "ext data.bin").write_bytes(blob)
    doc["buffers"][0]["uri"] = "ext%20data.bin"
    path.write_text(json.dumps(doc))
    c = ws.load_character(path)
    assert c.mesh.num_vertices == 4
    (tmp_path / "ext data.bin").unlink()
    expect_error(path, "buffer 0", "cannot read")
