"""Vertex order and the GPU's bone gathers: batched LBS and DQS on real meshes in their
file order, against the same vertices sorted by the bones they use (a permutation found
once), with the results written back through the permutation into the file's order.

    python bench/locality.py [--devices cuda:0] [--frames 8,16,64,256,4096] [--anny-mesh FILE.npz] [--out NAME]

Rows per mesh and frame count, for 4 influences first the two LBS kernels alone on the
same packed rows (file order, and sorted inside windows of 32 vertices) and the
Skinner's own call, which packs the rows too; then "file order" (Skinner.lbs_device /
dqs_device);
"sorted by bone, results in sorted order" (the gathers' best case: what sorting buys
before the writes are put back); "sorted by bone, written through the permutation"
(the kernels below: each thread reads its sorted vertex and stores into the file's slot,
so the output needs no extra pass). ratio = file order's time / the row's; the note
gives the largest difference from the file-order result (0: the same arithmetic).
anny's body (9 influences) runs the general tiled LBS and DQS kernels (file order and sorted
order only: the write-through kernels are the packed ones); Soldier (4) the packed ones.
"""

from __future__ import annotations

import warnings

import harness
import numpy as np
import warp as wp

import warpskin as ws
from warpskin import device as dev
from warpskin.kernel_choice import FRAMES_PER_THREAD, PACKED_FRAMES_PER_THREAD
from warpskin.kernels import packed as kp
from warpskin.kernels import skinning as ks
from warpskin.kernels.indexing import frame_tile
from warpskin.kernels.skinning import four_influences


@wp.kernel(enable_backward=False)
def skin_lbs_tiled4_to(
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
def skin_dqs_tiled4_to(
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


def bone_order(ids, w, window: int | None = None):
    """The permutation that sorts vertices by their heaviest bone, then the next ones;
    with ``window``, only inside each run of that many consecutive vertices (so that a
    block's stores stay within its window of the output)."""
    keys = [ids[:, j] for j in range(ids.shape[1] - 1, -1, -1)]  # lexsort: last key first
    if window is None:
        return np.lexsort(keys).astype(np.int64)
    block = np.arange(ids.shape[0]) // window
    return np.lexsort(keys + [block]).astype(np.int64)  # the block is the primary key


WINDOWS = (None, 2048, 256, 32)


def scatter_call(method, k, device, L, n, arrays, pose, slots, out):
    """The write-through kernel of ``method`` on sorted (rest, ids, weights) ``arrays``."""
    rest_s, ids_s, w_s = arrays
    if method == "lbs" and k == 4:
        packed = wp.empty((L, 3 * pose.num_bones), dtype=wp.vec4, device=device)

        def call():
            wp.launch(
                kp.pack_lbs_rows, (L, pose.num_bones), [pose.matrices, pose.translations], [packed], device=device
            )
            T = PACKED_FRAMES_PER_THREAD
            dev.launch(skin_lbs_tiled4_to, -(-L // T) * n, [rest_s, ids_s, w_s, packed, slots, T], [out], device=device)
    elif method == "dqs":

        def call():
            T = PACKED_FRAMES_PER_THREAD
            dev.launch(
                skin_dqs_tiled4_to,
                -(-L // T) * n,
                [rest_s, ids_s, w_s, pose.dual_real, pose.dual_dual, slots, T],
                [out],
                device=device,
            )
    else:

        def call():
            T = FRAMES_PER_THREAD
            dev.launch(
                skin_lbs_tiled_to,
                -(-L // T) * n,
                [rest_s, ids_s, w_s, pose.matrices, pose.translations, slots, T],
                [out],
                device=device,
            )

    return call


def dispatched(skinner, method, pose):
    """Which kernel the Skinner's call runs."""
    return f"kernel {skinner.kernel_for(method, pose).kernel.key}"


def bench_mesh(device, name, V, ids, w, K, L, rng, clock):
    import peers

    n, k = ids.shape
    size = float(np.ptp(V, axis=0).max())
    q, t = peers.random_pose(rng, L, K, size)
    no_faces = np.zeros((0, 3), np.int64)
    file_order = ws.Skinner(ws.Mesh(V, no_faces), None, influences=(ids, w, K), device=device)
    pose = file_order.pose(q, t)
    out = dev.empty_vec3(L * n, device=device)
    copy = harness.RESULTS.copy_bandwidth.get(str(device))
    nbytes = peers.lbs_bytes(n, k, L, K, False)
    case = f"{name} ({n} vertices x {k} influences)"
    orders = {window: bone_order(ids, w, window) for window in WINDOWS}
    sorted_skinners = {
        window: ws.Skinner(ws.Mesh(V[o], no_faces), None, influences=(ids[o], w[o], K), device=device)
        for window, o in orders.items()
    }

    def record(method, label, seconds, base, note=""):
        gb = nbytes / seconds / 1e9
        harness.record(
            device=device,
            case=case,
            vertices=n,
            bones=K,
            frames=L,
            method=f"{method}, {label}",
            ms_per_frame=1e3 * seconds / L,
            mvert_per_s=n * L / seconds / 1e6,
            gb_per_s=gb,
            pct_copy=100 * gb / copy if copy else None,
            ratio=base / seconds,
            note=note,
        )

    if k == 4:  # the two kernels alone, on the same packed rows: what the sort itself buys
        rows = wp.empty((L, 3 * K), dtype=wp.vec4, device=device)
        wp.launch(kp.pack_lbs_rows, (L, K), [pose.matrices, pose.translations], [rows], device=device)
        T = PACKED_FRAMES_PER_THREAD
        rest, ids_d, w_d = file_order.device_arrays()
        base = clock(
            lambda: dev.launch(ks.skin_lbs_tiled4, -(-L // T) * n, [rest, ids_d, w_d, rows, T], [out], device=device)
        )
        reference = out.numpy().copy()
        record("lbs", "kernel alone: skin_lbs_tiled4, file order", base, base)
        s_rest, s_ids, s_w = sorted_skinners[32].device_arrays()
        s_slots = wp.array(orders[32].astype(np.int32), dtype=wp.int32, device=device)
        seconds = clock(
            lambda: dev.launch(
                skin_lbs_tiled4_to, -(-L // T) * n, [s_rest, s_ids, s_w, rows, s_slots, T], [out], device=device
            )
        )
        record(
            "lbs",
            "kernel alone: sorted by bone within windows of 32 vertices, written through",
            seconds,
            base,
            f"max difference from file order's {np.abs(out.numpy() - reference).max():.2g}",
        )
        seconds = clock(lambda: file_order.lbs_device(pose, out))
        record(
            "lbs",
            "Skinner.lbs_device (packs the rows, then the file-order kernel)",
            seconds,
            base,
            f"max difference from file order's {np.abs(out.numpy() - reference).max():.2g}",
        )
    for method in ("lbs", "dqs"):

        def plain(skinner, method=method):
            return (
                (lambda: skinner.lbs_device(pose, out)) if method == "lbs" else (lambda: skinner.dqs_device(pose, out))
            )

        base = clock(plain(file_order))
        reference = out.numpy().copy()
        record(method, "file order", base, base, dispatched(file_order, method, pose))
        seconds = clock(plain(sorted_skinners[None]))
        in_sorted_order = reference.reshape(L, n, 3)[:, orders[None]].reshape(-1, 3)
        record(
            method,
            "sorted by bone, results in sorted order",
            seconds,
            base,
            f"max difference from file order's {np.abs(out.numpy() - in_sorted_order).max():.2g}; "
            + dispatched(sorted_skinners[None], method, pose),
        )
        if method == "dqs" and k != 4:
            continue  # the write-through kernels are the packed ones, for 4 influences
        for window in WINDOWS:
            slots = wp.array(orders[window].astype(np.int32), dtype=wp.int32, device=device)
            call = scatter_call(method, k, device, L, n, sorted_skinners[window].device_arrays(), pose, slots, out)
            seconds = clock(call)
            where = "sorted by bone" if window is None else f"sorted by bone within windows of {window} vertices"
            record(
                method,
                f"{where}, written through the permutation",
                seconds,
                base,
                f"max difference from file order's {np.abs(out.numpy() - reference).max():.2g}",
            )


def main():
    import peers

    def options(parser):
        parser.add_argument("--frames", default="8,16,64,256,4096")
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
