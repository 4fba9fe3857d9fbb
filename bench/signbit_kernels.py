"""Batched 4-influence DQS whose hemisphere check signs the weights by bit operations
(skin_dqs_signbit4): a research kernel for bench/layout_probe.py and
bench/sass_loops.py, not dispatched.

Why: the dispatched DQS tile (kernels/skinning.py, kernels/packed.dqs_point) signs each
non-pivot weight as ``w * sign(r . r0)`` behind a branch on ``hemisphere_check``: per
slot a compare, a select and a multiply, and per frame the branch and the moves that
join its two sides, a share of a frame loop that is bound by issuing its instructions.
Here the thread turns ``hemisphere_check`` into a mask once (the float sign bit, or 0),
and each weight takes the dot product's sign bit through it:
``w ^ (bits(r . r0) & mask)``, one three-input logic instruction a slot and no branch.
The one difference from ``sign``: a dot product of exactly -0.0 flips the weight (the
rotations are then orthogonal in 4D, where either sign blends the same).

Arguments and launch as skin_dqs_tiled4: ``(rest, bone_ids, weights, dual_real,
dual_dual, hemisphere_check, frames_per_thread, start, posed)``, ``ceil(L / T) * n``
threads, frame-major; ``rest`` the n points every frame shares; ``posed`` any 1-D vec3
array, strided too.
"""

import warp as wp

from warpskin.kernels import packed as kp
from warpskin.kernels.indexing import frame_tile
from warpskin.kernels.quaternion import dual_quat_transform_parts
from warpskin.kernels.skinning import influences_in_registers
from warpskin.kernels.stores import frame_bytes, point_address, store_streaming_at


@wp.func_native("""
#if defined(__CUDA_ARCH__)
    return __uint_as_float(__float_as_uint(w) ^ (__float_as_uint(d) & (unsigned int)mask));
#else
    union { float f; unsigned int u; } a, b;
    a.f = w;
    b.f = d;
    a.u ^= b.u & (unsigned int)mask;
    return a.f;
#endif
""")
def weight_signed_by(w: float, d: float, mask: int) -> float:
    """w with its sign flipped where d's sign bit is set in ``mask`` (mask = the float
    sign bit: w signed as d; mask = 0: w unchanged)."""
    ...


@wp.func
def sign_mask(hemisphere_check: int) -> int:
    """The float sign bit as an int32 when the hemisphere check is on, else 0."""
    if hemisphere_check != 0:
        return -2147483648  # 0x80000000
    return 0


@wp.func
def blend_four_duals_signbit(
    r0: wp.quat,
    r1: wp.quat,
    r2: wp.quat,
    r3: wp.quat,
    e0: wp.quat,
    e1: wp.quat,
    e2: wp.quat,
    e3: wp.quat,
    w: wp.vec4,
    mask: int,
):
    """kernels/packed.blend_four_duals with each weight signed by :func:`weight_signed_by`."""
    s1 = weight_signed_by(w[1], wp.dot(r1, r0), mask)
    s2 = weight_signed_by(w[2], wp.dot(r2, r0), mask)
    s3 = weight_signed_by(w[3], wp.dot(r3, r0), mask)
    real, dual = kp.blend_signed_duals(r0, r1, r2, r3, e0, e1, e2, e3, w[0], s1, s2, s3)
    return real, dual  # not the call's tuple itself: warp-lang 1.5.1 cannot return one


@wp.func
def dqs_point_signbit(
    dual_real: wp.array2d(dtype=wp.quat),
    dual_dual: wp.array2d(dtype=wp.quat),
    frame: int,
    b: wp.vec4i,
    w: wp.vec4,
    mask: int,
    v: wp.vec3,
):
    """kernels/packed.dqs_point with the weights signed by bits."""
    r0, r1, r2, r3, e0, e1, e2, e3 = kp.load_four_duals(dual_real, dual_dual, frame, b)
    real, dual = blend_four_duals_signbit(r0, r1, r2, r3, e0, e1, e2, e3, w, mask)
    scaled, n2 = dual_quat_transform_parts(real, dual, v)
    return scaled * kp.approximate_reciprocal(n2)


@wp.kernel(enable_backward=False)
def skin_dqs_signbit4(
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
    mask = sign_mask(hemisphere_check)
    v = rest[i]
    address = point_address(posed, first * n + i)
    step = frame_bytes(posed, n)
    for frame in range(first, last):
        store_streaming_at(address, dqs_point_signbit(dual_real, dual_dual, frame, b, w, mask, v))
        address += step
