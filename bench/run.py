"""warpskin benchmark: CPU and GPU skinning, weights and stitching against peers.

    python bench/run.py [--quick] [--devices cpu,cuda:0] [--out bench/results/NAME]

Every timing: warm-up first (Warp compiles on first launch), synchronize before
reading the clock, median of repeats. GPU skinning rows time 20 launches back
to back (host launch cost overlaps the kernels, as for the copy baseline) and
note one synchronized call's latency beside. Ratios compare against peers measured in
the same run: NumPy dense LBS, PyTorch dense LBS in the smplx style (when torch
is installed), igl.harmonic, and one scipy back-substitution of the prefactored
Poisson system. Bytes count inputs read once and outputs written once, float32:
LBS/DQS per vertex and frame 12 (rest) + 8k (ids, weights) + 12 (out).
Writes NAME.md (a table) and NAME.json.
"""
from __future__ import annotations

import argparse
import functools
import json
import os
import platform
import statistics
import sys
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import warp as wp  # noqa: E402

import warpskin as ws  # noqa: E402
from warpskin import device as dev  # noqa: E402
from warpskin import sparse_solve  # noqa: E402
from warpskin import weights as weights_module  # noqa: E402

SHARED = Path(os.environ.get("WARPSKIN_SHARED_DATA", Path(__file__).resolve().parent.parent.parent / "shared" / "data"))
ROWS: list[dict] = []
#: GPU skinning rows time this many launches back to back, then synchronize
STREAMED_LAUNCHES = 20


def results_dir() -> Path:
    """bench/results in a source checkout; ./warpskin-bench-results for an installed package."""
    here = Path(__file__).resolve().parent
    if (here.parent / "pyproject.toml").is_file():
        return here / "results"
    return Path.cwd() / "warpskin-bench-results"


def timeit(fn, *, device, repeats=7, warmup=2, inner=1):
    """Median seconds of one call of fn (synchronized), over repeats of ``inner`` calls."""
    for _ in range(warmup):
        fn()
    wp.synchronize_device(device)
    samples = []
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(inner):
            fn()
        wp.synchronize_device(device)
        samples.append((time.perf_counter() - start) / inner)
    return statistics.median(samples)


def paired(fn_a, fn_b, *, device, repeats=11, warmup=2, inner=1):
    """Median seconds of fn_a and fn_b, and the median of their paired ratios
    b / a. The two are timed alternately, so a machine whose speed drifts (a
    shared or throttled CPU) affects both sides of each ratio alike."""
    for _ in range(warmup):
        fn_a()
        fn_b()
    wp.synchronize_device(device)

    def once(fn):
        start = time.perf_counter()
        for _ in range(inner):
            fn()
        wp.synchronize_device(device)
        return (time.perf_counter() - start) / inner

    a, b = [], []
    for _ in range(repeats):
        a.append(once(fn_a))
        b.append(once(fn_b))
    return statistics.median(a), statistics.median(b), statistics.median([y / x for x, y in zip(a, b)])


def host_time(fn, repeats=5, warmup=1):
    for _ in range(warmup):
        fn()
    samples = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        samples.append(time.perf_counter() - start)
    return statistics.median(samples)


#: A running count of the rows measured (a tqdm bar on a terminal; see start_progress).
PROGRESS = None


def start_progress(enabled: bool = True):
    """Count rows on a bar at the foot of the terminal while the table prints above it."""
    global PROGRESS
    from warpskin.progress import bar

    PROGRESS = bar(None, "benchmark", unit="row", enabled=enabled)


def record(**row):
    ROWS.append(row)
    keys = ("device", "case", "method", "vertices", "bones", "frames", "ms_per_frame", "mvert_per_s", "gb_per_s", "pct_copy", "ratio", "note")
    line = " | ".join(f"{row.get(k, '')}" if not isinstance(row.get(k), float) else f"{row[k]:.4g}" for k in keys)
    if PROGRESS is not None and not PROGRESS.disable:
        PROGRESS.write(line)
        PROGRESS.update(1)
    else:
        print(line, flush=True)


# ---------------------------------------------------------------- inputs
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
    R = ws.quaternion_to_matrix(q)
    return np.concatenate([R, t[..., None]], axis=-1)  # (L, K, 3, 4)


def torch_lbs(torch, device):
    def run(V, W, A):
        T = (W @ A.reshape(A.shape[0], 12)).reshape(-1, 3, 4)
        return torch.einsum("nij,nj->ni", T[:, :, :3], V) + T[:, :, 3]

    return run


# ---------------------------------------------------------------- cases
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
    inner = STREAMED_LAUNCHES if gpu else 1
    lbs, dqs, ratio = paired(calls["lbs"], calls["dqs"], device=device, repeats=repeats, inner=inner)
    results = {"lbs": lbs, "dqs": dqs}
    for method, sec in results.items():
        row = dict(device=str(device), case=label, method=method, vertices=n, bones=K, frames=L, ms_per_frame=1e3 * sec / L,
                   mvert_per_s=n * L / sec / 1e6, gb_per_s=nbytes / sec / 1e9)
        if COPY_BW.get(str(device)):
            row["pct_copy"] = 100 * row["gb_per_s"] / COPY_BW[str(device)]
        notes = []
        if method == "dqs":
            row["ratio"] = ratio
            notes.append("ratio = DQS / LBS time (median of paired runs)")
        if gpu:
            single = timeit(calls[method], device=device, repeats=repeats)
            notes.append(f"{inner} launches back to back; one synchronized call {1e3 * single:.3g} ms")
        row["note"] = "; ".join(notes)
        record(**row)
    if peers and L == 1:
        A = bone_matrices(q, t)[0]
        W = dense_weights(n, K, influences)
        if str(device) == "cpu" and W is not None:
            sec = host_time(lambda: numpy_dense_lbs(V, W, A), repeats=3)
            record(device="cpu", case=label, method="numpy-dense-lbs", vertices=n, bones=K, frames=1, ms_per_frame=1e3 * sec,
                   mvert_per_s=n / sec / 1e6, ratio=sec / results["lbs"], note="ratio = peer / warpskin LBS")
        torch = _torch()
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

            sec = host_time(call, repeats=7, warmup=2)
            record(device=str(device), case=label, method="torch-dense-lbs", vertices=n, bones=K, frames=1, ms_per_frame=1e3 * sec,
                   mvert_per_s=n / sec / 1e6, ratio=sec / results["lbs"], note="ratio = peer / warpskin LBS")
    return results


_TORCH = "unset"


def _torch():
    global _TORCH
    if _TORCH == "unset":
        try:
            import torch

            _TORCH = torch
        except ImportError:
            _TORCH = None
    return _TORCH


COPY_BW: dict = {}


def bench_copy(device):
    """Device-to-device copy bandwidth (bytes read + written) for the %-of-copy column."""
    n = 256 * 1024 * 1024 // 4
    a = wp.zeros(n, dtype=wp.float32, device=device)
    b = wp.empty(n, dtype=wp.float32, device=device)
    sec = timeit(lambda: wp.copy(b, a), device=device, repeats=11, inner=5)
    bw = 2 * n * 4 / sec / 1e9
    COPY_BW[str(device)] = bw
    record(device=str(device), case="copy 256 MiB", method="wp.copy", gb_per_s=bw, note="device-to-device, read + write")


def bench_threads(device_cpu, n, K):
    """One single-threaded Warp CPU launch vs the chunked thread-pool launch."""
    V, influences, q, t = synthetic_rig(n, K, 1)
    mesh = ws.Mesh(V, np.zeros((0, 3), dtype=np.int64))
    out = wp.empty(n, dtype=wp.vec3, device="cpu")
    runs = {}
    for threads in (1, None):
        sk = ws.Skinner(mesh, None, influences=influences, device="cpu", threads=threads)
        pose = sk.pose(q, t)
        runs[threads] = (lambda sk=sk, pose=pose: sk.lbs_device(pose, out))
    chunked, single, speedup = paired(runs[None], runs[1], device="cpu", repeats=15)  # ratio = single / chunked
    res = {1: single, None: chunked}
    record(device="cpu", case=f"threads ({dev.cpu_threads()} cores)", method="lbs chunked vs single launch", vertices=n, bones=K, frames=1,
           ms_per_frame=1e3 * res[None], ratio=speedup, note=f"ratio = single-launch / chunked time, median of paired runs ({1e3 * res[1]:.3g} ms single)")


def bench_small_batched(device, character):
    """A 5k-vertex character's 200-frame animation: one batched launch, and a CUDA graph."""
    c = character
    W = _weights(c)
    anim = c.animation.resample(duration=200 / 30 - 1 / 30, fps=30)
    R, t = ws.forward_kinematics(c.skeleton, anim.rotations, anim.root_positions, device=device)
    L = R.shape[0]
    sk = ws.Skinner(c.mesh, W, device=device)
    pose = sk.pose(R, t)
    out = wp.empty(L * c.mesh.num_vertices, dtype=wp.vec3, device=device)
    for method, fn in (("lbs", lambda: sk.lbs_device(pose, out)), ("dqs", lambda: sk.dqs_device(pose, out))):
        sec = timeit(fn, device=device, repeats=21, inner=10)
        note = "whole animation, one launch"
        if not wp.get_device(device).is_cpu:
            with wp.ScopedCapture(device=device) as capture:
                for _ in range(10):
                    fn()
            graph = capture.graph
            g = timeit(lambda: wp.capture_launch(graph), device=device, repeats=21) / 10
            note += f"; CUDA graph replay {1e3 * g:.3g} ms"
        record(device=str(device), case=f"{c.name} x {L} frames", method=method, vertices=c.mesh.num_vertices, bones=c.skeleton.num_bones, frames=L,
               ms_per_frame=1e3 * sec / L, mvert_per_s=c.mesh.num_vertices * L / sec / 1e6, note=note + f"; {1e3 * sec:.3g} ms total")


_WEIGHTS = {}


def _weights(c):
    if c.name not in _WEIGHTS:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            _WEIGHTS[c.name] = ws.harmonic_weights(c.mesh, c.handles, skeleton=c.skeleton, unhandled="nearest")
    return _WEIGHTS[c.name]


def bench_character(device, c):
    """LBS/DQS/per-face on a real character, one frame per launch and all frames."""
    W = _weights(c)
    R, t = ws.forward_kinematics(c.skeleton, c.animation.rotations, c.animation.root_positions, device=device)
    n = c.mesh.num_vertices
    sk = ws.Skinner(c.mesh, W, skeleton=c.skeleton, device=device)
    pose1 = sk.pose(R[:1], t[:1])
    out = wp.empty(n, dtype=wp.vec3, device=device)
    lbs, dqs, ratio = paired(lambda: sk.lbs_device(pose1, out), lambda: sk.dqs_device(pose1, out), device=device)
    record(device=str(device), case=c.name, method="lbs", vertices=n, bones=c.skeleton.num_bones, frames=1, ms_per_frame=1e3 * lbs, mvert_per_s=n / lbs / 1e6)
    record(device=str(device), case=c.name, method="dqs", vertices=n, bones=c.skeleton.num_bones, frames=1, ms_per_frame=1e3 * dqs, mvert_per_s=n / dqs / 1e6,
           ratio=ratio, note="ratio = DQS / LBS time (median of paired runs)")
    bench_faces(device, c.name, sk, pose1)


def bench_faces(device, label, sk, pose):
    """Per-face: rotation kernel, rhs kernel, and the solve, against one back-substitution."""
    st = sk.stitcher
    m, n = sk.mesh.num_faces, sk.mesh.num_vertices
    face_q = wp.empty(m, dtype=wp.quat, device=sk.device)
    rot = timeit(lambda: sk.face_rotations_device(pose, face_q), device=sk.device)
    rhs = timeit(lambda: st.right_hand_side(face_q, 1), device=sk.device)
    fixed = sk.anchor_positions(pose)
    rhs_host = st.right_hand_side(face_q, 1).numpy().reshape(1, n, 3).astype(np.float64)
    solve = host_time(lambda: st.solve(rhs_host, fixed))
    B = np.random.default_rng(0).normal(size=(st.free.size, 3))
    superlu = sparse_solve.superlu_spd(st.free_system)
    backsub = host_time(lambda: superlu.solve(B))
    whole = host_time(lambda: sk.faces(pose))
    record(device=str(device), case=label, method="face: rotations kernel", vertices=n, frames=1, ms_per_frame=1e3 * rot, note=f"{m} faces")
    record(device=str(device), case=label, method="face: rhs kernel", vertices=n, frames=1, ms_per_frame=1e3 * rhs)
    record(device=str(device), case=label, method="face: solve", vertices=n, frames=1, ms_per_frame=1e3 * solve, ratio=solve / backsub,
           note=f"ratio = solve / one back-substitution ({1e3 * backsub:.3g} ms)")
    record(device=str(device), case=label, method="face: whole frame", vertices=n, frames=1, ms_per_frame=1e3 * whole, ratio=whole / backsub,
           note=f"kernels + transfers + solve ({st.engine}), ratio vs one SuperLU back-substitution")
    # the same frame with the host SuperLU engine (the stitch before cholespy)
    lu_stitcher = ws.PoissonStitcher(sk.mesh, st.constrained, device=sk.device, engine="superlu")
    whole_lu = host_time(lambda: lu_stitcher.stitch(sk.face_transforms_device(pose), fixed))
    record(device=str(device), case=label, method="face: whole frame, SuperLU engine", vertices=n, frames=1, ms_per_frame=1e3 * whole_lu,
           ratio=whole / whole_lu, note=f"ratio = {st.engine} whole frame / SuperLU whole frame")
    if pose.num_frames == 1 and st.engine == "cholespy":
        batch = 32
        R = np.repeat(pose.rotations, batch, axis=0)
        t = np.repeat(pose.host_translations, batch, axis=0)
        pose32 = sk.pose(R, t)
        whole32 = host_time(lambda: sk.faces(pose32), repeats=3)
        record(device=str(device), case=label, method="face: 32 frames in one call", vertices=n, frames=batch, ms_per_frame=1e3 * whole32 / batch,
               note=f"{1e3 * whole32:.4g} ms for all {batch} frames ({st.engine})")


def bench_context(device, c):
    """Context-aware deformation of a character with examples: per vertex (one
    frame and the whole animation per launch, against LBS) and per face."""
    W = _weights(c)
    cd = ws.ContextDeformer(c.mesh, W, c.skeleton, c.examples, device=device)
    n, J = c.mesh.num_vertices, cd.num_examples
    rot, rootpos = c.animation.rotations, c.animation.root_positions
    R, t = ws.forward_kinematics(c.skeleton, rot, rootpos, device=device)
    a = cd.weights_for(rot)
    for frames in (1, len(rot)):
        pose = cd.skinner.pose(R[:frames], t[:frames])
        a_dev = wp.array(a[:frames].astype(np.float32), dtype=wp.float32, device=device)
        out = wp.empty(frames * n, dtype=wp.vec3, device=device)
        lbs, ctx, ratio = paired(lambda: cd.skinner.lbs_device(pose, out), lambda: cd.vertices_device(pose, a_dev, out), device=device)
        nbytes = n * (12 + 8 * cd.skinner.num_influences + 12 * J) + frames * n * 12
        row = dict(device=str(device), case=c.name, method="context per vertex", vertices=n, bones=c.skeleton.num_bones, frames=frames,
                   ms_per_frame=1e3 * ctx / frames, mvert_per_s=n * frames / ctx / 1e6, gb_per_s=nbytes / ctx / 1e9, ratio=ratio,
                   note=f"ratio = context / LBS kernel time; {J} examples")
        if COPY_BW.get(str(device)):
            row["pct_copy"] = 100 * row["gb_per_s"] / COPY_BW[str(device)]
        record(**row)
    host_weights = host_time(lambda: cd.weights_for(rot))
    record(device="cpu", case=c.name, method="context pose-space weights", frames=len(rot), ms_per_frame=1e3 * host_weights / len(rot),
           note=f"host numpy, {J} examples")
    build = host_time(cd.unpose_examples_per_face, repeats=1, warmup=0)
    record(device=str(device), case=c.name, method="context per face: unpose examples", ms_per_frame=1e3 * build,
           note="once per character: face rotations, J Poisson stitches, gradients, polar factors")
    pose = cd.skinner.pose(R[:1], t[:1])
    face_q = cd.skinner.face_rotations_device(pose)
    a1 = a[:1]
    for blend in ("polar", "linear"):
        blend_t = timeit(lambda: cd.face_matrices_device(face_q, a1, face_blend=blend), device=device)
        whole = host_time(lambda: cd.deform(rot[:1], rootpos[:1], method="face", face_blend=blend))
        record(device=str(device), case=c.name, method=f"context per face ({blend}): blend kernel", vertices=n, frames=1, ms_per_frame=1e3 * blend_t,
               note=f"{c.mesh.num_faces} faces")
        record(device=str(device), case=c.name, method=f"context per face ({blend}): whole frame", vertices=n, frames=1, ms_per_frame=1e3 * whole,
               note="FK + weights + kernels + transfers + solve")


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
    ours, ref, ratio = paired(ours_fn, igl_fn, device="cpu", repeats=3, warmup=0)
    record(device="cpu", case=f"{c.name} upsampled", method="harmonic weights", vertices=len(V), bones=K, ms_per_frame=1e3 * ours, ratio=ratio,
           note=f"ratio = igl.harmonic ({ref:.3g} s) / warpskin time, median of paired runs; {free} free vertices, sparse Cholesky (libigl/Eigen), {K} rhs")
    real = weights_module.cholesky
    weights_module.cholesky = sparse_solve.superlu_spd  # the fallback where libigl lacks the Cholesky API
    try:
        ours_lu, ref_lu, ratio_lu = paired(ours_fn, igl_fn, device="cpu", repeats=3, warmup=0)
    finally:
        weights_module.cholesky = real
    record(device="cpu", case=f"{c.name} upsampled", method="harmonic weights (SuperLU fallback)", vertices=len(V), bones=K, ms_per_frame=1e3 * ours_lu,
           ratio=ratio_lu, note=f"ratio = igl.harmonic ({ref_lu:.3g} s) / warpskin time, median of paired runs")
    return mesh


def load(name):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return ws.load_character(SHARED / name)


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--devices", default=None, help="comma-separated Warp devices (default: cpu, and cuda:0 when present)")
    parser.add_argument("--quick", action="store_true", help="small sizes only (a minute on a laptop)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--out", default=None, help="results path without suffix (default bench/results/<date>-<device>)")
    parser.add_argument("--gpu-sizes", default="1000000,4000000,16000000")
    parser.add_argument("--cpu-sizes", default="1000000")
    parser.add_argument("--bones", default="20,50,100")
    parser.add_argument("--weights-vertices", type=int, default=300000)
    args = parser.parse_args()
    dev.init()
    start_progress(not args.no_progress)
    devices = args.devices.split(",") if args.devices else ["cpu"] + (["cuda:0"] if wp.is_cuda_available() else [])
    bones = [int(b) for b in args.bones.split(",")]
    have_shared = SHARED.is_dir()
    chars = [load(n) for n in ("hand", "cylinder", "context-aware")] if have_shared else []
    chars.append(ws.demo_character(examples=True))
    print("device | case | method | vertices | bones | frames | ms/frame | Mvert/s | GB/s | %copy | ratio | note")
    for device in devices:
        is_cpu = wp.get_device(device).is_cpu
        if not is_cpu:
            bench_copy(device)
        # the headline cases first; tables are rewritten after each part
        bench_small_batched(device, chars[0])
        sizes = [20000] if args.quick else [int(s) for s in (args.cpu_sizes if is_cpu else args.gpu_sizes).split(",")]
        for n in sizes:
            for K in (bones if not args.quick else bones[:1]):
                for L in (1, 8):
                    if is_cpu and L > 1 and n * L > 8e6:
                        continue
                    bench_skinning(device, n, K, L, label="synthetic", peers=(K == 50 or len(bones) == 1 or args.quick) and L == 1)
                if not is_cpu and n >= 4_000_000:
                    bench_skinning(device, n, K, 1, label="synthetic, coherent bones", peers=False, coherent=True)
            write(args, devices)
        for c in chars if not args.quick else chars[-1:]:
            bench_character(device, c)
            if c.examples:
                bench_context(device, c)
        write(args, devices)
        if is_cpu:
            bench_threads("cpu", sizes[-1], bones[0])
        write(args, devices)  # after each device: a run stopped later still leaves its tables
    try:
        import igl  # noqa: F401
    except ImportError:
        igl = None
    if have_shared and not args.quick:
        hand = chars[0]
        if igl is not None:
            big = bench_weights(hand, args.weights_vertices)
        else:  # no libigl (the GPU machine): the same mesh, without the weights race
            big = ws.Mesh(*ws.mesh.upsample(hand.mesh.vertices, hand.mesh.faces, args.weights_vertices))
        W = ws.harmonic_weights(big, ws.select_handles(big, hand.skeleton), num_bones=hand.skeleton.num_bones)
        for device in devices:
            sk = ws.Skinner(big, W, skeleton=hand.skeleton, device=device)
            R, t = ws.forward_kinematics(hand.skeleton, hand.animation.rotations[1:2], device=device)
            bench_faces(device, "hand upsampled", sk, sk.pose(R, t))
    write(args, devices)


def _cpu_name() -> str:
    """The processor's model name (platform.processor() is often empty on Linux)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "cpu"


def write(args, devices):
    names = []
    for d in devices:
        dd = wp.get_device(d)
        names.append(dd.name if not dd.is_cpu else _cpu_name())
    stamp = time.strftime("%Y-%m-%d")
    label = "gpu" if any(not wp.get_device(d).is_cpu for d in devices) else "cpu"
    out = Path(args.out) if args.out else results_dir() / f"{stamp}-{label}"
    out.parent.mkdir(parents=True, exist_ok=True)
    meta = dict(date=stamp, devices=devices, device_names=names, warp=wp.config.version, numpy=np.__version__,
                torch=getattr(_torch(), "__version__", None), cpu_threads=dev.cpu_threads(), command=" ".join(sys.argv), python=platform.python_version())
    out.with_suffix(".json").write_text(json.dumps(dict(meta=meta, rows=ROWS), indent=1))
    cols = ("device", "case", "method", "vertices", "bones", "frames", "ms_per_frame", "mvert_per_s", "gb_per_s", "pct_copy", "ratio", "note")
    lines = [f"# warpskin benchmark, {stamp}", "", "| " + " | ".join(f"{k}: {v}" for k, v in meta.items()) + " |", "", "| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in ROWS:
        lines.append("| " + " | ".join(f"{r[c]:.4g}" if isinstance(r.get(c), float) else str(r.get(c, "")) for c in cols) + " |")
    out.with_suffix(".md").write_text("\n".join(lines) + "\n")
    print(f"wrote {out.with_suffix('.md')} and {out.with_suffix('.json')}")


if __name__ == "__main__":
    main()
