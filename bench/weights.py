"""Harmonic weights benchmark: warpskin against igl.harmonic on the same input."""

from __future__ import annotations

import harness
import numpy as np

import warpskin as ws


def bench_weights(character, target):
    """Harmonic weights on an upsampled character: warpskin vs igl.harmonic, same input."""
    import igl

    c = character
    V, F = ws.mesh.upsample(c.mesh.vertices, c.mesh.faces, target)
    mesh = ws.Mesh(V, F)  # handles for the new vertices: geometric selection
    h = ws.select_handles(mesh, c.skeleton)
    b = np.flatnonzero(h >= 0)
    bc = np.zeros((b.size, c.skeleton.num_bones))
    bc[np.arange(b.size), h[b]] = 1
    K = c.skeleton.num_bones
    free = int((h < 0).sum())
    ours_fn, igl_fn = (lambda: ws.harmonic_weights(mesh, h, num_bones=K)), (lambda: igl.harmonic(V, F, b, bc, 1))
    # alternate ours and igl's, three times each: this VM's speed drifts
    ours, ref, ratio = harness.paired(ours_fn, igl_fn, device="cpu", repeats=3, warmup=0)
    harness.record(
        device="cpu",
        case=f"{c.name} upsampled",
        method="harmonic weights",
        vertices=len(V),
        bones=K,
        ms_per_frame=1e3 * ours,
        ratio=ratio,
        note=f"ratio = igl.harmonic ({ref:.3g} s) / warpskin time, median of paired runs; {free} free "
        f"vertices, sparse Cholesky (libigl/Eigen), {K} rhs",
    )
    superlu_fn = lambda: ws.harmonic_weights(mesh, h, num_bones=K, engine="superlu")  # noqa: E731 (the fallback where libigl lacks the Cholesky API)
    ours_lu, ref_lu, ratio_lu = harness.paired(superlu_fn, igl_fn, device="cpu", repeats=3, warmup=0)
    harness.record(
        device="cpu",
        case=f"{c.name} upsampled",
        method="harmonic weights (SuperLU fallback)",
        vertices=len(V),
        bones=K,
        ms_per_frame=1e3 * ours_lu,
        ratio=ratio_lu,
        note=f"ratio = igl.harmonic ({ref_lu:.3g} s) / warpskin time, median of paired runs",
    )
    return mesh
