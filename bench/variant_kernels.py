"""The packed4 kernel variants bench/store_probe.py times against the dispatched ones
(coherent row loads, two frames a step, all four slots loaded, zero-weight DQS slots
skipped, real and dual parts interleaved): research kernels, not dispatched by the
Skinner; the probe's docstring says what each measured."""

from __future__ import annotations

import numpy as np
import warp as wp

from warpskin.kernels import packed as kp
from warpskin.kernels.indexing import frame_tile
from warpskin.kernels.skinning import four_influences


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
    """kernels/packed.load_bone_row as it was before 2026-12-17: a plain (coherent) 128-bit load,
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
    """kernels/skinning.skin_lbs_tiled4 for a shared rest shape, one frame a step, each point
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
    """kernels/skinning.skin_lbs_tiled4 (shared rest points) two frames a step, each point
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
    """kernels/skinning.skin_dqs_tiled4 (shared rest points) two frames a step."""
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
    """kernels/skinning.skin_dqs_tiled4 (shared rest points) loading only the bones of a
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


@wp.func
def flipped_weight(w: float, r: wp.quat, pivot: wp.quat, hemisphere_check: int):
    """kp.signed_weight as a select: -w when r . pivot < 0 (hemisphere_check != 0), else w."""
    if hemisphere_check != 0:
        if wp.dot(r, pivot) < 0.0:
            return -w
    return w


def dqs_interleaved_kernel(weight_sign):
    """kernels/skinning.skin_dqs_tiled4 (shared rest points) reading (L, 2K) interleaved dual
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


def interleaved_duals(pose, device):
    """(L, 2K) quat: pose.dual_real[f, b] at [f, 2b], pose.dual_dual[f, b] at [f, 2b + 1]."""
    real, dual = pose.dual_real.numpy(), pose.dual_dual.numpy()
    both = np.stack([real, dual], axis=2).reshape(real.shape[0], 2 * real.shape[1], 4)
    return wp.array(both, dtype=wp.quat, device=device)
