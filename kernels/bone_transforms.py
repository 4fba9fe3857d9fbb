"""Bone transforms in the forms the skinning kernels read, made on the device: a
rigid pose's matrices and dual quaternions (:func:`convert_bone_transforms`), and an
affine pose's split into a scale part and a rigid part (:func:`split_bone_transforms`,
by :func:`polar_rotation`) for DQS of bones that scale."""

import warp as wp

from .quaternion import dual_from_rotation_translation

#: Most scaled Newton steps of the polar decomposition (converges quadratically; a
#: rigid matrix is done after the first, a scale of 1000 within about 8).
POLAR_ITERATIONS = wp.constant(12)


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
