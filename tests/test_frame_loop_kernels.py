"""The frame-loop research kernels (bench/prefetch_kernels.py, bench/signbit_kernels.py,
not dispatched) against the dense references of test_skinning."""

import numpy as np
import pytest
from test_skinning import bench_module, dense_dqs, dense_lbs, kernel_inputs, random_rig

from warpskin.weights import prune_influences


@pytest.mark.parametrize("module", ["prefetch_kernels", "signbit_kernels"])
def test_frame_loop_research_kernels_against_dense(device, rng, module):
    """DQS (with and without the hemisphere check) and rigid LBS with each frame's bones
    loaded one frame ahead (prefetch), DQS with the hemisphere check by sign bits
    (signbit), launched directly at several frames a thread (1, 3: 11 frames not a
    multiple of it, 16: all in one tile), on influences some of whose last slots weigh 0,
    into a strided output whose gaps must stay NaN."""
    import warp as wp

    from warpskin import device as dev

    found = bench_module(module)
    n, K, L = 300, 9, 11
    V, W, q, t = random_rig(rng, n=n, K=K, L=L)
    ids, w = prune_influences(W, 4)
    drop = np.cumsum(rng.uniform(size=(n, 4)) < [0.0, 0.2, 0.4, 0.6], axis=1) > 0  # heaviest first stays
    w = np.where(drop, 0.0, w)
    w /= w.sum(axis=1, keepdims=True)
    pose, rest, bone_ids, weights, dense = kernel_inputs(device, rng, V, (ids, w, K), q, t, False)
    tolerance = 2e-5 * (1 + np.abs(V).max())
    dqs = found.skin_dqs_prefetch4 if module == "prefetch_kernels" else found.skin_dqs_signbit4
    cases = [
        (dqs, [pose.dual_real, pose.dual_dual, 1], dense(dense_dqs)),
        (dqs, [pose.dual_real, pose.dual_dual, 0], dense(dense_dqs, check=False)),
    ]
    if module == "prefetch_kernels":
        cases.append((found.skin_lbs_rigid_prefetch4, [pose.rigid_rows], dense(dense_lbs)))
    for kernel, bones, expected in cases:
        for T in (1, 3, 16):
            both = wp.full(2 * L * n, wp.vec3(np.nan), dtype=wp.vec3, device=device)
            dev.launch(kernel, -(-L // T) * n, [rest, bone_ids, weights, *bones, T], [both[1::2]], device=device)
            both = both.numpy().reshape(L, n, 2, 3)
            np.testing.assert_allclose(both[:, :, 1], expected, atol=tolerance, err_msg=f"{kernel.key} T={T}")
            assert np.isnan(both[:, :, 0]).all(), kernel.key
