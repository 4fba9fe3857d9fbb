"""The memory-traffic kernels of bench/store_probe.py: each moves a batched skinning
kernel's bytes (rest point, ids and weights once; a point per frame; the bone rows or
quaternions it gathers) without its arithmetic, so that its time bounds the kernels'."""

from __future__ import annotations

import warp as wp

from warpskin.kernels import packed as kp
from warpskin.kernels.indexing import frame_tile
from warpskin.kernels.skinning import four_influences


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
    """skin_lbs_tiled4's 12 row loads of one frame (bones b), added up without weights."""
    total = wp.vec4(0.0)
    for r in range(3):
        total += (
            kp.load_bone_row(rows, frame, b[0], 3, r)
            + kp.load_bone_row(rows, frame, b[1], 3, r)
            + kp.load_bone_row(rows, frame, b[2], 3, r)
            + kp.load_bone_row(rows, frame, b[3], 3, r)
        )
    return total


@wp.func
def summed_quats(dual_real: wp.array2d(dtype=wp.quat), dual_dual: wp.array2d(dtype=wp.quat), frame: int, b: wp.vec4i):
    """skin_dqs_tiled4's 8 quaternion loads of one frame (bones b), added up without weights."""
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
    """traffic_only's loads and stores plus skin_lbs_tiled4's 12 row loads per frame, added up."""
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
    """traffic_only's loads and stores plus skin_dqs_tiled4's 8 quaternion loads per frame, added up."""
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
    // skin_dqs_tiled4's one frame a step (48 registers), which its time would then not bound.
#if defined(__CUDA_ARCH__)
#pragma unroll 1
#endif
    for (int frame = first; frame < last; ++frame) {
        float sum[4] = {0.0f, 0.0f, 0.0f, 0.0f};
        for (int s = 0; s < 4; ++s) {
            const float* real = reinterpret_cast<const float*>(dual_real.data + (frame * dual_real.shape[1] +
            bones.c[s]));
            const float* dual = reinterpret_cast<const float*>(dual_dual.data + (frame * dual_dual.shape[1] +
            bones.c[s]));
            float x[4], y[4];
#if defined(__CUDA_ARCH__)
            asm("ld.global.nc.v4.f32 {%0, %1, %2, %3}, [%4];" : "=f"(x[0]), "=f"(x[1]), "=f"(x[2]), "=f"(x[3])
            : "l"(real));
            asm("ld.global.nc.v4.f32 {%0, %1, %2, %3}, [%4];" : "=f"(y[0]), "=f"(y[1]), "=f"(y[2]), "=f"(y[3])
            : "l"(dual));
#else
            for (int c = 0; c < 4; ++c) { x[c] = real[c]; y[c] = dual[c]; }
#endif
            for (int c = 0; c < 4; ++c) sum[c] += x[c] + y[c];
        }
        posed.data[frame * n + vertex] = wp::vec3(point.c[0] + sum[0] + sum[3], point.c[1] + sum[1],
        point.c[2] + sum[2]);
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
    """traffic_and_quat_loads with its frame loop kept to one frame a step, as skin_dqs_tiled4's is."""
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
    """skin_lbs_tiled4's 12 row loads per vertex and frame, added up, and nothing else per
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
    """row_loads_only for skin_dqs_tiled4's 8 quaternion loads per vertex and frame."""
    n = bone_ids.shape[0]
    index = wp.tid() + start
    i, first, last = frame_tile(index, n, frames_per_thread, dual_real.shape[0])
    b = wp.vec4i(bone_ids[i, 0], bone_ids[i, 1], bone_ids[i, 2], bone_ids[i, 3])
    total = wp.quat(0.0, 0.0, 0.0, 0.0)
    for frame in range(first, last):
        total += summed_quats(dual_real, dual_dual, frame, b)
    if total[0] == -1.0e30:
        sums[index] = wp.vec4(total[0], total[1], total[2], total[3])
