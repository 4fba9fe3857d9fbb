"""Results that stay true: finite or nothing, memory and disk checked before work, outputs
that are all there or not there (an existing folder as output, an error, a Ctrl-C at any
moment), weights that say when they were normalized, default weights solved once."""

import os
import subprocess
import sys
import tracemalloc
import warnings

import numpy as np
import pytest
from gltf_spec import GltfWriter
from test_gltf import small_file

import warpskin as ws


def run(*args, timeout=300, **kwargs):
    return subprocess.run(
        [sys.executable, "-m", "warpskin.cli", *args], capture_output=True, text=True, timeout=timeout, **kwargs
    )


def one_error_line(r, *words):
    assert r.returncode == 2, (r.returncode, r.stderr)
    assert "Traceback" not in r.stderr, r.stderr
    errors = [line for line in r.stderr.splitlines() if line.startswith("warpskin: error:")]
    assert len(errors) == 1, r.stderr
    for word in words:
        assert word in errors[0], errors[0]


def exploding_rig(tmp_path, name="explode.glb"):
    """Four joints in a chain whose animated scales (up to 1e11 each, fine alone) multiply past
    float32 from t = 0.25 s on; at t = 0 they are 1."""
    w = GltfWriter()
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float)
    prim = {
        "attributes": {
            "POSITION": w.accessor(V),
            "JOINTS_0": w.accessor(np.full((3, 4), 0), 5121, "VEC4"),
            "WEIGHTS_0": w.accessor(np.tile([1.0, 0, 0, 0], (3, 1)), 5126, "VEC4"),
        }
    }
    nodes = [{"name": f"j{k}", "children": [k + 1]} for k in range(3)] + [{"name": "j3"}, {"mesh": 0, "skin": 0}]
    times = w.accessor(np.array([[0.0], [1.0]]), 5126, "SCALAR")
    scales = w.accessor(np.array([[1.0, 1, 1], [1e11, 1e11, 1e11]]), 5126, "VEC3")
    doc = {
        "scene": 0,
        "scenes": [{"nodes": [0, 4]}],
        "nodes": nodes,
        "meshes": [{"primitives": [prim]}],
        "skins": [{"joints": [3]}],
        "animations": [
            {
                "name": "grow",
                "samplers": [{"input": times, "output": scales}],
                "channels": [{"sampler": 0, "target": {"node": k, "path": "scale"}} for k in range(4)],
            }
        ],
    }
    return w.save(tmp_path / name, doc, glb=True)


def test_non_finite_results_are_an_error_naming_bone_and_time(tmp_path):
    path = exploding_rig(tmp_path)
    c = ws.load_character(path)
    assert np.all(np.isfinite(ws.animate(c, times=[0.0], device="cpu")))
    for method in ("lbs", "dqs", "face"):
        with pytest.raises(ValueError) as info:
            ws.animate(c, method=method, times=[0.0, 1.0], device="cpu")
        message = str(info.value)
        assert "bone 0 ('j3')" in message and "t = 1 s" in message and "NaN or infinite" in message
    out = tmp_path / "x.mp4"
    one_error_line(
        run("render", str(path), "--out", str(out), "--no-progress", "--duration", "1", "--fps", "4"),
        "bone 0 ('j3')",
        "is NaN or infinite at t = 0.25 s",
    )
    assert not out.exists() and [p.name for p in tmp_path.iterdir()] == ["explode.glb"]


def test_results_that_overflow_inside_the_skinning_are_named_by_vertex(rng):
    """Finite bone matrices whose products overflow float32 on the mesh."""
    from warpskin.playback import check_finite_frames

    c = ws.demo_character()
    frames = rng.normal(size=(3, c.mesh.num_vertices, 3))
    W = np.eye(c.skeleton.num_bones)[rng.integers(0, c.skeleton.num_bones, c.mesh.num_vertices)]
    assert check_finite_frames(frames, [0.0, 0.1, 0.2], W, c, "lbs") is frames
    frames[2, 17, 1] = np.inf
    with pytest.raises(
        ValueError,
        match=rf"lbs gives vertex 17 a NaN or infinite position at t = 0.2 s \(its heaviest bone: {W[17].argmax()}",
    ):
        check_finite_frames(frames, [0.0, 0.1, 0.2], W, c, "lbs")


def test_memory_is_checked_before_frames_are_allocated(tmp_path):
    c = ws.demo_character()
    for call, words in (
        (lambda: ws.animate(c, duration=2.5e5, device="cpu"), "would need .* GiB, this machine has"),
        (lambda: next(ws.iter_frames(c, duration=1e13, device="cpu")), "more than warpskin plays in one call"),
        (lambda: ws.frame_times(c.animation, duration=1e13), "more than warpskin plays in one call"),
    ):
        tracemalloc.start()
        with pytest.raises(ValueError, match=words):
            call()
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        assert peak < 2**28  # refused before the frames (or their times) were allocated
    # a keyframe at 1e7 s: a bake of its clip would make 3e8 frames
    path = small_file(
        tmp_path,
        "late.glb",
        mutate=lambda doc, writer: doc.update(
            animations=[
                {
                    "samplers": [
                        {
                            "input": writer.accessor(np.array([[0.0], [1e7]]), 5126, "SCALAR"),
                            "output": writer.accessor(np.array([[0, 0, 0, 1.0], [0, 0, 1, 0.0]]), 5126, "VEC4"),
                        }
                    ],
                    "channels": [{"sampler": 0, "target": {"node": 0, "path": "rotation"}}],
                }
            ]
        ),
    )
    out = tmp_path / "late.usdc"
    r = run("export", str(path), "--out", str(out), "--method", "lbs", "--no-progress", timeout=60)
    one_error_line(r, "3e+08 frames, more than warpskin plays in one call")
    assert not out.exists()
    with pytest.raises(ValueError, match="more than warpskin plays in one call"):
        ws.animate(ws.load_character(path), device="cpu")
    source = ws.save_character(c, tmp_path / "arm")
    r = run("export", str(source), "--out", str(out), "--duration", "1e6", "--no-progress", timeout=60)  # 3e7 frames
    one_error_line(r, "more than warpskin plays in one call")
    r = run(
        "export", str(source), "--out", str(out), "--duration", "1e5", "--fps", "50", "--no-progress", timeout=60
    )  # 5e6 frames
    one_error_line(r, "GiB")
    assert not out.exists()


def test_an_existing_folder_as_output_is_one_line_before_work(tmp_path):
    c = ws.demo_character()
    source = ws.save_character(c, tmp_path / "arm")
    for name, args in (("x.glb", []), ("x.usdc", ["--method", "dqs"]), ("w.npz", None), ("x.mp4", None)):
        folder = tmp_path / name
        folder.mkdir()
        if name == "w.npz":
            r = run("weights", str(source), "--out", str(folder))
        elif name == "x.mp4":
            r = run("render", str(source), "--out", str(folder), "--no-progress")
        else:
            r = run("export", str(source), "--out", str(folder), "--no-progress", *args)
        one_error_line(r, "is a folder")
        assert list(folder.iterdir()) == []
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "arm",
        "w.npz",
        "x.glb",
        "x.mp4",
        "x.usdc",
    ]  # no .partial beside them
    with pytest.raises(ValueError, match="is a folder"):
        ws.save_gltf(tmp_path / "x.glb", c)
    with pytest.raises(ValueError, match="is a folder"):
        ws.save_usd(tmp_path / "x.usdc", ws.animate(c, times=[0.0], device="cpu"), c.mesh)
    with pytest.raises(OSError, match="is a folder"):
        ws.save_weights(tmp_path / "w.npz", np.ones((3, 1)))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["arm", "w.npz", "x.glb", "x.mp4", "x.usdc"]


@pytest.mark.parametrize(
    "args, words",
    [
        (["--fps", "nan"], "positive number of frames per second"),
        (["--fps", "-3"], "positive number"),
        (["--duration", "inf"], "duration in seconds"),
    ],
)
def test_bad_numbers_on_the_command_line(tmp_path, args, words):
    source = ws.save_character(ws.demo_character(), tmp_path / "arm")
    r = run("render", str(source), "--out", str(tmp_path / "x.mp4"), *args)
    assert r.returncode == 2 and words in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert not (tmp_path / "x.mp4").exists()


def test_ctrl_c_as_the_command_exits_leaves_no_new_file(tmp_path):
    """A Ctrl-C after the work is done, while the interpreter shuts down (here from an atexit
    hook), exits 130 with one line and takes back the file written."""
    source = ws.save_character(ws.demo_character(), tmp_path / "arm")
    out = tmp_path / "arm.glb"
    script = (
        "import atexit, os, signal, sys, time\n"
        "import warpskin.cli as cli\n"
        "atexit.register(lambda: (os.kill(os.getpid(), signal.SIGINT), time.sleep(2)))\n"
        f"sys.argv = ['warpskin', 'export', {str(source)!r}, '--out', {str(out)!r}, '--no-progress']\n"
        "sys.exit(cli.main())\n"
    )
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300)
    assert r.returncode == 130, (r.returncode, r.stderr)
    assert r.stderr.strip().splitlines() == ["warpskin: interrupted"]
    assert not out.exists()


def test_unnormalized_weights_are_normalized_with_one_warning(tmp_path):
    W = np.tile([1.0, 0, 0, 0], (4, 1))
    W[1] = [1.75, 0, 0, 0]
    W[3] = [0.5, 0, 0, 0]
    path = small_file(tmp_path, "sums.glb", weights=W)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        c = ws.load_character(path)
    messages = [str(w.message) for w in caught]
    assert len(messages) == 1 and str(path) in messages[0] and "2 vertices" in messages[0] and "1.75" in messages[0], (
        messages
    )
    np.testing.assert_allclose(c.weights.sum(1), 1.0)
    doc_path = tmp_path / "w.npz"
    np.savez(doc_path, weights=np.array([[1.75, 0.0], [0.5, 0.5]]))
    with pytest.warns(
        UserWarning, match=r"w.npz: the weights of 1 vertices do not sum to 1 \(the farthest sums to 1.75\)"
    ):
        loaded = ws.load_weights(doc_path)
    np.testing.assert_allclose(loaded, [[1.0, 0.0], [0.5, 0.5]])


def test_default_weights_are_intrinsic_and_solved_once(monkeypatch):
    from warpskin import playback, weights

    c = ws.demo_character()
    calls = []
    solve = weights.harmonic_weights
    monkeypatch.setattr(weights, "harmonic_weights", lambda *a, **k: calls.append(k) or solve(*a, **k))
    W = playback.default_weights(c)
    assert calls[0]["laplacian"] == "intrinsic" and W.min() >= -1e-12 and W.max() <= 1 + 1e-12
    np.testing.assert_allclose(
        W, solve(c.mesh, c.handles, skeleton=c.skeleton, unhandled="nearest", laplacian="intrinsic")
    )
    frames = ws.animate(c, times=[0.0, 0.3], device="cpu")
    assert playback.default_weights(c) is W and len(calls) == 1  # animate and later calls reuse it
    np.testing.assert_allclose(frames, ws.animate(c, times=[0.0, 0.3], weights=W, device="cpu"))
    c.handles = c.handles.copy()
    c.handles[0] = -1  # new handles: solved again
    playback.default_weights(c)
    assert len(calls) == 2


def test_per_face_frames_peak_under_twice_their_size():
    c = ws.demo_character()
    ws.animate(c, method="face", times=[0.0, 0.5], device="cpu")  # compiled, the character's weights solved
    tracemalloc.start()
    frames = ws.animate(c, method="face", fps=120, device="cpu")
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert frames.shape[0] >= 100 and peak <= 2.0 * frames.nbytes, peak / frames.nbytes


USD_STREAM = """
import sys
import numpy as np
import warpskin as ws
from warpskin.mesh import Mesh

n, chunk = 20000, 16
rng = np.random.default_rng(0)
mesh = Mesh(rng.normal(size=(n, 3)), rng.integers(0, n, (2 * n, 3)))
marks = []

def rss():
    return int(open("/proc/self/statm").read().split()[1]) * 4096

def frames():
    for i in range(200):
        if i in (40, 199):
            marks.append(rss())
        yield np.full((chunk, n, 3), float(i), dtype=np.float32)

ws.save_usd(sys.argv[1], frames(), mesh)
print((marks[1] - marks[0]) / (chunk * n * 12))
"""


@pytest.mark.skipif(not os.path.exists("/proc/self/statm"), reason="reads the process's size from /proc")
def test_streaming_save_usd_holds_a_bounded_window(tmp_path):
    """3,200 frames in 200 chunks: after the first 40 the process grows by a few chunks at
    most, the allocator's slack (it grew by about a chunk per chunk when the stage kept every
    sample in memory)."""
    pytest.importorskip("pxr")
    r = subprocess.run(
        [sys.executable, "-c", USD_STREAM, str(tmp_path / "s.usdc")], capture_output=True, text=True, timeout=300
    )
    assert r.returncode == 0, r.stderr
    assert float(r.stdout.strip()) <= 4.0, r.stdout
