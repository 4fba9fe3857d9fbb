"""Vertex order and the GPU's bone gathers: batched LBS and DQS on real meshes in their
file order, against the same vertices sorted by the bones they use (a permutation found
once), with the results written back through the permutation into the file's order.

    python bench/locality.py [--devices cuda:0] [--frames 16,256,4096] [--anny-mesh FILE.npz] [--out NAME]

Rows per mesh and frame count: "file order" (warpskin's kernels as dispatched today);
"sorted by bone, results in sorted order" (the gathers' best case: what sorting buys
before the writes are put back); "sorted by bone, written through the permutation"
(the kernels below: each thread reads its sorted vertex and stores into the file's slot,
so the output needs no extra pass). ratio = file order's time / the row's; the note
gives the largest difference from the file-order result (0: the same arithmetic).
anny's body (9 influences) runs the general tiled LBS kernel; Soldier (4) the packed ones.
"""

from __future__ import annotations

import warnings

import harness
import numpy as np
import warp as wp

import warpskin as ws
from warpskin import device as dev
from warpskin.kernels import packed as kp
from warpskin.kernels import skinning as ks
from warpskin.kernels.indexing import frame_tile
from warpskin.kernels.skinning import four_influences
from warpskin.skinning import FRAMES_PER_THREAD, PACKED_FRAMES_PER_THREAD


@wp.kernel(enable_backward=False)
def skin_lbs_packed4_to(
    rest: wp.array(dtype=wp.vec3),  # (n,) sorted
    bone_ids: wp.array2d(dtype=wp.int32),  # (n, 4) sorted
    weights: wp.array2d(dtype=wp.float32),  # (n, 4) sorted
    rows: wp.array2d(dtype=wp.vec4),  # (L, 3K)
    slots: wp.array(dtype=wp.int32),  # (n,) sorted vertex -> its index in the file's order
    frames_per_thread: int,
    start: int,
    posed: wp.array(dtype=wp.vec3),  # out (L*n,) in the file's order
):
    i, first, last = frame_tile(wp.tid() + start, bone_ids.shape[0], frames_per_thread, rows.shape[0])
    n = bone_ids.shape[0]
    b, w = four_influences(bone_ids, weights, i)
    used = kp.used_slots(w)
    v = rest[i]
    slot = slots[i]
    for frame in range(first, last):
        posed[frame * n + slot] = kp.lbs_point(rows, frame, b, w, used, v)


@wp.kernel(enable_backward=False)
def skin_dqs_packed4_to(
    rest: wp.array(dtype=wp.vec3),
    bone_ids: wp.array2d(dtype=wp.int32),
    weights: wp.array2d(dtype=wp.float32),
    dual_real: wp.array2d(dtype=wp.quat),
    dual_dual: wp.array2d(dtype=wp.quat),
    slots: wp.array(dtype=wp.int32),
    frames_per_thread: int,
    start: int,
    posed: wp.array(dtype=wp.vec3),
):
    i, first, last = frame_tile(wp.tid() + start, bone_ids.shape[0], frames_per_thread, dual_real.shape[0])
    n = bone_ids.shape[0]
    b, w = four_influences(bone_ids, weights, i)
    v = rest[i]
    slot = slots[i]
    for frame in range(first, last):
        posed[frame * n + slot] = kp.dqs_point(dual_real, dual_dual, frame, b, w, 1, v)


@wp.kernel(enable_backward=False)
def skin_lbs_tiled_to(
    rest: wp.array(dtype=wp.vec3),
    bone_ids: wp.array2d(dtype=wp.int32),  # (n, k) sorted
    weights: wp.array2d(dtype=wp.float32),
    matrices: wp.array2d(dtype=wp.mat33),
    translations: wp.array2d(dtype=wp.vec3),
    slots: wp.array(dtype=wp.int32),
    frames_per_thread: int,
    start: int,
    posed: wp.array(dtype=wp.vec3),
):
    i, first, last = frame_tile(wp.tid() + start, bone_ids.shape[0], frames_per_thread, matrices.shape[0])
    n = bone_ids.shape[0]
    v = rest[i]
    slot = slots[i]
    for frame in range(first, last):
        blended, offset = ks.blend_affine(i, frame, bone_ids, weights, matrices, translations)
        posed[frame * n + slot] = blended * v + offset


def bone_order(ids, w):
    """The permutation that sorts vertices by their heaviest bone, then the next ones."""
    keys = [ids[:, j] for j in range(ids.shape[1] - 1, -1, -1)]  # lexsort: last key first
    return np.lexsort(keys).astype(np.int64)


def bench_mesh(device, name, V, ids, w, K, L, rng, clock):
    import peers

    n, k = ids.shape
    size = float(np.ptp(V, axis=0).max())
    q, t = peers.random_pose(rng, L, K, size)
    order = bone_order(ids, w)
    file_order = ws.Skinner(ws.Mesh(V, np.zeros((0, 3), np.int64)), None, influences=(ids, w, K), device=device)
    sorted_ = ws.Skinner(ws.Mesh(V[order], np.zeros((0, 3), np.int64)), None, influences=(ids[order], w[order], K),
                         device=device)
    pose = file_order.pose(q, t)
    out = dev.empty_vec3(L * n, device=device)
    slots = wp.array(order.astype(np.int32), dtype=wp.int32, device=device)
    rest_s, ids_s, w_s = sorted_.device_arrays()
    copy = harness.RESULTS.copy_bandwidth.get(str(device))
    nbytes = peers.lbs_bytes(n, k, L, K, False)
    case = f"{name} ({n} vertices x {k} influences)"
    methods = [("lbs", file_order.lbs_device, sorted_.lbs_device)]
    if k == 4:
        methods.append(("dqs", file_order.dqs_device, sorted_.dqs_device))
    for method, plain, on_sorted in methods:
        base = clock(lambda: plain(pose, out))
        reference = out.numpy().copy()
        rows = []
        sorted_s = clock(lambda: on_sorted(pose, out))
        in_sorted_order = reference.reshape(L, n, 3)[:, order].reshape(-1, 3)
        rows.append(("sorted by bone, results in sorted order", sorted_s, np.abs(out.numpy() - in_sorted_order).max()))
        if method == "lbs" and k == 4:
            packed = wp.empty((L, 3 * K), dtype=wp.vec4, device=device)

            def scatter():
                wp.launch(kp.pack_lbs_rows, (L, K), [pose.matrices, pose.translations], [packed], device=device)
                T = PACKED_FRAMES_PER_THREAD
                dev.launch(skin_lbs_packed4_to, -(-L // T) * n, [rest_s, ids_s, w_s, packed, slots, T], [out], device=device)
        elif method == "dqs":

            def scatter():
                T = PACKED_FRAMES_PER_THREAD
                dev.launch(skin_dqs_packed4_to, -(-L // T) * n, [rest_s, ids_s, w_s, pose.dual_real, pose.dual_dual, slots, T],
                           [out], device=device)
        else:

            def scatter():
                T = FRAMES_PER_THREAD
                dev.launch(skin_lbs_tiled_to, -(-L // T) * n, [rest_s, ids_s, w_s, pose.matrices, pose.translations, slots, T],
                           [out], device=device)

        scatter_s = clock(scatter)
        rows.append(("sorted by bone, written through the permutation", scatter_s, np.abs(out.numpy() - reference).max()))
        record = dict(device=device, case=case, vertices=n, bones=K, frames=L)
        gb = nbytes / base / 1e9
        harness.record(**record, method=f"{method}, file order", ms_per_frame=1e3 * base / L, mvert_per_s=n * L / base / 1e6,
                       gb_per_s=gb, pct_copy=100 * gb / copy if copy else None, ratio=1.0)
        for label, seconds, diff in rows:
            gb = nbytes / seconds / 1e9
            harness.record(**record, method=f"{method}, {label}", ms_per_frame=1e3 * seconds / L,
                           mvert_per_s=n * L / seconds / 1e6, gb_per_s=gb, pct_copy=100 * gb / copy if copy else None,
                           ratio=base / seconds, note=f"max difference from file order's {diff:.2g}")


def main():
    import peers

    def options(parser):
        parser.add_argument("--frames", default="16,256,4096")
        parser.add_argument("--anny-mesh", default=None, help="anny's body (bench/peers.py --save-anny-mesh)")

    args, devices = harness.command_line(__doc__, "locality", options)
    meshes = []
    soldier = peers.soldier_mesh()
    if soldier is not None:
        meshes.append(soldier)
    if args.anny_mesh:
        meshes.append(peers.anny_mesh(args.anny_mesh, None))
    rng = np.random.default_rng(0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for device in devices:
            harness.bench_copy(device)
            clock = peers.Clock(str(device), None)
            for name, V, _, ids, w, parents, _ in meshes:
                for L in (int(f) for f in args.frames.split(",")):
                    bench_mesh(str(device), name, V, ids, w, len(parents), L, rng, clock)
    harness.write(args, devices)


if __name__ == "__main__":
    main()
