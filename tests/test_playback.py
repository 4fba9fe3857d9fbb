"""Repeated calls on one character reuse what the first built: its Skinner (and the
per-face factorization inside it) is kept per device, weights and influences, and the
frames stay those of a Skinner built afresh."""

import numpy as np
import pytest
from conftest import SHARED_DATA

import warpskin as ws
from warpskin import playback, stitching


@pytest.fixture
def counts(monkeypatch):
    built = {"skinners": 0, "stitchers": 0}
    skinner_init, stitcher_init = ws.Skinner.__init__, stitching.PoissonStitcher.__init__

    def count_skinner(self, *args, **kwargs):
        built["skinners"] += 1
        skinner_init(self, *args, **kwargs)

    def count_stitcher(self, *args, **kwargs):
        built["stitchers"] += 1
        stitcher_init(self, *args, **kwargs)

    monkeypatch.setattr(ws.Skinner, "__init__", count_skinner)
    monkeypatch.setattr(stitching.PoissonStitcher, "__init__", count_stitcher)
    return built


def test_a_second_call_builds_nothing(counts, device):
    c = ws.demo_character()
    first = {m: ws.animate(c, method=m, times=[0.0, 0.4], device=device) for m in ("lbs", "dqs", "face")}
    built = dict(counts)
    assert built["skinners"] == 1 and built["stitchers"] >= 1
    for m in ("lbs", "dqs", "face"):
        np.testing.assert_array_equal(ws.animate(c, method=m, times=[0.0, 0.4], device=device), first[m])
    assert counts == built  # no Skinner, no factorization the second time
    fresh = ws.Skinner(c.mesh, playback.default_weights(c), skeleton=c.skeleton, device=device)
    pose = playback.bone_pose(c, c.clip(), [0.0, 0.4], device=device)
    np.testing.assert_allclose(fresh.faces(pose), first["face"], atol=1e-6 * c.mesh.size)


@pytest.mark.parametrize("name", ["demo", "gltf/Fox.glb"])
def test_a_second_call_uploads_only_its_pose(name, device, monkeypatch):
    """The second ws.animate(method="face") of a character sends the device only what
    changes with the times asked for (the times, the rig's local transforms at them):
    no weights, no fixed array of the rig or of the clip's keyframes, no factorization."""
    from conftest import load_shared

    from warpskin import device as dev

    c = ws.demo_character() if name == "demo" else load_shared(name)
    ws.animate(c, method="face", times=[0.1], device=device)
    uploads, to_warp = [], dev.to_warp

    def spy(array, dtype, *, device, name="array"):
        uploads.append((name, np.shape(array)))
        return to_warp(array, dtype, device=device, name=name)

    monkeypatch.setattr(dev, "to_warp", spy)
    built = {"stitchers": 0}
    stitcher_init = stitching.PoissonStitcher.__init__

    def count_stitcher(self, *args, **kwargs):
        built["stitchers"] += 1
        stitcher_init(self, *args, **kwargs)

    monkeypatch.setattr(stitching.PoissonStitcher, "__init__", count_stitcher)
    ws.animate(c, method="face", times=[0.3], device=device)
    nodes = c.rig.num_nodes
    per_call = {
        ("local translations", (1, nodes, 3)),
        ("local rotations", (1, nodes, 4)),
        ("local scales", (1, nodes, 3)),
    }
    assert set(uploads) <= per_call and len(uploads) == len(per_call), uploads
    assert built["stitchers"] == 0


@pytest.mark.parametrize("name", ["demo", "gltf/Fox.glb", "gltf/Soldier.glb"])
def test_a_second_call_downloads_only_its_frames(name, device, monkeypatch):
    """The second ws.animate of a character reads back from the device its frames and
    nothing else: no NaN check of the bone matrices (the frames are checked instead), no
    question whether they scale (answered once per clip), no host stage of the per-face
    pipeline. With the SuperLU engine (the CPU's for small meshes), the host adapter of
    the stitch reads its right-hand side and anchors instead, and solves into the frames."""
    import warp as wp
    from conftest import load_shared

    c = ws.demo_character() if name == "demo" else load_shared(name)
    for method in ("lbs", "dqs", "face"):
        first = ws.animate(c, method=method, times=[0.1, 0.2], device=device)
        reads, numpy = [], wp.array.numpy

        def spy(array):
            reads.append(array.shape)
            return numpy(array)

        monkeypatch.setattr(wp.array, "numpy", spy)
        again = ws.animate(c, method=method, times=[0.1, 0.2], device=device)
        monkeypatch.setattr(wp.array, "numpy", numpy)
        np.testing.assert_array_equal(again, first)
        W = playback.default_weights(c)
        k = playback.influence_count(W) if c.weights is not None else 4
        skinner = playback.cached_skinner(c, W, k, device=device)  # the one animate kept
        host_stitch = method == "face" and not skinner.face_blender.face_stitcher.solves_on_device
        if host_stitch:  # per slice of frames (playback.FACE_CHUNKS), its right-hand side and anchors
            slices = len(range(0, 2, -(-2 // playback.FACE_CHUNKS)))
            welded = skinner.face_blender.stitch_mesh[0].num_vertices
            assert len(reads) == 2 * slices and (welded,) in reads, (method, reads)
        else:
            assert reads == [(2 * c.mesh.num_vertices,)], (method, reads)  # the frames themselves


def test_other_weights_get_their_own_skinner(counts, rng):
    c = ws.demo_character()
    W = playback.default_weights(c)
    ws.animate(c, times=[0.2], device="cpu")
    same = np.array(W)  # a writable copy of the same numbers: known by content
    ws.animate(c, times=[0.2], weights=same, device="cpu")
    assert counts["skinners"] == 2  # the character's own (by identity) and the copy (by content)
    ws.animate(c, times=[0.2], weights=same.copy(), device="cpu")
    assert counts["skinners"] == 2
    other = rng.dirichlet(np.ones(c.skeleton.num_bones), c.mesh.num_vertices)
    a = ws.animate(c, times=[0.2], weights=other, device="cpu")
    assert counts["skinners"] == 3
    other[:, :] = rng.dirichlet(np.ones(c.skeleton.num_bones), c.mesh.num_vertices)  # edited in place: new content
    b = ws.animate(c, times=[0.2], weights=other, device="cpu")
    assert counts["skinners"] == 4 and not np.allclose(a, b)
    for _ in range(playback.SKINNERS_KEPT + 2):  # a bounded number kept
        ws.animate(
            c, times=[0.2], weights=rng.dirichlet(np.ones(c.skeleton.num_bones), c.mesh.num_vertices), device="cpu"
        )
    assert len(c.cache["skinners"]) == playback.SKINNERS_KEPT


def test_loaded_characters_own_read_only_arrays():
    path = SHARED_DATA / "gltf" / "Fox.glb"
    if not path.is_file():
        pytest.skip(f"{path} is absent")
    c = ws.load_character(path)
    for a in (c.weights, c.mesh.vertices, c.mesh.faces):
        with pytest.raises(ValueError, match="read-only"):
            a[0] = a[0]


def test_lbs_of_a_rig_skips_the_rigid_split(device, monkeypatch):
    """A glTF clip's pose is built from matrices; LBS reads them alone, so the polar
    split into rigid and scale parts (for DQS and per-face) runs only when asked for."""
    from conftest import load_shared

    from warpskin import pose as pose_module
    from warpskin.kernels import bone_transforms as kb

    c = load_shared("gltf/Soldier.glb")
    splits, launch = [], pose_module.dev.launch

    def spy(kernel, *args, **kwargs):
        splits.append(kernel is kb.split_bone_transforms)
        return launch(kernel, *args, **kwargs)

    monkeypatch.setattr(pose_module.dev, "launch", spy)
    lbs = ws.animate(c, method="lbs", times=[0.2, 0.4], device=device)
    assert not any(splits)
    ws.animate(c, method="dqs", times=[0.2, 0.4], device=device)
    assert sum(splits) == 1
    rigid = playback.bone_pose(c, c.clip(), [0.2, 0.4], device=device)
    assert not rigid.scaled  # Soldier's bones do not scale: LBS of its rotations is the same
    np.testing.assert_allclose(
        lbs,
        ws.Skinner(c.mesh, c.weights, device=device).lbs(rigid.host_rotations, rigid.host_translations),
        atol=1e-5 * c.mesh.size,
    )
