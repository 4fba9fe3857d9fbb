"""BVH files written from a joint hierarchy and its per-frame rotations and root
positions: each joint's Euler channels in the order that keeps the angles clear of gimbal
lock for its motion (:func:`euler_order`), read back by warpskin.bvh to the same motion."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np


def euler_order(quaternions) -> str:
    """The intrinsic Tait-Bryan order ("ZYX", "XYZ", ...) whose middle angle keeps farthest
    from +-90 degrees over (L, 4) rotations: their Euler angles then stay exact."""
    from scipy.spatial.transform import Rotation

    R = Rotation.from_quat(quaternions).as_matrix()
    best, margin = "ZYX", -1.0
    for order in ("ZYX", "XYZ", "YXZ", "ZXY", "XZY", "YZX"):
        i, k = "XYZ".index(order[0]), "XYZ".index(order[2])
        sign = 1.0 if (i, k) in ((0, 2), (2, 1), (1, 0)) else -1.0  # even permutation: R[i, k] = +sin(middle)
        # intrinsic a-b-c: R = Ra Rb Rc, and the sine of the middle angle is the (a, c) entry up to sign
        sine = np.abs(sign * R[:, i, k]).max(initial=0.0)
        if 1.0 - sine > margin:
            best, margin = order, 1.0 - sine
    return best


def write_bvh(
    path, names, parents, offsets, rotations, translations, frame_time: float, *, positioned=None, order: str = "auto"
) -> Path:
    """Write a BVH file whose every joint has 3 rotation channels (``order``, intrinsic, e.g.
    "ZYX"; "auto": per joint the order whose middle angle stays farthest from +-90 degrees
    over the clip, where Euler angles lose a degree of freedom), and whose roots (and the
    ``positioned`` joints) 3 position channels first.

    names : J joint names; parents : (J,) parent joint (-1 for a root)
    offsets : (J, 3) rest translations from the parent
    rotations : (L, J, 4) xyzw local rotations
    translations : (L, J, 3) local translations (read for the roots and ``positioned``)
    positioned : (J,) bool joints besides the roots whose translation moves
    """
    from scipy.spatial.transform import Rotation

    from .io import atomic_open

    parents = np.asarray(parents, dtype=np.int64)
    J = len(names)
    q = np.asarray(rotations, dtype=np.float64)
    L = q.shape[0]
    roots = np.flatnonzero(parents < 0)
    pos = np.asarray(translations, dtype=np.float64).reshape(L, J, 3)
    moving = (parents < 0) if positioned is None else (np.asarray(positioned, dtype=bool) | (parents < 0))
    if q.shape != (L, J, 4):
        raise ValueError(f"rotations: expected ({L}, {J}, 4), found {q.shape}")
    if not (np.isfinite(frame_time) and frame_time > 0):
        raise ValueError(f"frame_time must be positive, found {frame_time}")
    orders = [euler_order(q[:, j]) if order == "auto" else order.upper() for j in range(J)]
    angles = np.stack([Rotation.from_quat(q[:, j]).as_euler(orders[j], degrees=True) for j in range(J)], axis=1)
    children = [np.flatnonzero(parents == j) for j in range(J)]
    out, columns = [], []

    def emit(j: int, depth: int):
        pad = "\t" * depth
        out.append(f"{pad}{'ROOT' if parents[j] < 0 else 'JOINT'} {names[j]}")
        out.append(f"{pad}{{")
        out.append(f"{pad}\tOFFSET {' '.join(repr(float(x)) for x in offsets[j])}")
        if moving[j]:
            out.append(f"{pad}\tCHANNELS 6 Xposition Yposition Zposition {' '.join(f'{a}rotation' for a in orders[j])}")
            columns.append(pos[:, j])
        else:
            out.append(f"{pad}\tCHANNELS 3 {' '.join(f'{a}rotation' for a in orders[j])}")
        columns.append(angles[:, j])
        for c in children[j]:
            emit(int(c), depth + 1)
        if not children[j].size:
            out.append(f"{pad}\tEnd Site")
            out.append(f"{pad}\t{{")
            out.append(f"{pad}\t\tOFFSET 0.0 0.0 0.0")
            out.append(f"{pad}\t}}")
        out.append(f"{pad}}}")

    out.append("HIERARCHY")
    for r in roots:
        emit(int(r), 0)
    table = np.concatenate(columns, axis=1) if columns else np.zeros((L, 0))
    out += ["MOTION", f"Frames: {L}", f"Frame Time: {float(frame_time)!r}"]
    body = io.StringIO()
    np.savetxt(body, table, fmt="%.10g")
    path = Path(path)
    with atomic_open(path, "w") as fh:
        fh.write("\n".join(out) + "\n")
        fh.write(body.getvalue())
    return path
