"""The held-bone research kernels (bench/held_kernels.py, not dispatched) against the
dense references of test_skinning, and their reload share against a thread-by-thread
walk written here."""

import numpy as np
import pytest
from test_skinning import bench_module, dense_dqs, dense_lbs, kernel_inputs, random_rig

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


@pytest.mark.parametrize("per_frame_rest", [False, True])
@pytest.mark.parametrize("order", ["sorted", "shuffled"])
def test_held_bone_kernels_against_dense(device, rng, per_frame_rest, order):
    """Each held-bone kernel (affine and rigid LBS, DQS with and without the hemisphere
    check) launched directly, n not a multiple of a run, several vertices a thread, on a
    sorted mesh (bones held) and a shuffled one (reloads), zero-weight slots, one rest
    shape per frame, and into a strided output whose gaps must stay NaN."""
    import warp as wp

    from warpskin import device as dev

    hb = bench_module("held_kernels")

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
    """held_kernels.held_bone_reloads by walking each thread's vertices one by one."""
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
    held_bone_reloads = bench_module("held_kernels").held_bone_reloads
    n, K = 3000, 12
    _, ids, w, _, _ = sorted_rig(rng, n, K, 1, zero_slots=True)
    for M in (1, 4, 16):
        for case in (ids, ids[rng.permutation(n)]):
            weights = w if case is ids else w[rng.permutation(n)]
            assert held_bone_reloads(case, weights, M) == pytest.approx(walked_reloads(case, weights, M))
    # a mesh whose every run shares its bones reloads once a thread and slot
    same = np.tile(np.arange(4, dtype=np.int32), (32 * 16, 1))
    assert held_bone_reloads(same, np.full((32 * 16, 4), 0.25), 16) == pytest.approx(1 / 16)
