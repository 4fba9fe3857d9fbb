"""What is left of batched skinning's bandwidth to win: the dispatched 4-influence
kernels (kernels/skinning.py) against the one-change variants of bench/layout_kernels.py
-- frame tiles interleaved by warp, plain or warp-coalesced stores instead of the
evict-first ones the dispatched kernels make (kernels/stores.py), the quadratic rigid
blend, other frame-tile lengths, all four slots loaded, bone transforms staged in
shared memory by Warp tiles, other block sizes, the next frame's bones loaded before
the current frame is stored (bench/prefetch_kernels.py, rigid LBS and DQS), DQS's
hemisphere check by sign bits instead of a branch and a select (bench/signbit_kernels.py),
and the held-bone kernels (bench/held_kernels.py, not dispatched: a thread walks M vertices in
one frame, reloading a slot's bone only when it changes; the row gives the share of
weighted slots that reload, and :func:`loaded_bytes`, the bytes a point loads into
registers, the model of what bounds them) -- on the synthetic rig (coherent bones) and
on Soldier's influences repeated in file order and sorted by bone. (A table of a
tree before the dispatched kernels stored evict-first has "streaming stores" rows
instead of "plain stores": there the dispatched rows are the plain ones.)

    python bench/layout_probe.py [--devices cuda:0] [--sizes 1000000,4000000] [--frames 8,64]
                                 [--only WORDS] [--out NAME]

Shares of copy count bench/batched.py's minimal bytes. "kernel alone": the pose's rows
packed once (as BonePose keeps them between calls), as DQS's dual quaternions are;
"with packing": the packing launch in each timed call (a new pose's first call). Each
row's note gives its largest difference from the dispatched kernel's points (first and
last frame); the dispatched LBS is checked against a NumPy LBS of 2,000 sampled vertices.
"""

from __future__ import annotations

import harness
import held_kernels as hk
import layout_kernels as lk
import numpy as np
import prefetch_kernels as pf
import probe_cases
import shared_tile_kernels as stk
import signbit_kernels
import skinning
import warp as wp

import warpskin as ws
from warpskin.kernel_choice import PACKED_FRAMES_PER_THREAD
from warpskin.kernels import packed as kp
from warpskin.kernels import skinning as ks

K = 50


def numpy_lbs_sample(V, ids, w, q, t, frame, sample):
    """LBS of the sampled vertices in ``frame`` in float64 (scipy-free: matrices from q)."""
    R = ws.rotations.quaternion_to_matrix(q[frame])  # (K, 3, 3)
    b, ww, v = ids[sample], w[sample], V[sample]
    moved = np.einsum("skij,sj->ski", R[b], v) + t[frame][b]
    return np.einsum("sk,ski->si", ww, moved)


def cases(n):
    """(name, ids, weights, rest points (n, 3)) of the probe's meshes."""
    V, (ids, w, _), _, _ = skinning.synthetic_rig(n, K, 1, k=4, coherent=True)
    yield "synthetic, coherent bones", ids, w, V
    for sort in (False, True):
        found = probe_cases.repeated_influences("gltf/Soldier.glb", n, sort_by_bone=sort)
        if found is None:
            continue
        rids, rw = found
        order = "sorted by bone" if sort else "in file order"
        yield probe_cases.case_name(f"Soldier's influences {order}, repeated", rids), rids, rw, V


def bench(device, n, L, only=None):
    _, _, q, t = skinning.synthetic_rig(16, K, L, k=4, coherent=True)
    nbytes = skinning.lbs_bytes(n, 4, L, K)
    for case, ids, w, V in cases(n):
        sk = ws.Skinner(ws.Mesh(V, np.zeros((0, 3), dtype=np.int64)), None, influences=(ids, w, K), device=device)
        pose = sk.pose(q, t)
        rest, d_ids, d_w = sk.device_arrays()
        out = wp.empty(L * n, dtype=wp.vec3, device=device)
        synthetic = case.startswith("synthetic")
        for method in ("lbs_rigid", "lbs", "dqs"):
            reference = None
            for index, (label, fn) in enumerate(rows(method, device, L, n, rest, d_ids, d_w, pose, out, synthetic)):
                if index and only and not any(word in label for word in only):
                    continue  # --only: the dispatched row (the reference) and the rows named
                out.fill_(wp.vec3(float("nan")))  # a variant that writes nothing cannot pass its check
                try:
                    sec = harness.timeit(fn, device=device, inner=harness.STREAMED_LAUNCHES)
                except Exception as err:  # noqa: BLE001 (a variant that fails to build is a row)
                    harness.record(
                        device=str(device), case=case, method=f"{method} {label}", note=harness.failure_note(err)
                    )
                    continue
                sample = np.concatenate([out[:n].numpy(), out[(L - 1) * n :].numpy()])
                if reference is None:
                    reference = sample
                    note = check_note(method, V, ids, w, q, t, L, n, sample)
                else:
                    note = f"max diff from the dispatched row {np.abs(sample - reference).max():.1e}"
                harness.record_frames(device, case, f"{method} {label}", n, K, L, sec, nbytes, note)


def check_note(method, V, ids, w, q, t, L, n, sample):
    if method == "dqs":
        return "the reference row"
    rng = np.random.default_rng(1)
    pick = rng.choice(n, size=min(n, 2000), replace=False)
    got = np.concatenate([sample[:n][pick], sample[n:][pick]])
    want = np.concatenate([numpy_lbs_sample(V, ids, w, q, t, f, pick) for f in (0, L - 1)])
    return f"max diff from NumPy LBS (2,000 vertices) {np.abs(got - want).max():.1e}"


def rows(method, device, L, n, rest, ids, w, pose, out, synthetic):
    """(label, timed launch) of the method's dispatched kernel first, then its probes."""
    T = PACKED_FRAMES_PER_THREAD
    launch = launcher(method, device, L, n, rest, ids, w, pose, out)
    dispatched = {"lbs_rigid": ks.skin_lbs_tiled_rigid4, "lbs": ks.skin_lbs_tiled4, "dqs": ks.skin_dqs_tiled4}[method]
    host_ids, host_w = ids.numpy(), w.numpy()
    model = loaded_bytes(method, host_w, frames_per_thread=T)
    found = [
        (
            f"{dispatched.key}, {T} frames a thread, kernel alone (model: {model:.0f} B loaded a point)",
            launch(dispatched, T),
        )
    ]
    if method != "dqs":
        found.append((f"{dispatched.key}, {T} frames a thread, with packing", launch(dispatched, T, pack=True)))
    for Tp in (8, 32, 64):  # frame-major tiles of other lengths: fewer tiles re-read the vertex less often
        if Tp <= L and -(-L // Tp) != -(-L // T):
            found.append((f"{dispatched.key}, {Tp} frames a thread", launch(dispatched, Tp)))
    # each variant stores evict-first as the dispatched kernels do, unless it is the change
    variants = [
        ("interleaved", dict(interleaved=True, streaming=True), (8, 16, 32)),
        ("plain stores", dict(interleaved=False, streaming=False), (16,)),
        ("coalesced stores", dict(interleaved=False, streaming=False, coalesced=True), (16,)),
        ("interleaved, coalesced stores", dict(interleaved=True, streaming=False, coalesced=True), (16,)),
    ]
    if method == "lbs_rigid":
        variants.append(("quadratic blend", dict(interleaved=False, streaming=True, quadratic=True), (16, 64)))
        variants.append(
            ("interleaved, quadratic blend", dict(interleaved=True, streaming=True, quadratic=True), (16, 32))
        )
    if method != "dqs" and synthetic:
        variants.append(("interleaved, all four slots", dict(interleaved=True, streaming=True, all_slots=True), (16,)))
    for label, flags, lengths in variants:
        kernel = lk.dqs_probe(**flags) if method == "dqs" else lk.lbs_probe(rigid=method == "lbs_rigid", **flags)
        for Tp in lengths:
            if Tp < L or Tp == T:
                found.append((f"{label}, {Tp} frames a thread", launch(kernel, Tp)))
    best = lk.dqs_probe(True, True) if method == "dqs" else lk.lbs_probe(method == "lbs_rigid", True, True)
    for block in (128, 512):
        found.append((f"interleaved, {T} frames a thread, {block}-thread blocks", launch(best, T, block=block)))
    prefetch = {"lbs_rigid": pf.skin_lbs_rigid_prefetch4, "dqs": pf.skin_dqs_prefetch4}.get(method)
    for Tp in sorted({T, L}) if prefetch is not None else ():
        found.append((f"prefetch: the next frame's bones loaded first, {Tp} frames a thread", launch(prefetch, Tp)))
    for Tp in sorted({T, L}) if method == "dqs" else ():
        label = f"signbit: the hemisphere check by sign bits, no branch, {Tp} frames a thread"
        found.append((label, launch(signbit_kernels.skin_dqs_signbit4, Tp)))
    held = {"lbs_rigid": hk.skin_lbs_held_rigid4, "lbs": hk.skin_lbs_held4, "dqs": hk.skin_dqs_held4}[method]
    for M in (8, 16, 32):
        share = hk.held_bone_reloads(host_ids, host_w, M)
        model = loaded_bytes(method, host_w, held_share=share)
        label = f"held bones, {M} vertices a thread ({share:.1%} of slots reload; model: {model:.0f} B loaded a point)"
        found.append((label, launch(held, M, held=True)))
    if synthetic and method != "lbs" and L % 8 == 0:
        found.append(
            (
                "Warp tiles: 8 frames' bones in shared memory, 256-thread blocks",
                shared_tile(method, device, L, n, rest, ids, w, pose, out),
            )
        )
    return found


#: Bytes of one bone's transform as the kernels load it: affine rows, rigid rows, dual quaternions.
BONE_BYTES = {"lbs": 48, "lbs_rigid": 32, "dqs": 32}
#: A vertex's rest point, 4 ids and 4 weights.
VERTEX_BYTES = 12 + 16 + 16


def loaded_bytes(method, weights, frames_per_thread=None, held_share=None):
    """The model of what bounds these kernels: bytes each point loads into registers.
    Frame tiles: the bones of the slots they load (LBS up to the last weighted one, DQS
    all four) every point, the vertex once a tile. Held bones (``held_share`` of the
    weighted slots reload): those reloads, and the vertex every point. weights (n, 4)."""
    bone = BONE_BYTES[method]
    if held_share is not None:
        return VERTEX_BYTES + held_share * bone * np.count_nonzero(weights, axis=1).mean()
    weighted = weights != 0
    used = 4 - np.argmax(weighted[:, ::-1], axis=1)  # 1 + the last weighted slot
    slots = 4.0 if method == "dqs" else used.mean()
    return slots * bone + VERTEX_BYTES / frames_per_thread


def launcher(method, device, L, n, rest, ids, w, pose, out):
    def launch(kernel, T, pack=False, block=256, held=False):
        count = hk.held_launch_count(n, L, T) if held else -(-L // T) * n
        if method == "dqs":
            args = [rest, ids, w, pose.dual_real, pose.dual_dual, 1, T, 0]
            return lambda: wp.launch(kernel, count, inputs=args, outputs=[out], device=device, block_dim=block)
        rigid = method == "lbs_rigid"
        rows_ = pose.rigid_rows if rigid else pose.lbs_rows
        packer = kp.pack_rigid_rows if rigid else kp.pack_lbs_rows
        bones = [pose.quats if rigid else pose.matrices, pose.translations]

        def fn():
            if pack:
                wp.launch(packer, (L, pose.num_bones), bones, [rows_], device=device)
            wp.launch(kernel, count, inputs=[rest, ids, w, rows_, T, 0], outputs=[out], device=device, block_dim=block)

        return fn

    return launch


def shared_tile(method, device, L, n, rest, ids, w, pose, out, T=8, block=256):
    if wp.get_device(device).is_cpu:
        block = 1  # Warp runs a CPU tile block as one thread
    blocks = -(-n // block) * (L // T)
    if method == "dqs":
        kernel = stk.dqs_shared_tile(K, T, block)
        args = [rest, ids, w, pose.dual_real, pose.dual_dual, 1]
    else:
        kernel = stk.rigid_shared_tile(K, T, block)
        args = [rest, ids, w, pose.rigid_rows]
    return lambda: wp.launch_tiled(kernel, dim=[blocks], inputs=args, outputs=[out], device=device, block_dim=block)


def main():
    def sizes_and_frames(parser):
        parser.add_argument("--sizes", default="1000000,4000000")
        parser.add_argument("--frames", default="8,64")
        parser.add_argument("--only", default=None, help="comma-separated words: only the rows whose label has one")

    args, devices = harness.command_line(__doc__, "layout-probe", sizes_and_frames)
    only = args.only.split(",") if args.only else None
    for device in devices:
        if not wp.get_device(device).is_cpu:
            harness.bench_copy(device)
        for n in (int(s) for s in args.sizes.split(",")):
            for L in (int(f) for f in args.frames.split(",")):
                bench(device, n, L, only)
        harness.write(args, devices)


if __name__ == "__main__":
    main()
