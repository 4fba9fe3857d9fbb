"""Batched frames: each variant of the LBS and DQS kernels (kernels/skinning.py) over
L frames, one thread per (frame, vertex) against the frame-tiled ones (each thread T
consecutive frames of one vertex), as a share of the copy bandwidth counting minimal
bytes: per-vertex inputs once, outputs every frame, bone transforms once per frame.
The row of warpskin.kernel_choice's entry for a rigid pose says [dispatched].

    python bench/batched.py [--devices cuda:0] [--sizes 1000000,4000000] [--frames 8,64] [--out NAME]

Uses the timing harness and table writer of bench/run.py (GPU rows: 20 launches
back to back, as there).
"""

from __future__ import annotations

import harness
import numpy as np
import pair_kernels as pk
import skinning
import warp as wp

import warpskin as ws
from warpskin import device as dev
from warpskin.kernel_choice import FRAMES_PER_THREAD, PACKED_FRAMES_PER_THREAD
from warpskin.kernels import packed as kp
from warpskin.kernels import skinning as ks

TILES = (1, 2, 4, 8, 16)


def bench(device, n, L, K=50, k=4):
    V, influences, q, t = skinning.synthetic_rig(n, K, L, k=k, coherent=True)
    sk = ws.Skinner(ws.Mesh(V, np.zeros((0, 3), dtype=np.int64)), None, influences=influences, device=device)
    pose = sk.pose(q, t)
    rest, ids, w = sk.device_arrays()
    out = wp.empty(L * n, dtype=wp.vec3, device=device)
    nbytes = skinning.lbs_bytes(n, k, L, K)
    inner = 1 if wp.get_device(device).is_cpu else harness.STREAMED_LAUNCHES
    for method in ("lbs", "dqs"):
        reference = None
        for label, fn in variant_rows(method, device, L, n, k, rest, ids, w, pose, out, sk.kernel_for(method, pose)):
            sec = harness.timeit(fn, device=device, inner=inner)
            # every kernel checked against the first (one thread per (frame, vertex)) on the first and last frames
            sample = np.concatenate([out[:n].numpy(), out[(L - 1) * n :].numpy()])
            reference = sample if reference is None else reference
            diff = np.abs(sample - reference).max()
            harness.record_frames(
                device,
                "synthetic, coherent bones",
                f"{method} {label}",
                n,
                K,
                L,
                sec,
                nbytes,
                f"max diff from the first row {diff:.1e}",
            )


def variant_rows(method, device, L, n, k, rest, ids, w, pose, out, chosen):
    """(label, launch) of the method's kernel variants (kernels/skinning.py) at several
    frames per thread, the Skinner's choice (``chosen``, a KernelChoice) marked, and of
    the two-vertices-a-thread forms (bench/pair_kernels.py, a bone both vertices share
    loaded once). The LBS launches include packing the rows (L*K threads), as a new
    pose's first call does."""
    if method == "lbs":
        variants = [("", ks.skin_lbs, 1), *((f", {T} frames per thread", ks.skin_lbs_tiled, T) for T in TILES[1:])]
        if k == 4:
            variants += [(f" (16-byte rows), {T} frames per thread", ks.skin_lbs_tiled4, T) for T in tile_lengths(L)]
            variants += [
                (f" (quaternion + translation rows), {T} frames per thread", ks.skin_lbs_tiled_rigid4, T)
                for T in tile_lengths(L)
            ]
    else:
        variants = [("", ks.skin_dqs, 1), *((f", {T} frames per thread", ks.skin_dqs_tiled, T) for T in TILES[1:])]
        if k == 4:
            variants += [(f" (16-byte rows), {T} frames per thread", ks.skin_dqs_tiled4, T) for T in tile_lengths(L)]
    rows = []
    for label, kernel, T in variants:
        rigid = kernel is ks.skin_lbs_tiled_rigid4
        mark = " [dispatched]" if kernel is chosen.kernel and T == max(chosen.frames_per_thread, 1) else ""
        rows.append(
            (f"{kernel.key}{label}{mark}", bone_launch(method, kernel, rigid, device, L, n, T, rest, ids, w, pose, out))
        )
    if k == 4:
        pair = {"lbs": pk.skin_lbs_pairs4, "dqs": pk.skin_dqs_pairs4}[method]
        T = PACKED_FRAMES_PER_THREAD
        rows.append(
            (
                f"pairs4 (two vertices a thread), {T} frames per thread",
                bone_launch(method, pair, False, device, L, (n + 1) // 2, T, rest, ids, w, pose, out),
            )
        )
    return rows


def tile_lengths(L):
    """Frames per thread to try for the four-influence variants: the CPU's, the GPU's,
    32 when there are more frames, and all L in one thread."""
    return sorted({FRAMES_PER_THREAD, PACKED_FRAMES_PER_THREAD, L} | ({32} if L > 32 else set()))


def bone_launch(method, kernel, rigid, device, L, threads_per_frame_tile, T, rest, ids, w, pose, out):
    """A launch of ``kernel`` over ceil(L / T) x threads_per_frame_tile threads; LBS packs its rows first."""
    count = -(-L // T) * threads_per_frame_tile
    if method == "dqs":
        return lambda: dev.launch(
            kernel, count, [rest, ids, w, pose.dual_real, pose.dual_dual, 1, T], [out], device=device
        )
    packer, rows = (kp.pack_rigid_rows, pose.rigid_rows) if rigid else (kp.pack_lbs_rows, pose.lbs_rows)
    bones = [pose.quats if rigid else pose.matrices, pose.translations]

    def fn():
        wp.launch(packer, (L, pose.num_bones), bones, [rows], device=device)
        dev.launch(kernel, count, [rest, ids, w, rows, T], [out], device=device)

    return fn


def main(bench_rows=None, name="batched", doc=__doc__):
    """Run bench_rows(device, n, L) (default: this module's bench) over --sizes x --frames
    on each device, after the copy row; results to --out (default bench/results/<name>-<device label>)."""
    bench_rows = bench_rows or bench

    def sizes_and_frames(parser):
        parser.add_argument("--sizes", default="1000000,4000000")
        parser.add_argument("--frames", default="8,64")

    args, devices = harness.command_line(doc, name, sizes_and_frames)
    for device in devices:
        if not wp.get_device(device).is_cpu:
            harness.bench_copy(device)
        for n in (int(s) for s in args.sizes.split(",")):
            for L in (int(f) for f in args.frames.split(",")):
                if wp.get_device(device).is_cpu and n * L > 16e6:
                    continue
                bench_rows(device, n, L)
            harness.write(args, devices)


if __name__ == "__main__":
    main()
