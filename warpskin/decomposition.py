"""Skinning weights fitted to example shapes: given poses and the shapes they should
produce, the sparse non-negative weights, summing to 1 per vertex, whose LBS shapes
come closest (the weight step of Le and Deng 2012, "Smooth Skinning Decomposition
with Rigid Bones").

Per vertex i the LBS error of frame l is sum_c w_c q_lc with q_lc = R_c v_i + t_c -
target_li (the weights sum to 1), so the objective is w^T G_i w with G_i the Gram
matrix of the q over all frames. A kernel sums G_i for every vertex over its C
candidate bones (the nearest bones at rest); the host solves each small
non-negative problem with scipy's NNLS, keeps the ``max_influences`` largest
weights and solves again on them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp
from scipy.optimize import nnls

from warpskin.kernels import fitting as kf

from . import device as dev
from .kinematics import forward_kinematics
from .mesh import Mesh
from .skeleton import Skeleton

#: Weight of the sum-to-one row in the NNLS system, relative to the largest Gram entry.
SUM_TO_ONE_WEIGHT = 1e3


@dataclass
class WeightFit:
    """What :func:`fit_weights` found.

    weights : (n, K) float64, non-negative, rows summing to 1, at most max_influences nonzero
    candidates : (n, C) int64 the bones each vertex could use, nearest first
    residual : (L,) float64 RMS distance per frame between the LBS shapes and the targets
    """

    weights: np.ndarray
    candidates: np.ndarray
    residual: np.ndarray


def nearest_bones(mesh: Mesh, skeleton: Skeleton, count: int, prior=None) -> np.ndarray:
    """(n, count) int64 bones by distance from each rest vertex to the bone's segment,
    nearest first; with ``prior`` (n, K) weights, the bones it weights come first,
    heaviest first."""
    v = mesh.vertices[:, None, :]
    h, e = skeleton.heads[None], skeleton.tails[None]
    axis = e - h
    length2 = np.maximum(np.sum(axis * axis, -1), 1e-30)
    s = np.clip(np.sum((v - h) * axis, -1) / length2, 0, 1)
    distance = np.linalg.norm(v - (h + s[..., None] * axis), axis=-1)
    if prior is None:
        return np.argsort(distance, axis=1, kind="stable")[:, :count]
    return np.lexsort((distance, -np.asarray(prior, dtype=np.float64)), axis=-1)[:, :count]


def fit_weights(
    mesh: Mesh,
    skeleton: Skeleton,
    rotations,
    targets,
    *,
    root_positions=None,
    root_motion: str = "auto",
    max_influences: int = 4,
    candidates: int = 8,
    init_weights=None,
    device=None,
) -> WeightFit:
    """Sparse LBS weights whose shapes under the given poses best match the targets.

    mesh : Mesh (n vertices), skeleton : Skeleton (K bones)
    rotations : (L, K, 4) xyzw relative bone rotations (a PoseFit's, or a file's)
    targets : (L, n, 3) the shapes those poses should produce
    root_positions, root_motion : as for :func:`warpskin.forward_kinematics`
    max_influences : nonzero weights kept per vertex
    candidates : bones each vertex may use (its nearest at rest), >= max_influences
    init_weights : (n, K) weights whose bones come first among the candidates (e.g.
        harmonic weights: a far bone that matters is not left out)

    Frames should move the bones independently: bones that never move relative to
    each other leave their share of a vertex undetermined (any split fits as well).
    """
    n, K = mesh.num_vertices, skeleton.num_bones
    T = np.asarray(targets, dtype=np.float64)
    if T.ndim != 3 or T.shape[1:] != (n, 3):
        raise ValueError(f"targets: expected (L, {n}, 3) for the {n}-vertex mesh, found {T.shape}")
    if not np.all(np.isfinite(T)):
        bad = np.argwhere(~np.isfinite(T))[0]
        raise ValueError(f"targets: NaN or infinite value at {tuple(int(i) for i in bad)}")
    if not 1 <= max_influences <= candidates:
        raise ValueError(f"max_influences must lie in 1..candidates ({candidates}), found {max_influences}")
    C = min(candidates, K)
    q = np.asarray(rotations, dtype=np.float64)
    if q.ndim != 3 or q.shape[0] != T.shape[0]:
        raise ValueError(f"rotations: expected ({T.shape[0]}, {K}, 4), one pose per target, found {q.shape}")
    R, t = forward_kinematics(skeleton, q, root_positions, root_motion=root_motion, device=device)
    d = dev.get_device(device)
    if init_weights is not None and np.shape(init_weights) != (n, K):
        raise ValueError(f"init_weights: expected ({n}, {K}), found {np.shape(init_weights)}")
    near = nearest_bones(mesh, skeleton, C, prior=init_weights)
    gram = wp.empty((n, C, C), dtype=wp.float32, device=d)
    dev.launch(
        kf.accumulate_weight_systems,
        n,
        [
            dev.to_warp(mesh.vertices, wp.vec3, device=d),
            dev.to_warp(near, wp.int32, device=d),
            dev.to_warp(R, wp.quat, device=d),
            dev.to_warp(t, wp.vec3, device=d),
            dev.to_warp(T, wp.vec3, device=d),
        ],
        [wp.empty((n, C), dtype=wp.vec3, device=d), gram],
        device=d,
        min_items=1024,
    )
    G = gram.numpy().astype(np.float64)
    W = np.zeros((n, K))
    k = min(max_influences, C)
    w = _simplex_least_squares(G)
    crowded = np.flatnonzero(np.count_nonzero(w, axis=1) > k)
    if crowded.size:
        keep = np.sort(np.argsort(-w[crowded], axis=1, kind="stable")[:, :k], axis=1)
        sub = np.take_along_axis(np.take_along_axis(G[crowded], keep[:, :, None], 1), keep[:, None, :], 2)
        refit = np.zeros((crowded.size, C))
        np.put_along_axis(refit, keep, _simplex_least_squares(sub), 1)
        w[crowded] = refit
    np.put_along_axis(W, near, w, 1)
    residual = _rms_per_frame(mesh, W, R, t, T, d)
    return WeightFit(W, near.astype(np.int64), residual)


def _simplex_least_squares(G: np.ndarray) -> np.ndarray:
    """(m, C) argmin w^T G_j w over w >= 0, sum w = 1, for each of m (C, C) Gram matrices:
    NNLS with a heavy sum-to-one row, renormalized."""
    m, C = G.shape[:2]
    scale = np.maximum(np.abs(G).max(axis=(1, 2)), 1e-30)
    # square roots G = U^T U from the eigen-decomposition (G may be singular)
    values, vectors = np.linalg.eigh(G / scale[:, None, None])
    U = np.sqrt(np.clip(values, 0, None))[:, :, None] * np.swapaxes(vectors, 1, 2)
    rhs = np.zeros(C + 1)
    rhs[-1] = SUM_TO_ONE_WEIGHT
    row = np.full((1, C), SUM_TO_ONE_WEIGHT)
    w = np.empty((m, C))
    for j in range(m):
        w[j] = nnls(np.vstack([U[j], row]), rhs)[0]
    total = w.sum(axis=1, keepdims=True)
    return np.where(total > 0, w / np.where(total > 0, total, 1), 1.0 / C)


def _rms_per_frame(mesh, W, R, t, T, device) -> np.ndarray:
    from .skinning import Skinner

    posed = Skinner(mesh, W, max_influences=int(max(1, (W > 0).sum(1).max())), device=device).lbs(R, t)
    return np.sqrt(np.mean(np.sum((posed - T) ** 2, axis=-1), axis=1))
