"""Baked glTF (warpskin.baked_gltf): frames of every method written as morph targets and
a STEP weights channel, read back by the spec reference (tests/gltf_spec.py, written from
the glTF spec, sparse accessors included) and by warpskin's own reader, at the frames'
times and between them."""

import json
import struct

import numpy as np
import pytest
from conftest import load_shared
from gltf_spec import SpecGltf

import warpskin as ws


def glb_json(path):
    raw = path.read_bytes()
    assert raw[:4] == b"glTF" and struct.unpack("<I", raw[8:12])[0] == len(raw)
    n = struct.unpack("<I", raw[12:16])[0]
    return json.loads(raw[20 : 20 + n])


@pytest.mark.parametrize("name", ["gltf/Soldier.glb", "gltf/Fox.glb", "hand"])
@pytest.mark.parametrize("method", ["dqs", "face"])
def test_baked_frames_play_back_as_written(tmp_path, name, method):
    c = load_shared(name)
    clip = c.clip(None)
    t = ws.frame_times(clip, fps=10.0, duration=min(clip.duration, 0.5) or None)
    frames = ws.animate(c, method=method, times=t)
    path = ws.save_gltf(tmp_path / "baked.glb", c, frames=ws.iter_frames(c, method=method, times=t, chunk=2), fps=10.0)
    size = max(c.mesh.size, 1e-12)
    spec = SpecGltf(path)
    doc = glb_json(path)
    assert "skins" not in doc and len(doc["meshes"][0]["primitives"][0]["targets"]) == len(t)
    back = ws.load_character(path)  # warpskin's reader: a mesh with morph targets and their animation
    played = ws.animate(back, times=np.arange(len(t)) / 10.0)
    for k in range(len(t)):
        for when in (k / 10.0, k / 10.0 + 0.05):  # at the frame, and halfway to the next: STEP holds it
            shown = np.asarray(spec.deform(0, when)).reshape(-1, 3)
            # the rest mesh may split at UV seams: compare through each vertex's position
            np.testing.assert_allclose(_by_vertex(shown, back, c), frames[k], atol=1e-5 * size)
        np.testing.assert_allclose(_by_vertex(played[k], back, c), frames[k], atol=1e-5 * size)


def _by_vertex(points, back, c):
    """The exported vertices' positions in the source mesh's vertex order: each source
    vertex's first copy (a UV seam splits a vertex into copies that move together)."""
    from warpskin.gltf_export import split_by_uv

    source = split_by_uv(c.mesh)[0]
    first = np.full(c.mesh.num_vertices, -1)
    first[source[::-1]] = np.arange(len(source))[::-1]
    return points[first]


def test_normals_are_each_frames_own(tmp_path, rng):
    c = load_shared("gltf/SimpleSkin.gltf")
    t = np.array([0.0, 1.0, 2.5])
    frames = ws.animate(c, method="lbs", times=t)
    path = ws.save_gltf(tmp_path / "n.gltf", c, frames=frames, fps=4.0, normals=True)
    spec = SpecGltf(path)
    prim = spec.doc["meshes"][0]["primitives"][0]
    from warpskin.mesh import vertex_normals

    for k in range(3):
        normal = spec.accessor(prim["attributes"]["NORMAL"]) + spec.accessor(prim["targets"][k]["NORMAL"])
        np.testing.assert_allclose(normal, vertex_normals(frames[k], c.mesh.faces), atol=1e-6)
    times = spec.accessor(spec.doc["animations"][0]["samplers"][0]["input"])[:, 0]
    np.testing.assert_allclose(times, np.arange(3) / 4.0)


def test_bad_frames_are_refused_and_leave_no_file(tmp_path):
    c = load_shared("gltf/SimpleSkin.gltf")
    frames = ws.animate(c, times=[0.0, 1.0])
    bad = frames.copy()
    bad[1, 3, 0] = np.nan
    with pytest.raises(ValueError, match="NaN or infinite"):
        ws.save_gltf(tmp_path / "a.glb", c, frames=bad)
    with pytest.raises(ValueError, match=r"expected \(n, 3\) frames or \(l, n, 3\) chunks with n = 10"):
        ws.save_gltf(tmp_path / "a.glb", c, frames=frames[:, :5])
    big = frames.copy()
    big[0, 2, 1] = 1e39  # finite in float64, infinite in the file's float32
    with pytest.raises(ValueError, match="beyond float32"):
        ws.save_gltf(tmp_path / "a.glb", c, frames=big)
    with pytest.raises(ValueError, match="no frames to bake"):
        ws.save_gltf(tmp_path / "a.glb", c, frames=iter([]))
    with pytest.raises(ValueError, match="fps must be positive"):
        ws.save_gltf(tmp_path / "a.glb", c, frames=frames, fps=0.0)
    assert list(tmp_path.iterdir()) == []


def test_a_stream_holds_one_chunk_at_a_time(tmp_path, rng):
    """Each chunk handed over is let go before the next is asked for (so a bake's memory
    is one chunk, whatever its length); float64 and float32 chunks both play back as given."""
    import weakref

    c = load_shared("gltf/Soldier.glb")
    frames = ws.animate(c, method="dqs", times=rng.uniform(0.0, c.clip(None).duration, 9))
    alive = []

    def chunks(dtype):
        for start in range(0, len(frames), 2):
            assert not any(ref() is not None for ref in alive), "an earlier chunk is still held"
            chunk = frames[start : start + 2].astype(dtype)
            alive.append(weakref.ref(chunk))
            yield chunk
            del chunk

    for dtype in (np.float64, np.float32):
        alive.clear()
        path = ws.save_gltf(tmp_path / f"{np.dtype(dtype).name}.glb", c, frames=chunks(dtype), fps=10.0)
        spec, back = SpecGltf(path), ws.load_character(path)
        for k in range(len(frames)):
            shown = np.asarray(spec.deform(0, k / 10.0)).reshape(-1, 3)
            np.testing.assert_allclose(_by_vertex(shown, back, c), frames[k], atol=1e-5 * c.mesh.size)


def test_command_line_bakes_to_gltf(tmp_path):
    """`warpskin export FOLDER --method face --out x.glb` bakes per-face frames as morph targets."""
    from warpskin import cli

    c = load_shared("hand")
    out = tmp_path / "hand_face.glb"
    assert (
        cli.main(
            [
                "export",
                str(c_path("hand")),
                "--method",
                "face",
                "--fps",
                "10",
                "--duration",
                "0.3",
                "--out",
                str(out),
                "--no-progress",
            ]
        )
        == 0
    )
    t = ws.frame_times(c.clip(None), fps=10.0, duration=0.3)
    expected = ws.animate(c, method="face", times=t)
    spec = SpecGltf(out)
    for k in range(len(t)):
        shown = np.asarray(spec.deform(0, k / 10.0)).reshape(-1, 3)
        np.testing.assert_allclose(_by_vertex(shown, None, c), expected[k], atol=1e-5 * c.mesh.size)


def c_path(name):
    from conftest import shared_folder

    return shared_folder(name)
