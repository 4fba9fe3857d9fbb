"""Context-aware deformation kernels (Weber et al. 2007; docs/math.md, section 7).

Per vertex: unpose each example through the inverse of its LBS transform, and
deform with the pose-space blend of the displacements (Eq. 7). Per face: blend
the examples' deformation gradients, linearly (Eq. 9) or as polar factors
(Eq. 10), after the per-face rotation. Layouts follow kernels/skinning.py:
1-D over ``items * frames`` with a trailing ``start``.

Bytes per vertex and frame for ``deform_vertices`` (k influences, J examples,
float32): rest 12, ids and weights 8k, displacements 12 J, output 12.
"""

import warp as wp

from .indexing import frame_tile, split_index
from .skinning import blend_affine


@wp.kernel
def unpose_vertices(
    rest: wp.array(dtype=wp.vec3),  # (n,) v0
    example_points: wp.array2d(dtype=wp.vec3),  # (J, n) v_j
    bone_ids: wp.array2d(dtype=wp.int32),  # (n, k)
    weights: wp.array2d(dtype=wp.float32),  # (n, k)
    matrices: wp.array2d(dtype=wp.mat33),  # (J, K) global rotations of the example poses
    translations: wp.array2d(dtype=wp.vec3),  # (J, K)
    start: int,
    displacements: wp.array2d(dtype=wp.vec3),  # out (J, n) d_j = T(P_j)^-1 v_j - v0
    determinants: wp.array2d(dtype=wp.float32),  # out (J, n) det of the blended linear part
):
    """Unpose vertex i of example j through the inverse of its blended 3x4."""
    index = wp.tid() + start
    n = rest.shape[0]
    j, i = split_index(index, n)
    blended, offset = blend_affine(i, j, bone_ids, weights, matrices, translations)
    det = wp.determinant(blended)
    determinants[j, i] = det
    d = wp.vec3(0.0)
    if det != 0.0:
        d = wp.inverse(blended) * (example_points[j, i] - offset) - rest[i]
    displacements[j, i] = d


@wp.func
def corrected_rest(
    v0: wp.vec3,
    i: int,
    frame: int,
    displacements: wp.array2d(dtype=wp.vec3),
    pose_weights: wp.array2d(dtype=wp.float32),
):
    """v0_i + sum_j a_j(P) d_ji: the rest point with the pose-space blend of the corrections."""
    corrected = v0
    for j in range(displacements.shape[0]):
        corrected = corrected + pose_weights[frame, j] * displacements[j, i]
    return corrected


@wp.kernel
def deform_vertices(
    rest: wp.array(dtype=wp.vec3),  # (n,)
    bone_ids: wp.array2d(dtype=wp.int32),  # (n, k)
    weights: wp.array2d(dtype=wp.float32),  # (n, k)
    matrices: wp.array2d(dtype=wp.mat33),  # (L, K)
    translations: wp.array2d(dtype=wp.vec3),  # (L, K)
    displacements: wp.array2d(dtype=wp.vec3),  # (J, n)
    pose_weights: wp.array2d(dtype=wp.float32),  # (L, J) a_j(P) per frame
    start: int,
    posed: wp.array(dtype=wp.vec3),  # out (L*n,)
):
    """v_i = T(P, w(i)) (v0_i + sum_j a_j(P) d_ji)   (Eq. 7)."""
    index = wp.tid() + start
    n = rest.shape[0]
    frame, i = split_index(index, n)
    blended, offset = blend_affine(i, frame, bone_ids, weights, matrices, translations)
    posed[index] = blended * corrected_rest(rest[i], i, frame, displacements, pose_weights) + offset


@wp.kernel
def deform_vertices_tiled(
    rest: wp.array(dtype=wp.vec3),  # (n,)
    bone_ids: wp.array2d(dtype=wp.int32),  # (n, k)
    weights: wp.array2d(dtype=wp.float32),  # (n, k)
    matrices: wp.array2d(dtype=wp.mat33),  # (L, K)
    translations: wp.array2d(dtype=wp.vec3),  # (L, K)
    displacements: wp.array2d(dtype=wp.vec3),  # (J, n)
    pose_weights: wp.array2d(dtype=wp.float32),  # (L, J)
    frames_per_thread: int,  # T: each thread deforms one vertex in T consecutive frames
    start: int,
    posed: wp.array(dtype=wp.vec3),  # out (L*n,)
):
    """deform_vertices over (frame tiles x vertices), as skin_lbs_tiled: the rest point
    is read once per tile, the vertex's J displacements stay in cache across its T frames."""
    n = rest.shape[0]
    i, first, last = frame_tile(wp.tid() + start, n, frames_per_thread, matrices.shape[0])
    v0 = rest[i]
    for frame in range(first, last):
        blended, offset = blend_affine(i, frame, bone_ids, weights, matrices, translations)
        posed[frame * n + i] = blended * corrected_rest(v0, i, frame, displacements, pose_weights) + offset


@wp.func
def rotation_from_vector(v: wp.vec3):
    """exp of a rotation vector (angle * axis) as a unit quaternion."""
    angle = wp.length(v)
    if angle < 1.0e-8:
        return wp.normalize(wp.quat(0.5 * v[0], 0.5 * v[1], 0.5 * v[2], 1.0))
    s = wp.sin(0.5 * angle) / angle
    return wp.quat(s * v[0], s * v[1], s * v[2], wp.cos(0.5 * angle))


@wp.kernel
def blend_face_gradients(
    face_rotations: wp.array(dtype=wp.quat),  # (L*m,) R_f(P)
    pose_weights: wp.array2d(dtype=wp.float32),  # (L, J)
    gradients: wp.array2d(dtype=wp.mat33),  # (J, m) T_jf
    start: int,
    face_matrices: wp.array(dtype=wp.mat33),  # out (L*m,) R_f sum_j a_j T_jf
):
    """R'_f = R_f sum_j a_j(P) T_jf   (Eq. 9)."""
    index = wp.tid() + start
    m = gradients.shape[1]
    frame, f = split_index(index, m)
    blended = wp.mat33(0.0)
    for j in range(gradients.shape[0]):
        blended = blended + pose_weights[frame, j] * gradients[j, f]
    face_matrices[index] = wp.quat_to_matrix(face_rotations[index]) * blended


@wp.kernel
def blend_face_polar(
    face_rotations: wp.array(dtype=wp.quat),  # (L*m,) R_f(P)
    pose_weights: wp.array2d(dtype=wp.float32),  # (L, J)
    rotation_vectors: wp.array2d(dtype=wp.vec3),  # (J, m) log of Q_jf, angle <= pi
    stretches: wp.array2d(dtype=wp.mat33),  # (J, m) S_jf (symmetric)
    start: int,
    face_matrices: wp.array(dtype=wp.mat33),  # out (L*m,) R_f Q(P) S(P)
):
    """R'_f = R_f exp(sum_j a_j log Q_jf) (sum_j a_j S_jf)   (Eq. 10)."""
    index = wp.tid() + start
    m = stretches.shape[1]
    frame, f = split_index(index, m)
    log_q = wp.vec3(0.0)
    stretch = wp.mat33(0.0)
    for j in range(stretches.shape[0]):
        a = pose_weights[frame, j]
        log_q = log_q + a * rotation_vectors[j, f]
        stretch = stretch + a * stretches[j, f]
    q = rotation_from_vector(log_q)
    face_matrices[index] = wp.quat_to_matrix(face_rotations[index]) * (wp.quat_to_matrix(q) * stretch)
