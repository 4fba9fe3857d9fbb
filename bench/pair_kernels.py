"""Packed LBS and DQS two consecutive vertices a thread (skin_lbs_pairs4, skin_dqs_pairs4):
research kernels for bench/store_probe.py, not dispatched by the Skinner.

Why: per vertex and frame, LBS brings 48 floats of bone rows into each thread's
registers (DQS 32), and at the L1's published 128 bytes a clock per SM that delivery
alone may bound the batched kernels (bench/store_probe.py's "traffic + row loads" row
measures it). Neighbouring vertices of most shared characters use the same bones in
all four slots, so a thread that skins both loads a bone they share in a slot once.
Not dispatched: they measured slower than packed4 on the GPU (bench/store_probe.py),
their higher register count holding fewer warps per SM. They live here, with the
probes that measure them, not in the package.
"""

import warp as wp

from warpskin.kernels.indexing import frame_tile
from warpskin.kernels.packed import load_bone_row, load_quat, signed_weight
from warpskin.kernels.quaternion import blended_dual_quat_transform_point
from warpskin.kernels.skinning import four_influences


@wp.func
def pair_lbs_row(rows: wp.array2d(dtype=wp.vec4), frame: int, bone_a: int, bone_b: int, r: int):
    """Row r of bones bone_a and bone_b in one frame: one load when they are the same bone."""
    row_a = load_bone_row(rows, frame, bone_a, 3, r)
    row_b = row_a
    if bone_b != bone_a:
        row_b = load_bone_row(rows, frame, bone_b, 3, r)
    return row_a, row_b


@wp.func
def blend_pair_row(
    rows: wp.array2d(dtype=wp.vec4), frame: int, r: int, ba: wp.vec4i, wa: wp.vec4, bb: wp.vec4i, wb: wp.vec4
):
    """blend_row for two vertices (ids ba, bb; weights wa, wb), each shared bone loaded once."""
    a0, b0 = pair_lbs_row(rows, frame, ba[0], bb[0], r)
    a1, b1 = pair_lbs_row(rows, frame, ba[1], bb[1], r)
    a2, b2 = pair_lbs_row(rows, frame, ba[2], bb[2], r)
    a3, b3 = pair_lbs_row(rows, frame, ba[3], bb[3], r)
    return (wa[0] * a0 + wa[1] * a1 + wa[2] * a2 + wa[3] * a3, wb[0] * b0 + wb[1] * b1 + wb[2] * b2 + wb[3] * b3)


@wp.func
def lbs_pair(
    rows: wp.array2d(dtype=wp.vec4),
    frame: int,
    ba: wp.vec4i,
    wa: wp.vec4,
    va: wp.vec3,
    bb: wp.vec4i,
    wb: wp.vec4,
    vb: wp.vec3,
):
    """lbs_point of two rest points va, vb in one frame: 12 to 24 row loads for both."""
    pa = wp.vec4(va[0], va[1], va[2], 1.0)
    pb = wp.vec4(vb[0], vb[1], vb[2], 1.0)
    a0, b0 = blend_pair_row(rows, frame, 0, ba, wa, bb, wb)
    a1, b1 = blend_pair_row(rows, frame, 1, ba, wa, bb, wb)
    a2, b2 = blend_pair_row(rows, frame, 2, ba, wa, bb, wb)
    return wp.vec3(wp.dot(a0, pa), wp.dot(a1, pa), wp.dot(a2, pa)), wp.vec3(
        wp.dot(b0, pb), wp.dot(b1, pb), wp.dot(b2, pb)
    )


@wp.func
def vertex_pair(index: int, n: int, frames_per_thread: int, num_frames: int):
    """Flat index of a pair-tiled launch ((L/T) x ceil(n/2) threads) -> (vertex 2p, its
    partner 2p + 1 (2p itself for the last vertex of an odd n), first frame, end frame)."""
    p, first, last = frame_tile(index, (n + 1) // 2, frames_per_thread, num_frames)
    return 2 * p, wp.min(2 * p + 1, n - 1), first, last


@wp.kernel(enable_backward=False)
def skin_lbs_pairs4(
    rest: wp.array(dtype=wp.vec3),  # (n,) or (L*n,)
    bone_ids: wp.array2d(dtype=wp.int32),  # (n, 4)
    weights: wp.array2d(dtype=wp.float32),  # (n, 4)
    rows: wp.array2d(dtype=wp.vec4),  # (L, 3K) from pack_lbs_rows
    frames_per_thread: int,  # T, as for skin_lbs_tiled4
    start: int,
    posed: wp.array(dtype=wp.vec3),  # out (L*n,)
):
    """skin_lbs_tiled4 with two consecutive vertices a thread ((L/T) x ceil(n/2)
    threads): per frame 12 row loads and one more per row of a bone the two do not share."""
    n = bone_ids.shape[0]
    i, j, first, last = vertex_pair(wp.tid() + start, n, frames_per_thread, rows.shape[0])
    ba, wa = four_influences(bone_ids, weights, i)
    bb, wb = four_influences(bone_ids, weights, j)
    if rest.shape[0] == n:
        va = rest[i]
        vb = rest[j]
        for frame in range(first, last):
            pa, pb = lbs_pair(rows, frame, ba, wa, va, bb, wb, vb)
            posed[frame * n + i] = pa
            posed[frame * n + j] = pb  # j == i (an odd n's last vertex) stores the same point again
    else:
        for frame in range(first, last):
            pa, pb = lbs_pair(rows, frame, ba, wa, rest[frame * n + i], bb, wb, rest[frame * n + j])
            posed[frame * n + i] = pa
            posed[frame * n + j] = pb


@wp.func
def pair_quat(quats: wp.array2d(dtype=wp.quat), frame: int, bone_a: int, bone_b: int):
    """quats[frame, bone_a] and quats[frame, bone_b]: one load when they are the same bone."""
    qa = load_quat(quats, frame, bone_a)
    qb = qa
    if bone_b != bone_a:
        qb = load_quat(quats, frame, bone_b)
    return qa, qb


@wp.func
def blend_pair_quats(
    quats: wp.array2d(dtype=wp.quat), frame: int, ba: wp.vec4i, sa: wp.vec4, bb: wp.vec4i, sb: wp.vec4
):
    """sum_j s_j quats[frame, b_j] for two vertices (ids ba, bb; signed weights sa, sb)."""
    a0, b0 = pair_quat(quats, frame, ba[0], bb[0])
    a1, b1 = pair_quat(quats, frame, ba[1], bb[1])
    a2, b2 = pair_quat(quats, frame, ba[2], bb[2])
    a3, b3 = pair_quat(quats, frame, ba[3], bb[3])
    return sa[0] * a0 + sa[1] * a1 + sa[2] * a2 + sa[3] * a3, sb[0] * b0 + sb[1] * b1 + sb[2] * b2 + sb[3] * b3


@wp.func
def hemisphere_weights(
    dual_real: wp.array2d(dtype=wp.quat),
    frame: int,
    ba: wp.vec4i,
    wa: wp.vec4,
    bb: wp.vec4i,
    wb: wp.vec4,
    hemisphere_check: int,
):
    """Both vertices' weights, signed as dqs_point signs them, and their blended real parts."""
    ra0, rb0 = pair_quat(dual_real, frame, ba[0], bb[0])
    ra1, rb1 = pair_quat(dual_real, frame, ba[1], bb[1])
    ra2, rb2 = pair_quat(dual_real, frame, ba[2], bb[2])
    ra3, rb3 = pair_quat(dual_real, frame, ba[3], bb[3])
    sa = wp.vec4(
        wa[0],
        signed_weight(wa[1], ra1, ra0, hemisphere_check),
        signed_weight(wa[2], ra2, ra0, hemisphere_check),
        signed_weight(wa[3], ra3, ra0, hemisphere_check),
    )
    sb = wp.vec4(
        wb[0],
        signed_weight(wb[1], rb1, rb0, hemisphere_check),
        signed_weight(wb[2], rb2, rb0, hemisphere_check),
        signed_weight(wb[3], rb3, rb0, hemisphere_check),
    )
    real_a = sa[0] * ra0 + sa[1] * ra1 + sa[2] * ra2 + sa[3] * ra3
    real_b = sb[0] * rb0 + sb[1] * rb1 + sb[2] * rb2 + sb[3] * rb3
    return sa, sb, real_a, real_b


@wp.func
def dqs_pair(
    dual_real: wp.array2d(dtype=wp.quat),
    dual_dual: wp.array2d(dtype=wp.quat),
    frame: int,
    ba: wp.vec4i,
    wa: wp.vec4,
    va: wp.vec3,
    bb: wp.vec4i,
    wb: wp.vec4,
    vb: wp.vec3,
    hemisphere_check: int,
):
    """dqs_point of two rest points in one frame: 8 to 16 quaternion loads for both."""
    sa, sb, real_a, real_b = hemisphere_weights(dual_real, frame, ba, wa, bb, wb, hemisphere_check)
    dual_a, dual_b = blend_pair_quats(dual_dual, frame, ba, sa, bb, sb)
    return blended_dual_quat_transform_point(real_a, dual_a, va), blended_dual_quat_transform_point(real_b, dual_b, vb)


@wp.kernel(enable_backward=False)
def skin_dqs_pairs4(
    rest: wp.array(dtype=wp.vec3),  # (n,) or (L*n,)
    bone_ids: wp.array2d(dtype=wp.int32),  # (n, 4), heaviest first (the pivot)
    weights: wp.array2d(dtype=wp.float32),  # (n, 4)
    dual_real: wp.array2d(dtype=wp.quat),  # (L, K)
    dual_dual: wp.array2d(dtype=wp.quat),  # (L, K)
    hemisphere_check: int,
    frames_per_thread: int,  # T, as for skin_lbs_tiled4
    start: int,
    posed: wp.array(dtype=wp.vec3),  # out (L*n,)
):
    """skin_dqs_tiled4 with two consecutive vertices a thread, as skin_lbs_pairs4."""
    n = bone_ids.shape[0]
    i, j, first, last = vertex_pair(wp.tid() + start, n, frames_per_thread, dual_real.shape[0])
    ba, wa = four_influences(bone_ids, weights, i)
    bb, wb = four_influences(bone_ids, weights, j)
    if rest.shape[0] == n:
        va = rest[i]
        vb = rest[j]
        for frame in range(first, last):
            pa, pb = dqs_pair(dual_real, dual_dual, frame, ba, wa, va, bb, wb, vb, hemisphere_check)
            posed[frame * n + i] = pa
            posed[frame * n + j] = pb
    else:
        for frame in range(first, last):
            pa, pb = dqs_pair(
                dual_real, dual_dual, frame, ba, wa, rest[frame * n + i], bb, wb, rest[frame * n + j], hemisphere_check
            )
            posed[frame * n + i] = pa
            posed[frame * n + j] = pb
