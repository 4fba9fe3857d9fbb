"""The Levenberg-Marquardt pose fitter of warpskin.fitting: :class:`PoseFitter` steps all
frames of a batch through shared launches (FK, residuals, the normal equations from the
skinning Jacobian's 3x3 blocks, or the gradient through wp.Tape) and solves each frame's
(3K + 3)-unknown system on the host."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from warpskin.kernels import fitting as kf

from . import device as dev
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
