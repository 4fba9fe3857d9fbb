"""Forward kinematics over a bone forest."""

from __future__ import annotations

import numpy as np
import warp as wp

from warpskin.kernels import kinematics as kin

from . import device as dev
from .rotations import validate_quaternions
from .skeleton import Skeleton

ROOT_MOTIONS = ("auto", "root_head", "offset", "relative", "none")


def root_offsets(skeleton: Skeleton, root_positions, num_frames: int, root_motion: str = "auto") -> np.ndarray:
    """(L, 3) float64 translation added to every root bone, per frame.

    root_motion (docs/math.md, section 2; rho = the first root bone):
      "root_head": rho's head lands on root_positions[l] (r_l - h_rho);
      "offset": add r_l;  "relative": add r_l - r_0;  "none": add nothing;
      "auto" (default): "none" when root_positions is None or all zero, else
      "root_head" -- what real exported characters mean (docs/design.md, "Data formats").
    """
    if root_motion not in ROOT_MOTIONS:
        raise ValueError(f"root_motion must be one of {ROOT_MOTIONS}, found {root_motion!r}")
    if root_positions is None:
        if root_motion not in ("auto", "none"):
            raise ValueError(f"root_motion={root_motion!r} needs root_positions")
        return np.zeros((num_frames, 3))
    r = np.asarray(root_positions, dtype=np.float64)
    if r.ndim == 1:
        r = r[None, :]
    if r.shape != (num_frames, 3):
        raise ValueError(f"root_positions: expected ({num_frames}, 3) to match the rotations' frames, found {r.shape}")
    if not np.all(np.isfinite(r)):
        raise ValueError("root_positions contain NaN or infinite values")
    if root_motion == "auto":
        root_motion = "none" if not np.any(r) else "root_head"
    if root_motion == "none":
        return np.zeros_like(r)
    if root_motion == "offset":
        return r.copy()
    if root_motion == "relative":
        return r - r[0]
    return r - skeleton.heads[skeleton.roots[0]]


def forward_kinematics(skeleton: Skeleton, rotations, root_positions=None, *, root_motion: str = "auto", device=None):
    """Global bone transforms x -> R_k x + t_k for every frame.

    rotations : (L, K, 4) or (K, 4) xyzw, each bone's rotation about its own head,
        relative to its parent, in rest-pose world coordinates (normalized here,
        with a warning when off unit length; NaN or zero raises ValueError).
    root_positions : (L, 3) or (3,) or None; see :func:`root_offsets` for root_motion.

    Returns (global rotations (L, K, 4) float64 unit xyzw, translations (L, K, 3)
    float64); a (K, 4) input gives L = 1. Computed in float32 by one Warp thread
    per frame walking the bones parents-first.
    """
    q = np.asarray(rotations, dtype=np.float64)
    if q.ndim == 2:
        q = q[None]
    K = skeleton.num_bones
    if q.ndim != 3 or q.shape[1:] != (K, 4):
        raise ValueError(f"rotations: expected (L, {K}, 4) for a {K}-bone skeleton, found {np.shape(rotations)}")
    q = validate_quaternions(q, name="rotations")
    L = q.shape[0]
    offsets = root_offsets(skeleton, root_positions, L, root_motion)
    device = dev.get_device(device)
    out_q = wp.empty((L, K), dtype=wp.quat, device=device)
    out_t = wp.empty((L, K), dtype=wp.vec3, device=device)
    wp.launch(
        kin.compose_forward_kinematics,
        dim=L,
        inputs=[
            dev.to_warp(q, wp.quat, device=device),
            dev.to_warp(offsets, wp.vec3, device=device),
            dev.to_warp(skeleton.heads, wp.vec3, device=device),
            dev.to_warp(skeleton.parents, wp.int32, device=device),
            dev.to_warp(skeleton.order, wp.int32, device=device),
        ],
        outputs=[out_q, out_t],
        device=device,
    )
    return out_q.numpy().astype(np.float64), out_t.numpy().astype(np.float64)


def posed_bones(skeleton: Skeleton, rotations, translations):
    """Posed heads and tails (L, K, 3) from global transforms (L, K, 4) / (L, K, 3)."""
    from .rotations import quaternion_to_matrix

    R = quaternion_to_matrix(rotations)
    heads = np.einsum("lkij,kj->lki", R, skeleton.heads) + translations
    tails = np.einsum("lkij,kj->lki", R, skeleton.tails) + translations
    return heads, tails
