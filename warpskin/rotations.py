"""Host-side rotation conversions (through scipy's Rotation) and quaternion checks.

Quaternions are (x, y, z, w), as in the data files, Warp and scipy. Arrays may
have any leading shape: ``(..., 4)`` quaternions, ``(..., 3, 3)`` matrices,
``(..., 3)`` Euler angles or rotation vectors.
"""

from __future__ import annotations

import warnings

import numpy as np
from scipy.spatial.transform import Rotation

#: Relative deviation from unit length above which normalizing warns.
UNIT_TOLERANCE = 1e-4  # relative; float32 files carry ~1e-7, only real drift is worth a word


def validate_quaternions(quaternions, *, name: str = "quaternions") -> np.ndarray:
    """Unit-length copy of (..., 4) quaternions.

    Raises ValueError naming ``name`` and the first offending index for NaN,
    infinite or zero quaternions; warns (and normalizes) when any is off unit
    length by more than UNIT_TOLERANCE.
    """
    q = np.asarray(quaternions, dtype=np.float64)
    if q.shape[-1:] != (4,):
        raise ValueError(f"{name}: expected (..., 4) xyzw quaternions, found shape {q.shape}")
    bad = ~np.all(np.isfinite(q), axis=-1)
    if bad.any():
        raise ValueError(f"{name}: quaternion at index {_first(bad)} contains NaN or infinite values")
    norm = np.linalg.norm(q, axis=-1)
    zero = norm < 1e-12
    if zero.any():
        raise ValueError(f"{name}: quaternion at index {_first(zero)} has zero length")
    deviation = np.abs(norm - 1.0)
    if deviation.size and deviation.max() > UNIT_TOLERANCE:
        warnings.warn(
            f"{name}: {int((deviation > UNIT_TOLERANCE).sum())} quaternions are not unit length "
            f"(up to {100 * deviation.max():.2g}% off, at index {_first(deviation == deviation.max())}); normalized",
            stacklevel=2,
        )
    return q / norm[..., None]


def _first(mask: np.ndarray):
    index = tuple(int(i) for i in np.argwhere(mask)[0])
    return index[0] if len(index) == 1 else index


def _apply(quaternions, fn, trailing):
    q = np.asarray(quaternions, dtype=np.float64)
    lead = q.shape[: q.ndim - trailing]
    return lead, fn(q.reshape((-1,) + q.shape[q.ndim - trailing :]))


def quaternion_to_matrix(quaternions) -> np.ndarray:
    """(..., 4) xyzw -> (..., 3, 3) rotation matrices."""
    lead, out = _apply(quaternions, lambda q: Rotation.from_quat(q).as_matrix(), 1)
    return out.reshape(lead + (3, 3))


def matrix_to_quaternion(matrices) -> np.ndarray:
    """(..., 3, 3) rotation matrices -> (..., 4) unit xyzw (w >= 0)."""
    lead, out = _apply(matrices, lambda m: Rotation.from_matrix(m).as_quat(canonical=True), 2)
    return out.reshape(lead + (4,))


def euler_to_quaternion(angles, order: str = "xyz", *, degrees: bool = False) -> np.ndarray:
    """(..., 3) Euler angles -> (..., 4) xyzw.

    order : three letters; lowercase "xyz" for extrinsic (fixed axes), uppercase
        "XYZ" for intrinsic (moving axes), any permutation or repeat (scipy's rule).
    """
    lead, out = _apply(angles, lambda a: Rotation.from_euler(order, a, degrees=degrees).as_quat(), 1)
    return out.reshape(lead + (4,))


def quaternion_to_euler(quaternions, order: str = "xyz", *, degrees: bool = False) -> np.ndarray:
    """(..., 4) xyzw -> (..., 3) Euler angles (scipy warns at gimbal lock)."""
    lead, out = _apply(quaternions, lambda q: Rotation.from_quat(q).as_euler(order, degrees=degrees), 1)
    return out.reshape(lead + (3,))


def axis_angle_to_quaternion(axes, angles=None, *, degrees: bool = False) -> np.ndarray:
    """Rotation vectors (..., 3) (angle = length), or unit axes (..., 3) with angles (...)."""
    axes = np.asarray(axes, dtype=np.float64)
    if angles is not None:
        angles = np.asarray(angles, dtype=np.float64)
        norm = np.linalg.norm(axes, axis=-1, keepdims=True)
        if np.any(norm < 1e-12):
            raise ValueError("axis_angle_to_quaternion: an axis has zero length")
        axes = axes / norm * (np.deg2rad(angles) if degrees else angles)[..., None]
    lead, out = _apply(axes, lambda v: Rotation.from_rotvec(v).as_quat(), 1)
    return out.reshape(lead + (4,))


def quaternion_to_axis_angle(quaternions, *, degrees: bool = False):
    """(..., 4) xyzw -> (unit axes (..., 3), angles (...) in [0, pi]); axis (1,0,0) at angle 0."""
    lead, rotvec = _apply(quaternions, lambda q: Rotation.from_quat(q).as_rotvec(), 1)
    angle = np.linalg.norm(rotvec, axis=-1)
    axis = np.divide(
        rotvec, angle[:, None], out=np.tile([1.0, 0.0, 0.0], (rotvec.shape[0], 1)), where=angle[:, None] > 0
    )
    if degrees:
        angle = np.rad2deg(angle)
    return axis.reshape(lead + (3,)), angle.reshape(lead)


def quaternion_multiply(a, b) -> np.ndarray:
    """Hamilton product a b of (..., 4) xyzw arrays (broadcasting), component by component."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    ax, ay, az, aw = (a[..., i] for i in range(4))
    bx, by, bz, bw = (b[..., i] for i in range(4))
    return np.stack(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ],
        axis=-1,
    )


def quaternion_conjugate(q) -> np.ndarray:
    q = np.asarray(q, dtype=np.float64)
    return np.concatenate([-q[..., :3], q[..., 3:]], axis=-1)


def rotate_vectors(q, v) -> np.ndarray:
    """(..., 3) vectors v rotated by unit quaternions q (..., 4) xyzw (broadcasting):
    v + w c + u x c with c = 2 u x v."""
    q = np.asarray(q, dtype=np.float64)
    v = np.asarray(v, dtype=np.float64)
    x, y, z, w = (q[..., i] for i in range(4))
    vx, vy, vz = (v[..., i] for i in range(3))
    cx, cy, cz = 2 * (y * vz - z * vy), 2 * (z * vx - x * vz), 2 * (x * vy - y * vx)
    return np.stack(
        [vx + w * cx + (y * cz - z * cy), vy + w * cy + (z * cx - x * cz), vz + w * cz + (x * cy - y * cx)], axis=-1
    )


def to_dual_quaternion(quaternions, translations) -> np.ndarray:
    """Unit rotations (..., 4) and translations (..., 3) -> dual quaternions (..., 8):
    real part [..., :4], dual part [..., 4:] = 1/2 (t, 0) q."""
    q = np.asarray(quaternions, dtype=np.float64)
    t = np.asarray(translations, dtype=np.float64)
    pure = np.concatenate([t, np.zeros(t.shape[:-1] + (1,))], axis=-1)
    return np.concatenate([q, 0.5 * quaternion_multiply(pure, q)], axis=-1)


def from_dual_quaternion(dual_quaternions):
    """(..., 8) dual quaternions -> (unit rotations (..., 4), translations (..., 3)),
    normalizing first (t = 2 vec(b conj(a)) / |a|^2)."""
    dq = np.asarray(dual_quaternions, dtype=np.float64)
    a, b = dq[..., :4], dq[..., 4:]
    n2 = np.sum(a * a, axis=-1, keepdims=True)
    if np.any(n2 < 1e-24):
        raise ValueError("from_dual_quaternion: a real part has zero length")
    t = 2.0 * quaternion_multiply(b, quaternion_conjugate(a))[..., :3] / n2
    return a / np.sqrt(n2), t
