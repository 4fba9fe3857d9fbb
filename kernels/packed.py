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
    return wp.vec3(
        wp.dot(blend_row(rows, frame, 0, b, w, used), p),
        wp.dot(blend_row(rows, frame, 1, b, w, used), p),
        wp.dot(blend_row(rows, frame, 2, b, w, used), p),
    )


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
def dqs_point(
    dual_real: wp.array2d(dtype=wp.quat),
    dual_dual: wp.array2d(dtype=wp.quat),
    frame: int,
    b: wp.vec4i,
    w: wp.vec4,
    hemisphere_check: int,
    v: wp.vec3,
):
    """DQS of rest point v in one frame (b[0] the pivot): 8 quaternion loads."""
    r0 = load_quat(dual_real, frame, b[0])
    r1 = load_quat(dual_real, frame, b[1])
    r2 = load_quat(dual_real, frame, b[2])
    r3 = load_quat(dual_real, frame, b[3])
    s1 = signed_weight(w[1], r1, r0, hemisphere_check)
    s2 = signed_weight(w[2], r2, r0, hemisphere_check)
    s3 = signed_weight(w[3], r3, r0, hemisphere_check)
    real = w[0] * r0 + s1 * r1 + s2 * r2 + s3 * r3
    dual = (
        w[0] * load_quat(dual_dual, frame, b[0])
        + s1 * load_quat(dual_dual, frame, b[1])
        + s2 * load_quat(dual_dual, frame, b[2])
        + s3 * load_quat(dual_dual, frame, b[3])
    )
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
