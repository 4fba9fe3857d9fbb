"""Fit skeleton poses to target shapes through the skinning kernels' gradients.

For each target frame the unknowns are the bones' rotations and the root
translation; the objective is 1/2 sum_i |v_i(pose) - target_i|^2 with v the LBS
or DQS shape. Each Levenberg-Marquardt step takes

- the Gauss-Newton matrix J^T J from the method's Jacobian in closed form
  (kernels/fitting.py: 3x3 blocks per vertex and bone above it), and J^T r from the
  same blocks; or, with gradient="tape", the gradient from wp.Tape through the
  forward-kinematics kernel (one launch per depth of the bone forest) and the
  residual kernel of the method (the same numbers, at a higher cost a step:
  bench/fitting.py compares the two);

and solves the (3K + 3)-unknown system per frame on the host. Without a given start,
each frame starts from a per-bone Procrustes estimate (:func:`procrustes_start`): the
rigid motion that best carries the vertices a bone owns onto the target, which puts
LM in the right basin where a start at rest can end in a local minimum. All frames of a
batch share every launch. A step costs one trial (FK in one launch, residuals,
objective) and, where the trial is taken, the normal equations at the trial
point itself; a rejected frame keeps its J^T J and gradient (only the damping
changes), so the launches and host round trips per step stay few (on a GPU they,
not the arithmetic, set a step's time).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from .pose_fitter import PoseFitter
from .rotations import matrix_to_quaternion, validate_quaternions
from .skinning import Skinner

#: procrustes_start weighs vertex i for bone k by w_ik ** PROCRUSTES_POWER, so that the
#: vertices the bone owns decide. Random poses (every bone up to 90 degrees) of
#: context-aware, fitted with DQS: 5 of 34 stopped in a local minimum from the rest pose,
#: 2 of 34 from this start with power 2, none with power 8 (and LBS: 2, 0, 0).
PROCRUSTES_POWER = 8.0
#: A fit that ends farther than this share of the skeleton's size from its target is warned about.
FAR_RESIDUAL = 0.01


@dataclass
class PoseFit:
    """What :func:`fit_pose` found, for one target (shapes without L) or L targets.

    rotations : (L, K, 4) float64 unit xyzw, each bone relative to its parent about its
        own head (the .dmat pose convention of docs/math.md, section 2)
    root_position : (L, 3) float64 where the first root's head lands ("root_head"
        root motion: ``forward_kinematics(skeleton, rotations, root_position,
        root_motion="root_head")`` reproduces the pose)
    residual : (L,) float64 RMS distance between the fitted shape and the target
    history : (iterations + 1, L) float64 the RMS distance before each step and at the end
    iterations : (L,) int64 steps taken per frame
    method : "lbs" or "dqs"
    """

    rotations: np.ndarray
    root_position: np.ndarray
    residual: np.ndarray
    history: np.ndarray
    iterations: np.ndarray
    method: str


def fit_pose(
    skinner_or_character,
    target_vertices=None,
    *,
    target_joints=None,
    method: str = "lbs",
    init=None,
    init_root_position=None,
    root_translation: bool = True,
    iterations: int = 50,
    tolerance: float = 1e-7,
    warm_start: bool | None = None,
    gradient: str = "closed-form",
    device=None,
) -> PoseFit:
    """Bone rotations and root translation whose LBS or DQS shape best matches a target,
    or whose joints land on target positions.

    skinner_or_character : a Skinner with a skeleton, or a Character (its own weights:
        the file's, or harmonic weights from its handles, solved on each call; pass a
        Skinner to fit many times with the same weights; 4 influences per vertex)
    target_vertices : (n, 3) one target, or (L, n, 3) a sequence, in the rest mesh's
        vertex order
    target_joints : instead of target_vertices, (K, 3) or (L, K, 3) positions of the
        bones' joints (their heads; ws.joint_positions gives a clip's), a joint whose
        rows are NaN in every frame left free: the rotations move only as far as the
        targeted joints need (a bone's twist, and bones with no targeted joint below
        them, keep their start). ``method`` does not matter (joints move rigidly), and
        ``skinner_or_character`` may be a Skeleton.
    init : None (the default: a per-bone Procrustes estimate from the target, see
        :func:`procrustes_start`; for a warm-started sequence, of its first frame; the
        rest pose for target_joints), "rest" (the rest pose), or (K, 4) / (L, K, 4)
        relative rotations xyzw (ws.clip_pose gives a clip's)
    init_root_position : None (with init=None the estimate's, else the rest position),
        (3,) or (L, 3), as PoseFit.root_position
    root_translation : also fit the root translation (else it stays at its start)
    iterations : most Levenberg-Marquardt steps per frame
    warm_start : a sequence starts each frame from the last frame's fit (default when
        ``init`` has no frame axis); False fits all frames at once from ``init``
    gradient : "closed-form" (default: J^T r from the Jacobian blocks that also give
        J^T J, one pass less per step) or "tape" (through wp.Tape); the same numbers
    device : for a Character (a Skinner brings its own)

    Returns PoseFit (arrays without the L axis for one (n, 3) target).
    """
    if (target_vertices is None) == (target_joints is None):
        raise ValueError("fit_pose: give target_vertices or target_joints (one of them)")
    if target_joints is not None:
        skinner, target_vertices = _joint_problem(skinner_or_character, target_joints, device)
        method, init = "lbs", "rest" if init is None else init
    else:
        skinner = _skinner(skinner_or_character, device)
    fitter = PoseFitter(skinner, method)
    K, n = fitter.num_bones, fitter.num_vertices
    targets = np.asarray(target_vertices, dtype=np.float64)
    single = targets.ndim == 2
    if single:
        targets = targets[None]
    if targets.ndim != 3 or targets.shape[1:] != (n, 3):
        raise ValueError(
            f"target_vertices: expected (n, 3) or (L, n, 3) with n = {n} (the mesh's vertices), found "
            f"{np.shape(target_vertices)}"
        )
    if not np.all(np.isfinite(targets)):
        bad = np.argwhere(~np.isfinite(targets))[0]
        raise ValueError(f"target_vertices: NaN or infinite value at {tuple(int(i) for i in bad)}")
    L = targets.shape[0]
    if warm_start is None:
        warm_start = L > 1 and (init is None or isinstance(init, str) or np.ndim(init) == 2)
    head = fitter.skeleton.heads[fitter.root_bone]
    if init is None:
        # estimated from the targets: all of them, or the first of a warm-started sequence
        local, root = procrustes_start(skinner, targets[:1] if warm_start else targets)
        if warm_start:  # only the first frame's start is used
            local, root = np.repeat(local, L, axis=0), np.repeat(root, L, axis=0)
        if init_root_position is not None:
            root = _start_offsets(init_root_position, L)
        offsets = root - head
    else:
        local = _start_rotations(init, L, K)
        offsets = _start_offsets(init_root_position, L) - head if init_root_position is not None else np.zeros((L, 3))
    if warm_start:
        results = []
        start_local, start_offset = local[:1], offsets[:1]
        for frame in range(L):
            out = fitter.fit(
                targets[frame : frame + 1],
                start_local,
                start_offset,
                root_translation=root_translation,
                iterations=iterations,
                tolerance=tolerance,
                gradient=gradient,
            )
            results.append(out)
            start_local, start_offset = out[0], out[1]
        local = np.concatenate([r[0] for r in results])
        offsets = np.concatenate([r[1] for r in results])
        depth = max(len(r[2]) for r in results)
        history = np.concatenate(
            [np.vstack([r[2], np.repeat(r[2][-1:], depth - len(r[2]), 0)]) for r in results], axis=1
        )
        steps = np.concatenate([r[3] for r in results])
    else:
        parts = []
        B = fitter.frames_per_batch
        for lo in range(0, L, B):
            parts.append(
                fitter.fit(
                    targets[lo : lo + B],
                    local[lo : lo + B],
                    offsets[lo : lo + B],
                    root_translation=root_translation,
                    iterations=iterations,
                    tolerance=tolerance,
                    gradient=gradient,
                )
            )
        local = np.concatenate([p[0] for p in parts])
        offsets = np.concatenate([p[1] for p in parts])
        depth = max(len(p[2]) for p in parts)
        history = np.concatenate([np.vstack([p[2], np.repeat(p[2][-1:], depth - len(p[2]), 0)]) for p in parts], axis=1)
        steps = np.concatenate([p[3] for p in parts])
    local = local / np.linalg.norm(local, axis=-1, keepdims=True)
    fit = PoseFit(local, offsets + head, history[-1].copy(), history, steps, method)
    far = np.flatnonzero(fit.residual > FAR_RESIDUAL * fitter.skeleton.size)
    if far.size:
        warnings.warn(
            f"fit_pose: {far.size} of {L} frames (first: frame {int(far[0])}) stopped at an RMS distance of "
            f"{100 * fit.residual[far[0]] / fitter.skeleton.size:.3g}% of the skeleton's size or more: the target "
            "is not a pose of this rig with these weights, or the fit ended in a local minimum",
            stacklevel=2,
        )
    if single:
        fit = PoseFit(
            fit.rotations[0],
            fit.root_position[0],
            float(fit.residual[0]),
            fit.history[:, 0],
            int(fit.iterations[0]),
            method,
        )
    return fit


def _joint_problem(source, target_joints, device) -> tuple[Skinner, np.ndarray]:
    """A Skinner whose vertices are the targeted bones' heads, each moved by its bone
    alone, and the targets (L, P, 3) of those P joints, for fitting to joint positions."""
    from .mesh import Mesh
    from .skeleton import Skeleton

    skeleton = source if isinstance(source, Skeleton) else getattr(source, "skeleton", None)
    if skeleton is None:
        raise ValueError(
            "fit_pose with target_joints needs a skeleton (a Skeleton, a Character, or a Skinner built with one)"
        )
    device = source.device if isinstance(source, Skinner) else device
    K = skeleton.num_bones
    joints = np.asarray(target_joints, dtype=np.float64)
    if joints.ndim == 2:
        joints = joints[None]
    if joints.ndim != 3 or joints.shape[1:] != (K, 3):
        raise ValueError(
            f"target_joints: expected (K, 3) or (L, K, 3) with K = {K} (the bones), found {np.shape(target_joints)}"
        )
    given = np.isfinite(joints).all(axis=(0, 2))
    partly = ~given & np.isfinite(joints).any(axis=(0, 2))
    if partly.any():
        raise ValueError(
            f"target_joints: joint {int(np.flatnonzero(partly)[0])} has NaN or infinite values in some frames or "
            "coordinates only; give a joint in every frame, or NaN in every frame to leave it free"
        )
    if np.isinf(joints).any():
        raise ValueError("target_joints: infinite values (NaN rows leave a joint free)")
    bones = np.flatnonzero(given)
    if bones.size == 0:
        raise ValueError("target_joints: every joint is NaN; nothing to fit")
    points = Mesh(skeleton.heads[bones], np.zeros((0, 3), dtype=np.int64), source="the targeted joints")
    weights = np.zeros((bones.size, K))
    weights[np.arange(bones.size), bones] = 1.0
    return Skinner(points, weights, skeleton=skeleton, max_influences=1, device=device), joints[:, bones]


def _skinner(source, device) -> Skinner:
    if isinstance(source, Skinner):
        return source
    from .character import Character
    from .playback import default_weights

    if not isinstance(source, Character):
        raise TypeError(f"fit_pose takes a Skinner or a Character, found {type(source).__name__}")
    return Skinner(source.mesh, default_weights(source), skeleton=source.skeleton, device=device)


def procrustes_start(skinner: Skinner, targets) -> tuple[np.ndarray, np.ndarray]:
    """A start for fitting: relative rotations (L, K, 4) xyzw and the first root's head
    position (L, 3) from targets (L, n, 3).

    Each bone's global rotation is the weighted Procrustes (Kabsch) rotation from the
    rest points to the target points, vertex i weighing w_ik ** PROCRUSTES_POWER (w from
    the Skinner's influences); a bone without vertices takes its parent's (a root: the
    identity). The root's head goes where its fit carries it (rest head where the root
    has no vertices).
    """
    skeleton = skinner.skeleton
    rest, ids, w = (a.numpy() for a in skinner.device_arrays())
    rest, ids, w = rest.astype(np.float64), ids.astype(np.int64), w.astype(np.float64)
    Y = np.asarray(targets, dtype=np.float64)
    L, K = Y.shape[0], skeleton.num_bones
    G = np.tile(np.eye(3), (L, K, 1, 1))
    root = int(skeleton.roots[0])
    root_position = np.repeat(skeleton.heads[root][None], L, axis=0)
    owned = np.zeros(K, dtype=bool)
    for k in range(K):
        weight = np.where(ids == k, w, 0.0).sum(axis=1) ** PROCRUSTES_POWER
        mine = np.flatnonzero(weight > 1e-12)
        if mine.size < 3:
            continue
        a = weight[mine] / weight[mine].sum()
        x_mean = a @ rest[mine]
        y_mean = np.einsum("i,lid->ld", a, Y[:, mine])
        H = np.einsum("i,id,lie->lde", a, rest[mine] - x_mean, Y[:, mine] - y_mean[:, None])  # (L, 3, 3)
        U, _, Vt = np.linalg.svd(H)
        flip = np.sign(np.linalg.det(np.matmul(np.swapaxes(Vt, 1, 2), np.swapaxes(U, 1, 2))))
        D = np.zeros((L, 3, 3))
        D[:, 0, 0] = D[:, 1, 1] = 1.0
        D[:, 2, 2] = np.where(flip == 0, 1.0, flip)
        G[:, k] = np.swapaxes(Vt, 1, 2) @ D @ np.swapaxes(U, 1, 2)  # R = V D U^T
        owned[k] = True
        if k == root:
            root_position = np.einsum("lde,e->ld", G[:, k], skeleton.heads[root] - x_mean) + y_mean
    local = np.empty((L, K, 3, 3))
    for k in skeleton.order:  # parents first
        p = skeleton.parents[k]
        if p >= 0 and not owned[k]:
            G[:, k] = G[:, p]
        local[:, k] = G[:, k] if p < 0 else np.swapaxes(G[:, p], 1, 2) @ G[:, k]
    return matrix_to_quaternion(local), root_position


def _start_rotations(init, L: int, K: int) -> np.ndarray:
    if isinstance(init, str) and init == "rest":
        q = np.zeros((L, K, 4))
        q[..., 3] = 1.0
        return q
    if isinstance(init, str):
        raise ValueError(f"init must be None, 'rest' or rotations (K, 4) / (L, K, 4), found {init!r}")
    q = validate_quaternions(init, name="init")
    if q.shape == (K, 4):
        return np.repeat(q[None], L, axis=0)
    if q.shape != (L, K, 4):
        raise ValueError(f"init: expected ({K}, 4) or ({L}, {K}, 4) rotations, found {q.shape}")
    return q


def _start_offsets(root_position, L: int) -> np.ndarray:
    r = np.asarray(root_position, dtype=np.float64)
    if r.shape == (3,):
        r = np.repeat(r[None], L, axis=0)
    if r.shape != (L, 3):
        raise ValueError(f"init_root_position: expected (3,) or ({L}, 3), found {r.shape}")
    if not np.all(np.isfinite(r)):
        raise ValueError("init_root_position contains NaN or infinite values")
    return r
