"""Batched 4-influence DQS and rigid LBS whose frame loop loads the next frame's bones
before it blends and stores the current frame (skin_dqs_prefetch4,
skin_lbs_rigid_prefetch4): research kernels for bench/layout_probe.py, not dispatched.

Why: bench/store_probe.py's rows show the bone loads alone and the stores alone each
near copy bandwidth, and the two together in one frame loop far below it. In the
dispatched frame tiles (kernels/skinning.py) each frame's loads wait for nothing but
are issued only after the previous frame's store, so a thread has one frame's loads in
flight at a time. Here the loads of frame f + 1 are issued before frame f is blended
and stored, so their latency overlaps that work; the cost is a second set of bone
registers (8 quaternions for DQS, 4 x 2 rows for rigid LBS).
Not dispatched: on the GPU they measured no faster than the frame tiles at best and
mostly slower, on the synthetic rig and on Soldier alike
(bench/results/layout-probe-h200.md, its second table), so the latency of a frame's
loads is not what holds the tiles back. They live here, with the probe that measures
them, not in the package.

Arguments and launch layout as skin_dqs_tiled4 / skin_lbs_tiled_rigid4: DQS
``(rest, bone_ids, weights, dual_real, dual_dual, hemisphere_check, frames_per_thread,
start, posed)``, rigid LBS ``(rest, bone_ids, weights, rows, frames_per_thread, start,
posed)``, rows (L, 2K) from kernels/packed.pack_rigid_rows; ``ceil(L / T) * n`` threads,
frame-major; ``rest`` holds the n points every frame shares.
"""

import warp as wp

from warpskin.kernels import packed as kp
from warpskin.kernels.indexing import frame_tile
from warpskin.kernels.quaternion import blended_dual_quat_transform_point
from warpskin.kernels.skinning import influences_in_registers
from warpskin.kernels.stores import store_streaming


@wp.kernel(enable_backward=False)
def skin_dqs_prefetch4(
    rest: wp.array(dtype=wp.vec3),  # (n,)
    bone_ids: wp.array2d(dtype=wp.int32),  # (n, 4), heaviest first (the pivot)
    weights: wp.array2d(dtype=wp.float32),  # (n, 4)
    dual_real: wp.array2d(dtype=wp.quat),  # (L, K)
    dual_dual: wp.array2d(dtype=wp.quat),  # (L, K)
    hemisphere_check: int,
    frames_per_thread: int,
    start: int,
    posed: wp.array(dtype=wp.vec3),  # out (L*n,)
):
    n = bone_ids.shape[0]
    i, first, last = frame_tile(wp.tid() + start, n, frames_per_thread, dual_real.shape[0])
    b, w, used = influences_in_registers(bone_ids, weights, i)
    v = rest[i]
    r0, r1, r2, r3, e0, e1, e2, e3 = kp.load_four_duals(dual_real, dual_dual, first, b)
    for frame in range(first, last):
        ahead = wp.min(frame + 1, last - 1)  # the last frame loads itself again (a cache hit)
        n0, n1, n2, n3, m0, m1, m2, m3 = kp.load_four_duals(dual_real, dual_dual, ahead, b)
        real, dual = kp.blend_four_duals(r0, r1, r2, r3, e0, e1, e2, e3, w, hemisphere_check)
        p = blended_dual_quat_transform_point(real, dual, v)
        store_streaming(posed, frame * n + i, p)
        r0, r1, r2, r3, e0, e1, e2, e3 = n0, n1, n2, n3, m0, m1, m2, m3


@wp.func
def load_rigid_rows(rows: wp.array2d(dtype=wp.vec4), frame: int, b: wp.vec4i, used: int):
    """The used slots' (quaternion, translation) rows in ``frame``; zeros past them."""
    q0 = kp.load_bone_row(rows, frame, b[0], 2, 0)
    t0 = kp.load_bone_row(rows, frame, b[0], 2, 1)
    q1, t1 = wp.vec4(0.0), wp.vec4(0.0)
    q2, t2 = wp.vec4(0.0), wp.vec4(0.0)
    q3, t3 = wp.vec4(0.0), wp.vec4(0.0)
    if used > 1:
        q1 = kp.load_bone_row(rows, frame, b[1], 2, 0)
        t1 = kp.load_bone_row(rows, frame, b[1], 2, 1)
    if used > 2:
        q2 = kp.load_bone_row(rows, frame, b[2], 2, 0)
        t2 = kp.load_bone_row(rows, frame, b[2], 2, 1)
    if used > 3:
        q3 = kp.load_bone_row(rows, frame, b[3], 2, 0)
        t3 = kp.load_bone_row(rows, frame, b[3], 2, 1)
    return q0, t0, q1, t1, q2, t2, q3, t3


@wp.func
def moved(q: wp.vec4, t: wp.vec4, v: wp.vec3):
    """R(q) v + t of one rigid bone's rows."""
    return wp.quat_rotate(wp.quat(q[0], q[1], q[2], q[3]), v) + wp.vec3(t[0], t[1], t[2])


@wp.kernel(enable_backward=False)
def skin_lbs_rigid_prefetch4(
    rest: wp.array(dtype=wp.vec3),  # (n,)
    bone_ids: wp.array2d(dtype=wp.int32),  # (n, 4)
    weights: wp.array2d(dtype=wp.float32),  # (n, 4)
    rows: wp.array2d(dtype=wp.vec4),  # (L, 2K) rigid rows
    frames_per_thread: int,
    start: int,
    posed: wp.array(dtype=wp.vec3),  # out (L*n,)
):
    n = bone_ids.shape[0]
    i, first, last = frame_tile(wp.tid() + start, n, frames_per_thread, rows.shape[0])
    b, w, used = influences_in_registers(bone_ids, weights, i)
    v = rest[i]
    q0, t0, q1, t1, q2, t2, q3, t3 = load_rigid_rows(rows, first, b, used)
    for frame in range(first, last):
        ahead = wp.min(frame + 1, last - 1)
        a0, c0, a1, c1, a2, c2, a3, c3 = load_rigid_rows(rows, ahead, b, used)
        p = w[0] * moved(q0, t0, v) + w[1] * moved(q1, t1, v) + w[2] * moved(q2, t2, v) + w[3] * moved(q3, t3, v)
        store_streaming(posed, frame * n + i, p)
        q0, t0, q1, t1, q2, t2, q3, t3 = a0, c0, a1, c1, a2, c2, a3, c3
