"""Quaternion and dual-quaternion helpers (@wp.func), xyzw order.

A dual quaternion is carried as two ``wp.quat``: the real part ``r`` (the
rotation) and the dual part ``d = 1/2 t r`` (t the translation as a pure
quaternion). See docs/math.md, section 1.
"""

import warp as wp


@wp.func
def quat_product(a: wp.quat, b: wp.quat):
    """Hamilton product a b (apply b first, then a)."""
    return a * b


@wp.func
def rotate_point(q: wp.quat, v: wp.vec3):
    """q v conj(q) for a unit quaternion q."""
    return wp.quat_rotate(q, v)


@wp.func
def align_hemisphere(q: wp.quat, reference: wp.quat):
    """q or -q, whichever lies in the hemisphere of ``reference`` (q . ref >= 0)."""
    if wp.dot(q, reference) < 0.0:
        return q * -1.0  # warp 1.5 has no unary minus for quaternions
    return q


@wp.func
def dual_from_rotation_translation(r: wp.quat, t: wp.vec3):
    """Dual part of the unit dual quaternion of x -> R(r) x + t: d = 1/2 (t, 0) r."""
    return 0.5 * (wp.quat(t[0], t[1], t[2], 0.0) * r)


@wp.func
def dual_quat_product(ar: wp.quat, ad: wp.quat, br: wp.quat, bd: wp.quat):
    """(ar + eps ad)(br + eps bd) = ar br + eps (ar bd + ad br); returns (real, dual)."""
    return ar * br, ar * bd + ad * br


@wp.func
def dual_quat_normalize(r: wp.quat, d: wp.quat):
    """Nearest unit dual quaternion: divide by |r| and remove from d its part along r."""
    n2 = wp.dot(r, r)
    inv = 1.0 / wp.sqrt(n2)
    d_orth = d - (wp.dot(r, d) / n2) * r
    return r * inv, d_orth * inv


@wp.func
def dual_quat_translation(r: wp.quat, d: wp.quat):
    """Translation of a unit dual quaternion: t = 2 vec(d conj(r))
    = 2 (w_r d_v - w_d r_v + r_v x d_v), written out (no quaternion inverse)."""
    rv = wp.vec3(r[0], r[1], r[2])
    dv = wp.vec3(d[0], d[1], d[2])
    return 2.0 * (r[3] * dv - d[3] * rv + wp.cross(rv, dv))


@wp.func
def dual_quat_transform_point(r: wp.quat, d: wp.quat, v: wp.vec3):
    """Apply the unit dual quaternion (r, d) to a point: R v + t."""
    return wp.quat_rotate(r, v) + dual_quat_translation(r, d)


@wp.func
def dual_quat_transform_parts(r: wp.quat, d: wp.quat, v: wp.vec3):
    """The blended dual quaternion (r, d) applied to v before normalizing: (n2 v', n2),
    n2 = |r|^2 (blended_dual_quat_transform_point divides; a caller may take 1 / n2 its
    own way)."""
    u = wp.vec3(r[0], r[1], r[2])
    dv = wp.vec3(d[0], d[1], d[2])
    w = r[3]
    n2 = wp.dot(u, u) + w * w
    # w (u x v) + u x d_v = u x (w v + d_v): one cross product instead of two
    twice = (wp.dot(u, v) - d[3]) * u + w * dv + wp.cross(u, w * v + dv)
    return (w * w - wp.dot(u, u)) * v + 2.0 * twice, n2


@wp.func
def blended_dual_quat_transform_point(r: wp.quat, d: wp.quat, v: wp.vec3):
    """Normalize the blended dual quaternion (r, d) and apply it to v, in one step.

    With n2 = |r|^2: the rotation is (r v conj(r)) / n2 and the translation
    2 vec(d conj(r)) / n2 -- the part of d along r drops out of vec(d conj(r)),
    so no orthogonalization and no square root are needed:
    v' = ((w^2 - |u|^2) v + 2 (u . v) u + 2 w u x v + 2 (w d_v - d_w u + u x d_v)) / n2,
    u the vector part of r and w its scalar part (about 40 flops, one division).
    """
    scaled, n2 = dual_quat_transform_parts(r, d, v)
    return scaled * (1.0 / n2)


@wp.func
def slerp_shortest(q0: wp.quat, q1: wp.quat, s: float):
    """SLERP from q0 to q1 along the short arc (q1 flipped when q0 . q1 < 0).

    The angle comes from atan2(|q1 - q0|, |q1 + q0|), accurate for nearby and
    distant quaternions alike; below 1e-4 rad it falls back to normalized lerp.
    """
    b = align_hemisphere(q1, q0)
    # omega: the angle between q0 and b on the unit 3-sphere
    omega = 2.0 * wp.atan2(wp.length(b - q0), wp.length(b + q0))
    out = q0
    if omega < 1.0e-4:
        out = wp.normalize(q0 * (1.0 - s) + b * s)
    else:
        sin_omega = wp.sin(omega)
        out = q0 * (wp.sin((1.0 - s) * omega) / sin_omega) + b * (wp.sin(s * omega) / sin_omega)
    return out
