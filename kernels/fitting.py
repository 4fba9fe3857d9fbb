"""Fitting kernels: forward kinematics with pose increments, skinning residuals that
Warp differentiates (wp.Tape), the Gauss-Newton matrix of LBS and DQS in closed form
(warpskin/fitting.py), and the per-vertex Gram matrices of the weight solve
(warpskin/decomposition.py).

The fit's unknowns per frame are a world-frame rotation increment w_j (3) per bone
and the root translation tau (3). The increment rotates bone j's subtree about its
posed head c_j: G_j <- exp(w_j) G_p L_j (docs/math.md, section 2, with the
increment applied first). At w = 0 a point p = R_b v + t_b of a descendant b of j
moves by w_j x (p - c_j), so the LBS Jacobian of vertex i has the 3x3 blocks

    dv_i / dw_j = -[s_ij]x,   s_ij = sum over influences b of i below j of w_ib (p_ib - c_j),
    dv_i / dtau = I.

DQS has blocks of its own (dqs_jacobian_blocks, by the chain rule through the
blend's normalization); J^T J and J^T r are summed from the blocks.

The taped kernels (compose_level, residual_*) are 2-D launches without the chunking
``start`` of kernels/skinning.py: their adjoints add into per-bone gradients, which
must not race across CPU threads. The Jacobian kernels are 1-D over frames x vertices
with ``start``, chunked on whole frames.
"""

import warp as wp

from .indexing import split_index
from .kinematics import compose_bone
from .quaternion import blended_dual_quat_transform_point, dual_from_rotation_translation

#: Most influences per vertex the differentiable kernels take. The loop over them has
#: this constant trip count so that Warp unrolls it: the adjoint of a dynamic loop that
#: accumulates a sum is not generated correctly.
MAX_FIT_INFLUENCES = wp.constant(8)


@wp.func
def rotation_exp(w: wp.vec3):
    """Unit quaternion of the rotation vector w (angle |w| about w / |w|), smooth at 0."""
    t2 = wp.dot(w, w)
    s = 0.5 - t2 / 48.0  # sin(t/2)/t and cos(t/2) by their series near t = 0
    c = 1.0 - t2 / 8.0
    if t2 > 1.0e-6:
        t = wp.sqrt(t2)
        s = wp.sin(0.5 * t) / t
        c = wp.cos(0.5 * t)
    return wp.quat(w[0] * s, w[1] * s, w[2] * s, c)


@wp.kernel
def compose_level(
    level: wp.array(dtype=wp.int32),  # (m,) bones of one depth
    local: wp.array2d(dtype=wp.quat),  # (L, K) rotation about each head, relative to the parent
    increments: wp.array2d(dtype=wp.vec3),  # (L, K) world-frame rotation vectors w_j
    root_offsets: wp.array(dtype=wp.vec3),  # (L,) tau, added to every root
    heads: wp.array(dtype=wp.vec3),  # (K,) rest heads
    parents: wp.array(dtype=wp.int32),  # (K,) parent id, -1 for roots
    rotations: wp.array2d(dtype=wp.quat),  # in/out (L, K) global rotations (parents' rows already set)
    translations: wp.array2d(dtype=wp.vec3),  # in/out (L, K) global translations
):
    """FK for the bones of one depth, one thread per (frame, bone) (kernels.kinematics.compose_bone).
    Launched level by level (roots first), so each launch reads what the last wrote
    and Warp's adjoints stay exact."""
    frame, j = wp.tid()
    k = level[j]
    p = parents[k]
    parent_q = wp.quat_identity()
    parent_t = root_offsets[frame]
    if p >= 0:
        parent_q = rotations[frame, p]
        parent_t = translations[frame, p]
    q, t = compose_bone(parent_q, parent_t, rotation_exp(increments[frame, k]), wp.normalize(local[frame, k]), heads[k])
    rotations[frame, k] = q
    translations[frame, k] = t


@wp.kernel(enable_backward=False)
def compose_frames(
    order: wp.array(dtype=wp.int32),  # (K,) bone ids, every parent before its children
    local: wp.array2d(dtype=wp.quat),  # (L, K)
    increments: wp.array2d(dtype=wp.vec3),  # (L, K)
    root_offsets: wp.array(dtype=wp.vec3),  # (L,)
    heads: wp.array(dtype=wp.vec3),  # (K,)
    parents: wp.array(dtype=wp.int32),  # (K,)
    rotations: wp.array2d(dtype=wp.quat),  # out (L, K)
    translations: wp.array2d(dtype=wp.vec3),  # out (L, K)
):
    """The FK of compose_level for all bones in one launch, one thread per frame
    walking the bones parents first (kernels.kinematics.compose_bone); no adjoint (the taped pass
    uses compose_level)."""
    frame = wp.tid()
    for j in range(order.shape[0]):
        k = order[j]
        p = parents[k]
        head = heads[k]
        parent_q = wp.quat_identity()
        parent_t = root_offsets[frame]
        if p >= 0:
            parent_q = rotations[frame, p]
            parent_t = translations[frame, p]
        q, t = compose_bone(parent_q, parent_t, rotation_exp(increments[frame, k]), wp.normalize(local[frame, k]), head)
        rotations[frame, k] = q
        translations[frame, k] = t


@wp.kernel(enable_backward=False)
def relative_rotations(
    rotations: wp.array2d(dtype=wp.quat),  # (L, K) global rotations
    parents: wp.array(dtype=wp.int32),  # (K,)
    local: wp.array2d(dtype=wp.quat),  # out (L, K) rotation relative to the parent
):
    """L_k = conj(R_p) R_k (L_k = R_k for a root), renormalized."""
    frame, k = wp.tid()
    p = parents[k]
    q = rotations[frame, k]
    if p >= 0:
        q = wp.quat_inverse(rotations[frame, p]) * q
    local[frame, k] = wp.normalize(q)


@wp.kernel
def residual_lbs(
    rest: wp.array(dtype=wp.vec3),  # (n,)
    bone_ids: wp.array2d(dtype=wp.int32),  # (n, k), k <= MAX_FIT_INFLUENCES
    weights: wp.array2d(dtype=wp.float32),  # (n, k)
    rotations: wp.array2d(dtype=wp.quat),  # (L, K) global rotations
    translations: wp.array2d(dtype=wp.vec3),  # (L, K)
    targets: wp.array2d(dtype=wp.vec3),  # (L, n)
    residuals: wp.array2d(dtype=wp.vec3),  # out (L, n) LBS vertex minus target
):
    """r = sum_j w_j (R_j v0 + t_j) - target, one thread per (frame, vertex)."""
    frame, i = wp.tid()
    v0 = rest[i]
    v = wp.vec3(0.0)
    for j in range(MAX_FIT_INFLUENCES):
        if j < bone_ids.shape[1]:
            b = bone_ids[i, j]
            v = v + weights[i, j] * (wp.quat_rotate(rotations[frame, b], v0) + translations[frame, b])
    residuals[frame, i] = v - targets[frame, i]


@wp.kernel
def residual_dqs(
    rest: wp.array(dtype=wp.vec3),  # (n,)
    bone_ids: wp.array2d(dtype=wp.int32),  # (n, k), heaviest first
    weights: wp.array2d(dtype=wp.float32),  # (n, k)
    rotations: wp.array2d(dtype=wp.quat),  # (L, K) global rotations
    translations: wp.array2d(dtype=wp.vec3),  # (L, K)
    targets: wp.array2d(dtype=wp.vec3),  # (L, n)
    residuals: wp.array2d(dtype=wp.vec3),  # out (L, n) DQS vertex minus target
):
    """DQS with the hemisphere check (pivot: column 0), minus the target."""
    frame, i = wp.tid()
    pivot = rotations[frame, bone_ids[i, 0]]
    real = wp.quat(0.0, 0.0, 0.0, 0.0)
    dual = wp.quat(0.0, 0.0, 0.0, 0.0)
    for j in range(MAX_FIT_INFLUENCES):
        if j < bone_ids.shape[1]:
            b = bone_ids[i, j]
            r = rotations[frame, b]
            s = weights[i, j] * wp.sign(wp.dot(r, pivot))
            real = real + s * r
            dual = dual + s * dual_from_rotation_translation(r, translations[frame, b])
    residuals[frame, i] = blended_dual_quat_transform_point(real, dual, rest[i]) - targets[frame, i]


@wp.kernel(enable_backward=False)
def sum_squares(
    residuals: wp.array2d(dtype=wp.vec3),  # (L, n)
    totals: wp.array(dtype=wp.float32),  # in/out (L,) zeroed: 1/2 sum_i |r_i|^2 per frame
):
    """Per-frame objective 1/2 |r|^2 (one thread per (frame, vertex), atomic adds)."""
    frame, i = wp.tid()
    r = residuals[frame, i]
    wp.atomic_add(totals, frame, 0.5 * wp.dot(r, r))


@wp.kernel(enable_backward=False)
def lbs_jacobian_blocks(
    rest: wp.array(dtype=wp.vec3),  # (n,)
    bone_ids: wp.array2d(dtype=wp.int32),  # (n, k)
    weights: wp.array2d(dtype=wp.float32),  # (n, k)
    chains: wp.array2d(dtype=wp.int32),  # (n, A) bones above any influence of the vertex (-1 pads)
    below: wp.array2d(dtype=wp.int32),  # (K, K) 1 where bone b is bone j or lies below it ([j, b])
    heads: wp.array(dtype=wp.vec3),  # (K,) rest heads
    rotations: wp.array2d(dtype=wp.quat),  # (L, K) global rotations
    translations: wp.array2d(dtype=wp.vec3),  # (L, K)
    start: int,
    blocks: wp.array3d(dtype=wp.mat33),  # out (L, n, A) dv_i / dw_j per chain slot
):
    """J_ij = -[s_ij]x, s_ij = sum over influences b below j of w_ib (R_b v0 + t_b - c_j),
    c_j bone j's posed head."""
    frame, i = split_index(wp.tid() + start, rest.shape[0])
    v0 = rest[i]
    for a in range(chains.shape[1]):
        j = chains[i, a]
        s = wp.vec3(0.0)
        if j >= 0:
            head = wp.quat_rotate(rotations[frame, j], heads[j]) + translations[frame, j]
            for m in range(bone_ids.shape[1]):
                b = bone_ids[i, m]
                if below[j, b] != 0:
                    p = wp.quat_rotate(rotations[frame, b], v0) + translations[frame, b]
                    s = s + weights[i, m] * (p - head)
        blocks[frame, i, a] = -skew(s)


@wp.func
def blended_point_derivative(r: wp.quat, d: wp.quat, dr: wp.quat, dd: wp.quat, v: wp.vec3):
    """Directional derivative of blended_dual_quat_transform_point(r, d, v) along (dr, dd)."""
    u = wp.vec3(r[0], r[1], r[2])
    dv = wp.vec3(d[0], d[1], d[2])
    w = r[3]
    du = wp.vec3(dr[0], dr[1], dr[2])
    ddv = wp.vec3(dd[0], dd[1], dd[2])
    dw = dr[3]
    n2 = wp.dot(u, u) + w * w
    twice = (wp.dot(u, v) - d[3]) * u + w * dv + wp.cross(u, w * v + dv)
    numerator = (w * w - wp.dot(u, u)) * v + 2.0 * twice
    d_twice = (
        (wp.dot(du, v) - dd[3]) * u
        + (wp.dot(u, v) - d[3]) * du
        + dw * dv
        + w * ddv
        + wp.cross(du, w * v + dv)
        + wp.cross(u, dw * v + ddv)
    )
    d_numerator = (2.0 * w * dw - 2.0 * wp.dot(u, du)) * v + 2.0 * d_twice
    d_n2 = 2.0 * wp.dot(u, du) + 2.0 * w * dw
    return d_numerator / n2 - numerator * (d_n2 / (n2 * n2))


@wp.kernel(enable_backward=False)
def dqs_jacobian_blocks(
    rest: wp.array(dtype=wp.vec3),  # (n,)
    bone_ids: wp.array2d(dtype=wp.int32),  # (n, k), heaviest first
    weights: wp.array2d(dtype=wp.float32),  # (n, k)
    chains: wp.array2d(dtype=wp.int32),  # (n, A)
    below: wp.array2d(dtype=wp.int32),  # (K, K)
    heads: wp.array(dtype=wp.vec3),  # (K,)
    rotations: wp.array2d(dtype=wp.quat),  # (L, K)
    translations: wp.array2d(dtype=wp.vec3),  # (L, K)
    start: int,
    blocks: wp.array3d(dtype=wp.mat33),  # out (L, n, A) dv_i / dw_j per chain slot
):
    """Exact DQS blocks: turning bone j's subtree by w about c_j moves each of its dual
    quaternions by (1/2 w q, 1/2 (w q_d + (c_j x w) q)) (pure quaternions w, c_j x w), so
    the blend moves by the same map of its partial sum over the bones below j; the
    normalized blend's point follows by the chain rule (blended_point_derivative)."""
    frame, i = split_index(wp.tid() + start, rest.shape[0])
    v0 = rest[i]
    pivot = rotations[frame, bone_ids[i, 0]]
    real = wp.quat(0.0, 0.0, 0.0, 0.0)
    dual = wp.quat(0.0, 0.0, 0.0, 0.0)
    for m in range(bone_ids.shape[1]):
        b = bone_ids[i, m]
        r = rotations[frame, b]
        s = weights[i, m] * wp.sign(wp.dot(r, pivot))
        real = real + s * r
        dual = dual + s * dual_from_rotation_translation(r, translations[frame, b])
    for a in range(chains.shape[1]):
        j = chains[i, a]
        block = wp.mat33(0.0)
        if j >= 0:
            head = wp.quat_rotate(rotations[frame, j], heads[j]) + translations[frame, j]
            part_real = wp.quat(0.0, 0.0, 0.0, 0.0)
            part_dual = wp.quat(0.0, 0.0, 0.0, 0.0)
            for m in range(bone_ids.shape[1]):
                b = bone_ids[i, m]
                if below[j, b] != 0:
                    r = rotations[frame, b]
                    s = weights[i, m] * wp.sign(wp.dot(r, pivot))
                    part_real = part_real + s * r
                    part_dual = part_dual + s * dual_from_rotation_translation(r, translations[frame, b])
            for c in range(3):
                axis = wp.vec3(0.0)
                axis[c] = 1.0
                lever = wp.cross(head, axis)
                w_q = wp.quat(axis[0], axis[1], axis[2], 0.0)
                lever_q = wp.quat(lever[0], lever[1], lever[2], 0.0)
                dr = 0.5 * (w_q * part_real)
                dd = 0.5 * (w_q * part_dual + lever_q * part_real)
                column = blended_point_derivative(real, dual, dr, dd, v0)
                for row in range(3):
                    block[row, c] = column[row]
        blocks[frame, i, a] = block


@wp.func
def add_block(h: wp.array3d(dtype=wp.float32), frame: int, row: int, col: int, m: wp.mat33):
    for r in range(3):
        for c in range(3):
            wp.atomic_add(h, frame, row + r, col + c, m[r, c])


@wp.func
def skew(s: wp.vec3):
    """[s]x, the matrix of x -> s cross x."""
    return wp.mat33(0.0, -s[2], s[1], s[2], 0.0, -s[0], -s[1], s[0], 0.0)


@wp.kernel(enable_backward=False)
def accumulate_normal_equations(
    chains: wp.array2d(dtype=wp.int32),  # (n, A)
    blocks: wp.array3d(dtype=wp.mat33),  # (L, n, A) J_ij
    residuals: wp.array2d(dtype=wp.vec3),  # (L, n)
    start: int,
    hessian: wp.array3d(dtype=wp.float32),  # in/out (L, 3K+3, 3K+3) zeroed: J^T J
    gradient: wp.array2d(dtype=wp.float32),  # in/out (L, 3K+3) zeroed: J^T r
):
    """Add vertex i's J_i^T J_i and J_i^T r_i, J_i = [J_i1 ... J_iK | I] (dv_i / dtau = I:
    moving every root moves every vertex). Unknowns: 3 per bone (rows 3j..3j+2), then the
    root translation (rows 3K..3K+2). Only the blocks on and above the block diagonal are
    added (chains ascend, so slot a <= b means bone ja <= jb); the caller mirrors them.
    Launch aligned to whole frames: the adds into one frame's sums must not race."""
    frame, i = split_index(wp.tid() + start, residuals.shape[1])
    root = hessian.shape[1] - 3
    r = residuals[frame, i]
    add_block(hessian, frame, root, root, wp.identity(n=3, dtype=float))
    for c in range(3):
        wp.atomic_add(gradient, frame, root + c, r[c])
    for a in range(chains.shape[1]):
        ja = chains[i, a]
        if ja >= 0:
            block_t = wp.transpose(blocks[frame, i, a])
            ga = block_t * r
            for c in range(3):
                wp.atomic_add(gradient, frame, 3 * ja + c, ga[c])
            add_block(hessian, frame, 3 * ja, root, block_t)
            for b in range(a, chains.shape[1]):
                jb = chains[i, b]
                if jb >= 0:
                    add_block(hessian, frame, 3 * ja, 3 * jb, block_t * blocks[frame, i, b])


@wp.kernel(enable_backward=False)
def accumulate_weight_systems(
    rest: wp.array(dtype=wp.vec3),  # (n,)
    candidates: wp.array2d(dtype=wp.int32),  # (n, C) bones each vertex's weights may use
    rotations: wp.array2d(dtype=wp.quat),  # (L, K) global rotations
    translations: wp.array2d(dtype=wp.vec3),  # (L, K)
    targets: wp.array2d(dtype=wp.vec3),  # (L, n)
    start: int,
    offsets: wp.array2d(dtype=wp.vec3),  # scratch (n, C): this frame's R_c v0 + t_c - target
    gram: wp.array3d(dtype=wp.float32),  # out (n, C, C) sum over frames of q_a . q_b
):
    """Per vertex, the Gram matrix of q_lc = R_c v0 + t_c - target_l over all frames l:
    with weights summing to 1, the LBS error of frame l is sum_c w_c q_lc, so
    sum_l |error_l|^2 = w^T G w (the weight solve's quadratic form). One thread per
    vertex, looping over the frames; the scratch row is the thread's own."""
    i = wp.tid() + start
    v0 = rest[i]
    C = candidates.shape[1]
    for a in range(C):
        for b in range(C):
            gram[i, a, b] = 0.0
    for frame in range(targets.shape[0]):
        target = targets[frame, i]
        for a in range(C):
            c = candidates[i, a]
            offsets[i, a] = wp.quat_rotate(rotations[frame, c], v0) + translations[frame, c] - target
        for a in range(C):
            qa = offsets[i, a]
            for b in range(a, C):
                gram[i, a, b] = gram[i, a, b] + wp.dot(qa, offsets[i, b])
    for a in range(C):
        for b in range(a + 1, C):
            gram[i, b, a] = gram[i, a, b]
