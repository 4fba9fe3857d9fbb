"""Where batched skinning's bandwidth ends: the memory traffic of the frame-tiled
kernels without their arithmetic, and the packed4 kernels with either store.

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
  skin_dqs_packed4's 48, whose loop is not); "one frame a step" writes the loop natively
  with "#pragma unroll 1", the schedule of skin_dqs_packed4 minus its arithmetic: the bound
  to hold packed4 DQS against.
- "row loads alone" and "quaternion loads alone": packed4 LBS's 12 row loads (DQS's 8
  quaternion loads) per vertex and frame with no per-frame store and no rest point,
  weights or blend: the time the L1 takes to deliver the bone rows by themselves. Its
  share of copy (the same minimal bytes) is a ceiling for any kernel that gathers each
  vertex's four bones per frame into registers.
- packed4 LBS and DQS as dispatched (read-only ld.global.nc row loads), LBS with the
  plain loads it had before (which the compiler may not hoist above the
  previous frame's store), and both kernels two frames a step, LBS with either load (a frame's loads issued before the other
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

import ctypes
import functools
from pathlib import Path

import batched
import harness
import numpy as np
import pair_kernels as pk
import skinning
import warp as wp

import warpskin as ws
from warpskin import device as dev
from warpskin.kernels import packed as kp
from warpskin.kernels.indexing import frame_tile
from warpskin.kernels.skinning import four_influences
from warpskin.skinning import PACKED_FRAMES_PER_THREAD


@wp.func_native("""
#if defined(__CUDA_ARCH__)
    // A warp whose 32 lanes store consecutive, 16-byte-aligned vectors writes its 384
    // bytes as 24 128-bit stores (lane l: floats 4l..4l+3, gathered by shuffles) instead
    // of 96 scattered 4-byte stores; any other warp (a tail, a tile boundary) stores plainly.
    const unsigned full = 0xffffffffu;
    const int lane = threadIdx.x & 31;
    bool coalesce = false;
    int base = 0;
    if (__activemask() == full) {
        base = __shfl_sync(full, index, 0);
        coalesce = __all_sync(full, index == base + lane) && (base & 3) == 0;
    }
    if (coalesce) {
        float gathered[4];
        for (int j = 0; j < 4; ++j) {
            const int k = 4 * lane + j;  // float k of the warp's 96 is component k % 3 of lane k / 3
            const int source = min(k / 3, 31);
            const float x = __shfl_sync(full, value[0], source);
            const float y = __shfl_sync(full, value[1], source);
            const float z = __shfl_sync(full, value[2], source);
            const int component = k % 3;
            gathered[j] = component == 0 ? x : (component == 1 ? y : z);
        }
        if (lane < 24) {
            struct alignas(16) Packed4 { float x, y, z, w; };
            reinterpret_cast<Packed4*>(reinterpret_cast<float*>(out.data) + 3 * (size_t)base)[lane] =
                Packed4{gathered[0], gathered[1], gathered[2], gathered[3]};
        }
    } else {
        out.data[index] = value;
    }
#else
    out.data[index] = value;
#endif
""")
def store_vec3_coalesced(out: wp.array(dtype=wp.vec3), index: int, value: wp.vec3):
    """out[index] = value; on CUDA a full warp storing 32 consecutive vec3 (the first
    16-byte aligned) writes them as 24 128-bit stores. Every lane of a warp must call it
    in the same place (it shuffles); out must be contiguous."""
    ...


@wp.kernel(enable_backward=False)
def traffic_only(
    rest: wp.array(dtype=wp.vec3),
    bone_ids: wp.array2d(dtype=wp.int32),
    weights: wp.array2d(dtype=wp.float32),
    frames_per_thread: int,
    num_frames: int,
    coalesced: int,
    start: int,
    posed: wp.array(dtype=wp.vec3),
):
    """The loads and stores of a frame tile: inputs once, a point per frame."""
    n = bone_ids.shape[0]
    i, first, last = frame_tile(wp.tid() + start, n, frames_per_thread, num_frames)
    b, w = four_influences(bone_ids, weights, i)
    v = rest[i] * (w[0] + w[1] + w[2] + w[3]) + wp.vec3(float(b[0] + b[1] + b[2] + b[3]) * 1e-9)
    for frame in range(first, last):
        p = v + wp.vec3(float(frame))
        if coalesced != 0:
            store_vec3_coalesced(posed, frame * n + i, p)
        else:
            posed[frame * n + i] = p


@wp.func
def summed_rows(rows: wp.array2d(dtype=wp.vec4), frame: int, b: wp.vec4i):
    """skin_lbs_packed4's 12 row loads of one frame (bones b), added up without weights."""
    total = wp.vec4(0.0)
    for r in range(3):
        total += (
            kp.load_lbs_row(rows, frame, b[0], r)
            + kp.load_lbs_row(rows, frame, b[1], r)
            + kp.load_lbs_row(rows, frame, b[2], r)
            + kp.load_lbs_row(rows, frame, b[3], r)
        )
    return total


@wp.func
def summed_quats(dual_real: wp.array2d(dtype=wp.quat), dual_dual: wp.array2d(dtype=wp.quat), frame: int, b: wp.vec4i):
    """skin_dqs_packed4's 8 quaternion loads of one frame (bones b), added up without weights."""
    total = wp.quat(0.0, 0.0, 0.0, 0.0)
    for s in range(4):
        total += kp.load_quat(dual_real, frame, b[s]) + kp.load_quat(dual_dual, frame, b[s])
    return total


@wp.kernel(enable_backward=False)
def traffic_and_row_loads(
    rest: wp.array(dtype=wp.vec3),
    bone_ids: wp.array2d(dtype=wp.int32),
    weights: wp.array2d(dtype=wp.float32),
    rows: wp.array2d(dtype=wp.vec4),
    frames_per_thread: int,
    start: int,
    posed: wp.array(dtype=wp.vec3),
):
    """traffic_only's loads and stores plus skin_lbs_packed4's 12 row loads per frame, added up."""
    n = bone_ids.shape[0]
    i, first, last = frame_tile(wp.tid() + start, n, frames_per_thread, rows.shape[0])
    b, w = four_influences(bone_ids, weights, i)
    v = rest[i] * (w[0] + w[1] + w[2] + w[3])
    for frame in range(first, last):
        total = summed_rows(rows, frame, b)
        posed[frame * n + i] = v + wp.vec3(total[0] + total[3], total[1], total[2])


@wp.kernel(enable_backward=False)
def traffic_and_quat_loads(
    rest: wp.array(dtype=wp.vec3),
    bone_ids: wp.array2d(dtype=wp.int32),
    weights: wp.array2d(dtype=wp.float32),
    dual_real: wp.array2d(dtype=wp.quat),
    dual_dual: wp.array2d(dtype=wp.quat),
    frames_per_thread: int,
    start: int,
    posed: wp.array(dtype=wp.vec3),
):
    """traffic_only's loads and stores plus skin_dqs_packed4's 8 quaternion loads per frame, added up."""
    n = bone_ids.shape[0]
    i, first, last = frame_tile(wp.tid() + start, n, frames_per_thread, dual_real.shape[0])
    b, w = four_influences(bone_ids, weights, i)
    v = rest[i] * (w[0] + w[1] + w[2] + w[3])
    for frame in range(first, last):
        total = summed_quats(dual_real, dual_dual, frame, b)
        posed[frame * n + i] = v + wp.vec3(total[0] + total[3], total[1], total[2])


@wp.func_native("""
    // The frame loop of traffic_and_quat_loads written out, so that it can carry
    // "#pragma unroll 1": compiled from Warp, that small loop body is unrolled twice (24
    // quaternion loads in its sm_90 code, 56 registers), a different schedule from
    // skin_dqs_packed4's one frame a step (48 registers), which its time would then not bound.
#if defined(__CUDA_ARCH__)
#pragma unroll 1
#endif
    for (int frame = first; frame < last; ++frame) {
        float sum[4] = {0.0f, 0.0f, 0.0f, 0.0f};
        for (int s = 0; s < 4; ++s) {
            const float* real = reinterpret_cast<const float*>(dual_real.data + (frame * dual_real.shape[1] + bones.c[s]));
            const float* dual = reinterpret_cast<const float*>(dual_dual.data + (frame * dual_dual.shape[1] + bones.c[s]));
            float x[4], y[4];
#if defined(__CUDA_ARCH__)
            asm("ld.global.nc.v4.f32 {%0, %1, %2, %3}, [%4];" : "=f"(x[0]), "=f"(x[1]), "=f"(x[2]), "=f"(x[3]) : "l"(real));
            asm("ld.global.nc.v4.f32 {%0, %1, %2, %3}, [%4];" : "=f"(y[0]), "=f"(y[1]), "=f"(y[2]), "=f"(y[3]) : "l"(dual));
#else
            for (int c = 0; c < 4; ++c) { x[c] = real[c]; y[c] = dual[c]; }
#endif
            for (int c = 0; c < 4; ++c) sum[c] += x[c] + y[c];
        }
        posed.data[frame * n + vertex] = wp::vec3(point.c[0] + sum[0] + sum[3], point.c[1] + sum[1], point.c[2] + sum[2]);
    }
""")
def store_summed_quat_frames(
    dual_real: wp.array2d(dtype=wp.quat),
    dual_dual: wp.array2d(dtype=wp.quat),
    bones: wp.vec4i,
    point: wp.vec3,
    vertex: int,
    n: int,
    first: int,
    last: int,
    posed: wp.array(dtype=wp.vec3),
):
    """For frame in first..last-1: posed[frame n + vertex] = point + summed_quats(frame) (its
    x + w, y, z), one frame a step (the loop not unrolled on CUDA)."""
    ...


@wp.kernel(enable_backward=False)
def traffic_and_quat_loads_one_frame(
    rest: wp.array(dtype=wp.vec3),
    bone_ids: wp.array2d(dtype=wp.int32),
    weights: wp.array2d(dtype=wp.float32),
    dual_real: wp.array2d(dtype=wp.quat),
    dual_dual: wp.array2d(dtype=wp.quat),
    frames_per_thread: int,
    start: int,
    posed: wp.array(dtype=wp.vec3),
):
    """traffic_and_quat_loads with its frame loop kept to one frame a step, as skin_dqs_packed4's is."""
    n = bone_ids.shape[0]
    i, first, last = frame_tile(wp.tid() + start, n, frames_per_thread, dual_real.shape[0])
    b, w = four_influences(bone_ids, weights, i)
    store_summed_quat_frames(dual_real, dual_dual, b, rest[i] * (w[0] + w[1] + w[2] + w[3]), i, n, first, last, posed)


@wp.kernel(enable_backward=False)
def row_loads_only(
    bone_ids: wp.array2d(dtype=wp.int32),
    rows: wp.array2d(dtype=wp.vec4),
    frames_per_thread: int,
    start: int,
    sums: wp.array(dtype=wp.vec4),
):
    """skin_lbs_packed4's 12 row loads per vertex and frame, added up, and nothing else per
    frame. The sum is stored only if it equals -1e30, which these rows never give; the
    comparison keeps the loads from being compiled away. DRAM traffic is the ids once
    (16 bytes a vertex and tile; no weights, so not four_influences). Its time is what
    delivering the rows through L1 costs on its own."""
    n = bone_ids.shape[0]
    index = wp.tid() + start
    i, first, last = frame_tile(index, n, frames_per_thread, rows.shape[0])
    b = wp.vec4i(bone_ids[i, 0], bone_ids[i, 1], bone_ids[i, 2], bone_ids[i, 3])
    total = wp.vec4(0.0)
    for frame in range(first, last):
        total += summed_rows(rows, frame, b)
    if total[0] == -1.0e30:
        sums[index] = total


@wp.kernel(enable_backward=False)
def quat_loads_only(
    bone_ids: wp.array2d(dtype=wp.int32),
    dual_real: wp.array2d(dtype=wp.quat),
    dual_dual: wp.array2d(dtype=wp.quat),
    frames_per_thread: int,
    start: int,
    sums: wp.array(dtype=wp.vec4),
):
    """row_loads_only for skin_dqs_packed4's 8 quaternion loads per vertex and frame."""
    n = bone_ids.shape[0]
    index = wp.tid() + start
    i, first, last = frame_tile(index, n, frames_per_thread, dual_real.shape[0])
    b = wp.vec4i(bone_ids[i, 0], bone_ids[i, 1], bone_ids[i, 2], bone_ids[i, 3])
    total = wp.quat(0.0, 0.0, 0.0, 0.0)
    for frame in range(first, last):
        total += summed_quats(dual_real, dual_dual, frame, b)
    if total[0] == -1.0e30:
        sums[index] = wp.vec4(total[0], total[1], total[2], total[3])


@wp.func_native("""
#if defined(__CUDA_ARCH__)
    struct alignas(16) Packed4 { float x, y, z, w; };
    const Packed4 p = reinterpret_cast<const Packed4*>(rows.data)[frame * rows.shape[1] + 3 * bone + r];
    return wp::vec4(p.x, p.y, p.z, p.w);
#else
    return rows.data[frame * rows.shape[1] + 3 * bone + r];
#endif
""")
def load_lbs_row_coherent(rows: wp.array2d(dtype=wp.vec4), frame: int, bone: int, r: int) -> wp.vec4:
    """kernels/packed.load_lbs_row as it was before 2026-12-17: a plain (coherent) 128-bit load,
    which the compiler may not move above an earlier store."""
    ...


@wp.func
def lbs_point_coherent(rows: wp.array2d(dtype=wp.vec4), frame: int, b: wp.vec4i, w: wp.vec4, v: wp.vec3):
    """LBS of v as before 2026-12-17: the weighted rows blended, then applied to (v, 1)."""
    p = wp.vec4(v[0], v[1], v[2], 1.0)
    out = wp.vec3()
    for r in range(3):
        row = (
            w[0] * load_lbs_row_coherent(rows, frame, b[0], r)
            + w[1] * load_lbs_row_coherent(rows, frame, b[1], r)
            + w[2] * load_lbs_row_coherent(rows, frame, b[2], r)
            + w[3] * load_lbs_row_coherent(rows, frame, b[3], r)
        )
        out[r] = wp.dot(row, p)
    return out


def lbs_one_frame_kernel(lbs_point):
    """kernels/packed.skin_lbs_packed4 for a shared rest shape, one frame a step, each point
    from lbs_point (lbs_point_coherent: the kernel before 2026-12-17; lbs_point_all_slots:
    before 2026-12-20)."""

    @wp.kernel(enable_backward=False)
    def lbs_packed4_one_frame(
        rest: wp.array(dtype=wp.vec3),
        bone_ids: wp.array2d(dtype=wp.int32),
        weights: wp.array2d(dtype=wp.float32),
        rows: wp.array2d(dtype=wp.vec4),
        frames_per_thread: int,
        start: int,
        posed: wp.array(dtype=wp.vec3),
    ):
        i, first, last = frame_tile(wp.tid() + start, bone_ids.shape[0], frames_per_thread, rows.shape[0])
        n = bone_ids.shape[0]
        b, w = four_influences(bone_ids, weights, i)
        v = rest[i]
        for frame in range(first, last):
            posed[frame * n + i] = lbs_point(rows, frame, b, w, v)

    return lbs_packed4_one_frame


def lbs_two_frames_kernel(lbs_point):
    """kernels/packed.skin_lbs_packed4 (shared rest points) two frames a step, each point
    from lbs_point (lbs_point_all_slots or lbs_point_coherent): both frames' 24 row loads come
    before the two stores in program order, so no load need pass a store."""

    @wp.kernel(enable_backward=False)
    def lbs_packed4_two_frames(
        rest: wp.array(dtype=wp.vec3),
        bone_ids: wp.array2d(dtype=wp.int32),
        weights: wp.array2d(dtype=wp.float32),
        rows: wp.array2d(dtype=wp.vec4),
        frames_per_thread: int,
        start: int,
        posed: wp.array(dtype=wp.vec3),
    ):
        i, first, last = frame_tile(wp.tid() + start, bone_ids.shape[0], frames_per_thread, rows.shape[0])
        n = bone_ids.shape[0]
        b, w = four_influences(bone_ids, weights, i)
        v = rest[i]
        frame = first
        while frame + 1 < last:
            a = lbs_point(rows, frame, b, w, v)
            c = lbs_point(rows, frame + 1, b, w, v)
            posed[frame * n + i] = a
            posed[(frame + 1) * n + i] = c
            frame += 2
        if frame < last:
            posed[frame * n + i] = lbs_point(rows, frame, b, w, v)

    return lbs_packed4_two_frames


@wp.func
def lbs_point_all_slots(rows: wp.array2d(dtype=wp.vec4), frame: int, b: wp.vec4i, w: wp.vec4, v: wp.vec3):
    """kp.lbs_point with all four slots loaded, zero weights too (as dispatched before 2026-12-20)."""
    return kp.lbs_point(rows, frame, b, w, 4, v)


lbs_packed4_coherent_loads = lbs_one_frame_kernel(lbs_point_coherent)
lbs_packed4_all_slots = lbs_one_frame_kernel(
    lbs_point_all_slots
)  # 12 row loads per vertex and frame whatever its weights
lbs_packed4_two_frames = lbs_two_frames_kernel(lbs_point_all_slots)
lbs_packed4_coherent_two_frames = lbs_two_frames_kernel(lbs_point_coherent)


@wp.kernel(enable_backward=False)
def dqs_packed4_two_frames(
    rest: wp.array(dtype=wp.vec3),
    bone_ids: wp.array2d(dtype=wp.int32),
    weights: wp.array2d(dtype=wp.float32),
    dual_real: wp.array2d(dtype=wp.quat),
    dual_dual: wp.array2d(dtype=wp.quat),
    hemisphere_check: int,
    frames_per_thread: int,
    start: int,
    posed: wp.array(dtype=wp.vec3),
):
    """kernels/packed.skin_dqs_packed4 (shared rest points) two frames a step."""
    i, first, last = frame_tile(wp.tid() + start, bone_ids.shape[0], frames_per_thread, dual_real.shape[0])
    n = bone_ids.shape[0]
    b, w = four_influences(bone_ids, weights, i)
    v = rest[i]
    frame = first
    while frame + 1 < last:
        a = kp.dqs_point(dual_real, dual_dual, frame, b, w, hemisphere_check, v)
        c = kp.dqs_point(dual_real, dual_dual, frame + 1, b, w, hemisphere_check, v)
        posed[frame * n + i] = a
        posed[(frame + 1) * n + i] = c
        frame += 2
    if frame < last:
        posed[frame * n + i] = kp.dqs_point(dual_real, dual_dual, frame, b, w, hemisphere_check, v)


@wp.func
def add_used_slot(
    dual_real: wp.array2d(dtype=wp.quat),
    dual_dual: wp.array2d(dtype=wp.quat),
    frame: int,
    bone: int,
    weight: float,
    pivot: wp.quat,
    hemisphere_check: int,
    real: wp.quat,
    dual: wp.quat,
):
    """(real, dual) plus one slot's dual quaternion, signed against the pivot as kp.dqs_point signs it."""
    r = kp.load_quat(dual_real, frame, bone)
    s = kp.signed_weight(weight, r, pivot, hemisphere_check)
    return real + s * r, dual + s * kp.load_quat(dual_dual, frame, bone)


@wp.kernel(enable_backward=False)
def dqs_packed4_used_slots(
    rest: wp.array(dtype=wp.vec3),
    bone_ids: wp.array2d(dtype=wp.int32),
    weights: wp.array2d(dtype=wp.float32),
    dual_real: wp.array2d(dtype=wp.quat),
    dual_dual: wp.array2d(dtype=wp.quat),
    hemisphere_check: int,
    frames_per_thread: int,
    start: int,
    posed: wp.array(dtype=wp.vec3),
):
    """kernels/packed.skin_dqs_packed4 (shared rest points) loading only the bones of a
    vertex's nonzero weights: 2 quaternion loads per used slot and frame instead of 8."""
    i, first, last = frame_tile(wp.tid() + start, bone_ids.shape[0], frames_per_thread, dual_real.shape[0])
    n = bone_ids.shape[0]
    b, w = four_influences(bone_ids, weights, i)
    used = kp.used_slots(w)
    v = rest[i]
    for frame in range(first, last):
        pivot = kp.load_quat(dual_real, frame, b[0])
        real = w[0] * pivot
        dual = w[0] * kp.load_quat(dual_dual, frame, b[0])
        if used > 1:
            real, dual = add_used_slot(dual_real, dual_dual, frame, b[1], w[1], pivot, hemisphere_check, real, dual)
        if used > 2:
            real, dual = add_used_slot(dual_real, dual_dual, frame, b[2], w[2], pivot, hemisphere_check, real, dual)
        if used > 3:
            real, dual = add_used_slot(dual_real, dual_dual, frame, b[3], w[3], pivot, hemisphere_check, real, dual)
        posed[frame * n + i] = kp.blended_dual_quat_transform_point(real, dual, v)


@wp.func_native("""
#if defined(__CUDA_ARCH__)
    // One address a bone for both parts: the dual part is the real part's address + 16, an
    // immediate, so a frame computes 4 addresses instead of kp.load_quat's 8.
    const float* p = reinterpret_cast<const float*>(duals.data + (frame * duals.shape[1] + 2 * bone));
    float x, y, z, w;
    if (part == 0) {
        asm("ld.global.nc.v4.f32 {%0, %1, %2, %3}, [%4];" : "=f"(x), "=f"(y), "=f"(z), "=f"(w) : "l"(p));
    } else {
        asm("ld.global.nc.v4.f32 {%0, %1, %2, %3}, [%4+16];" : "=f"(x), "=f"(y), "=f"(z), "=f"(w) : "l"(p));
    }
    return wp::quat(x, y, z, w);
#else
    return duals.data[frame * duals.shape[1] + 2 * bone + part];
#endif
""")
def load_dual_part(duals: wp.array2d(dtype=wp.quat), frame: int, bone: int, part: int) -> wp.quat:
    """duals[frame, 2 bone + part]: bone's real (part 0) or dual (part 1) quaternion of a contiguous
    (L, 2K) array that interleaves them, in one 128-bit read-only load on CUDA."""
    ...


@wp.func
def flipped_weight(w: float, r: wp.quat, pivot: wp.quat, hemisphere_check: int):
    """kp.signed_weight as a select: -w when r . pivot < 0 (hemisphere_check != 0), else w."""
    if hemisphere_check != 0:
        if wp.dot(r, pivot) < 0.0:
            return -w
    return w


def dqs_interleaved_kernel(weight_sign):
    """kernels/packed.skin_dqs_packed4 (shared rest points) reading (L, 2K) interleaved dual
    quaternions (load_dual_part), the hemisphere signs from weight_sign (kp.signed_weight or
    flipped_weight)."""

    @wp.kernel(enable_backward=False)
    def dqs_packed4_interleaved(
        rest: wp.array(dtype=wp.vec3),
        bone_ids: wp.array2d(dtype=wp.int32),
        weights: wp.array2d(dtype=wp.float32),
        duals: wp.array2d(dtype=wp.quat),
        hemisphere_check: int,
        frames_per_thread: int,
        start: int,
        posed: wp.array(dtype=wp.vec3),
    ):
        i, first, last = frame_tile(wp.tid() + start, bone_ids.shape[0], frames_per_thread, duals.shape[0])
        n = bone_ids.shape[0]
        b, w = four_influences(bone_ids, weights, i)
        v = rest[i]
        for frame in range(first, last):
            r0 = load_dual_part(duals, frame, b[0], 0)
            r1 = load_dual_part(duals, frame, b[1], 0)
            r2 = load_dual_part(duals, frame, b[2], 0)
            r3 = load_dual_part(duals, frame, b[3], 0)
            s1 = weight_sign(w[1], r1, r0, hemisphere_check)
            s2 = weight_sign(w[2], r2, r0, hemisphere_check)
            s3 = weight_sign(w[3], r3, r0, hemisphere_check)
            real = w[0] * r0 + s1 * r1 + s2 * r2 + s3 * r3
            dual = (
                w[0] * load_dual_part(duals, frame, b[0], 1)
                + s1 * load_dual_part(duals, frame, b[1], 1)
                + s2 * load_dual_part(duals, frame, b[2], 1)
                + s3 * load_dual_part(duals, frame, b[3], 1)
            )
            posed[frame * n + i] = kp.blended_dual_quat_transform_point(real, dual, v)

    return dqs_packed4_interleaved


dqs_packed4_interleaved = dqs_interleaved_kernel(kp.signed_weight)
dqs_packed4_interleaved_select = dqs_interleaved_kernel(flipped_weight)


def interleaved_duals(pose, device):
    """(L, 2K) quat: pose.dual_real[f, b] at [f, 2b], pose.dual_dual[f, b] at [f, 2b + 1]."""
    real, dual = pose.dual_real.numpy(), pose.dual_dual.numpy()
    both = np.stack([real, dual], axis=2).reshape(real.shape[0], 2 * real.shape[1], 4)
    return wp.array(both, dtype=wp.quat, device=device)


CU_FUNC_ATTRIBUTE_LOCAL_SIZE_BYTES, CU_FUNC_ATTRIBUTE_NUM_REGS = 3, 4  # the driver API's CUfunction_attribute
REGISTERS_RECORDED: set[str] = set()


def record_registers(device, kernels):
    """A "registers" row per kernel of kernels ({label: Warp kernel}, each launched on
    device already), read from its compiled CUDA module (Warp's kernel cache, PTX or
    CUBIN) loaded again through the driver: registers per thread, local (spill) bytes,
    and the warps per SM they allow at Warp's 256-thread blocks."""
    threads_per_block = 256
    cuda = ctypes.CDLL("libcuda.so.1")
    cuda.cuCtxSetCurrent(ctypes.c_void_p(device.context))
    labels = {f"{kernel.get_mangled_name()}_cuda_kernel_forward".encode(): label for label, kernel in kernels.items()}
    for module_name in sorted({kernel.module.name for kernel in kernels.values()}):
        for path in sorted(Path(wp.config.kernel_cache_dir).glob(f"wp_{module_name}_*/*")):
            module = ctypes.c_void_p()
            if (
                path.suffix not in (".ptx", ".cubin")
                or cuda.cuModuleLoad(ctypes.byref(module), str(path).encode()) != 0
            ):
                continue
            count = ctypes.c_uint()
            cuda.cuModuleGetFunctionCount(ctypes.byref(count), module)
            functions = (ctypes.c_void_p * count.value)()
            cuda.cuModuleEnumerateFunctions(functions, count, module)
            for function in functions:
                name = ctypes.c_char_p()
                cuda.cuFuncGetName(ctypes.byref(name), ctypes.c_void_p(function))
                if name.value not in labels:
                    continue
                registers, local_bytes = ctypes.c_int(), ctypes.c_int()
                cuda.cuFuncGetAttribute(ctypes.byref(registers), CU_FUNC_ATTRIBUTE_NUM_REGS, ctypes.c_void_p(function))
                cuda.cuFuncGetAttribute(
                    ctypes.byref(local_bytes), CU_FUNC_ATTRIBUTE_LOCAL_SIZE_BYTES, ctypes.c_void_p(function)
                )
                # registers are allotted 8 per thread at a time; an SM has 65,536 and holds 64 warps at most
                blocks = min(65536 // (-(-registers.value // 8) * 8 * threads_per_block), 2048 // threads_per_block)
                harness.record(
                    device=str(device),
                    case="registers",
                    method=labels[name.value],
                    note=f"{registers.value} registers per thread, {local_bytes.value} local bytes, "
                    f"{blocks * threads_per_block // 32} warps per SM at {threads_per_block}-thread blocks ({path.parent.name}/{path.name})",
                )
            cuda.cuModuleUnload(module)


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


def distinct_per_warp(values: np.ndarray) -> np.ndarray:
    """(warps,) distinct entries of each warp's 32 consecutive values (n,) (a tail warp dropped)."""
    warps = np.sort(values[: values.shape[0] // 32 * 32].reshape(-1, 32), axis=1)
    return 1 + (np.diff(warps, axis=1) != 0).sum(axis=1)


def rows_per_warp_load(ids: np.ndarray) -> float:
    """Mean over warps (32 consecutive vertices) and influence slots of the distinct bones
    a warp's load of one slot reads: 1 when the warp's vertices agree, up to 32. ids (n, 4)."""
    return float(np.mean([distinct_per_warp(ids[:, s]).mean() for s in range(ids.shape[1])]))


def lines_per_warp_frame(ids: np.ndarray) -> tuple[float, float]:
    """(LBS, DQS): mean over warps of the 128-byte L1 lines one warp's bone loads touch
    in one frame (frame 0's offsets), the count that sets a gather's L1 cost: packed4
    LBS loads rows[3 b + r] (16-byte rows, 8 a line) for its 4 slots and 3 rows, DQS
    dual_real[b] and dual_dual[b] (16-byte quaternions) for its 4 slots. A coherent warp
    needs 12 and 8 lines. ids (n, 4) int."""
    bones = ids.astype(np.int64)
    slots = range(ids.shape[1])
    lbs = sum(distinct_per_warp((3 * bones[:, s] + r) // 8) for s in slots for r in range(3))
    dqs = 2 * sum(distinct_per_warp(bones[:, s] // 8) for s in slots)  # the real and the dual part alike
    return float(lbs.mean()), float(dqs.mean())


CASE_NAMES: dict[tuple[str, int], str] = {}


def case_name(description: str, ids: np.ndarray) -> str:
    """A case's name with its gather counts: distinct bones a warp load, L1 lines a warp and
    frame. Counted once per (description, n): a case's influences do not depend on the frame
    count (synthetic_rig reuses them across L), and counting 4M vertices takes seconds."""
    key = (description, ids.shape[0])
    if key not in CASE_NAMES:
        lbs, dqs = lines_per_warp_frame(ids)
        CASE_NAMES[key] = (
            f"{description} ({rows_per_warp_load(ids):.2f} rows a warp load; L1 lines a warp and frame: LBS {lbs:.1f}, DQS {dqs:.1f})"
        )
    return CASE_NAMES[key]


@functools.cache
def file_influences(name: str):
    """(ids (n0, 4) int32, weights (n0, 4) float32) of a shared character as its Skinner
    packs them (heaviest first), in the file's vertex order, read once; None without the
    shared data."""
    if not (harness.SHARED / name).exists():
        return None
    c = harness.load(name)
    _, ids, w = ws.Skinner(c.mesh, c.weights, skeleton=c.skeleton, device="cpu").device_arrays()
    return ids.numpy(), w.numpy()


def repeated_influences(name: str, n: int, *, sort_by_bone: bool = False):
    """:func:`file_influences` repeated in order to n vertices; with sort_by_bone, the
    file's vertices sorted by their four bone ids (slot 0 first) before repeating. None
    without the shared data."""
    influences = file_influences(name)
    if influences is None:
        return None
    ids, w = influences
    if sort_by_bone:
        order = np.lexsort(ids.T[::-1])  # lexsort's last key is its primary one
        ids, w = ids[order], w[order]
    repeats = -(-n // ids.shape[0])
    return np.tile(ids, (repeats, 1))[:n], np.tile(w, (repeats, 1))[:n]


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
                lambda: dev.launch(kp.skin_lbs_packed4, tiles, [rest, ids, w, packed, T], [out], device=device),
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
                    kp.skin_dqs_packed4,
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
                    "skin_lbs_packed4": kp.skin_lbs_packed4,
                    "lbs_packed4_coherent_loads": lbs_packed4_coherent_loads,
                    "lbs_packed4_two_frames": lbs_packed4_two_frames,
                    "lbs_packed4_coherent_two_frames": lbs_packed4_coherent_two_frames,
                    "skin_dqs_packed4": kp.skin_dqs_packed4,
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
