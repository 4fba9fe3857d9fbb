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
import warp as wp

from warpskin.kernels import fitting as kf

from . import device as dev
from .rotations import matrix_to_quaternion, validate_quaternions
from .skinning import Skinner

METHODS = ("lbs", "dqs")
#: Frames per batch are capped so that the Jacobian blocks (frames x n x chain x 36
#: bytes) stay near this many bytes.
BATCH_BYTES = 256 * 2**20
#: A frame stops after this many rejected steps in a row (each multiplies the damping by 4).
MAX_REJECTIONS = 12
#: A frame stops once its RMS falls below this share of the skeleton's size, a few times
#: the float32 rounding of the shapes. At 1e-6 it stopped early enough that the root was
#: off by more than 1e-5 of the size on 10 of 6,000 random-rig fits (tests/test_fitting.py's
#: recovery rig, seeds 0-2999, LBS and DQS); at 5e-7 on none. 2e-7 is inside the rounding
#: (fits of the hand stall at 1.4-1.9e-7 and stop only by rejected steps: 8-13 steps
#: from the Procrustes start on 6 of 150 random poses, against 3 at 5e-7).
RMS_FLOOR = 5e-7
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


class PoseFitter:
    """The device data of one skinned skeleton, and LM steps over batches of frames.

    skinner : Skinner with a skeleton (K bones) and at most 8 influences per vertex
    method : "lbs" or "dqs"
    """

    def __init__(self, skinner: Skinner, method: str = "lbs"):
        if method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, found {method!r}")
        skeleton = skinner.skeleton
        if skeleton is None:
            raise ValueError("fitting needs the Skinner's skeleton (Skinner(..., skeleton=...))")
        if skinner.num_influences > kf.MAX_FIT_INFLUENCES:
            raise ValueError(
                f"fitting takes at most {kf.MAX_FIT_INFLUENCES} influences per vertex, "
                f"the Skinner has {skinner.num_influences} (Skinner(..., max_influences=4))"
            )
        self.skinner, self.skeleton, self.method = skinner, skeleton, method
        self.device, self.launcher = skinner.device, skinner.launcher
        self.num_bones = skeleton.num_bones
        self.num_vertices = skinner.mesh.num_vertices
        self.num_unknowns = 3 * self.num_bones + 3
        d = self.device
        self.rest, self.bone_ids, self.bone_weights = skinner.device_arrays()
        self.heads = dev.to_warp(skeleton.heads, wp.vec3, device=d)
        self.parents = dev.to_warp(skeleton.parents, wp.int32, device=d)
        depths = skeleton.depths()
        self.levels = [
            dev.to_warp(np.flatnonzero(depths == level), wp.int32, device=d) for level in range(depths.max() + 1)
        ]
        self.order = dev.to_warp(skeleton.order, wp.int32, device=d)
        below = bones_below(skeleton.parents)
        ids, w = self.bone_ids.numpy(), self.bone_weights.numpy()
        chains = influence_chains(ids, w, below)
        self.chain_length = chains.shape[1]
        self.below = dev.to_warp(below, wp.int32, device=d)
        self.chains = dev.to_warp(chains, wp.int32, device=d)
        self.residual_kernel = kf.residual_lbs if method == "lbs" else kf.residual_dqs
        self.jacobian_kernel = kf.lbs_jacobian_blocks if method == "lbs" else kf.dqs_jacobian_blocks
        self.root_bone = int(skeleton.roots[0])

    @property
    def frames_per_batch(self) -> int:
        return max(1, BATCH_BYTES // (36 * self.num_vertices * max(1, self.chain_length)))

    # ------------------------------------------------------------------ passes
    def compose(self, local, increments, offsets, rotations, translations):
        """Global transforms (L, K) from relative rotations, increments and root offsets."""
        L = local.shape[0]
        for level in self.levels:
            wp.launch(
                kf.compose_level,
                dim=(L, level.shape[0]),
                inputs=[level, local, increments, offsets, self.heads, self.parents],
                outputs=[rotations, translations],
                device=self.device,
            )

    def posed(self, local, increments, offsets) -> Posed:
        """Global transforms (L, K) after ``increments`` (L, K) vec3 (None: zero) from
        relative rotations ``local`` (L, K) and root offsets (L,), in one launch
        (kernels/fitting.py compose_frames; untaped)."""
        L, K = local.shape
        d = self.device
        increments = wp.zeros((L, K), dtype=wp.vec3, device=d) if increments is None else increments
        posed = Posed(wp.empty((L, K), dtype=wp.quat, device=d), wp.empty((L, K), dtype=wp.vec3, device=d))
        wp.launch(
            kf.compose_frames,
            dim=L,
            inputs=[self.order, local, increments, offsets, self.heads, self.parents],
            outputs=[posed.rotations, posed.translations],
            device=d,
        )
        return posed

    def residuals(self, rotations, translations, targets, out):
        """(L, n) skinned vertices minus targets."""
        wp.launch(
            self.residual_kernel,
            dim=out.shape,
            inputs=[self.rest, self.bone_ids, self.bone_weights, rotations, translations, targets],
            outputs=[out],
            device=self.device,
        )

    def objective(self, residuals) -> np.ndarray:
        """(L,) float64 1/2 sum_i |r_i|^2."""
        totals = wp.zeros(residuals.shape[0], dtype=wp.float32, device=self.device)
        wp.launch(kf.sum_squares, dim=residuals.shape, inputs=[residuals], outputs=[totals], device=self.device)
        return totals.numpy().astype(np.float64)

    def gradient(self, state: FitState, targets) -> tuple[np.ndarray, np.ndarray]:
        """Objective (L,) and its gradient (L, 3K+3) with respect to the world-frame
        rotation increments of every bone and the root translation, at zero increment,
        through wp.Tape."""
        L, K = state.local.shape
        d = self.device
        increments = wp.zeros((L, K), dtype=wp.vec3, device=d, requires_grad=True)
        offsets = wp.clone(state.offsets, requires_grad=True)
        rotations = wp.zeros((L, K), dtype=wp.quat, device=d, requires_grad=True)
        translations = wp.zeros((L, K), dtype=wp.vec3, device=d, requires_grad=True)
        residuals = wp.zeros((L, self.num_vertices), dtype=wp.vec3, device=d, requires_grad=True)
        tape = wp.Tape()
        with tape:
            self.compose(state.local, increments, offsets, rotations, translations)
            self.residuals(rotations, translations, targets, residuals)
        value = self.objective(residuals)
        # d(1/2 |r|^2)/dr = r: seed the residuals' adjoint with themselves
        tape.backward(grads={residuals: wp.clone(residuals)})
        grad = np.concatenate([increments.grad.numpy().reshape(L, 3 * K), offsets.grad.numpy()], axis=1)
        tape.zero()
        state.rotations, state.translations = rotations, translations
        return value, grad.astype(np.float64)

    def linearize(self, state: FitState, targets, gradient: str = "closed-form"):
        """Objective (L,), gradient (L, 3K+3) and J^T J (L, 3K+3, 3K+3) at ``state``.

        gradient "tape": through wp.Tape (:meth:`gradient`); "closed-form": J^T r from the
        same Jacobian blocks as J^T J, which saves the taped pass (equal to float32
        rounding; tests/test_fitting.py checks both against central differences)."""
        if gradient == "tape":
            value, grad = self.gradient(state, targets)
            hessian, _ = self.normal_equations(state.rotations, state.translations)
            return value, grad, hessian
        if gradient != "closed-form":
            raise ValueError(f"gradient must be 'tape' or 'closed-form', found {gradient!r}")
        posed = self.posed(state.local, None, state.offsets)
        residuals = wp.empty((state.local.shape[0], self.num_vertices), dtype=wp.vec3, device=self.device)
        self.residuals(posed.rotations, posed.translations, targets, residuals)
        hessian, grad = self.normal_equations(posed.rotations, posed.translations, residuals)
        return self.objective(residuals), grad, hessian

    def normal_equations(self, rotations, translations, residuals=None):
        """J^T J (L, 3K+3, 3K+3) of the method at the given global transforms, and J^T r
        (L, 3K+3) when residuals (L, n) are given (zeros otherwise)."""
        L = rotations.shape[0]
        n, P, d = self.num_vertices, self.num_unknowns, self.device
        blocks = wp.empty((L, n, self.chain_length), dtype=wp.mat33, device=d)
        # chunks on whole frames: the accumulation adds into per-frame sums
        self.launcher.launch(
            self.jacobian_kernel,
            L * n,
            [self.rest, self.bone_ids, self.bone_weights, self.chains, self.below, self.heads, rotations, translations],
            [blocks],
            align=n,
        )
        hessian = wp.zeros((L, P, P), dtype=wp.float32, device=d)
        gradient = wp.zeros((L, P), dtype=wp.float32, device=d)
        if residuals is None:
            residuals = wp.zeros((L, n), dtype=wp.vec3, device=d)
        self.launcher.launch(
            kf.accumulate_normal_equations, L * n, [self.chains, blocks, residuals], [hessian, gradient], align=n
        )
        upper = hessian.numpy().astype(np.float64)
        block = np.arange(P) // 3
        strictly_upper = block[:, None] < block[None, :]
        return upper + np.swapaxes(upper * strictly_upper, 1, 2), gradient.numpy().astype(np.float64)

    def trial(self, state: FitState, offsets: np.ndarray, step: np.ndarray, targets):
        """After ``step`` (L, 3K+3) from ``state`` (whose root offsets are ``offsets`` (L, 3)
        on the host): objective (L,), relative rotations (L, K, 4) and root offsets (L, 3),
        float64 host arrays, and the trial point on the device (a :class:`Trial`, whose
        normal equations the next step needs where the step is taken)."""
        L, K = state.local.shape
        d = self.device
        increments = wp.array(step[:, : 3 * K].reshape(L, K, 3).astype(np.float32), dtype=wp.vec3, device=d)
        moved = (offsets + step[:, 3 * K :]).astype(np.float32)
        offsets_d = wp.array(moved, dtype=wp.vec3, device=d)
        posed = self.posed(state.local, increments, offsets_d)
        residuals = wp.empty((L, self.num_vertices), dtype=wp.vec3, device=d)
        self.residuals(posed.rotations, posed.translations, targets, residuals)
        local = wp.empty((L, K), dtype=wp.quat, device=d)
        wp.launch(kf.relative_rotations, dim=(L, K), inputs=[posed.rotations, self.parents], outputs=[local], device=d)
        point = Trial(FitState(local, offsets_d), posed, residuals)
        return self.objective(residuals), local.numpy().astype(np.float64), moved.astype(np.float64), point

    # ------------------------------------------------------------------ solve
    def fit(
        self,
        targets: np.ndarray,
        local: np.ndarray,
        offsets: np.ndarray,
        *,
        root_translation: bool = True,
        iterations: int = 50,
        tolerance: float = 1e-7,
        gradient: str = "closed-form",
    ):
        """Levenberg-Marquardt on L frames at once (gradient: see :meth:`linearize`).

        targets : (L, n, 3); local : (L, K, 4) unit xyzw start; offsets : (L, 3) root
        translations tau. Returns (local (L, K, 4), offsets (L, 3), history
        (steps + 1, L) RMS, steps (L,)). A frame stops when a step lowers its
        objective by less than ``tolerance`` of itself, MAX_REJECTIONS steps in a
        row fail to lower it, or its RMS falls below RMS_FLOOR of the skeleton's size.
        """
        L, K, n = targets.shape[0], self.num_bones, self.num_vertices
        d = self.device
        local, offsets = local.copy(), offsets.copy()
        damping = np.full(L, 1e-3)
        rejected = np.zeros(L, np.int64)  # consecutive rejected steps
        done = np.zeros(L, bool)
        steps = np.zeros(L, np.int64)
        floor = (RMS_FLOOR * self.skeleton.size) ** 2 * n / 2
        P = self.num_unknowns

        def upload(frames):
            return FitState(
                wp.array(local[frames].astype(np.float32), dtype=wp.quat, device=d),
                wp.array(offsets[frames].astype(np.float32), dtype=wp.vec3, device=d),
            )

        def upload_targets(frames):
            return wp.array(targets[frames].astype(np.float32), dtype=wp.vec3, device=d)

        # only the frames still moving take part in each step's launches
        active = np.arange(L)
        targets_d = upload_targets(active)
        state = upload(active)
        value = np.zeros(L)
        value[active], grad, hessian = self.linearize(state, targets_d, gradient)
        history = [np.sqrt(2 * value / n)]
        for _ in range(iterations):
            done |= value <= floor
            moving = ~done[active]
            if not moving.all():
                active, grad, hessian = active[moving], grad[moving], hessian[moving]
                if not active.size:
                    break
                targets_d, state = upload_targets(active), upload(active)
            if not root_translation:
                hessian[:, 3 * K :, :] = 0
                hessian[:, :, 3 * K :] = 0
                hessian[:, 3 * K :, 3 * K :] = np.eye(3)
                grad[:, 3 * K :] = 0
            diagonal = np.einsum("lii->li", hessian)
            scale = diagonal.max(axis=1, keepdims=True)
            system = hessian + (damping[active, None] * diagonal + 1e-9 * scale)[:, :, None] * np.eye(P)
            step = -np.linalg.solve(system, grad[:, :, None])[..., 0]
            new_value, new_local, new_offsets, point = self.trial(state, offsets[active], step, targets_d)
            old = value[active]
            better = new_value < old
            converged = better & (old - new_value <= tolerance * old)
            steps[active] += 1
            improved = active[better]
            local[improved], offsets[improved] = new_local[better], new_offsets[better]
            damping[active] = np.where(better, np.maximum(damping[active] / 3, 1e-9), damping[active] * 4)
            rejected[active] = np.where(better, 0, rejected[active] + 1)
            # MAX_REJECTIONS in a row: no step lowers the float32 objective any more
            done[active] |= converged | (rejected[active] >= MAX_REJECTIONS)
            # a rejected frame keeps its state, so its J^T J and gradient stand; where
            # every frame moved, the trial point already holds FK and residuals; a
            # batch where some moved linearizes all its frames again in one pass
            # (the targets are on the device for all of them)
            if better.all() and gradient == "closed-form":
                value[active] = new_value
                hessian, grad = self.normal_equations(point.posed.rotations, point.posed.translations, point.residuals)
                state = point.state
            elif better.any():
                state = upload(active)
                value[active], grad, hessian = self.linearize(state, targets_d, gradient)
            history.append(np.sqrt(2 * np.maximum(value, 0) / n))
        return local, offsets, np.array(history), steps


@dataclass
class Posed:
    """Global transforms of a batch: rotations (L, K) wp.quat, translations (L, K) wp.vec3."""

    rotations: wp.array
    translations: wp.array


@dataclass
class Trial:
    """A trial point on the device: its state, global transforms and residuals (L, n) wp.vec3."""

    state: FitState
    posed: Posed
    residuals: wp.array


@dataclass
class FitState:
    """Device state of a batch: relative rotations (L, K) wp.quat, root offsets (L,)
    wp.vec3, and the global transforms of the last taped pass."""

    local: wp.array
    offsets: wp.array
    rotations: wp.array = None
    translations: wp.array = None


def bones_below(parents: np.ndarray) -> np.ndarray:
    """(K, K) int32: [j, b] = 1 when bone b is bone j or one of its descendants."""
    K = len(parents)
    below = np.eye(K, dtype=np.int32)
    for b in range(K):
        j = parents[b]
        while j >= 0:
            below[j, b] = 1
            j = parents[j]
    return below


def influence_chains(ids: np.ndarray, weights: np.ndarray, below: np.ndarray) -> np.ndarray:
    """(n, A) int32: per vertex, every bone at or above one of its weighted influences
    (the bones whose rotation moves it), ascending, padded with -1."""
    n = ids.shape[0]
    moves = np.zeros((n, below.shape[0]), bool)
    for m in range(ids.shape[1]):
        hit = weights[:, m] > 0
        moves[hit] |= below[:, ids[hit, m]].T.astype(bool)
    A = max(1, int(moves.sum(axis=1).max(initial=1)))
    chains = np.full((n, A), -1, np.int32)
    rows, cols = np.nonzero(moves)
    slot = np.arange(len(rows)) - np.searchsorted(rows, rows)
    chains[rows, slot] = cols
    return chains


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
            f"target_vertices: expected (n, 3) or (L, n, 3) with n = {n} (the mesh's vertices), found {np.shape(target_vertices)}"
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
