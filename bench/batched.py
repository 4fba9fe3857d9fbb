"""Batched frames: LBS and DQS over L frames, one thread per (frame, vertex) against
the frame-tiled kernels (each thread T consecutive frames of one vertex), as a share
of the copy bandwidth counting minimal bytes: per-vertex inputs once, outputs every
frame, bone transforms once per frame.

    python bench/batched.py [--devices cuda:0] [--sizes 1000000,4000000] [--frames 8,64] [--out NAME]

Uses the timing harness and table writer of bench/run.py (GPU rows: 20 launches
back to back, as there).
"""

from __future__ import annotations

import harness
import numpy as np
import pair_kernels as pk
import skinning
import variant_kernels as vk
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
    copy = harness.RESULTS.copy_bandwidth.get(str(device))
    for method, plain, tiled, extra in (
        ("lbs", ks.skin_lbs, ks.skin_lbs_tiled, [pose.matrices, pose.translations]),
        ("dqs", ks.skin_dqs, ks.skin_dqs_tiled, [pose.dual_real, pose.dual_dual, 1]),
    ):
        rows = []
        for T in TILES:
            if T == 1:
                fn = lambda: dev.launch(plain, L * n, [rest, ids, w, *extra], [out], device=device)  # noqa: E731
                label = "one thread per (frame, vertex)"
            else:
                fn = lambda T=T: dev.launch(tiled, -(-L // T) * n, [rest, ids, w, *extra, T], [out], device=device)  # noqa: E731
                label = f"tiled, {T} frames per thread"
            rows.append((method, label, fn))
        if method == "lbs" and k == 4:
            rows.append(
                (
                    method,
                    f"tiled4 (ids and weights in registers), {FRAMES_PER_THREAD} frames per thread",
                    lambda: dev.launch(
                        ks.skin_lbs_tiled4,
                        -(-L // FRAMES_PER_THREAD) * n,
                        [rest, ids, w, *extra, FRAMES_PER_THREAD],
                        [out],
                        device=device,
                    ),
                )
            )
        if k == 4:
            rows += packed_rows(method, device, L, n, rest, ids, w, pose, out)
        reference = None
        for method, label, fn in rows:
            sec = harness.timeit(fn, device=device, inner=inner)
            gbs = nbytes / sec / 1e9
            # every kernel checked against the first (one thread per (frame, vertex)) on the first and last frames
            sample = np.concatenate([out[:n].numpy(), out[(L - 1) * n :].numpy()])
            reference = sample if reference is None else reference
            harness.record(
                device=str(device),
                case="synthetic, coherent bones",
                method=f"{method} {label}",
                vertices=n,
                bones=K,
                frames=L,
                ms_per_frame=1e3 * sec / L,
                mvert_per_s=n * L / sec / 1e6,
                gb_per_s=gbs,
                pct_copy=100 * gbs / copy if copy else None,
                note=f"{1e3 * sec:.3g} ms for all {L} frames; max diff from the first row "
                f"{np.abs(sample - reference).max():.1e}",
            )


def packed_rows(method, device, L, n, rest, ids, w, pose, out):
    """(method, label, launch) of the 16-byte-row kernels of kernels/packed.py at
    several tile lengths, and of their two-vertices-a-thread forms (bench/pair_kernels.py, a bone
    both vertices share loaded once); the LBS launches include packing the rows (L*K threads)."""
    kernels = {"lbs": (kp.skin_lbs_packed4, pk.skin_lbs_pairs4), "dqs": (kp.skin_dqs_packed4, pk.skin_dqs_pairs4)}[
        method
    ]
    variants = [
        (f"packed4 (16-byte rows), {T} frames per thread", kernels[0], n, T) for T in sorted({FRAMES_PER_THREAD, 16, L})
    ]  # a set: with L = 8 the tile of all frames is the first one
    variants.append(
        (
            f"pairs4 (two vertices a thread), {PACKED_FRAMES_PER_THREAD} frames per thread",
            kernels[1],
            (n + 1) // 2,
            PACKED_FRAMES_PER_THREAD,
        )
    )
    rows = []
    for label, kernel, threads_per_tile, T in variants:
        if method == "lbs":
            packed = wp.empty((L, 3 * pose.matrices.shape[1]), dtype=wp.vec4, device=device)

            def fn(kernel=kernel, count=-(-L // T) * threads_per_tile, T=T, packed=packed):
                wp.launch(
                    kp.pack_lbs_rows, pose.matrices.shape, [pose.matrices, pose.translations], [packed], device=device
                )
                dev.launch(kernel, count, [rest, ids, w, packed, T], [out], device=device)
        else:

            def fn(kernel=kernel, count=-(-L // T) * threads_per_tile, T=T):
                dev.launch(kernel, count, [rest, ids, w, pose.dual_real, pose.dual_dual, 1, T], [out], device=device)

        rows.append((method, label, fn))
    if method == "lbs":  # rigid bones (this rig's): a quaternion and a translation row a bone
        rigid = wp.empty((L, 2 * pose.num_bones), dtype=wp.quat, device=device)
        for T in sorted({PACKED_FRAMES_PER_THREAD, L}):

            def fn(T=T):
                wp.launch(vk.pack_rigid_rows, pose.quats.shape, [pose.quats, pose.translations], [rigid], device=device)
                dev.launch(vk.skin_lbs_rigid4, -(-L // T) * n, [rest, ids, w, rigid, T], [out], device=device)

            rows.append((method, f"rigid4 (quaternion + translation rows), {T} frames per thread", fn))
    return rows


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
