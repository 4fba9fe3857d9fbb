"""glTF export: round trips through load_character, validity checked by the
independent spec reader (tests/gltf_spec.py), and atomic writes."""

import numpy as np
import pytest
from conftest import SHARED_DATA, load_shared
from gltf_spec import SpecGltf

import warpskin as ws
from warpskin.playback import frame_times


def lbs_frames(c, clip_name, times, weights=None, device="cpu"):
    return ws.animate(
        c,
        method="lbs",
        animation=clip_name,
        times=times,
        weights=weights,
        max_influences=4 if weights is not None else None,
        device=device,
    )


def check_valid(path, num_bones):
    """What a strict reader checks: min/max of every accessor that has them, weights
    summing to 1, joint ids in range."""
    ref = SpecGltf(path)
    for i, acc in enumerate(ref.doc["accessors"]):
        if "min" in acc:
            data = ref.accessor(i)
            np.testing.assert_allclose(data.min(0), acc["min"], rtol=1e-6, atol=1e-6)
            np.testing.assert_allclose(data.max(0), acc["max"], rtol=1e-6, atol=1e-6)
    prim = ref.doc["meshes"][0]["primitives"][0]
    assert "min" in ref.doc["accessors"][prim["attributes"]["POSITION"]]
    total = sum(
        ref.accessor(prim["attributes"][f"WEIGHTS_{s}"]).sum(1)
        for s in range(2)
        if f"WEIGHTS_{s}" in prim["attributes"]
    )
    np.testing.assert_allclose(total, 1.0, atol=1e-6)
    for s in range(2):
        if f"JOINTS_{s}" in prim["attributes"]:
            J = ref.accessor(prim["attributes"][f"JOINTS_{s}"])
            assert J.min() >= 0 and J.max() < num_bones
    for anim in ref.doc.get("animations", []):
        for sampler in anim["samplers"]:
            assert "min" in ref.doc["accessors"][sampler["input"]]
    return ref


@pytest.mark.parametrize("name", ["hand", "context-aware", "cylinder", "sphere"])
@pytest.mark.parametrize("suffix", [".glb", ".gltf"])
def test_course_character_round_trip(name, suffix, tmp_path):
    c = load_shared(name)
    W = ws.harmonic_weights(c.mesh, c.handles, skeleton=c.skeleton, unhandled="nearest")
    path = ws.save_gltf(tmp_path / f"{name}{suffix}", c, weights=W)
    back = ws.load_character(path)
    ref = check_valid(path, c.skeleton.num_bones)
    times = c.animation.times
    source = lbs_frames(c, None, times, weights=W)
    # exported vertices may be split where one vertex carries several UVs: map them back
    from scipy.spatial import cKDTree

    distance, split = cKDTree(c.mesh.vertices).query(back.mesh.vertices)
    assert distance.max() < 1e-6 * c.mesh.size
    assert back.mesh.num_vertices >= c.mesh.num_vertices and np.unique(split).size == c.mesh.num_vertices
    frames = ws.animate(back, method="lbs", animation="pose", times=times, device="cpu")
    assert np.abs(frames - source[:, split]).max() < 1e-5 * c.mesh.size
    # and the spec reader plays the file the same way
    for i in (0, len(times) - 1):
        assert np.abs(ref.deform(0, times[i]) - source[i, split]).max() < 1e-5 * c.mesh.size
    assert back.skeleton.roots.size == c.skeleton.roots.size


@pytest.mark.parametrize("name", ["SimpleSkin.gltf", "Fox.glb", "Soldier.glb"])
def test_gltf_source_round_trip(name, tmp_path):
    src = SHARED_DATA / "gltf" / name
    if not src.is_file():
        pytest.skip(f"{src} is absent")
    c = ws.load_character(src)
    path = ws.save_gltf(tmp_path / "out.glb", c)
    check_valid(path, c.skeleton.num_bones)
    back = ws.load_character(path)
    assert list(back.animations) == list(c.animations)
    for anim in c.animations:
        times = frame_times(c.clip(anim), fps=10)
        a = ws.animate(c, animation=anim, times=times, max_influences=4, device="cpu")
        b = ws.animate(back, animation=anim, times=times, device="cpu")
        assert np.abs(a - b).max() < 1e-5 * c.mesh.size, anim


def test_export_errors_and_atomic_write(tmp_path, monkeypatch):
    c = ws.demo_character()
    with pytest.raises(ValueError, match="ends in .glb or .gltf"):
        ws.save_gltf(tmp_path / "x.fbx", c)
    with pytest.raises(ValueError, match="does not exist"):
        ws.save_gltf(tmp_path / "missing" / "x.glb", c)
    import warpskin.gltf_buffer as gb

    def broken(*args, **kwargs):
        raise KeyboardInterrupt

    # interrupted while the buffer is copied in, after the header and the JSON are written
    monkeypatch.setattr(gb.shutil, "copyfileobj", broken)
    with pytest.raises(KeyboardInterrupt):
        ws.save_gltf(tmp_path / "x.glb", c)
    assert list(tmp_path.iterdir()) == []


def test_usd_bake_reads_back(tmp_path):
    pytest.importorskip("pxr")
    from pxr import Usd, UsdGeom

    c = ws.demo_character()
    frames = ws.animate(c, method="dqs", fps=12, device="cpu")
    for suffix in (".usdc", ".usda", ".usd"):
        path = ws.save_usd(
            tmp_path / f"arm{suffix}",
            iter(frames[i : i + 3] for i in range(0, len(frames), 3)),
            c.mesh,
            fps=12,
            normals=True,
        )
        stage = Usd.Stage.Open(str(path))
        assert stage.GetTimeCodesPerSecond() == 12 and UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.y
        assert (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (0, len(frames) - 1)
        mesh = UsdGeom.Mesh(next(p for p in stage.Traverse() if p.IsA(UsdGeom.Mesh)))
        assert list(mesh.GetFaceVertexIndicesAttr().Get()) == c.mesh.faces.reshape(-1).tolist()
        points = mesh.GetPointsAttr()
        assert points.GetTimeSamples() == list(range(len(frames)))
        for l in (0, len(frames) // 2, len(frames) - 1):
            np.testing.assert_array_equal(np.asarray(points.Get(l)), frames[l].astype(np.float32))
        assert len(mesh.GetNormalsAttr().Get(1)) == c.mesh.num_vertices
    assert sorted(p.name for p in tmp_path.iterdir()) == ["arm.usd", "arm.usda", "arm.usdc"]


def test_usd_errors_leave_no_file(tmp_path):
    pytest.importorskip("pxr")
    c = ws.demo_character()
    with pytest.raises(ValueError, match="ends in .usd"):
        ws.save_usd(tmp_path / "x.abc", np.zeros((1, c.mesh.num_vertices, 3)), c.mesh)

    def frames():
        yield np.zeros((2, c.mesh.num_vertices, 3))
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        ws.save_usd(tmp_path / "x.usdc", frames(), c.mesh)
    with pytest.raises(ValueError, match="expected"):
        ws.save_usd(tmp_path / "x.usdc", np.zeros((2, 5, 3)), c.mesh)
    assert list(tmp_path.iterdir()) == []


def test_more_than_four_influences_use_joints_1(tmp_path, rng):
    """Six influences kept: JOINTS_1/WEIGHTS_1 carry the rest, and LBS survives the trip."""
    c = load_shared("hand")
    W = rng.dirichlet(np.ones(c.skeleton.num_bones), size=c.mesh.num_vertices)
    path = ws.save_gltf(tmp_path / "six.gltf", c, weights=W, max_influences=6)
    ref = check_valid(path, c.skeleton.num_bones)
    assert "JOINTS_1" in ref.doc["meshes"][0]["primitives"][0]["attributes"]
    back = ws.load_character(path)
    times = c.animation.times
    a = ws.animate(c, times=times, weights=W, max_influences=6, device="cpu")
    np.testing.assert_allclose(ws.animate(back, times=times, device="cpu"), a, atol=1e-5 * c.mesh.size)


def test_texture_is_embedded(tmp_path):
    c = load_shared("sphere")
    if c.texture is None:
        pytest.skip("the sphere has no texture here")
    path = ws.save_gltf(tmp_path / "sphere.glb", c)
    ref = SpecGltf(path)
    image = ref.doc["images"][0]
    view = ref.doc["bufferViews"][image["bufferView"]]
    data = ref.buffers[0][view["byteOffset"] : view["byteOffset"] + view["byteLength"]]
    assert data == c.texture.read_bytes()
    assert ref.doc["materials"][0]["pbrMetallicRoughness"]["baseColorTexture"]["index"] == 0


def test_usd_without_usd_core_says_how_to_get_it(tmp_path, monkeypatch):
    import builtins

    real_import = builtins.__import__

    def no_pxr(name, *args, **kwargs):
        if name == "pxr" or name.startswith("pxr."):
            raise ImportError("No module named 'pxr'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_pxr)
    c = ws.demo_character()
    with pytest.raises(ValueError, match=r'pip install "warpskin\[usd\]"'):
        ws.save_usd(tmp_path / "x.usdc", np.zeros((1, c.mesh.num_vertices, 3)), c.mesh)
    assert list(tmp_path.iterdir()) == []
