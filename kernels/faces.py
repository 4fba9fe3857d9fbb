"""Per-face kernels: rotation averaging (Markley) and the Poisson right-hand side."""

from typing import Any

import warp as wp

from .indexing import split_index
from .quaternion import align_hemisphere, rotate_point

# Repeated squaring of the trace-normalized 4x4 matrix: after s squarings the
# second eigen-direction has shrunk by (lambda2/lambda1)^(2^s). We stop as soon
# as the normalized matrix is rank one to RANK_ONE_TOLERANCE (1 - |a|_F^2, which
# is about 2 (lambda2/lambda1)^(2^s)), so a face with one dominant bone costs no
# squaring and a near-tie gets up to MAX_SQUARINGS (2^24 powers). The Rayleigh
# quotient then lies within ~1e-7 * lambda_max of the top eigenvalue in float32
# even for near-ties (tests/test_skinning.py measures it against numpy eigh).
MAX_SQUARINGS = wp.constant(24)
RANK_ONE_TOLERANCE = wp.constant(1.0e-6)


@wp.func
def frobenius_squared(a: wp.mat44):
    total = float(0.0)
    for r in range(4):
        for c in range(4):
            total = total + a[r, c] * a[r, c]
    return total


@wp.func
def top_eigenvector(m: wp.mat44, start: wp.vec4):
    """Unit eigenvector of the largest eigenvalue of a symmetric PSD 4x4 matrix.

    Repeated squaring (a power iteration on m^(2^s), renormalized by the trace
    each time) until the matrix is rank one, applied to ``start``, then one
    Rayleigh step with m itself.
    """
    a = m
    tr = a[0, 0] + a[1, 1] + a[2, 2] + a[3, 3]
    if tr > 0.0:
        a = a * (1.0 / tr)
    s = int(0)
    while s < MAX_SQUARINGS and 1.0 - frobenius_squared(a) > RANK_ONE_TOLERANCE:
        a = wp.mul(a, a)
        tr = a[0, 0] + a[1, 1] + a[2, 2] + a[3, 3]
        if tr > 0.0:
            a = a * (1.0 / tr)
        s = s + 1
    v = wp.mul(a, start)
    if wp.length(v) < 1.0e-12:
        # start orthogonal to the top eigenspace: take the largest column of a
        best = float(-1.0)
        for c in range(4):
            col = wp.vec4(a[0, c], a[1, c], a[2, c], a[3, c])
            if wp.length(col) > best:
                best = wp.length(col)
                v = col
    v = wp.normalize(v)
    w = wp.mul(m, v)
    if wp.length(w) > 1.0e-12:
        v = wp.normalize(w)
    return v


@wp.kernel
def average_face_rotations(
    bone_ids: wp.array2d(dtype=wp.int32),  # (m, k) face influences
    weights: wp.array2d(dtype=wp.float32),  # (m, k) face weights h_k(f)
    bone_rotations: wp.array2d(dtype=wp.quat),  # (L, K) unit global rotations
    start: int,
    face_rotations: wp.array(dtype=wp.quat),  # out (L*m,)
):
    """q_f = argmax_|q|=1 q^T (sum_k h_k q_k q_k^T) q, sign-aligned to the heaviest bone."""
    index = wp.tid() + start
    m = bone_ids.shape[0]
    frame, f = split_index(index, m)
    k = bone_ids.shape[1]
    pivot_q = bone_rotations[frame, bone_ids[f, 0]]  # heaviest first
    mat = wp.mat44(0.0)
    guess = wp.quat(0.0, 0.0, 0.0, 0.0)
    for j in range(k):
        q = bone_rotations[frame, bone_ids[f, j]]
        h = weights[f, j]
        v = wp.vec4(q[0], q[1], q[2], q[3])
        mat = mat + h * wp.outer(v, v)
        guess = guess + h * align_hemisphere(q, pivot_q)
    e = top_eigenvector(mat, wp.vec4(guess[0], guess[1], guess[2], guess[3]))
    out = wp.quat(e[0], e[1], e[2], e[3])
    face_rotations[index] = align_hemisphere(out, pivot_q)


@wp.func
def transform_corner(q: wp.quat, v: wp.vec3):
    """A face's rotation applied to a corner vector."""
    return rotate_point(q, v)


@wp.func
def transform_corner(m: wp.mat33, v: wp.vec3):  # noqa: F811  (Warp overloads by argument type)
    """A face's general linear map applied to a corner vector."""
    return m * v


@wp.kernel
def gather_poisson_rhs(
    offsets: wp.array(dtype=wp.int32),  # (n+1,) CSR rows: the corners of vertex i
    corner_faces: wp.array(dtype=wp.int32),  # (3m,) face of each corner
    corner_vectors: wp.array(dtype=wp.vec3),  # (3m,) A_f sum_j (grad phi_i . grad phi_j) v0_j
    face_transforms: wp.array(dtype=Any),  # (L*m,) wp.quat rotations R_f or wp.mat33 maps M_f
    num_faces: int,
    start: int,
    rhs: wp.array(dtype=wp.vec3),  # out (L*n,) G^T A T for every frame
):
    """rhs_i = sum over faces f at i of M_f c_(f,i), i.e. the target gradients
    G_f V0 M_f^T (M_f = R_f for plain per-face skinning): a gather, so no atomics."""
    index = wp.tid() + start
    n = offsets.shape[0] - 1
    frame, i = split_index(index, n)
    acc = wp.vec3(0.0)
    for c in range(offsets[i], offsets[i + 1]):
        acc = acc + transform_corner(face_transforms[frame * num_faces + corner_faces[c]], corner_vectors[c])
    rhs[index] = acc


# both instances exist before any launch, so chunked CPU launches from several
# threads never race to build one
wp.overload(gather_poisson_rhs, {"face_transforms": wp.array(dtype=wp.quat)})
wp.overload(gather_poisson_rhs, {"face_transforms": wp.array(dtype=wp.mat33)})


@wp.kernel
def scale_face_rotations(
    face_rotations: wp.array(dtype=wp.quat),  # (L*m,) averaged rotations R_f
    bone_ids: wp.array2d(dtype=wp.int32),  # (m, k) face influences
    weights: wp.array2d(dtype=wp.float32),  # (m, k) face weights h_k(f)
    scale_linear: wp.array2d(dtype=wp.mat33),  # (L, K) scale/shear part S_k of each bone
    start: int,
    face_maps: wp.array(dtype=wp.mat33),  # out (L*m,) R_f (sum_k h_k(f) S_k)
):
    """Per-face linear maps for bones that scale: the averaged rotation after the
    linearly blended scale parts (as DQS blends them)."""
    index = wp.tid() + start
    m = bone_ids.shape[0]
    frame, f = split_index(index, m)
    blended = wp.mat33(0.0)
    for j in range(bone_ids.shape[1]):
        blended = blended + weights[f, j] * scale_linear[frame, bone_ids[f, j]]
    face_maps[index] = wp.quat_to_matrix(face_rotations[index]) * blended


@wp.kernel
def pack_free_rhs(
    rhs: wp.array(dtype=wp.vec3),  # (L*n,) G^T A T of every frame
    fixed: wp.array(dtype=wp.vec3),  # (L*c,) positions of the constrained vertices
    free: wp.array(dtype=wp.int32),  # (f,) free vertex ids
    coupling_offsets: wp.array(dtype=wp.int32),  # (f+1,) CSR rows of K_fc (free x constrained)
    coupling_columns: wp.array(dtype=wp.int32),  # (nnz,) constrained column of each entry
    coupling_values: wp.array(dtype=wp.float64),  # (nnz,)
    num_vertices: int,  # n
    num_constrained: int,  # c
    first_frame: int,  # frame of column block 0
    start: int,
    packed: wp.array2d(dtype=wp.float64),  # out (f, 3 Lc): frame ll's x, y, z in columns 3 ll .. 3 ll + 2
):
    """Right-hand side of the free rows, rhs_free - K_fc fixed, frames and coordinates
    side by side as the columns of one matrix (what the Cholesky solve takes)."""
    index = wp.tid() + start
    f = free.shape[0]
    ll, r = split_index(index, f)
    frame = first_frame + ll
    b = rhs[frame * num_vertices + free[r]]
    x = wp.float64(b[0])
    y = wp.float64(b[1])
    z = wp.float64(b[2])
    for e in range(coupling_offsets[r], coupling_offsets[r + 1]):
        p = fixed[frame * num_constrained + coupling_columns[e]]
        v = coupling_values[e]
        x = x - v * wp.float64(p[0])
        y = y - v * wp.float64(p[1])
        z = z - v * wp.float64(p[2])
    packed[r, 3 * ll] = x
    packed[r, 3 * ll + 1] = y
    packed[r, 3 * ll + 2] = z


@wp.kernel
def unpack_free_solution(
    solution: wp.array2d(dtype=wp.float64),  # (f, 3 Lc) as packed by pack_free_rhs
    free: wp.array(dtype=wp.int32),  # (f,)
    num_vertices: int,
    first_frame: int,
    start: int,
    positions: wp.array(dtype=wp.vec3),  # out (L*n,) the free rows of frames first_frame ...
):
    index = wp.tid() + start
    f = free.shape[0]
    ll, r = split_index(index, f)
    positions[(first_frame + ll) * num_vertices + free[r]] = wp.vec3(
        float(solution[r, 3 * ll]), float(solution[r, 3 * ll + 1]), float(solution[r, 3 * ll + 2])
    )


@wp.kernel
def add_screening(
    targets: wp.array(dtype=wp.vec3),  # (L*n,) positions each vertex is pulled toward
    weights: wp.array(dtype=wp.float32),  # (n,) lambda_i (0 at the constrained vertices)
    start: int,
    rhs: wp.array(dtype=wp.vec3),  # in/out (L*n,): G^T A T + lambda_i target_i
):
    """The screening term of the right-hand side, (K + Lambda) x = G^T A T + Lambda p."""
    index = wp.tid() + start
    frame, i = split_index(index, weights.shape[0])
    rhs[index] = rhs[index] + weights[i] * targets[index]


@wp.kernel
def place_constrained(
    fixed: wp.array(dtype=wp.vec3),  # (L*c,)
    constrained: wp.array(dtype=wp.int32),  # (c,)
    num_vertices: int,
    start: int,
    positions: wp.array(dtype=wp.vec3),  # out (L*n,)
):
    index = wp.tid() + start
    c = constrained.shape[0]
    frame, j = split_index(index, c)
    positions[frame * num_vertices + constrained[j]] = fixed[index]


@wp.func
def anchor_position(
    linear: wp.array(dtype=wp.mat33),
    translations: wp.array(dtype=wp.vec3),
    bones: wp.array(dtype=wp.int32),
    frame: int,
    j: int,
    num_bones: int,
    point: wp.vec3,
):
    b = frame * num_bones + bones[j]
    return linear[b] * point + translations[b]


@wp.kernel
def place_anchors(
    linear: wp.array(dtype=wp.mat33),  # (L*K,) each bone's linear part per frame
    translations: wp.array(dtype=wp.vec3),  # (L*K,)
    rest: wp.array(dtype=wp.vec3),  # (c,) the anchors' rest positions
    bones: wp.array(dtype=wp.int32),  # (c,) the bone that places each anchor
    num_bones: int,
    start: int,
    fixed: wp.array(dtype=wp.vec3),  # out (L*c,) A_b v0 + t_b
):
    index = wp.tid() + start
    frame, j = split_index(index, rest.shape[0])
    fixed[index] = anchor_position(linear, translations, bones, frame, j, num_bones, rest[j])


@wp.kernel
def place_corrected_anchors(
    linear: wp.array(dtype=wp.mat33),  # (L*K,)
    translations: wp.array(dtype=wp.vec3),  # (L*K,)
    rest: wp.array(dtype=wp.vec3),  # (c,)
    bones: wp.array(dtype=wp.int32),  # (c,)
    anchor_vertices: wp.array(dtype=wp.int32),  # (c,) mesh vertex of each anchor
    displacements: wp.array2d(dtype=wp.vec3),  # (J, n) each example's rest-space correction
    pose_weights: wp.array2d(dtype=wp.float32),  # (L, J)
    num_bones: int,
    start: int,
    fixed: wp.array(dtype=wp.vec3),  # out (L*c,) A_b (v0 + sum_j a_j d_j) + t_b
):
    """Anchors of context-aware per-face deformation: each moves with its own
    per-vertex correction, so the examples stay reproduced there."""
    index = wp.tid() + start
    frame, j = split_index(index, rest.shape[0])
    point = rest[j]
    for e in range(displacements.shape[0]):
        point = point + pose_weights[frame, e] * displacements[e, anchor_vertices[j]]
    fixed[index] = anchor_position(linear, translations, bones, frame, j, num_bones, point)


@wp.kernel
def gather_frame_vertices(
    source: wp.array(dtype=wp.vec3),  # (L*s,) per-frame positions on s vertices
    vertex_map: wp.array(dtype=wp.int32),  # (n,) source vertex of each output vertex
    source_count: int,  # s
    start: int,
    out: wp.array(dtype=wp.vec3),  # out (L*n,)
):
    index = wp.tid() + start
    frame, i = split_index(index, vertex_map.shape[0])
    out[index] = source[frame * source_count + vertex_map[i]]
