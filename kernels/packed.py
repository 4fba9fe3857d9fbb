"""16-byte rows of bone transforms, and the per-frame point functions of the
4-influence skinning kernels that read them (kernels/skinning.py builds the kernels).

Why rows: on a GPU the batched kernels are bound by load instructions, not by memory.
Per vertex and frame, 4 influences gather 4 x 12 floats of bone transform (mat33 +
vec3), and Warp's vectors carry no 16-byte alignment, so each float is its own load:
48 loads to write 12 bytes. Here a bone's LBS transform is 3 rows (R_r0, R_r1, R_r2, t_r)
of a vec4 array, a rigid bone's 2 rows (its quaternion, then (t, 0)), and its dual
quaternion two quats, read through :func:`load_bone_row` / :func:`load_quat`, which
issue one 128-bit read-only load per row on CUDA and a plain load on the CPU. They are
native snippets, so they live apart: were a toolkit to reject them, only this module
would fail to build.

The loads are read-only (ld.global.nc): the arrays must not change during the kernel
and must be contiguous, as :func:`pack_lbs_rows`, :func:`pack_rigid_rows` and
warpskin's BonePose allocate them.

LBS loads only the slots up to a vertex's last nonzero weight (:func:`used_slots`): on
real characters, whose vertices use fewer than four slots on average, that is faster
than loading all four; on a rig whose vertices all use four, the slot branches lengthen
the frame loop and cost a little (bench/store_probe.py measures both). DQS keeps all
four: skipping there raised its register count and was slower on the synthetic rig.

Layouts: ``rows`` (L, 3K) vec4, row 3b + r of frame f = (R_f,b[r, :], t_f,b[r]);
rigid ``rows`` (L, 2K) vec4, row 2b = q_f,b (xyzw), row 2b + 1 = (t_f,b, 0);
``dual_real``/``dual_dual`` (L, K) quat.
"""

import warp as wp

from .quaternion import dual_quat_transform_parts


@wp.func_native("""
#if defined(__CUDA_ARCH__)
    // ld.global.nc: a read-only load with no memory clobber, so the compiler may issue
    // the next frame's rows before this frame's store (a plain load may not pass a store
    // that could alias it). The row offset is an immediate, as a plain load's would be:
    // r is a constant where the point functions unroll, so the other branches fold away.
    const float* p = reinterpret_cast<const float*>(rows.data + (frame * rows.shape[1] + rows_per_bone * bone));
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
    return rows.data[frame * rows.shape[1] + rows_per_bone * bone + r];
#endif
""")
def load_bone_row(rows: wp.array2d(dtype=wp.vec4), frame: int, bone: int, rows_per_bone: int, r: int) -> wp.vec4:
    """rows[frame, rows_per_bone * bone + r] (r in 0..2) of a contiguous (L, rows_per_bone K)
    vec4 array, in one 128-bit read-only load on CUDA (rows must not change during the kernel)."""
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


@wp.kernel(enable_backward=False)
def pack_rigid_rows(
    rotations: wp.array2d(dtype=wp.quat),  # (L, K) unit rotations
    translations: wp.array2d(dtype=wp.vec3),  # (L, K)
    rows: wp.array2d(dtype=wp.vec4),  # out (L, 2K)
):
    """Bone b's x -> R x + t in frame f -> rows[f, 2b] = q (xyzw), rows[f, 2b + 1] = (t, 0)."""
    f, b = wp.tid()
    q = rotations[f, b]
    t = translations[f, b]
    rows[f, 2 * b] = wp.vec4(q[0], q[1], q[2], q[3])
    rows[f, 2 * b + 1] = wp.vec4(t[0], t[1], t[2], 0.0)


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
    row = w[0] * load_bone_row(rows, frame, b[0], 3, r)
    if used > 1:
        row += w[1] * load_bone_row(rows, frame, b[1], 3, r)
    if used > 2:
        row += w[2] * load_bone_row(rows, frame, b[2], 3, r)
    if used > 3:
        row += w[3] * load_bone_row(rows, frame, b[3], 3, r)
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


@wp.func
def half_rotation_offset(q: wp.vec4, v: wp.vec3):
    """(R(q) v - v) / 2 for a unit quaternion q = (x, y, z, w), u its vector part:
    w t + u x t with t = u x v (R(q) v = v + 2 w (u x v) + 2 u x (u x v)), two cross
    products and three multiply-adds."""
    u = wp.vec3(q[0], q[1], q[2])
    t = wp.cross(u, v)
    return q[3] * t + wp.cross(u, t)


@wp.func
def rigid_offset(rows: wp.array2d(dtype=wp.vec4), frame: int, bone: int, w: float, v: wp.vec3):
    """w (R v + t) - w v of rigid bone ``bone`` in ``frame``, as 2 w (R v - v) / 2 + w t:
    2 row loads at one address."""
    q = load_bone_row(rows, frame, bone, 2, 0)
    t = load_bone_row(rows, frame, bone, 2, 1)
    return (2.0 * w) * half_rotation_offset(q, v) + w * wp.vec3(t[0], t[1], t[2])


@wp.func
def rigid_point(rows: wp.array2d(dtype=wp.vec4), frame: int, b: wp.vec4i, w: wp.vec4, used: int, v: wp.vec3):
    """LBS of rest point v over rigid bones, sum_j w_j (R_j v + t_j) (the same as blending
    the matrices), 2 row loads a used slot instead of the 3 of :func:`lbs_point`, summed
    as (sum_j w_j) v + sum_j (w_j (R_j v + t_j) - w_j v): no bone adds a term in v of its
    own, and the slots past ``used`` weigh 0."""
    p = (w[0] + w[1] + w[2] + w[3]) * v + rigid_offset(rows, frame, b[0], w[0], v)
    if used > 1:
        p += rigid_offset(rows, frame, b[1], w[1], v)
    if used > 2:
        p += rigid_offset(rows, frame, b[2], w[2], v)
    if used > 3:
        p += rigid_offset(rows, frame, b[3], w[3], v)
    return p


@wp.func
def signed_weight(w: float, r: wp.quat, pivot: wp.quat, hemisphere_check: int):
    """w, negated when r lies across the pivot's hemisphere (hemisphere_check != 0)."""
    if hemisphere_check != 0:
        return w * wp.sign(wp.dot(r, pivot))
    return w


@wp.func
def load_four_duals(
    dual_real: wp.array2d(dtype=wp.quat), dual_dual: wp.array2d(dtype=wp.quat), frame: int, b: wp.vec4i
):
    """The 4 slots' dual quaternions in ``frame``: (real 0..3, dual 0..3), 8 loads."""
    return (
        load_quat(dual_real, frame, b[0]),
        load_quat(dual_real, frame, b[1]),
        load_quat(dual_real, frame, b[2]),
        load_quat(dual_real, frame, b[3]),
        load_quat(dual_dual, frame, b[0]),
        load_quat(dual_dual, frame, b[1]),
        load_quat(dual_dual, frame, b[2]),
        load_quat(dual_dual, frame, b[3]),
    )


@wp.func
def blend_signed_duals(
    r0: wp.quat,
    r1: wp.quat,
    r2: wp.quat,
    r3: wp.quat,
    e0: wp.quat,
    e1: wp.quat,
    e2: wp.quat,
    e3: wp.quat,
    w0: float,
    s1: float,
    s2: float,
    s3: float,
):
    """sum_j s_j (r_j, e_j) of 4 slots' dual quaternions (real parts r, dual parts e) with
    slot 0's weight w0 and the others' weights already signed (s1..s3): (real, dual),
    unnormalized."""
    return w0 * r0 + s1 * r1 + s2 * r2 + s3 * r3, w0 * e0 + s1 * e1 + s2 * e2 + s3 * e3


@wp.func
def blend_four_duals(
    r0: wp.quat,
    r1: wp.quat,
    r2: wp.quat,
    r3: wp.quat,
    e0: wp.quat,
    e1: wp.quat,
    e2: wp.quat,
    e3: wp.quat,
    w: wp.vec4,
    hemisphere_check: int,
):
    """The DQS blend of 4 slots' loaded dual quaternions (real parts r, dual parts e,
    slot 0 the pivot, weights w), each other slot's weight signed against the pivot
    (:func:`signed_weight`): (real, dual), unnormalized."""
    s1 = signed_weight(w[1], r1, r0, hemisphere_check)
    s2 = signed_weight(w[2], r2, r0, hemisphere_check)
    s3 = signed_weight(w[3], r3, r0, hemisphere_check)
    real, dual = blend_signed_duals(r0, r1, r2, r3, e0, e1, e2, e3, w[0], s1, s2, s3)
    return real, dual  # not the call's tuple itself: warp-lang 1.5.1 cannot return one


@wp.func_native("""
#if defined(__CUDA_ARCH__)
    float r;
    asm("rcp.approx.ftz.f32 %0, %1;" : "=f"(r) : "f"(x));
    return r;
#else
    return 1.0f / x;
#endif
""")
def approximate_reciprocal(x: float) -> float:
    """1 / x; on CUDA the hardware's approximation, one instruction (within one unit in
    the last place) instead of an IEEE division's range check and Newton step."""
    ...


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
    """DQS of rest point v in one frame (b[0] the pivot): 8 quaternion loads, the blend
    normalized as kernels/quaternion.blended_dual_quat_transform_point does, its
    division by |r|^2 an :func:`approximate_reciprocal`."""
    r0, r1, r2, r3, e0, e1, e2, e3 = load_four_duals(dual_real, dual_dual, frame, b)
    real, dual = blend_four_duals(r0, r1, r2, r3, e0, e1, e2, e3, w, hemisphere_check)
    scaled, n2 = dual_quat_transform_parts(real, dual, v)
    return scaled * approximate_reciprocal(n2)
