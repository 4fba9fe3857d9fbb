"""Batched 4-influence DQS and rigid LBS frame tiles with fewer instructions a frame
(skin_dqs_lean4, skin_dqs_lean_interleaved4, skin_lbs_rigid_lean4): research kernels
for bench/layout_probe.py and bench/sass_loops.py, not dispatched.

Why: bench/sass_loops.py counts the machine instructions of the dispatched tiles' frame
loop, and at 4 warp instructions a clock and SM that count alone bounds the points an
H200 can write (its rows say how far below copy bandwidth). These parts of the loop do
more work a frame than they need:
- the store: ``posed[frame * n + i]`` is indexed again every frame (index arithmetic,
  a negative-index check, 64-bit address); here the thread takes its point's address
  once and steps it by one frame's bytes;
- DQS's 1 / |r|^2: an IEEE division (a range check and a Newton step around the
  hardware reciprocal); here the hardware's approximate reciprocal (rcp.approx, within
  one unit in the last place), as graphics code uses;
- rigid LBS's rotation of the point by each bone's quaternion (wp.quat_rotate's form);
  here sum_j w_j (R_j v + t_j) as (sum_j w_j) v + sum_j [2 w_j (w_j' t_j' + u_j x t_j')
  + w_j t_j] with t_j' = u_j x v (q_j = (u_j, w_j')), 2 w_j and the weights' sum taken
  once a thread, so no bone adds a term in v of its own;
- DQS's 8 addresses a frame (skin_dqs_lean_interleaved4): with each bone's real and dual
  parts side by side in one (L, 2K) array, the dual part's load is the real part's
  address plus an immediate 16 bytes, 4 addresses a frame.
Arguments and launch as skin_dqs_tiled4 / skin_lbs_tiled_rigid4 (kernels/skinning.py),
``rest`` the n points every frame shares; ``posed`` any 1-D vec3 array, strided too.
"""

import warp as wp

from warpskin.kernels import packed as kp
from warpskin.kernels.indexing import frame_tile
from warpskin.kernels.quaternion import dual_quat_transform_parts
from warpskin.kernels.skinning import influences_in_registers


@wp.func_native("""
return (uint64_t)(&wp::index(out, index));
""")
def point_address(out: wp.array(dtype=wp.vec3), index: int) -> wp.uint64:
    """The address of out[index]."""
    ...


@wp.func_native("""
return (uint64_t)n * (uint64_t)out.strides[0];
""")
def frame_bytes(out: wp.array(dtype=wp.vec3), n: int) -> wp.uint64:
    """The bytes between out[f * n + i] and out[(f + 1) * n + i]."""
    ...


@wp.func_native("""
float* p = reinterpret_cast<float*>(address);
#if defined(__CUDA_ARCH__)
    __stcs(p, value[0]);
    __stcs(p + 1, value[1]);
    __stcs(p + 2, value[2]);
#else
    p[0] = value[0];
    p[1] = value[1];
    p[2] = value[2];
#endif
""")
def store_streaming_at(address: wp.uint64, value: wp.vec3):
    """The point at ``address`` (from :func:`point_address`) = value, evict-first on CUDA."""
    ...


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
    """1 / x, on CUDA the hardware's approximation (one instruction)."""
    ...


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
def lean_dual_quat_transform_point(r: wp.quat, d: wp.quat, v: wp.vec3):
    """kernels/quaternion.blended_dual_quat_transform_point with its division by |r|^2
    as an approximate reciprocal."""
    scaled, n2 = dual_quat_transform_parts(r, d, v)
    return scaled * approximate_reciprocal(n2)


@wp.func
def lean_dqs_point(
    dual_real: wp.array2d(dtype=wp.quat),
    dual_dual: wp.array2d(dtype=wp.quat),
    frame: int,
    b: wp.vec4i,
    w: wp.vec4,
    hemisphere_check: int,
    v: wp.vec3,
):
    """kernels/packed.dqs_point with :func:`lean_dual_quat_transform_point`: 8 loads at 8 addresses."""
    real, dual = kp.blend_four_duals(
        kp.load_quat(dual_real, frame, b[0]),
        kp.load_quat(dual_real, frame, b[1]),
        kp.load_quat(dual_real, frame, b[2]),
        kp.load_quat(dual_real, frame, b[3]),
        kp.load_quat(dual_dual, frame, b[0]),
        kp.load_quat(dual_dual, frame, b[1]),
        kp.load_quat(dual_dual, frame, b[2]),
        kp.load_quat(dual_dual, frame, b[3]),
        w,
        hemisphere_check,
    )
    return lean_dual_quat_transform_point(real, dual, v)


@wp.func
def lean_dqs_point_side_by_side(
    duals: wp.array2d(dtype=wp.quat), frame: int, b: wp.vec4i, w: wp.vec4, hemisphere_check: int, v: wp.vec3
):
    """:func:`lean_dqs_point` from (L, 2K) real and dual parts side by side: 8 loads at 4 addresses."""
    real, dual = kp.blend_four_duals(
        load_dual_part(duals, frame, b[0], 0),
        load_dual_part(duals, frame, b[1], 0),
        load_dual_part(duals, frame, b[2], 0),
        load_dual_part(duals, frame, b[3], 0),
        load_dual_part(duals, frame, b[0], 1),
        load_dual_part(duals, frame, b[1], 1),
        load_dual_part(duals, frame, b[2], 1),
        load_dual_part(duals, frame, b[3], 1),
        w,
        hemisphere_check,
    )
    return lean_dual_quat_transform_point(real, dual, v)


@wp.kernel(enable_backward=False)
def skin_dqs_lean4(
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
    address = point_address(posed, first * n + i)
    step = frame_bytes(posed, n)
    for frame in range(first, last):
        store_streaming_at(address, lean_dqs_point(dual_real, dual_dual, frame, b, w, hemisphere_check, v))
        address += step


@wp.func
def half_rotation_offset(q: wp.vec4, v: wp.vec3):
    """(R(q) v - v) / 2 for a unit quaternion q = (x, y, z, w), u its vector part:
    w t + u x t with t = u x v (R(q) v = v + 2 w (u x v) + 2 u x (u x v)), two cross
    products and three multiply-adds."""
    u = wp.vec3(q[0], q[1], q[2])
    t = wp.cross(u, v)
    return q[3] * t + wp.cross(u, t)


@wp.func
def lean_rigid_term(rows: wp.array2d(dtype=wp.vec4), frame: int, bone: int, twice_w: float, w: float, v: wp.vec3):
    """w (R v + t) - w v of rigid bone ``bone`` in ``frame`` as 2 w (R v - v) / 2 + w t:
    2 row loads at one address."""
    q = kp.load_bone_row(rows, frame, bone, 2, 0)
    t = kp.load_bone_row(rows, frame, bone, 2, 1)
    return twice_w * half_rotation_offset(q, v) + w * wp.vec3(t[0], t[1], t[2])


@wp.func
def lean_rigid_point(
    rows: wp.array2d(dtype=wp.vec4),
    frame: int,
    b: wp.vec4i,
    w: wp.vec4,
    twice: wp.vec4,
    total: float,
    used: int,
    v: wp.vec3,
):
    """kernels/packed.rigid_point, sum_j w_j (R_j v + t_j) over the used slots, as
    (sum_j w_j) v + sum_j [2 w_j (R_j v - v) / 2 + w_j t_j]: ``twice`` = 2 w and ``total``
    = sum_j w_j computed once a thread, so a bone costs no term in v of its own."""
    p = total * v + lean_rigid_term(rows, frame, b[0], twice[0], w[0], v)
    if used > 1:
        p += lean_rigid_term(rows, frame, b[1], twice[1], w[1], v)
    if used > 2:
        p += lean_rigid_term(rows, frame, b[2], twice[2], w[2], v)
    if used > 3:
        p += lean_rigid_term(rows, frame, b[3], twice[3], w[3], v)
    return p


@wp.kernel(enable_backward=False)
def skin_lbs_rigid_lean4(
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
    address = point_address(posed, first * n + i)
    step = frame_bytes(posed, n)
    twice = 2.0 * w
    total = w[0] + w[1] + w[2] + w[3]
    for frame in range(first, last):
        store_streaming_at(address, lean_rigid_point(rows, frame, b, w, twice, total, used, v))
        address += step


@wp.kernel(enable_backward=False)
def skin_dqs_lean_interleaved4(
    rest: wp.array(dtype=wp.vec3),  # (n,)
    bone_ids: wp.array2d(dtype=wp.int32),  # (n, 4), heaviest first (the pivot)
    weights: wp.array2d(dtype=wp.float32),  # (n, 4)
    duals: wp.array2d(dtype=wp.quat),  # (L, 2K): bone b's real part at 2b, its dual part at 2b + 1
    hemisphere_check: int,
    frames_per_thread: int,
    start: int,
    posed: wp.array(dtype=wp.vec3),  # out (L*n,)
):
    n = bone_ids.shape[0]
    i, first, last = frame_tile(wp.tid() + start, n, frames_per_thread, duals.shape[0])
    b, w, used = influences_in_registers(bone_ids, weights, i)
    v = rest[i]
    address = point_address(posed, first * n + i)
    step = frame_bytes(posed, n)
    for frame in range(first, last):
        store_streaming_at(address, lean_dqs_point_side_by_side(duals, frame, b, w, hemisphere_check, v))
        address += step
