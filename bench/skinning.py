"""Skinning benchmarks: LBS and DQS on synthetic rigs (against dense NumPy and
PyTorch LBS in the smplx style), on the characters, a short animation in one launch,
and chunked CPU launches.

Bytes count inputs read once and outputs written once, float32: LBS/DQS per vertex
and frame 12 (rest) + 8k (ids, weights) + 12 (out).
"""

from __future__ import annotations

import functools

import harness
import numpy as np
import warp as wp

import warpskin as ws
from warpskin import device as dev


@functools.lru_cache(maxsize=1)
def _synthetic_points(n, K, k, seed):
    rng = np.random.default_rng(seed)
    V = rng.standard_normal(size=(n, 3), dtype=np.float32).astype(np.float64)
    # k distinct bones per vertex: a random start and stride modulo K
    ids = ((rng.integers(0, K, n)[:, None] + np.arange(k)[None] * max(1, K // k)) % K).astype(np.int32)
    # Dirichlet(1, ..., 1) weights: normalized exponentials, heaviest first
    e = rng.standard_exponential(size=(n, k), dtype=np.float32)
    w = -np.sort(-(e / e.sum(axis=1, keepdims=True)), axis=1)
    return V, ids, w


def synthetic_rig(n, K, L, k=4, seed=0, coherent=False):
    """Points (n, 3), influences (ids, weights (n, k) heaviest first, K) and
    transforms (L, K); the points and influences are reused across L.

    Each vertex's bones are drawn at random: neighbouring vertices share none,
    the worst case for the GPU's gathers of bone transforms. coherent=True sorts
    the rows by their first bone, so that neighbouring vertices share bones, as
    they do on a real mesh; the bytes and the arithmetic are the same."""
    V, ids, w = _synthetic_points(n, K, k, seed)
    if coherent:
        order = np.argsort(ids[:, 0], kind="stable")
        ids, w = ids[order], w[order]
    rng = np.random.default_rng(seed + L)
    q = rng.normal(size=(L, K, 4))
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    t = rng.normal(size=(L, K, 3))
    return V, (ids, w, K), q, t


def dense_weights(n, K, influences):
    """(n, K) float64 dense weights of pruned influences, for the dense peers (None past 2e8 entries)."""
    ids, w, _ = influences
    if n * K > 2e8:
        return None
    W = np.zeros((n, K), dtype=np.float64)
    np.put_along_axis(W, ids.astype(np.int64), w.astype(np.float64), axis=1)
    return W


def lbs_bytes(n, k, L, K):
    return n * (12 + 8 * k) + L * n * 12 + L * K * (36 + 12)


def numpy_dense_lbs(V, W, A):
    """smplx-style dense LBS in NumPy: T = W @ A (n, 12), then a 3x4 per vertex."""
    T = (W @ A.reshape(A.shape[0], 12)).reshape(-1, 3, 4)
    return np.einsum("nij,nj->ni", T[:, :, :3], V) + T[:, :, 3]


def bone_matrices(q, t):
    R = ws.rotations.quaternion_to_matrix(q)
    return np.concatenate([R, t[..., None]], axis=-1)  # (L, K, 3, 4)


def torch_lbs(torch, device):
    def run(V, W, A):
        T = (W @ A.reshape(A.shape[0], 12)).reshape(-1, 3, 4)
        return torch.einsum("nij,nj->ni", T[:, :, :3], V) + T[:, :, 3]

    return run


def bench_skinning(device, n, K, L, *, label, peers=True, threads=None, repeats=7, coherent=False):
    V, influences, q, t = synthetic_rig(n, K, L, coherent=coherent)
    mesh = ws.Mesh(V, np.zeros((0, 3), dtype=np.int64))
    sk = ws.Skinner(mesh, None, influences=influences, device=device, threads=threads)
    pose = sk.pose(q, t)
    out = wp.empty(L * n, dtype=wp.vec3, device=device)
    k = sk.num_influences
    nbytes = lbs_bytes(n, k, L, K)
    calls = {"lbs": lambda: sk.lbs_device(pose, out), "dqs": lambda: sk.dqs_device(pose, out)}
    gpu = not wp.get_device(device).is_cpu
    # On the GPU, launches stream back to back (as frames of an animation do, and as
    # the copy baseline is timed), so the host's launch cost overlaps the kernels;
    # one synchronized call, which pays it in full, goes in the note.
    inner = harness.STREAMED_LAUNCHES if gpu else 1
    lbs, dqs, ratio = harness.paired(calls["lbs"], calls["dqs"], device=device, repeats=repeats, inner=inner)
    results = {"lbs": lbs, "dqs": dqs}
    for method, sec in results.items():
        row = dict(
            device=str(device),
            case=label,
            method=method,
            vertices=n,
            bones=K,
            frames=L,
            ms_per_frame=1e3 * sec / L,
            mvert_per_s=n * L / sec / 1e6,
            gb_per_s=nbytes / sec / 1e9,
        )
        row["pct_copy"] = harness.RESULTS.pct_copy(device, row["gb_per_s"])
        notes = []
        if method == "dqs":
            row["ratio"] = ratio
            notes.append("ratio = DQS / LBS time (median of paired runs)")
        if gpu:
            single = harness.timeit(calls[method], device=device, repeats=repeats)
            notes.append(f"{inner} launches back to back; one synchronized call {1e3 * single:.3g} ms")
        row["note"] = "; ".join(notes)
        harness.record(**row)
    if peers and L == 1:
        A = bone_matrices(q, t)[0]
        W = dense_weights(n, K, influences)
        if str(device) == "cpu" and W is not None:
            sec = harness.host_time(lambda: numpy_dense_lbs(V, W, A), repeats=3)
            harness.record(
                device="cpu",
                case=label,
                method="numpy-dense-lbs",
                vertices=n,
                bones=K,
                frames=1,
                ms_per_frame=1e3 * sec,
                mvert_per_s=n / sec / 1e6,
                ratio=sec / results["lbs"],
                note="ratio = peer / warpskin LBS",
            )
        torch = harness.torch_or_none()
        if torch is not None and W is not None:
            tdev = "cpu" if str(device) == "cpu" else "cuda"
            Vt = torch.tensor(V, dtype=torch.float32, device=tdev)
            Wt = torch.tensor(W, dtype=torch.float32, device=tdev)
            At = torch.tensor(A, dtype=torch.float32, device=tdev)
            run = torch_lbs(torch, tdev)

            def call():
                run(Vt, Wt, At)
                if tdev == "cuda":
                    torch.cuda.synchronize()

            sec = harness.host_time(call, repeats=7, warmup=2)
            harness.record(
                device=str(device),
                case=label,
                method="torch-dense-lbs",
                vertices=n,
                bones=K,
                frames=1,
                ms_per_frame=1e3 * sec,
                mvert_per_s=n / sec / 1e6,
                ratio=sec / results["lbs"],
                note="ratio = peer / warpskin LBS",
            )
    return results


def bench_threads(device_cpu, n, K):
    """One single-threaded Warp CPU launch vs the chunked thread-pool launch."""
    V, influences, q, t = synthetic_rig(n, K, 1)
    mesh = ws.Mesh(V, np.zeros((0, 3), dtype=np.int64))
    out = wp.empty(n, dtype=wp.vec3, device="cpu")
    runs = {}
    for threads in (1, None):
        sk = ws.Skinner(mesh, None, influences=influences, device="cpu", threads=threads)
        pose = sk.pose(q, t)
        runs[threads] = lambda sk=sk, pose=pose: sk.lbs_device(pose, out)
    chunked, single, speedup = harness.paired(runs[None], runs[1], device="cpu", repeats=15)  # ratio = single / chunked
    res = {1: single, None: chunked}
    harness.record(
        device="cpu",
        case=f"threads ({dev.cpu_threads()} cores)",
        method="lbs chunked vs single launch",
        vertices=n,
        bones=K,
        frames=1,
        ms_per_frame=1e3 * res[None],
        ratio=speedup,
        note=f"ratio = single-launch / chunked time, median of paired runs ({1e3 * res[1]:.3g} ms single)",
    )


def bench_small_batched(device, character):
    """A 5k-vertex character's 200-frame animation: one batched launch, and a CUDA graph."""
    c = character
    W = harness.character_weights(c)
    anim = c.animation.resample(duration=200 / 30 - 1 / 30, fps=30)
    R, t = ws.forward_kinematics(c.skeleton, anim.rotations, anim.root_positions, device=device)
    L = R.shape[0]
    sk = ws.Skinner(c.mesh, W, device=device)
    pose = sk.pose(R, t)
    out = wp.empty(L * c.mesh.num_vertices, dtype=wp.vec3, device=device)
    for method, fn in (("lbs", lambda: sk.lbs_device(pose, out)), ("dqs", lambda: sk.dqs_device(pose, out))):
        sec = harness.timeit(fn, device=device, repeats=21, inner=10)
        note = "whole animation, one launch"
        if not wp.get_device(device).is_cpu:
            with wp.ScopedCapture(device=device) as capture:
                for _ in range(10):
                    fn()
            graph = capture.graph
            g = harness.timeit(lambda: wp.capture_launch(graph), device=device, repeats=21) / 10
            note += f"; CUDA graph replay {1e3 * g:.3g} ms"
        harness.record(
            device=str(device),
            case=f"{c.name} x {L} frames",
            method=method,
            vertices=c.mesh.num_vertices,
            bones=c.skeleton.num_bones,
            frames=L,
            ms_per_frame=1e3 * sec / L,
            mvert_per_s=c.mesh.num_vertices * L / sec / 1e6,
            note=note + f"; {1e3 * sec:.3g} ms total",
        )


def bench_character(device, c):
    """LBS/DQS/per-face on a real character, one frame per launch and all frames."""
    W = harness.character_weights(c)
    R, t = ws.forward_kinematics(c.skeleton, c.animation.rotations, c.animation.root_positions, device=device)
    n = c.mesh.num_vertices
    sk = ws.Skinner(c.mesh, W, skeleton=c.skeleton, device=device)
    pose1 = sk.pose(R[:1], t[:1])
    out = wp.empty(n, dtype=wp.vec3, device=device)
    lbs, dqs, ratio = harness.paired(
        lambda: sk.lbs_device(pose1, out), lambda: sk.dqs_device(pose1, out), device=device
    )
    harness.record(
        device=str(device),
        case=c.name,
        method="lbs",
        vertices=n,
        bones=c.skeleton.num_bones,
        frames=1,
        ms_per_frame=1e3 * lbs,
        mvert_per_s=n / lbs / 1e6,
    )
    harness.record(
        device=str(device),
        case=c.name,
        method="dqs",
        vertices=n,
        bones=c.skeleton.num_bones,
        frames=1,
        ms_per_frame=1e3 * dqs,
        mvert_per_s=n / dqs / 1e6,
        ratio=ratio,
        note="ratio = DQS / LBS time (median of paired runs)",
    )
    return sk, pose1
