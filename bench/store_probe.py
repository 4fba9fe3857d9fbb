"""Where batched skinning's bandwidth ends: the memory traffic of the frame-tiled
kernels without their arithmetic, and the packed4 kernels with either store.

"packed4" (the name its rows and committed table keep) is the four-influence variant of
each method on 16-byte rows, kernels/skinning.py's skin_lbs_tiled4 (affine rows) and
skin_dqs_tiled4; "as dispatched" meant the table's choice when the table was run (a rigid
pose's LBS is now skin_lbs_tiled_rigid4, which bench/batched.py measures).

Rows, each as a share of the copy bandwidth counting the same minimal bytes as
bench/batched.py (per-vertex inputs once, outputs every frame, bone transforms once per
frame):
- "outputs alone, memset": the L frames' output bytes written by the driver's memset, no
  reads: the DRAM's write rate, against which every batched kernel's stores are measured as
  L grows (the outputs are 12 L of the 44 + 12 L minimal bytes a vertex). It skips the
  inputs, so its share of copy may pass 100%; far above every kernel row, it shows the
  DRAM's write path is not their limit.
- "traffic only": each thread reads one vertex's rest point, ids and weights once and
  writes a point in each of T frames (no bone transforms, no blending): the ceiling of
  the (L, n) vec3 output layout, with plain vec3 stores (three 4-byte stores, 12-byte
  stride across a warp) and with store_vec3_coalesced below (a warp's 32 points as
  24 128-bit stores, gathered by shuffles).
- "traffic + row loads": the traffic-only kernel plus packed4 LBS's 12 transform-row loads
  per vertex and frame, summed without the blend's multiplies: where it lands between the
  traffic-only row and packed4 LBS tells whether the gathers or the arithmetic hold LBS back;
  "traffic + quaternion loads" the same with packed4 DQS's 8 quaternion loads, for DQS.
  Compiled from Warp, that DQS loop is unrolled two frames a step (56 registers against
  skin_dqs_tiled4's 48, whose loop is not); "one frame a step" writes the loop natively
  with "#pragma unroll 1", the schedule of skin_dqs_tiled4 minus its arithmetic: the bound
  to hold packed4 DQS against.
- "row loads alone" and "quaternion loads alone": packed4 LBS's 12 row loads (DQS's 8
  quaternion loads) per vertex and frame with no per-frame store and no rest point,
  weights or blend: the time the L1 takes to deliver the bone rows by themselves. Its
  share of copy (the same minimal bytes) is a ceiling for any kernel that gathers each
  vertex's four bones per frame into registers.
- packed4 LBS and DQS as dispatched (read-only ld.global.nc row loads), LBS with the
  plain loads it had before (which the compiler may not hoist above the
  previous frame's store), and both kernels two frames a step, LBS with either load (a frame's loads issued
  before the other
  frame's store in program order), from the same inputs; their outputs are compared.
- packed4 LBS and DQS two consecutive vertices a thread (bench/pair_kernels.py, skin_*_pairs4),
  a bone both vertices hold in the same slot loaded once: fewer floats per vertex and
  frame through L1 (here every pair shares all four bones: 24 floats for LBS, 16 for DQS),
  and, against packed4, their worst case: the rig's influences shuffled over its vertices.
- packed4 and pairs4 on a real rig's vertex order: Soldier's influences (49 bones) as its
  glTF file orders them, repeated to n vertices. Each case's name gives its mean distinct
  bones per warp load of one influence slot (:func:`rows_per_warp_load`). Then the same with
  one copy of Soldier's vertices sorted by their four bones before repeating: the
  bandwidth that reordering a real rig's vertices by bone would win back. Each name also
  gives the 128-byte L1 lines one warp's bone loads touch per frame
  (:func:`lines_per_warp_frame`; 12 for LBS and 8 for DQS when the warp agrees): the
  gather's L1 cost, to hold the rows against.
- packed4 LBS as dispatched loads only the bones up to a vertex's last nonzero weight
  (kernels/packed.used_slots); "all four slots loaded" is the kernel before. DQS with
  zero-weight slots not loaded is the same idea for DQS, which stays undispatched.
- DQS with the real and dual quaternions interleaved ((L, 2K), load_dual_part): one address
  a bone for both, a shorter sm_90 loop at a register more; "signs by select" flips a
  weight instead of multiplying it by a sign. They measured no faster on coherent rigs and
  slower where the gathers diverge, so they stay here.
- "registers": per kernel, the registers per thread and the local (spill) bytes read from
  the compiled CUDA modules through the driver, and the warps per SM that leaves at
  Warp's 256-thread blocks: the occupancy behind each row.

The coalesced store (store_vec3_coalesced) made the real kernels slower on the GPU
and stays here, for the traffic rows.

    python bench/store_probe.py [--devices cuda:0] [--sizes 1000000,4000000] [--frames 8,64] [--out NAME]
"""

from __future__ import annotations

import batched
import harness
import numpy as np
import pair_kernels as pk
import skinning
import warp as wp
from probe_cases import REGISTERS_RECORDED, case_name, record_registers, repeated_influences
from traffic_kernels import (
    quat_loads_only,
    row_loads_only,
    traffic_and_quat_loads,
    traffic_and_quat_loads_one_frame,
    traffic_and_row_loads,
    traffic_only,
)
from variant_kernels import (
    dqs_interleaved_kernel,
    dqs_packed4_two_frames,
    dqs_packed4_used_slots,
    flipped_weight,
    interleaved_duals,
    lbs_one_frame_kernel,
    lbs_point_all_slots,
    lbs_point_coherent,
    lbs_two_frames_kernel,
)

import warpskin as ws
from warpskin import device as dev
from warpskin.kernel_choice import PACKED_FRAMES_PER_THREAD
from warpskin.kernels import packed as kp
from warpskin.kernels import skinning as ks

lbs_packed4_coherent_loads = lbs_one_frame_kernel(lbs_point_coherent)
lbs_packed4_all_slots = lbs_one_frame_kernel(
    lbs_point_all_slots
)  # 12 row loads per vertex and frame whatever its weights
lbs_packed4_two_frames = lbs_two_frames_kernel(lbs_point_all_slots)
lbs_packed4_coherent_two_frames = lbs_two_frames_kernel(lbs_point_coherent)


dqs_packed4_interleaved = dqs_interleaved_kernel(kp.signed_weight)
dqs_packed4_interleaved_select = dqs_interleaved_kernel(flipped_weight)


def time_rows(device, case, rows, out, n, K, L, T):
    """Time each (label, launch, method) of rows and record it under case; outputs of one
    method are compared with that method's first row."""
    nbytes = skinning.lbs_bytes(n, 4, L, K)
    reference = {}
    for label, fn, method in rows:
        out.zero_()  # a kernel that writes nothing must not inherit the previous row's output
        try:
            sec = harness.timeit(fn, device=device, inner=harness.STREAMED_LAUNCHES)
        except Exception as error:  # a kernel that does not build on this warp-lang: say so, time the others
            harness.record(
                device=str(device),
                case=case,
                method=label,
                vertices=n,
                bones=K,
                frames=L,
                note=harness.failure_note(error),
            )
            continue
        result = out.numpy()
        tiling = "" if method == "memset" else f", {T} frames per thread"  # the memset row has no threads of its own
        note = f"{1e3 * sec:.3g} ms for all {L} frames{tiling}"
        key = method or label.split(",")[0]
        if key in reference:
            note += f"; max diff from the first {key} row {np.abs(result - reference[key]).max():.1e}"
        else:
            reference[key] = result
        gbs = nbytes / sec / 1e9
        harness.record(
            device=str(device),
            case=case,
            method=label,
            vertices=n,
            bones=K,
            frames=L,
            ms_per_frame=1e3 * sec / L,
            gb_per_s=gbs,
            pct_copy=harness.RESULTS.pct_copy(device, gbs),
            note=note,
        )


def bench(device, n, L, K=50, T=PACKED_FRAMES_PER_THREAD):
    V, influences, q, t = skinning.synthetic_rig(n, K, L, k=4, coherent=True)
    sk = ws.Skinner(ws.Mesh(V, np.zeros((0, 3), dtype=np.int64)), None, influences=influences, device=device)
    pose = sk.pose(q, t)
    rest, ids, w = sk.device_arrays()
    out = wp.empty(L * n, dtype=wp.vec3, device=device)
    packed = wp.empty((L, 3 * K), dtype=wp.vec4, device=device)
    wp.launch(kp.pack_lbs_rows, pose.matrices.shape, [pose.matrices, pose.translations], [packed], device=device)
    tiles = -(-L // T) * n
    sums = wp.empty(
        tiles, dtype=wp.vec4, device=device
    )  # row_loads_only and quat_loads_only write it only on a sum of -1e30: never
    pair_tiles = -(-L // T) * ((n + 1) // 2)
    duals = interleaved_duals(pose, device)

    def dispatched_and_pairs(ids, w):
        """packed4 LBS and DQS as dispatched (each method's reference row), their pairs4 forms, and their bone loads
        alone, on influences ids, w."""
        return [
            (
                "LBS row loads alone (12 a frame)",
                lambda: dev.launch(row_loads_only, tiles, [ids, packed, T], [sums], device=device),
                None,
            ),
            (
                "DQS quaternion loads alone (8 a frame)",
                lambda: dev.launch(
                    quat_loads_only, tiles, [ids, pose.dual_real, pose.dual_dual, T], [sums], device=device
                ),
                None,
            ),
            (
                "lbs packed4, as dispatched",
                lambda: dev.launch(ks.skin_lbs_tiled4, tiles, [rest, ids, w, packed, T], [out], device=device),
                "lbs",
            ),
            (
                "lbs pairs4, two vertices a thread",
                lambda: dev.launch(pk.skin_lbs_pairs4, pair_tiles, [rest, ids, w, packed, T], [out], device=device),
                "lbs",
            ),
            (
                "dqs packed4, as dispatched",
                lambda: dev.launch(
                    ks.skin_dqs_tiled4,
                    tiles,
                    [rest, ids, w, pose.dual_real, pose.dual_dual, 1, T],
                    [out],
                    device=device,
                ),
                "dqs",
            ),
            (
                "dqs pairs4, two vertices a thread",
                lambda: dev.launch(
                    pk.skin_dqs_pairs4,
                    pair_tiles,
                    [rest, ids, w, pose.dual_real, pose.dual_dual, 1, T],
                    [out],
                    device=device,
                ),
                "dqs",
            ),
            (
                "lbs packed4, all four slots loaded (before 2026-12-20)",
                lambda: dev.launch(lbs_packed4_all_slots, tiles, [rest, ids, w, packed, T], [out], device=device),
                "lbs",
            ),
            (
                "dqs packed4, real and dual parts interleaved",
                lambda: dev.launch(dqs_packed4_interleaved, tiles, [rest, ids, w, duals, 1, T], [out], device=device),
                "dqs",
            ),
            (
                "dqs packed4, interleaved, signs by select",
                lambda: dev.launch(
                    dqs_packed4_interleaved_select, tiles, [rest, ids, w, duals, 1, T], [out], device=device
                ),
                "dqs",
            ),
            (
                "dqs packed4, zero-weight slots not loaded",
                lambda: dev.launch(
                    dqs_packed4_used_slots,
                    tiles,
                    [rest, ids, w, pose.dual_real, pose.dual_dual, 1, T],
                    [out],
                    device=device,
                ),
                "dqs",
            ),
        ]

    rows = [
        # the DRAM's write rate: the L frames' outputs alone, written by the driver's memset (no reads)
        ("outputs alone, memset", lambda: out.zero_(), "memset"),
        (
            "traffic only, plain vec3 stores",
            lambda: dev.launch(traffic_only, tiles, [rest, ids, w, T, L, 0], [out], device=device),
            None,
        ),
        (
            "traffic only, coalesced stores",
            lambda: dev.launch(traffic_only, tiles, [rest, ids, w, T, L, 1], [out], device=device),
            None,
        ),
        (
            "traffic + row loads, plain vec3 stores",
            lambda: dev.launch(traffic_and_row_loads, tiles, [rest, ids, w, packed, T], [out], device=device),
            None,
        ),
        (
            "traffic + quaternion loads, plain vec3 stores",
            lambda: dev.launch(
                traffic_and_quat_loads, tiles, [rest, ids, w, pose.dual_real, pose.dual_dual, T], [out], device=device
            ),
            None,
        ),
        (
            "traffic + quaternion loads, one frame a step",
            lambda: dev.launch(
                traffic_and_quat_loads_one_frame,
                tiles,
                [rest, ids, w, pose.dual_real, pose.dual_dual, T],
                [out],
                device=device,
            ),
            None,
        ),
        *dispatched_and_pairs(ids, w),
        (
            "lbs packed4, coherent row loads (before)",
            lambda: dev.launch(lbs_packed4_coherent_loads, tiles, [rest, ids, w, packed, T], [out], device=device),
            "lbs",
        ),
        (
            "lbs packed4, two frames a step",
            lambda: dev.launch(lbs_packed4_two_frames, tiles, [rest, ids, w, packed, T], [out], device=device),
            "lbs",
        ),
        (
            "lbs packed4, coherent row loads, two frames a step",
            lambda: dev.launch(lbs_packed4_coherent_two_frames, tiles, [rest, ids, w, packed, T], [out], device=device),
            "lbs",
        ),
        (
            "dqs packed4, two frames a step",
            lambda: dev.launch(
                dqs_packed4_two_frames,
                tiles,
                [rest, ids, w, pose.dual_real, pose.dual_dual, 1, T],
                [out],
                device=device,
            ),
            "dqs",
        ),
    ]
    time_rows(device, case_name("synthetic, coherent bones", ids.numpy()), rows, out, n, K, L, T)
    # the pairs' worst case: the same rig with its vertices' influences shuffled, so that
    # neighbours hold the same bone in a slot 1 time in 50 and a pair loads both vertices' rows
    order = np.random.default_rng(1).permutation(n)
    ids_s, w_s = (dev.to_warp(a.numpy()[order], a.dtype, device=device) for a in (ids, w))
    time_rows(
        device, case_name("synthetic, shuffled bones", ids_s.numpy()), dispatched_and_pairs(ids_s, w_s), out, n, K, L, T
    )
    # a real rig's vertex order, between the two: Soldier's influences (49 of the 50 bones) in its file's order, then
    # the same vertices sorted by bone: what reordering a real rig's vertices by bone would win back
    for arrangement, sort_by_bone in (("in file order", False), ("sorted by bone", True)):
        soldier = repeated_influences("gltf/Soldier.glb", n, sort_by_bone=sort_by_bone)
        if soldier is None:
            break
        soldier_ids, soldier_w = soldier
        time_rows(
            device,
            case_name(f"Soldier's influences {arrangement}, repeated", soldier_ids),
            dispatched_and_pairs(
                dev.to_warp(soldier_ids, wp.int32, device=device), dev.to_warp(soldier_w, wp.float32, device=device)
            ),
            out,
            n,
            K,
            L,
            T,
        )
    if (
        wp.get_device(device).is_cuda and str(device) not in REGISTERS_RECORDED
    ):  # once per device, the kernels being built by now
        REGISTERS_RECORDED.add(str(device))
        try:
            record_registers(
                wp.get_device(device),
                {
                    "traffic_only": traffic_only,
                    "traffic_and_row_loads": traffic_and_row_loads,
                    "traffic_and_quat_loads": traffic_and_quat_loads,
                    "traffic_and_quat_loads_one_frame": traffic_and_quat_loads_one_frame,
                    "row_loads_only": row_loads_only,
                    "quat_loads_only": quat_loads_only,
                    "skin_lbs_tiled4": ks.skin_lbs_tiled4,
                    "lbs_packed4_coherent_loads": lbs_packed4_coherent_loads,
                    "lbs_packed4_two_frames": lbs_packed4_two_frames,
                    "lbs_packed4_coherent_two_frames": lbs_packed4_coherent_two_frames,
                    "skin_dqs_tiled4": ks.skin_dqs_tiled4,
                    "dqs_packed4_two_frames": dqs_packed4_two_frames,
                    "lbs_packed4_all_slots": lbs_packed4_all_slots,
                    "dqs_packed4_used_slots": dqs_packed4_used_slots,
                    "dqs_packed4_interleaved": dqs_packed4_interleaved,
                    "dqs_packed4_interleaved_select": dqs_packed4_interleaved_select,
                    "skin_lbs_pairs4": pk.skin_lbs_pairs4,
                    "skin_dqs_pairs4": pk.skin_dqs_pairs4,
                },
            )
        except Exception as error:  # a driver without the 12.4 module-enumeration calls: say so
            harness.record(device=str(device), case="registers", method="all", note=harness.failure_note(error))


if __name__ == "__main__":
    batched.main(bench, "store-probe", __doc__)
