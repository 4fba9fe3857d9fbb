"""Aligning a source skeleton's frame to a target's: up axis and facing found from the rest
skeletons (feet to head; left to right across the hips or shoulders), and the ratio of the
hip heights that scales the root's travel; a capture's unit guessed from its hip height.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from .joint_matching import Skeleton3, roles


@dataclass(frozen=True)
class Alignment:
    """How the source's frame maps onto the target's.

    rotation : (3, 3) G, the source's axes onto the target's
    root_scale : the target's hip height over the source's (root displacements scale by it)
    up_source, up_target, forward_source, forward_target : (3,) unit axes detected
    """

    rotation: np.ndarray
    root_scale: float
    up_source: np.ndarray
    up_target: np.ndarray
    forward_source: np.ndarray
    forward_target: np.ndarray


def _axis(v: np.ndarray) -> np.ndarray:
    """The signed principal axis nearest to v."""
    k = int(np.argmax(np.abs(v)))
    out = np.zeros(3)
    out[k] = np.sign(v[k]) or 1.0
    return out


def detect_axes(skeleton: Skeleton3, role_of: dict):
    """(up, forward) unit principal axes of a rest skeleton: up from the feet (or hips)
    to the head, forward = (left - right) x up from the thighs or upper arms."""
    P = skeleton.positions

    def at(*keys):
        js = [role_of[k] for k in keys if k in role_of]
        return P[js].mean(axis=0) if js else None

    top = at("head") if "head" in role_of else at(("neck", 0), ("spine", 0))
    bottom = at(("left", "foot"), ("right", "foot"))
    bottom = at("hips") if bottom is None else bottom
    if top is None or bottom is None or np.linalg.norm(top - bottom) < 1e-12:
        extent = P.max(0) - P.min(0)
        up = np.eye(3)[int(np.argmax(extent))]
    else:
        up = _axis(top - bottom)
    left, right = at(("left", "thigh")), at(("right", "thigh"))
    if left is None or right is None:
        left, right = at(("left", "upperarm")), at(("right", "upperarm"))
    forward = None
    if left is not None and right is not None:
        across = (left - right) - up * ((left - right) @ up)
        if np.linalg.norm(across) > 1e-12:
            forward = _axis(np.cross(across, up))
    if forward is None:
        forward = np.eye(3)[2] if abs(up[2]) < 0.5 else np.eye(3)[1]
    return up, forward


def leg_height(skeleton: Skeleton3, role_of: dict, up: np.ndarray) -> float:
    """The hips' height above the feet along ``up`` at rest (the skeleton's height when it has no such joints)."""
    P = skeleton.positions
    feet = [role_of[k] for k in (("left", "foot"), ("right", "foot")) if k in role_of]
    if "hips" in role_of and feet:
        h = float((P[role_of["hips"]] - P[feet].mean(0)) @ up)
        if h > 0:
            return h
    return float(np.ptp(P @ up)) or 1.0


#: (unit, metres per unit, the hip heights of an adult in that unit) for guessing a capture's unit.
UNITS = (
    ("metres", 1.0, 0.4, 1.4),
    ("inches", 0.0254, 15.0, 55.0),
    ("centimetres", 0.01, 55.0, 140.0),
    ("millimetres", 0.001, 400.0, 1400.0),
)


def describe(motion) -> dict:
    """What ``warpskin info`` says of a motion's rest skeleton: its up and forward axes
    (as "+Y", "-Z", ...), its hip height and the unit that height suggests (a human's
    hips stand 0.4-1.4 m high; None when no unit fits)."""
    skeleton = Skeleton3(motion.joint_names, motion.parents, motion.rest_transforms()[:, :3, 3])
    found = roles(skeleton)
    up, forward = detect_axes(skeleton, found)
    height = leg_height(skeleton, found, up)
    unit = next(((name, scale) for name, scale, lo, hi in UNITS if lo <= height <= hi), (None, None))

    def axis(v):
        k = int(np.argmax(np.abs(v)))
        return ("+" if v[k] > 0 else "-") + "XYZ"[k]

    return {
        "up": axis(up),
        "forward": axis(forward),
        "hip_height": height,
        "unit": unit[0],
        "metres_per_unit": unit[1],
        "roles": found,
    }


def align(source: Skeleton3, target: Skeleton3) -> Alignment:
    """The :class:`Alignment` of two rest skeletons (their roles found by name)."""
    rs, rt = roles(source), roles(target)
    up_s, fwd_s = detect_axes(source, rs)
    up_t, fwd_t = detect_axes(target, rt)
    basis_s = np.column_stack([fwd_s, up_s, np.cross(fwd_s, up_s)])
    basis_t = np.column_stack([fwd_t, up_t, np.cross(fwd_t, up_t)])
    G = basis_t @ basis_s.T
    return Alignment(G, leg_height(target, rt, up_t) / leg_height(source, rs, up_s), up_s, up_t, fwd_s, fwd_t)


def best_rotation(from_dirs: np.ndarray, to_dirs: np.ndarray) -> np.ndarray:
    """(3, 3) rotation taking unit directions (m, 3) onto others: the shortest arc for one, Kabsch for several."""
    if len(from_dirs) == 1:
        a, b = from_dirs[0], to_dirs[0]
        axis = np.cross(a, b)
        s, c = np.linalg.norm(axis), float(a @ b)
        if s < 1e-12:
            if c > 0:
                return np.eye(3)
            perp = np.cross(a, np.eye(3)[int(np.argmin(np.abs(a)))])  # a half turn about any axis across a
            return Rotation.from_rotvec(np.pi * perp / np.linalg.norm(perp)).as_matrix()
        return Rotation.from_rotvec(axis / s * np.arctan2(s, c)).as_matrix()
    H = from_dirs.T @ to_dirs
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(Vt.T @ U.T)) or 1.0
    return Vt.T @ np.diag([1.0, 1.0, d]) @ U.T


def unit_vectors(v):
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.where(n > 0, n, 1.0)
