"""Per-vertex skinning kernels: linear blend and dual quaternion.

Launch layout: 1-D over ``frames * n`` (frame-major), plus a ``start`` offset
for chunked CPU launches. Influences are ``(n, k)`` bone ids and weights,
heaviest first (as :func:`warpskin.prune_influences` returns them), so the
DQS pivot -- the influence of largest weight -- is column 0.

Bytes per vertex and frame (k influences, float32): rest point 12, ids 4k,
weights 4k, output 12; the per-bone transforms are small and stay in cache.
LBS reads each influence's bone as one packed 3x4 ``[R | t]`` (48 bytes, one
gather) rather than a 3x3 and a vec3 from two arrays: on a GPU, the gathers of
random bones are what costs beyond the streamed bytes.
"""
import warp as wp

from .quaternion import blended_dual_quat_transform_point, dual_from_rotation_translation

#: a bone's affine transform [R | t] as one 3x4 matrix, for LBS
mat34 = wp.types.matrix(shape=(3, 4), dtype=wp.float32)


@wp.kernel
def convert_bone_transforms(
    rotations: wp.array(dtype=wp.quat),  # (L*K,) unit rotations
    translations: wp.array(dtype=wp.vec3),  # (L*K,)
    affine: wp.array(dtype=mat34),  # out (L*K,) [R | t] for LBS
    dual_real: wp.array(dtype=wp.quat),  # out (L*K,) dual quaternion real parts for DQS
    dual_dual: wp.array(dtype=wp.quat),  # out (L*K,) dual parts
):
    """Per bone and frame: [R | t] and the unit dual quaternion of x -> R x + t."""
    i = wp.tid()
    q = wp.normalize(rotations[i])
    R = wp.quat_to_matrix(q)
    t = translations[i]
    affine[i] = mat34(R[0, 0], R[0, 1], R[0, 2], t[0],
                      R[1, 0], R[1, 1], R[1, 2], t[1],
                      R[2, 0], R[2, 1], R[2, 2], t[2])
    dual_real[i] = q
    dual_dual[i] = dual_from_rotation_translation(q, translations[i])


@wp.func
def blend_affine(i: int, frame: int, bone_ids: wp.array2d(dtype=wp.int32), weights: wp.array2d(dtype=wp.float32),
                 affine: wp.array2d(dtype=mat34)):
    """T(P, w(i)) = sum_j w_j [R_j | t_j] of vertex i in ``frame``, as (linear part, offset)."""
    T = mat34(0.0)
    for j in range(bone_ids.shape[1]):
        T = T + weights[i, j] * affine[frame, bone_ids[i, j]]
    blended = wp.mat33(T[0, 0], T[0, 1], T[0, 2],
                       T[1, 0], T[1, 1], T[1, 2],
                       T[2, 0], T[2, 1], T[2, 2])
    return blended, wp.vec3(T[0, 3], T[1, 3], T[2, 3])


@wp.kernel
def skin_lbs(
    rest: wp.array(dtype=wp.vec3),  # (n,)
    bone_ids: wp.array2d(dtype=wp.int32),  # (n, k)
    weights: wp.array2d(dtype=wp.float32),  # (n, k)
    affine: wp.array2d(dtype=mat34),  # (L, K) [R | t]
    start: int,
    posed: wp.array(dtype=wp.vec3),  # out (L*n,)
):
    """v = (sum_j w_j R_j) v0 + sum_j w_j t_j."""
    index = wp.tid() + start
    n = rest.shape[0]
    frame = index // n
    i = index - frame * n
    blended, offset = blend_affine(i, frame, bone_ids, weights, affine)
    posed[index] = blended * rest[i] + offset


@wp.kernel
def skin_lbs_with_normals(
    rest: wp.array(dtype=wp.vec3),  # (n,)
    rest_normals: wp.array(dtype=wp.vec3),  # (n,)
    bone_ids: wp.array2d(dtype=wp.int32),  # (n, k)
    weights: wp.array2d(dtype=wp.float32),  # (n, k)
    affine: wp.array2d(dtype=mat34),  # (L, K) [R | t]
    start: int,
    posed: wp.array(dtype=wp.vec3),  # out (L*n,)
    normals: wp.array(dtype=wp.vec3),  # out (L*n,) unit normals
):
    """LBS, and the rest normal rotated by the blended linear part, renormalized."""
    index = wp.tid() + start
    n = rest.shape[0]
    frame = index // n
    i = index - frame * n
    blended, offset = blend_affine(i, frame, bone_ids, weights, affine)
    posed[index] = blended * rest[i] + offset
    normals[index] = wp.normalize(blended * rest_normals[i])


@wp.kernel
def skin_dqs(
    rest: wp.array(dtype=wp.vec3),  # (n,)
    bone_ids: wp.array2d(dtype=wp.int32),  # (n, k)
    weights: wp.array2d(dtype=wp.float32),  # (n, k)
    dual_real: wp.array2d(dtype=wp.quat),  # (L, K)
    dual_dual: wp.array2d(dtype=wp.quat),  # (L, K)
    hemisphere_check: int,  # 1: align each influence with the pivot; 0: blend as given
    start: int,
    posed: wp.array(dtype=wp.vec3),  # out (L*n,)
):
    """Blend unit dual quaternions (sign-aligned to the heaviest influence), normalize, apply."""
    index = wp.tid() + start
    n = rest.shape[0]
    frame = index // n
    i = index - frame * n
    # pivot: column 0, the heaviest influence; it starts the blend unflipped
    pivot = bone_ids[i, 0]
    w0 = weights[i, 0]
    pivot_real = dual_real[frame, pivot]
    real = w0 * pivot_real
    dual = w0 * dual_dual[frame, pivot]
    for j in range(1, bone_ids.shape[1]):
        b = bone_ids[i, j]
        w = weights[i, j]
        r = dual_real[frame, b]
        if hemisphere_check != 0:
            w = w * wp.sign(wp.dot(r, pivot_real))  # -w across the hemisphere, without a data branch
        real = real + w * r
        dual = dual + w * dual_dual[frame, b]
    posed[index] = blended_dual_quat_transform_point(real, dual, rest[i])
