"""Host conversions against scipy, and every kernel-side quaternion helper against a
dense reference written here, on random inputs, on every device."""

import numpy as np
import pytest
import warp as wp
from conftest import random_quaternions
from scipy.spatial.transform import Rotation

import warpskin.rotations as rot
from warpskin.kernels import quaternion as kq


def test_host_conversions_round_trip(rng):
    q = random_quaternions(rng, (5, 3))
    R = rot.quaternion_to_matrix(q)
    np.testing.assert_allclose(R, Rotation.from_quat(q.reshape(-1, 4)).as_matrix().reshape(5, 3, 3, 3), atol=1e-12)
    back = rot.matrix_to_quaternion(R)
    np.testing.assert_allclose(np.abs(np.sum(back * q, -1)), 1, atol=1e-12)
    for order in ("xyz", "ZYX", "zxz"):
        e = rot.quaternion_to_euler(q, order)
        np.testing.assert_allclose(np.abs(np.sum(rot.euler_to_quaternion(e, order) * q, -1)), 1, atol=1e-10)
    axis, angle = rot.quaternion_to_axis_angle(q)
    np.testing.assert_allclose(np.linalg.norm(axis, axis=-1), 1, atol=1e-12)
    np.testing.assert_allclose(np.abs(np.sum(rot.axis_angle_to_quaternion(axis, angle) * q, -1)), 1, atol=1e-12)
    deg = rot.axis_angle_to_quaternion(axis, np.rad2deg(angle), degrees=True)
    np.testing.assert_allclose(np.abs(np.sum(deg * q, -1)), 1, atol=1e-12)


def test_host_product_and_dual_quaternions(rng):
    a, b = random_quaternions(rng, (20,)), random_quaternions(rng, (20,))
    ref = (Rotation.from_quat(a) * Rotation.from_quat(b)).as_quat()
    np.testing.assert_allclose(np.abs(np.sum(rot.quaternion_multiply(a, b) * ref, -1)), 1, atol=1e-12)
    t = rng.normal(size=(20, 3))
    q_back, t_back = rot.from_dual_quaternion(to_dq := rot.to_dual_quaternion(a, t))
    np.testing.assert_allclose(q_back, a, atol=1e-12)
    np.testing.assert_allclose(t_back, t, atol=1e-12)
    np.testing.assert_allclose(rot.from_dual_quaternion(3.0 * to_dq)[1], t, atol=1e-12)


def test_validate_quaternions():
    with pytest.warns(UserWarning, match="15% off"):
        out = rot.validate_quaternions([[0, 0, 0, 1.15], [0, 0, 0, 1]], name="pose")
    np.testing.assert_allclose(out, [[0, 0, 0, 1], [0, 0, 0, 1]])
    with pytest.raises(ValueError, match="pose: quaternion at index 1 has zero length"):
        rot.validate_quaternions([[0, 0, 0, 1], [0, 0, 0, 0]], name="pose")
    with pytest.raises(ValueError, match=r"index \(0, 1\) contains NaN"):
        rot.validate_quaternions([[[0, 0, 0, 1], [np.nan, 0, 0, 1]]])
    with pytest.raises(ValueError, match=r"expected \(\.\.\., 4\)"):
        rot.validate_quaternions(np.zeros((2, 3)))


@wp.kernel
def _helpers_kernel(
    a: wp.array(dtype=wp.quat),
    b: wp.array(dtype=wp.quat),
    v: wp.array(dtype=wp.vec3),
    t: wp.array(dtype=wp.vec3),
    s: wp.array(dtype=float),
    product: wp.array(dtype=wp.quat),
    rotated: wp.array(dtype=wp.vec3),
    aligned: wp.array(dtype=wp.quat),
    dq_point: wp.array(dtype=wp.vec3),
    dq_translation: wp.array(dtype=wp.vec3),
    composed: wp.array(dtype=wp.vec3),
    normalized: wp.array(dtype=wp.vec3),
    slerped: wp.array(dtype=wp.quat),
    blended: wp.array(dtype=wp.vec3),
):
    i = wp.tid()
    product[i] = kq.quat_product(a[i], b[i])
    rotated[i] = kq.rotate_point(a[i], v[i])
    aligned[i] = kq.align_hemisphere(b[i], a[i])
    d = kq.dual_from_rotation_translation(a[i], t[i])
    dq_point[i] = kq.dual_quat_transform_point(a[i], d, v[i])
    dq_translation[i] = kq.dual_quat_translation(a[i], d)
    # (a, t) after (b, -t): compose two rigid motions
    d2 = kq.dual_from_rotation_translation(b[i], -t[i])
    r3, d3 = kq.dual_quat_product(a[i], d, b[i], d2)
    composed[i] = kq.dual_quat_transform_point(r3, d3, v[i])
    # a scaled and perturbed dual quaternion normalizes back to the rigid motion
    rn, dn = kq.dual_quat_normalize(a[i] * 2.5, d * 2.5 + a[i] * 0.3)
    normalized[i] = kq.dual_quat_transform_point(rn, dn, v[i])
    # the skinning kernel's fused normalize-and-apply, on the same input
    blended[i] = kq.blended_dual_quat_transform_point(a[i] * 2.5, d * 2.5 + a[i] * 0.3, v[i])
    slerped[i] = kq.slerp_shortest(a[i], b[i], s[i])


def test_kernel_helpers_against_scipy(device, rng):
    N = 257
    a, b = random_quaternions(rng, (N,)), random_quaternions(rng, (N,))
    v, t = rng.normal(size=(N, 3)), rng.normal(size=(N, 3))
    s = rng.uniform(size=N)
    arrays = [
        wp.array(x.astype(np.float32), dtype=dt, device=device)
        for x, dt in ((a, wp.quat), (b, wp.quat), (v, wp.vec3), (t, wp.vec3), (s, float))
    ]
    outs = [
        wp.empty(N, dtype=dt, device=device)
        for dt in (wp.quat, wp.vec3, wp.quat, wp.vec3, wp.vec3, wp.vec3, wp.vec3, wp.quat, wp.vec3)
    ]
    wp.launch(_helpers_kernel, N, inputs=arrays, outputs=outs, device=device)
    product, rotated, aligned, dq_point, dq_t, composed, normalized, slerped, blended = (
        o.numpy().astype(np.float64) for o in outs
    )
    Ra, Rb = Rotation.from_quat(a), Rotation.from_quat(b)
    ref_product = (Ra * Rb).as_quat()
    np.testing.assert_allclose(np.abs(np.sum(product * ref_product, -1)), 1, atol=1e-5)
    np.testing.assert_allclose(rotated, Ra.apply(v), atol=1e-5)
    np.testing.assert_allclose(aligned, np.where(np.sum(a * b, -1, keepdims=True) < 0, -b, b), atol=1e-6)
    np.testing.assert_allclose(dq_point, Ra.apply(v) + t, atol=1e-5)
    np.testing.assert_allclose(dq_t, t, atol=1e-5)
    np.testing.assert_allclose(composed, Ra.apply(Rb.apply(v) - t) + t, atol=1e-4)
    np.testing.assert_allclose(normalized, Ra.apply(v) + t, atol=1e-4)
    np.testing.assert_allclose(blended, Ra.apply(v) + t, atol=1e-4)
    # SLERP: scipy's Slerp between a and the hemisphere-aligned b
    b_short = np.where(np.sum(a * b, -1, keepdims=True) < 0, -b, b)
    ref = np.array(
        [
            (
                Rotation.from_quat(a[i])
                * Rotation.from_rotvec(
                    s[i] * (Rotation.from_quat(a[i]).inv() * Rotation.from_quat(b_short[i])).as_rotvec()
                )
            ).as_quat()
            for i in range(N)
        ]
    )
    np.testing.assert_allclose(np.abs(np.sum(slerped * ref, -1)), 1, atol=1e-5)
    # and the kernel's result stays in a's hemisphere (short arc, no sign jump)
    assert np.all(np.sum(slerped * a, -1) > -1e-6)


def test_only_deviations_that_matter_warn():
    import warnings

    from warpskin.rotations import validate_quaternions

    q = np.array([[0.0, 0.0, 0.0, 1.0 + 1e-6]])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        validate_quaternions(q)  # float32 noise: silent
    with pytest.warns(UserWarning, match="not unit length"):
        validate_quaternions(np.array([[0.0, 0.0, 0.0, 1.001]]))
