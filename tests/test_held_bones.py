"""The held-bone kernels (kernels/held_bones.py) against the dense references of
test_skinning, and warpskin.kernel_choice's reload share against a thread-by-thread
walk written here."""

import numpy as np
import pytest
from test_skinning import dense_dqs, dense_lbs, kernel_inputs, mesh_of, random_rig

from warpskin import Skinner
from warpskin.kernel_choice import held_bone_reloads, skinning_kernel
from warpskin.weights import prune_influences


def sorted_rig(rng, n, K, L, zero_slots):
    """A random 4-influence rig with its vertices sorted by bone ids (long runs of the
    same bones, so the kernels hold them), some vertices' last slots weighing 0."""
    V, W, q, t = random_rig(rng, n=n, K=K, L=L)
    ids, w = prune_influences(W, 4)
    if zero_slots:
        drop = rng.uniform(size=(n, 4)) < [0.0, 0.2, 0.4, 0.6]
        drop = np.cumsum(drop, axis=1) > 0  # a slot past a dropped one is dropped too: heaviest first
        w = np.where(drop, 0.0, w)
        w /= w.sum(axis=1, keepdims=True)
    order = np.lexsort(ids.T[::-1])
    return V[order], ids[order], w[order], q, t


def dense_weights(ids, w, K):
    Wk = np.zeros((len(ids), K))
    np.put_along_axis(Wk, ids, w, axis=1)
    return Wk


@pytest.mark.parametrize("per_frame_rest", [False, True])
@pytest.mark.parametrize("order", ["sorted", "shuffled"])
def test_held_bone_kernels_against_dense(device, rng, per_frame_rest, order):
    """Each held-bone kernel (affine and rigid LBS, DQS with and without the hemisphere
    check) launched directly, n not a multiple of a run, several vertices a thread, on a
    sorted mesh (bones held) and a shuffled one (reloads), zero-weight slots, one rest
    shape per frame, and into a strided output whose gaps must stay NaN."""
    import warp as wp

    from warpskin import device as dev
    from warpskin.kernels import held_bones as hb

    n, K, L = 1000, 9, 5
    V, ids, w, q, t = sorted_rig(rng, n, K, L, zero_slots=True)
    if order == "shuffled":
        perm = rng.permutation(n)
        V, ids, w = V[perm], ids[perm], w[perm]
    pose, rest, bone_ids, weights, dense = kernel_inputs(device, rng, V, (ids, w, K), q, t, per_frame_rest)
    tolerance = 2e-5 * (1 + np.abs(V).max())
    cases = [
        (hb.skin_lbs_held4, [pose.lbs_rows], dense(dense_lbs)),
        (hb.skin_lbs_held_rigid4, [pose.rigid_rows], dense(dense_lbs)),
        (hb.skin_dqs_held4, [pose.dual_real, pose.dual_dual, 1], dense(dense_dqs)),
        (hb.skin_dqs_held4, [pose.dual_real, pose.dual_dual, 0], dense(dense_dqs, check=False)),
    ]
    for kernel, bones, expected in cases:
        for M in (1, 3, 16):
            count = hb.held_launch_count(n, L, M)
            both = wp.full(2 * L * n, wp.vec3(np.nan), dtype=wp.vec3, device=device)
            dev.launch(kernel, count, [rest, bone_ids, weights, *bones, M], [both[1::2]], device=device)
            both = both.numpy().reshape(L, n, 2, 3)
            np.testing.assert_allclose(both[:, :, 1], expected, atol=tolerance, err_msg=f"{kernel.key} M={M}")
            assert np.isnan(both[:, :, 0]).all(), kernel.key


def walked_reloads(ids, w, M):
    """held_bone_reloads by walking each thread's vertices one by one."""
    n = len(ids)
    loads = weighted = 0
    for run_start in range(0, n, 32 * M):
        for lane in range(32):
            held = [None] * 4
            for j in range(M):
                i = run_start + lane + 32 * j
                if i >= n:
                    break
                for s in range(4):
                    if w[i, s] != 0:
                        weighted += 1
                        if held[s] != ids[i, s]:
                            loads += 1
                            held[s] = ids[i, s]
    return loads / weighted


def test_held_bone_reloads_against_a_walk(rng):
    n, K = 3000, 12
    _, ids, w, _, _ = sorted_rig(rng, n, K, 1, zero_slots=True)
    for M in (1, 4, 16):
        for case in (ids, ids[rng.permutation(n)]):
            weights = w if case is ids else w[rng.permutation(n)]
            assert held_bone_reloads(case, weights, M) == pytest.approx(walked_reloads(case, weights, M))
    # a mesh whose every run shares its bones reloads once a thread and slot
    same = np.tile(np.arange(4, dtype=np.int32), (32 * 16, 1))
    assert held_bone_reloads(same, np.full((32 * 16, 4), 0.25), 16) == pytest.approx(1 / 16)


def test_held_bones_dispatch_rule(monkeypatch):
    """With no limit (HELD_RELOAD_LIMIT None) the frame tiles stay, and the mesh's share is
    not even computed; with one, the held-bone entry at or below it, on a GPU, several
    frames and four influences only, and never for bones that scale."""
    from warpskin import kernel_choice as kc

    def never():
        raise AssertionError("the reload share was computed with no limit to compare it with")

    monkeypatch.setattr(kc, "HELD_RELOAD_LIMIT", None)
    assert skinning_kernel("lbs", 8, 4, True, rigid=True, held_reloads=never) == kc.LBS[(True, True, True, True)]
    monkeypatch.setattr(kc, "HELD_RELOAD_LIMIT", 0.25)
    assert skinning_kernel("lbs", 8, 4, True, rigid=True, held_reloads=lambda: 0.1) == kc.HELD[("lbs", True)]
    assert skinning_kernel("lbs", 8, 4, True, held_reloads=lambda: 0.25) == kc.HELD[("lbs", False)]
    assert skinning_kernel("dqs", 8, 4, True, held_reloads=lambda: 0.1) == kc.HELD[("dqs", True)]
    assert skinning_kernel("lbs", 8, 4, True, held_reloads=lambda: 0.5) == kc.LBS[(True, True, True, False)]
    assert skinning_kernel("dqs", 8, 4, True, held_reloads=lambda: None) == kc.DQS[(True, True, True)]
    assert skinning_kernel("lbs", 8, 4, False, held_reloads=never) == kc.LBS[(True, True, False, False)]
    assert skinning_kernel("lbs", 1, 4, True, held_reloads=never) == kc.LBS[(False, True, True, False)]
    assert skinning_kernel("lbs", 8, 3, True, held_reloads=never) == kc.LBS[(True, False, True, False)]
    assert skinning_kernel("dqs", 8, 4, True, scaled=True, held_reloads=never) == kc.DQS_SCALED


def test_skinner_launches_held_bone_kernels(device, rng, monkeypatch):
    """The Skinner's own lbs and dqs calls, made to choose the held-bone kernels (on every
    device: the launch shape is the Skinner's), against the dense references, on a sorted
    and a shuffled vertex order; its reload share against the walk (GPU; None on the CPU)."""
    import warpskin.skinning as skinning_module
    from warpskin import kernel_choice as kc

    def held_choice(method, num_frames, num_influences, on_gpu, scaled=False, rigid=False, held_reloads=None):
        return kc.HELD[(method, bool(rigid))]

    monkeypatch.setattr(skinning_module, "skinning_kernel", held_choice)
    n, K, L = 4000, 6, 4
    V, ids, w, q, t = sorted_rig(rng, n, K, L, zero_slots=True)
    for order in (np.arange(n), rng.permutation(n)):
        sk = Skinner(mesh_of(V[order]), None, influences=(ids[order], w[order], K), device=device)
        if device == "cpu":
            assert sk.held_reloads is None
        else:
            assert sk.held_reloads == pytest.approx(walked_reloads(ids[order], w[order], kc.HELD_VERTICES_PER_THREAD))
        Wk = dense_weights(ids[order], w[order], K)
        tolerance = 2e-5 * (1 + np.abs(V).max())
        np.testing.assert_allclose(sk.lbs(q, t), dense_lbs(V[order], Wk, q, t), atol=tolerance)
        np.testing.assert_allclose(sk.dqs(q, t), dense_dqs(V[order], Wk, q, t), atol=tolerance)
