"""Per-vertex skinning kernels: linear blend and dual quaternion.

Launch layout: 1-D over ``frames * n`` (frame-major), plus a ``start`` offset
for chunked CPU launches. ``rest`` holds n points shared by every frame, or
L*n (one rest shape per frame: morph targets applied before skinning). Influences are ``(n, k)`` bone ids and weights,
heaviest first (as :func:`warpskin.prune_influences` returns them), so the
DQS pivot -- the influence of largest weight -- is column 0.

Bytes per vertex and frame (k influences, float32): rest point 12, ids 4k,
weights 4k, output 12; the per-bone transforms are small and stay in cache.
"""

import warp as wp

from .indexing import frame_tile, split_index
from .quaternion import blended_dual_quat_transform_point, dual_from_rotation_translation

#: Most scaled Newton steps of the polar decomposition (converges quadratically; a
#: rigid matrix is done after the first, a scale of 1000 within about 8).
POLAR_ITERATIONS = wp.constant(12)


@wp.func
def rest_point(rest: wp.array(dtype=wp.vec3), n: int, i: int, index: int):
    """Vertex i's rest position for flat index ``index``: shared, or one per frame."""
    if rest.shape[0] == n:
        return rest[i]
    return rest[index]


@wp.kernel
def convert_bone_transforms(
    rotations: wp.array(dtype=wp.quat),  # (L*K,) unit rotations
    translations: wp.array(dtype=wp.vec3),  # (L*K,)
    matrices: wp.array(dtype=wp.mat33),  # out (L*K,) rotation matrices for LBS
    dual_real: wp.array(dtype=wp.quat),  # out (L*K,) dual quaternion real parts for DQS
    dual_dual: wp.array(dtype=wp.quat),  # out (L*K,) dual parts
):
    """Per bone and frame: the matrix and the unit dual quaternion of x -> R x + t."""
    i = wp.tid()
    q = wp.normalize(rotations[i])
    matrices[i] = wp.quat_to_matrix(q)
    dual_real[i] = q
    dual_dual[i] = dual_from_rotation_translation(q, translations[i])


@wp.func
def blend_affine(
    i: int,
    frame: int,
    bone_ids: wp.array2d(dtype=wp.int32),
    weights: wp.array2d(dtype=wp.float32),
    matrices: wp.array2d(dtype=wp.mat33),
    translations: wp.array2d(dtype=wp.vec3),
):
    """T(P, w(i)) = sum_j w_j [R_j | t_j] of vertex i in ``frame``, as (linear part, offset).
    Zero weights (padding of vertices with fewer influences) are skipped: glTF rigs
    give most vertices 1 to 3 of their 4 slots."""
    blended = wp.mat33(0.0)
    offset = wp.vec3(0.0)
    for j in range(bone_ids.shape[1]):
        w = weights[i, j]
        if w != 0.0:
            b = bone_ids[i, j]
            blended = blended + w * matrices[frame, b]
            offset = offset + w * translations[frame, b]
    return blended, offset


@wp.kernel
def skin_lbs(
    rest: wp.array(dtype=wp.vec3),  # (n,) or (L*n,)
    bone_ids: wp.array2d(dtype=wp.int32),  # (n, k)
    weights: wp.array2d(dtype=wp.float32),  # (n, k)
    matrices: wp.array2d(dtype=wp.mat33),  # (L, K)
    translations: wp.array2d(dtype=wp.vec3),  # (L, K)
    start: int,
    posed: wp.array(dtype=wp.vec3),  # out (L*n,)
):
    """v = (sum_j w_j R_j) v0 + sum_j w_j t_j."""
    index = wp.tid() + start
    n = bone_ids.shape[0]
    frame, i = split_index(index, n)
    blended, offset = blend_affine(i, frame, bone_ids, weights, matrices, translations)
    posed[index] = blended * rest_point(rest, n, i, index) + offset


@wp.kernel
def skin_lbs_with_normals(
    rest: wp.array(dtype=wp.vec3),  # (n,) or (L*n,)
    rest_normals: wp.array(dtype=wp.vec3),  # (n,)
    bone_ids: wp.array2d(dtype=wp.int32),  # (n, k)
    weights: wp.array2d(dtype=wp.float32),  # (n, k)
    matrices: wp.array2d(dtype=wp.mat33),  # (L, K)
    translations: wp.array2d(dtype=wp.vec3),  # (L, K)
    start: int,
    posed: wp.array(dtype=wp.vec3),  # out (L*n,)
    normals: wp.array(dtype=wp.vec3),  # out (L*n,) unit normals
):
    """LBS, and the rest normal rotated by the blended linear part, renormalized."""
    index = wp.tid() + start
    n = bone_ids.shape[0]
    frame, i = split_index(index, n)
    blended, offset = blend_affine(i, frame, bone_ids, weights, matrices, translations)
    posed[index] = blended * rest_point(rest, n, i, index) + offset
    normals[index] = wp.normalize(blended * rest_normals[i])


@wp.func
def dqs_pivot(
    i: int,
    frame: int,
    bone_ids: wp.array2d(dtype=wp.int32),
    weights: wp.array2d(dtype=wp.float32),
    dual_real: wp.array2d(dtype=wp.quat),
    dual_dual: wp.array2d(dtype=wp.quat),
):
    """The DQS blend's start: column 0, the heaviest influence, unflipped, as
    (pivot real part, w0 * real, w0 * dual)."""
    pivot = bone_ids[i, 0]
    w0 = weights[i, 0]
    pivot_real = dual_real[frame, pivot]
    return pivot_real, w0 * pivot_real, w0 * dual_dual[frame, pivot]


@wp.func
def dqs_add(
    real: wp.quat,
    dual: wp.quat,
    pivot_real: wp.quat,
    i: int,
    j: int,
    frame: int,
    bone_ids: wp.array2d(dtype=wp.int32),
    weights: wp.array2d(dtype=wp.float32),
    dual_real: wp.array2d(dtype=wp.quat),
    dual_dual: wp.array2d(dtype=wp.quat),
    hemisphere_check: int,
):
    """Influence j of vertex i added to the blend: (real, dual) + w (r, d), with w negated
    when r lies across the pivot's hemisphere (hemisphere_check != 0), without a data branch."""
    b = bone_ids[i, j]
    r = dual_real[frame, b]
    s = weights[i, j]
    if hemisphere_check != 0:
        s = s * wp.sign(wp.dot(r, pivot_real))
    return real + s * r, dual + s * dual_dual[frame, b]


@wp.func
def blend_dual_quats(
    i: int,
    frame: int,
    bone_ids: wp.array2d(dtype=wp.int32),
    weights: wp.array2d(dtype=wp.float32),
    dual_real: wp.array2d(dtype=wp.quat),
    dual_dual: wp.array2d(dtype=wp.quat),
    hemisphere_check: int,
):
    """The DQS blend of vertex i in ``frame`` over all its influences: (real, dual),
    unnormalized (blended_dual_quat_transform_point normalizes as it applies)."""
    pivot_real, real, dual = dqs_pivot(i, frame, bone_ids, weights, dual_real, dual_dual)
    for j in range(1, bone_ids.shape[1]):
        real, dual = dqs_add(
            real, dual, pivot_real, i, j, frame, bone_ids, weights, dual_real, dual_dual, hemisphere_check
        )
    return real, dual


@wp.kernel
def skin_dqs(
    rest: wp.array(dtype=wp.vec3),  # (n,) or (L*n,)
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
    n = bone_ids.shape[0]
    frame, i = split_index(index, n)
    real, dual = blend_dual_quats(i, frame, bone_ids, weights, dual_real, dual_dual, hemisphere_check)
    posed[index] = blended_dual_quat_transform_point(real, dual, rest_point(rest, n, i, index))


@wp.kernel
def skin_dqs4(
    rest: wp.array(dtype=wp.vec3),  # (n,) or (L*n,)
    bone_ids: wp.array2d(dtype=wp.int32),  # (n, 4)
    weights: wp.array2d(dtype=wp.float32),  # (n, 4)
    dual_real: wp.array2d(dtype=wp.quat),  # (L, K)
    dual_dual: wp.array2d(dtype=wp.quat),  # (L, K)
    hemisphere_check: int,
    start: int,
    posed: wp.array(dtype=wp.vec3),  # out (L*n,)
):
    """skin_dqs for exactly 4 influences, the GPU's default. The constant trip count
    lets Warp unroll the loop, so the gathers of the 3 other bones issue together
    instead of one per iteration, which is faster on a GPU. On the CPU the general loop
    is as fast or faster, so it stays there."""
    index = wp.tid() + start
    n = bone_ids.shape[0]
    frame, i = split_index(index, n)
    pivot_real, real, dual = dqs_pivot(i, frame, bone_ids, weights, dual_real, dual_dual)
    for j in range(1, 4):
        real, dual = dqs_add(
            real, dual, pivot_real, i, j, frame, bone_ids, weights, dual_real, dual_dual, hemisphere_check
        )
    posed[index] = blended_dual_quat_transform_point(real, dual, rest_point(rest, n, i, index))


@wp.func
def polar_rotation(a: wp.mat33):
    """The rotation Q of the polar decomposition a = Q S (S symmetric), by scaled
    Newton steps X <- (g X + X^-T / g) / 2 (Higham 1986), until a step moves X by
    less than 1e-6 (relative; a rigid matrix stops after one). A reflection
    (det a < 0) gives -Q, a rotation, and S negative definite; a singular a gives the
    identity (any Q keeps Q S = a exact; Q only steers how DQS blends)."""
    x = a
    det = wp.determinant(a)
    scale = wp.ddot(a, a)
    if wp.abs(det) <= 1.0e-12 * scale * wp.sqrt(scale) + 1.0e-30:
        return wp.identity(n=3, dtype=float)
    step = int(0)
    change = float(1.0)
    while step < POLAR_ITERATIONS and change > 1.0e-12:
        inv_t = wp.transpose(wp.inverse(x))
        g = wp.sqrt(wp.sqrt(wp.ddot(inv_t, inv_t) / wp.ddot(x, x)))
        nxt = 0.5 * (g * x + inv_t * (1.0 / g))
        diff = nxt - x
        change = wp.ddot(diff, diff) / wp.ddot(nxt, nxt)
        x = nxt
        step = step + 1
    if det < 0.0:
        x = x * -1.0
    return x


@wp.kernel
def split_bone_transforms(
    linear: wp.array(dtype=wp.mat33),  # (L*K,) affine bone transforms x -> A x + t ...
    offsets: wp.array(dtype=wp.vec3),  # (L*K,) ... their t
    pivots: wp.array(dtype=wp.vec3),  # (K,) each bone's joint in bind space (scale acts about it)
    start: int,
    rotations: wp.array(dtype=wp.quat),  # out (L*K,) rotation Q of A = Q S
    dual_real: wp.array(dtype=wp.quat),  # out (L*K,) unit dual quaternion of the rigid part
    dual_dual: wp.array(dtype=wp.quat),  # out (L*K,)
    scale_linear: wp.array(dtype=wp.mat33),  # out (L*K,) S
    scale_offset: wp.array(dtype=wp.vec3),  # out (L*K,) h - S h
):
    """A x + t = Q (S (x - h) + h) + (t + A h - Q h): a scale/shear about the joint h,
    then a rigid motion (Kavan et al. 2008, scale before the dual quaternions)."""
    i = wp.tid() + start
    a = linear[i]
    h = pivots[i % pivots.shape[0]]
    q_mat = polar_rotation(a)
    q = wp.normalize(wp.quat_from_matrix(q_mat))
    s = wp.transpose(q_mat) * a
    rotations[i] = q
    dual_real[i] = q
    dual_dual[i] = dual_from_rotation_translation(q, offsets[i] + a * h - q_mat * h)
    scale_linear[i] = s
    scale_offset[i] = h - s * h


@wp.kernel
def skin_dqs_scaled(
    rest: wp.array(dtype=wp.vec3),  # (n,) or (L*n,)
    bone_ids: wp.array2d(dtype=wp.int32),  # (n, k)
    weights: wp.array2d(dtype=wp.float32),  # (n, k)
    scale_linear: wp.array2d(dtype=wp.mat33),  # (L, K) S of each bone
    scale_offset: wp.array2d(dtype=wp.vec3),  # (L, K) h - S h
    dual_real: wp.array2d(dtype=wp.quat),  # (L, K) rigid parts
    dual_dual: wp.array2d(dtype=wp.quat),  # (L, K)
    hemisphere_check: int,
    start: int,
    posed: wp.array(dtype=wp.vec3),  # out (L*n,)
):
    """DQS for bones that scale: blend the scale/shear parts linearly and apply them,
    then blend the rigid parts as dual quaternions. With one influence this is the
    bone's affine map exactly; with rigid bones (S = I) it is plain DQS."""
    index = wp.tid() + start
    n = bone_ids.shape[0]
    frame, i = split_index(index, n)
    blended, offset = blend_affine(i, frame, bone_ids, weights, scale_linear, scale_offset)
    scaled = blended * rest_point(rest, n, i, index) + offset
    real, dual = blend_dual_quats(i, frame, bone_ids, weights, dual_real, dual_dual, hemisphere_check)
    posed[index] = blended_dual_quat_transform_point(real, dual, scaled)


@wp.kernel
def skin_lbs_tiled(
    rest: wp.array(dtype=wp.vec3),  # (n,) or (L*n,)
    bone_ids: wp.array2d(dtype=wp.int32),  # (n, k)
    weights: wp.array2d(dtype=wp.float32),  # (n, k)
    matrices: wp.array2d(dtype=wp.mat33),  # (L, K)
    translations: wp.array2d(dtype=wp.vec3),  # (L, K)
    frames_per_thread: int,  # T: each thread skins one vertex in T consecutive frames
    start: int,
    posed: wp.array(dtype=wp.vec3),  # out (L*n,)
):
    """LBS over (frame tiles x vertices): a thread reads its vertex's rest point, ids
    and weights once and writes T frames, so batched frames stream the per-vertex
    inputs once per tile instead of once per frame. Threads of a tile cover
    consecutive vertices, so each frame's writes stay coalesced."""
    i, first, last = frame_tile(wp.tid() + start, bone_ids.shape[0], frames_per_thread, matrices.shape[0])
    n = bone_ids.shape[0]
    shared_rest = rest.shape[0] == n
    v = rest[i]  # read once for all T frames (the point of tiling)
    for frame in range(first, last):
        if not shared_rest:
            v = rest[frame * n + i]
        blended, offset = blend_affine(i, frame, bone_ids, weights, matrices, translations)
        posed[frame * n + i] = blended * v + offset


@wp.func
def four_influences(bone_ids: wp.array2d(dtype=wp.int32), weights: wp.array2d(dtype=wp.float32), i: int):
    """Vertex i's 4 bone ids and weights as (wp.vec4i, wp.vec4), read once into registers
    by the kernels that loop over frames (4-influence kernels here and in packed.py)."""
    return (
        wp.vec4i(bone_ids[i, 0], bone_ids[i, 1], bone_ids[i, 2], bone_ids[i, 3]),
        wp.vec4(weights[i, 0], weights[i, 1], weights[i, 2], weights[i, 3]),
    )


@wp.kernel
def skin_lbs_tiled4(
    rest: wp.array(dtype=wp.vec3),  # (n,) or (L*n,)
    bone_ids: wp.array2d(dtype=wp.int32),  # (n, 4)
    weights: wp.array2d(dtype=wp.float32),  # (n, 4)
    matrices: wp.array2d(dtype=wp.mat33),  # (L, K)
    translations: wp.array2d(dtype=wp.vec3),  # (L, K)
    frames_per_thread: int,  # T, as for skin_lbs_tiled
    start: int,
    posed: wp.array(dtype=wp.vec3),  # out (L*n,)
):
    """skin_lbs_tiled for exactly 4 influences: the ids and weights are read into
    registers once per tile (the loop of blend_affine reads them again every frame,
    as the compiler cannot prove the output does not alias them), so per frame a
    thread loads only the 4 bone transforms and stores its vertex."""
    i, first, last = frame_tile(wp.tid() + start, bone_ids.shape[0], frames_per_thread, matrices.shape[0])
    n = bone_ids.shape[0]
    shared_rest = rest.shape[0] == n
    b, w = four_influences(bone_ids, weights, i)
    v = rest[i]
    for frame in range(first, last):
        if not shared_rest:
            v = rest[frame * n + i]
        blended = (
            w[0] * matrices[frame, b[0]]
            + w[1] * matrices[frame, b[1]]
            + w[2] * matrices[frame, b[2]]
            + w[3] * matrices[frame, b[3]]
        )
        offset = (
            w[0] * translations[frame, b[0]]
            + w[1] * translations[frame, b[1]]
            + w[2] * translations[frame, b[2]]
            + w[3] * translations[frame, b[3]]
        )
        posed[frame * n + i] = blended * v + offset


@wp.kernel
def skin_dqs_tiled(
    rest: wp.array(dtype=wp.vec3),  # (n,) or (L*n,)
    bone_ids: wp.array2d(dtype=wp.int32),  # (n, k)
    weights: wp.array2d(dtype=wp.float32),  # (n, k)
    dual_real: wp.array2d(dtype=wp.quat),  # (L, K)
    dual_dual: wp.array2d(dtype=wp.quat),  # (L, K)
    hemisphere_check: int,
    frames_per_thread: int,  # T, as for skin_lbs_tiled
    start: int,
    posed: wp.array(dtype=wp.vec3),  # out (L*n,)
):
    """DQS over (frame tiles x vertices), as skin_lbs_tiled for LBS."""
    i, first, last = frame_tile(wp.tid() + start, bone_ids.shape[0], frames_per_thread, dual_real.shape[0])
    n = bone_ids.shape[0]
    shared_rest = rest.shape[0] == n
    v = rest[i]
    for frame in range(first, last):
        if not shared_rest:
            v = rest[frame * n + i]
        real, dual = blend_dual_quats(i, frame, bone_ids, weights, dual_real, dual_dual, hemisphere_check)
        posed[frame * n + i] = blended_dual_quat_transform_point(real, dual, v)


@wp.kernel
def skin_lbs_with_normals_tiled(
    rest: wp.array(dtype=wp.vec3),  # (n,) or (L*n,)
    rest_normals: wp.array(dtype=wp.vec3),  # (n,)
    bone_ids: wp.array2d(dtype=wp.int32),  # (n, k)
    weights: wp.array2d(dtype=wp.float32),  # (n, k)
    matrices: wp.array2d(dtype=wp.mat33),  # (L, K)
    translations: wp.array2d(dtype=wp.vec3),  # (L, K)
    frames_per_thread: int,  # T, as for skin_lbs_tiled
    start: int,
    posed: wp.array(dtype=wp.vec3),  # out (L*n,)
    normals: wp.array(dtype=wp.vec3),  # out (L*n,) unit normals
):
    """skin_lbs_with_normals over (frame tiles x vertices), as skin_lbs_tiled."""
    i, first, last = frame_tile(wp.tid() + start, bone_ids.shape[0], frames_per_thread, matrices.shape[0])
    n = bone_ids.shape[0]
    shared_rest = rest.shape[0] == n
    v = rest[i]
    rest_normal = rest_normals[i]
    for frame in range(first, last):
        if not shared_rest:
            v = rest[frame * n + i]
        blended, offset = blend_affine(i, frame, bone_ids, weights, matrices, translations)
        posed[frame * n + i] = blended * v + offset
        normals[frame * n + i] = wp.normalize(blended * rest_normal)
