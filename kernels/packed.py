"""Batched-frame skinning kernels that load bone transforms as 16-byte rows.

Why a module of its own: on a GPU the frame-tiled kernels of kernels/skinning.py
are bound by load instructions, not by memory. Per vertex and frame, 4 influences
gather 4 x 12 floats of bone transform (mat33 + vec3), and Warp's vectors carry no
16-byte alignment, so each float is its own load: 48 loads to write 12 bytes. Here a
bone's LBS transform is 3 rows (R_r0, R_r1, R_r2, t_r) of a vec4 array and its dual
quaternion two quats, read through :func:`load_lbs_row` / :func:`load_quat`, which issue
one 128-bit read-only load per row on CUDA (up to 12 loads per vertex and frame for
LBS, 8 for DQS) and a plain load on the CPU. They are native snippets, so they live apart: were a
toolkit to reject them, only this module would fail to build.

The loads are read-only (ld.global.nc), and the frame loop of a shared rest shape
carries no branch on the rest layout, which shortens the compiled frame loop (read in
the sm_90 PTX) and raised the share of copy bandwidth reached (bench/store_probe.py).

LBS loads only the slots up to a vertex's last nonzero weight (:func:`used_slots`): on
real characters, whose vertices use fewer than four slots on average, that is faster
than loading all four; on a rig whose vertices all use four, the slot branches lengthen
the frame loop and cost a little (bench/store_probe.py measures both). DQS keeps all
four: skipping there raised its register count and was slower on the synthetic rig.

Layouts (contiguous, as :func:`pack_lbs_rows` and warpskin's BonePose allocate them):
``rows`` (L, 3K) vec4, row 3b + r of frame f = (R_f,b[r, :], t_f,b[r]);
``dual_real``/``dual_dual`` (L, K) quat.
"""
import warp as wp

from .indexing import frame_tile
from .quaternion import blended_dual_quat_transform_point
from .skinning import four_influences


@wp.func_native("""
#if defined(__CUDA_ARCH__)
    // ld.global.nc: a read-only load with no memory clobber, so the compiler may issue
    // the next frame's rows before this frame's store (a plain load may not pass a store
    // that could alias it). The row offset is an immediate, as a plain load's would be:
    // r is a constant where blend_row unrolls, so two of the branches fold away.
    const float* p = reinterpret_cast<const float*>(rows.data + (frame * rows.shape[1] + 3 * bone));
    float x, y, z, w;
    if (r == 0) {
        asm("ld.global.nc.v4.f32 {%0, %1, %2, %3}, [%4];" : "=f"(x), "=f"(y), "=f"(z), "=f"(w) : "l"(p));
    } else if (r == 1) {
        asm("ld.global.nc.v4.f32 {%0, %1, %2, %3}, [%4+16];" : "=f"(x), "=f"(y), "=f"(z), "=f"(w) : "l"(p));
    } else {
        asm("ld.global.nc.v4.f32 {%0, %1, %2, %3}, [%4+32];" : "=f"(x), "=f"(y), "=f"(z), "=f"(w) : "l"(p));
    }
    return wp::vec4(x, y, z, w);
#else
    return rows.data[frame * rows.shape[1] + 3 * bone + r];
#endif
""")
def load_lbs_row(rows: wp.array2d(dtype=wp.vec4), frame: int, bone: int, r: int) -> wp.vec4:
    """rows[frame, 3 bone + r] (r in 0..2) of a contiguous (L, 3K) vec4 array, in one
    128-bit read-only load on CUDA (rows must not change during the kernel)."""
    ...


@wp.func_native("""
#if defined(__CUDA_ARCH__)
    const float* p = reinterpret_cast<const float*>(quats.data + (row * quats.shape[1] + col));
    float x, y, z, w;
    asm("ld.global.nc.v4.f32 {%0, %1, %2, %3}, [%4];" : "=f"(x), "=f"(y), "=f"(z), "=f"(w) : "l"(p));
    return wp::quat(x, y, z, w);
#else
    return quats.data[row * quats.shape[1] + col];
#endif
""")
def load_quat(quats: wp.array2d(dtype=wp.quat), row: int, col: int) -> wp.quat:
    """quats[row, col] of a contiguous (L, K) quat array, in one 128-bit read-only load on
    CUDA (quats must not change during the kernel)."""
    ...


@wp.kernel(enable_backward=False)
def pack_lbs_rows(
    matrices: wp.array2d(dtype=wp.mat33),  # (L, K) linear parts
    translations: wp.array2d(dtype=wp.vec3),  # (L, K)
    rows: wp.array2d(dtype=wp.vec4),  # out (L, 3K)
):
    """Row r of bone b's [M | t] in frame f -> rows[f, 3b + r]."""
    f, b = wp.tid()
    m = matrices[f, b]
    t = translations[f, b]
    for r in range(3):
        rows[f, 3 * b + r] = wp.vec4(m[r, 0], m[r, 1], m[r, 2], t[r])


@wp.func
def used_slots(w: wp.vec4) -> int:
    """1 + the last of the 4 slots with a nonzero weight (1 when only the first has one):
    the slots whose bones a frame must load. Weights come heaviest first, so a real rig's
    vertices with fewer than 4 bones end in zeros (Soldier: slot 3 zero at 89% of its
    vertices, slot 2 at 54%, 2.46 slots used on average; the hand's harmonic weights 1.82
    with 26% of its vertices using all four, the context-aware character 1.48 / 10%, Fox
    1.58 / 0.3%)."""
    if w[3] != 0.0:
        return 4
    if w[2] != 0.0:
        return 3
    if w[1] != 0.0:
        return 2
    return 1


@wp.func
def blend_row(rows: wp.array2d(dtype=wp.vec4), frame: int, r: int, b: wp.vec4i, w: wp.vec4, used: int):
    """Row r of sum_j w_j [M_j | t_j] over the first `used` of 4 influences (ids b,
    weights w; the slots past them weigh 0 and are not loaded)."""
    row = w[0] * load_lbs_row(rows, frame, b[0], r)
    if used > 1:
        row += w[1] * load_lbs_row(rows, frame, b[1], r)
    if used > 2:
        row += w[2] * load_lbs_row(rows, frame, b[2], r)
    if used > 3:
        row += w[3] * load_lbs_row(rows, frame, b[3], r)
    return row


@wp.func
def lbs_point(rows: wp.array2d(dtype=wp.vec4), frame: int, b: wp.vec4i, w: wp.vec4, used: int, v: wp.vec3):
    """LBS of rest point v in one frame: 3 row loads and 15 multiply-adds per used slot."""
    p = wp.vec4(v[0], v[1], v[2], 1.0)
    return wp.vec3(wp.dot(blend_row(rows, frame, 0, b, w, used), p), wp.dot(blend_row(rows, frame, 1, b, w, used), p),
                   wp.dot(blend_row(rows, frame, 2, b, w, used), p))


@wp.kernel(enable_backward=False)
def skin_lbs_packed4(
    rest: wp.array(dtype=wp.vec3),  # (n,) or (L*n,)
    bone_ids: wp.array2d(dtype=wp.int32),  # (n, 4)
    weights: wp.array2d(dtype=wp.float32),  # (n, 4)
    rows: wp.array2d(dtype=wp.vec4),  # (L, 3K) from pack_lbs_rows
    frames_per_thread: int,  # T: each thread skins one vertex in T consecutive frames
    start: int,
    posed: wp.array(dtype=wp.vec3),  # out (L*n,)
):
    """LBS, 4 influences, over (frame tiles x vertices): ids, weights and the rest point
    read once per tile into registers; per frame 3 row loads per used slot (up to the
    last nonzero weight, :func:`used_slots`) and one store."""
    i, first, last = frame_tile(wp.tid() + start, bone_ids.shape[0], frames_per_thread, rows.shape[0])
    n = bone_ids.shape[0]
    b, w = four_influences(bone_ids, weights, i)
    used = used_slots(w)
    if rest.shape[0] == n:  # one rest shape for all frames: no branch inside the frame loop
        v = rest[i]
        for frame in range(first, last):
            posed[frame * n + i] = lbs_point(rows, frame, b, w, used, v)
    else:
        for frame in range(first, last):
            posed[frame * n + i] = lbs_point(rows, frame, b, w, used, rest[frame * n + i])


@wp.func
def signed_weight(w: float, r: wp.quat, pivot: wp.quat, hemisphere_check: int):
    """w, negated when r lies across the pivot's hemisphere (hemisphere_check != 0)."""
    if hemisphere_check != 0:
        return w * wp.sign(wp.dot(r, pivot))
    return w


@wp.func
def dqs_point(dual_real: wp.array2d(dtype=wp.quat), dual_dual: wp.array2d(dtype=wp.quat), frame: int, b: wp.vec4i, w: wp.vec4,
              hemisphere_check: int, v: wp.vec3):
    """DQS of rest point v in one frame (b[0] the pivot): 8 quaternion loads."""
    r0 = load_quat(dual_real, frame, b[0])
    r1 = load_quat(dual_real, frame, b[1])
    r2 = load_quat(dual_real, frame, b[2])
    r3 = load_quat(dual_real, frame, b[3])
    s1 = signed_weight(w[1], r1, r0, hemisphere_check)
    s2 = signed_weight(w[2], r2, r0, hemisphere_check)
    s3 = signed_weight(w[3], r3, r0, hemisphere_check)
    real = w[0] * r0 + s1 * r1 + s2 * r2 + s3 * r3
    dual = (w[0] * load_quat(dual_dual, frame, b[0]) + s1 * load_quat(dual_dual, frame, b[1])
            + s2 * load_quat(dual_dual, frame, b[2]) + s3 * load_quat(dual_dual, frame, b[3]))
    return blended_dual_quat_transform_point(real, dual, v)


@wp.kernel(enable_backward=False)
def skin_dqs_packed4(
    rest: wp.array(dtype=wp.vec3),  # (n,) or (L*n,)
    bone_ids: wp.array2d(dtype=wp.int32),  # (n, 4), heaviest first (the pivot)
    weights: wp.array2d(dtype=wp.float32),  # (n, 4)
    dual_real: wp.array2d(dtype=wp.quat),  # (L, K)
    dual_dual: wp.array2d(dtype=wp.quat),  # (L, K)
    hemisphere_check: int,
    frames_per_thread: int,  # T, as for skin_lbs_packed4
    start: int,
    posed: wp.array(dtype=wp.vec3),  # out (L*n,)
):
    """DQS, 4 influences, over (frame tiles x vertices), as skin_lbs_packed4: per
    frame 8 quaternion loads and one store."""
    i, first, last = frame_tile(wp.tid() + start, bone_ids.shape[0], frames_per_thread, dual_real.shape[0])
    n = bone_ids.shape[0]
    b, w = four_influences(bone_ids, weights, i)
    if rest.shape[0] == n:
        v = rest[i]
        for frame in range(first, last):
            posed[frame * n + i] = dqs_point(dual_real, dual_dual, frame, b, w, hemisphere_check, v)
    else:
        for frame in range(first, last):
            posed[frame * n + i] = dqs_point(dual_real, dual_dual, frame, b, w, hemisphere_check, rest[frame * n + i])


# ---------------------------------------------------------------- two vertices a thread
# Why: per vertex and frame, LBS brings 48 floats of bone rows into each thread's
# registers (DQS 32), and at the L1's published 128 bytes a clock per SM that delivery
# alone may bound the batched kernels (bench/store_probe.py's "traffic + row loads" row
# measures it). Neighbouring vertices of most shared characters use the same bones in
# all four slots, so a thread that skins both loads a bone they share in a slot once.
# Not dispatched: they measured slower than packed4 on the GPU (bench/store_probe.py),
# their higher register count holding fewer warps per SM. Kept for that comparison.


@wp.func
def pair_lbs_row(rows: wp.array2d(dtype=wp.vec4), frame: int, bone_a: int, bone_b: int, r: int):
    """Row r of bones bone_a and bone_b in one frame: one load when they are the same bone."""
    row_a = load_lbs_row(rows, frame, bone_a, r)
    row_b = row_a
    if bone_b != bone_a:
        row_b = load_lbs_row(rows, frame, bone_b, r)
    return row_a, row_b


@wp.func
def blend_pair_row(rows: wp.array2d(dtype=wp.vec4), frame: int, r: int, ba: wp.vec4i, wa: wp.vec4, bb: wp.vec4i, wb: wp.vec4):
    """blend_row for two vertices (ids ba, bb; weights wa, wb), each shared bone loaded once."""
    a0, b0 = pair_lbs_row(rows, frame, ba[0], bb[0], r)
    a1, b1 = pair_lbs_row(rows, frame, ba[1], bb[1], r)
    a2, b2 = pair_lbs_row(rows, frame, ba[2], bb[2], r)
    a3, b3 = pair_lbs_row(rows, frame, ba[3], bb[3], r)
    return (wa[0] * a0 + wa[1] * a1 + wa[2] * a2 + wa[3] * a3,
            wb[0] * b0 + wb[1] * b1 + wb[2] * b2 + wb[3] * b3)


@wp.func
def lbs_pair(rows: wp.array2d(dtype=wp.vec4), frame: int, ba: wp.vec4i, wa: wp.vec4, va: wp.vec3, bb: wp.vec4i, wb: wp.vec4, vb: wp.vec3):
    """lbs_point of two rest points va, vb in one frame: 12 to 24 row loads for both."""
    pa = wp.vec4(va[0], va[1], va[2], 1.0)
    pb = wp.vec4(vb[0], vb[1], vb[2], 1.0)
    a0, b0 = blend_pair_row(rows, frame, 0, ba, wa, bb, wb)
    a1, b1 = blend_pair_row(rows, frame, 1, ba, wa, bb, wb)
    a2, b2 = blend_pair_row(rows, frame, 2, ba, wa, bb, wb)
    return wp.vec3(wp.dot(a0, pa), wp.dot(a1, pa), wp.dot(a2, pa)), wp.vec3(wp.dot(b0, pb), wp.dot(b1, pb), wp.dot(b2, pb))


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
    frames_per_thread: int,  # T, as for skin_lbs_packed4
    start: int,
    posed: wp.array(dtype=wp.vec3),  # out (L*n,)
):
    """skin_lbs_packed4 with two consecutive vertices a thread ((L/T) x ceil(n/2)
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
def blend_pair_quats(quats: wp.array2d(dtype=wp.quat), frame: int, ba: wp.vec4i, sa: wp.vec4, bb: wp.vec4i, sb: wp.vec4):
    """sum_j s_j quats[frame, b_j] for two vertices (ids ba, bb; signed weights sa, sb)."""
    a0, b0 = pair_quat(quats, frame, ba[0], bb[0])
    a1, b1 = pair_quat(quats, frame, ba[1], bb[1])
    a2, b2 = pair_quat(quats, frame, ba[2], bb[2])
    a3, b3 = pair_quat(quats, frame, ba[3], bb[3])
    return sa[0] * a0 + sa[1] * a1 + sa[2] * a2 + sa[3] * a3, sb[0] * b0 + sb[1] * b1 + sb[2] * b2 + sb[3] * b3


@wp.func
def hemisphere_weights(dual_real: wp.array2d(dtype=wp.quat), frame: int, ba: wp.vec4i, wa: wp.vec4, bb: wp.vec4i, wb: wp.vec4,
                       hemisphere_check: int):
    """Both vertices' weights, signed as dqs_point signs them, and their blended real parts."""
    ra0, rb0 = pair_quat(dual_real, frame, ba[0], bb[0])
    ra1, rb1 = pair_quat(dual_real, frame, ba[1], bb[1])
    ra2, rb2 = pair_quat(dual_real, frame, ba[2], bb[2])
    ra3, rb3 = pair_quat(dual_real, frame, ba[3], bb[3])
    sa = wp.vec4(wa[0], signed_weight(wa[1], ra1, ra0, hemisphere_check), signed_weight(wa[2], ra2, ra0, hemisphere_check),
                 signed_weight(wa[3], ra3, ra0, hemisphere_check))
    sb = wp.vec4(wb[0], signed_weight(wb[1], rb1, rb0, hemisphere_check), signed_weight(wb[2], rb2, rb0, hemisphere_check),
                 signed_weight(wb[3], rb3, rb0, hemisphere_check))
    real_a = sa[0] * ra0 + sa[1] * ra1 + sa[2] * ra2 + sa[3] * ra3
    real_b = sb[0] * rb0 + sb[1] * rb1 + sb[2] * rb2 + sb[3] * rb3
    return sa, sb, real_a, real_b


@wp.func
def dqs_pair(dual_real: wp.array2d(dtype=wp.quat), dual_dual: wp.array2d(dtype=wp.quat), frame: int, ba: wp.vec4i, wa: wp.vec4,
             va: wp.vec3, bb: wp.vec4i, wb: wp.vec4, vb: wp.vec3, hemisphere_check: int):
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
    frames_per_thread: int,  # T, as for skin_lbs_packed4
    start: int,
    posed: wp.array(dtype=wp.vec3),  # out (L*n,)
):
    """skin_dqs_packed4 with two consecutive vertices a thread, as skin_lbs_pairs4."""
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
            pa, pb = dqs_pair(dual_real, dual_dual, frame, ba, wa, rest[frame * n + i], bb, wb, rest[frame * n + j], hemisphere_check)
            posed[frame * n + i] = pa
            posed[frame * n + j] = pb
