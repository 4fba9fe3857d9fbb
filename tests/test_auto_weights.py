"""Automatic weights: the inside test against an analytic box, stub bones, the
bones= restriction of select_handles, and LBS with automatic weights against LBS
with the artist weights of the shared glTF files."""
import warnings

import numpy as np
import pytest

from conftest import SHARED_DATA, load_shared
from warpskin import Mesh, Skeleton, auto_weights, select_handles
from warpskin.automatic_weights import auto_handles, extend_stub_bones, inside_segments
from warpskin.handles import jaccard_per_bone


def box_mesh(lo, hi):
    """A closed axis-aligned box, 8 vertices and 12 outward triangles."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    V = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    F = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                  [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
    return Mesh(V, F)


def test_inside_segments_clip_to_an_analytic_box(rng):
    """Random segments clipped to the unit box: the clipped ends are the first and
    last of the 33 samples inside the box by the analytic test (|x_i| < 1)."""
    import igl  # noqa: F401 (the inside test needs libigl)

    box = box_mesh([-1, -1, -1], [1, 1, 1])
    H, T = rng.uniform(-2, 2, size=(40, 3)), rng.uniform(-2, 2, size=(40, 3))
    h, t, any_inside = inside_segments(box, H, T)
    s = np.linspace(0, 1, 33)
    for k in range(len(H)):
        samples = H[k] + s[:, None] * (T[k] - H[k])
        inside = np.all(np.abs(samples) < 1, axis=1)
        assert any_inside[k] == inside.any()
        if inside.any():
            idx = np.flatnonzero(inside)
            np.testing.assert_allclose(h[k], samples[idx[0]], atol=1e-12)
            np.testing.assert_allclose(t[k], samples[idx[-1]], atol=1e-12)


def test_stub_leaf_bones_extend_along_their_parent():
    """A leaf of 1% of its parent's length reaches on by the parent's length; a long
    leaf and inner bones keep their tails."""
    heads = np.array([[0, 0, 0], [0, 1, 0], [0, 2, 0], [1, 0, 0]], float)
    tails = np.array([[0, 1, 0], [0, 2, 0], [0, 2.01, 0], [2, 0, 0]], float)
    skel = Skeleton(heads, tails, np.array([-1, 0, 1, 0]))
    out = extend_stub_bones(skel)
    np.testing.assert_allclose(out[2], [0, 3, 0])  # parent 1 runs (0,1,0) -> (0,2,0), length 1
    np.testing.assert_allclose(out[[0, 1, 3]], tails[[0, 1, 3]])


def test_select_handles_ignores_bones_left_out():
    c = load_shared("hand")
    K = c.skeleton.num_bones
    keep = np.arange(0, K, 2)
    h = select_handles(c.mesh, c.skeleton, bones=keep)
    assert set(np.unique(h[h >= 0])) <= set(keep)
    assert np.sum(h >= 0) > 0  # the kept bones still take handles
    with pytest.raises(ValueError, match="bones must be"):
        select_handles(c.mesh, c.skeleton, bones=[K])


@pytest.mark.parametrize("name", ["hand", "context-aware", "cylinder"])
def test_auto_weights_course_characters(name):
    """In [0, 1] to 1e-9, rows summing to 1, and handles closer to the reference
    handles than select_handles' (measured: hand 0.564 -> 0.642, context-aware 0.254 -> 0.453)."""
    c = load_shared(name)
    K = c.skeleton.num_bones
    W = auto_weights(c.mesh, c.skeleton)
    assert W.shape == (c.mesh.num_vertices, K)
    assert W.min() >= -1e-9 and W.max() <= 1 + 1e-9
    np.testing.assert_allclose(W.sum(axis=1), 1, atol=1e-9)
    ours = np.nanmean(jaccard_per_bone(auto_handles(c.mesh, c.skeleton), c.handles, K))
    today = np.nanmean(jaccard_per_bone(select_handles(c.mesh, c.skeleton), c.handles, K))
    assert ours >= today - 0.01  # cylinder: 0.995 vs 0.996
    if name == "hand":
        assert ours >= 0.6  # the target (context-aware's 0.6 is not reached)
    if name == "context-aware":
        assert ours >= 0.4


def lbs_distance_to_artist(character, W):
    """Per vertex and frame (over every animation), |LBS(W) - LBS(artist)| / size."""
    import warpskin as ws

    out = []
    for name in character.animations:
        a = ws.animate(character, animation=name, weights=character.weights, dtype=np.float32)
        b = ws.animate(character, animation=name, weights=W, dtype=np.float32)
        out.append((np.linalg.norm(a - b, axis=-1) / character.mesh.size).ravel())
    return np.concatenate(out)


# measured (bench/auto_weights.py): Fox mean 0.545%, Soldier 0.492%; the bounds guard against regressions
@pytest.mark.parametrize("name, mean_bound", [("Fox", 0.006), ("Soldier", 0.0055)])
def test_auto_weights_follow_the_artist_weights_of_gltf_rigs(name, mean_bound):
    from warpskin.character import load_gltf_character

    path = SHARED_DATA / "gltf" / f"{name}.glb"
    if not path.is_file():
        pytest.skip(f"{path} not present")
    c = load_gltf_character(path)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        W = auto_weights(c.mesh, c.skeleton)
    assert W.min() >= -1e-9 and W.max() <= 1 + 1e-9
    np.testing.assert_allclose(W.sum(axis=1), 1, atol=1e-9)  # no vertex left unweighted
    d = lbs_distance_to_artist(c, W)
    assert d.mean() <= mean_bound
    if name == "Fox":
        # the surface-aware rule beats the nearest-bone rule on the same solve (Fox 0.545% vs 0.80%;
        # Soldier 0.492% vs 0.526%, a smaller gap left untested here)
        plain = lbs_distance_to_artist(c, auto_weights(c.mesh, c.skeleton, handles="nearest"))
        assert d.mean() < plain.mean()


def test_auto_weights_rejects_unknown_rule():
    c = load_shared("cylinder")
    with pytest.raises(ValueError, match="handles must be one of"):
        auto_weights(c.mesh, c.skeleton, handles="heat")
