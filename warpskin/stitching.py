"""Poisson stitching: vertex positions whose per-face gradients best match the rest
gradients rotated per face (docs/math.md, section 6); which vertices it fixes
(:func:`select_anchors`) and how strongly it pulls the others toward DQS
(:func:`screening_strengths`).

minimize sum_f A_f || G_f V - G_f V0 R_f^T ||^2 with Dirichlet rows: K V = G^T A T with
K = G^T A G = -L (the cotangent Laplacian), K on the free vertices factorized once; each
frame's right-hand side is a Warp gather over each vertex's corners (no atomics), frames
batched as the columns of one right-hand side. Screening adds sum_i lambda_i |x_i - p_i|^2
(lambda_i = mu_i K_ii) toward per-frame targets p (per-face skinning passes its DQS
positions): the gradients set the local shape, the targets hold the low frequencies, so a
limb whose blended rotations drift along a joint band stays on its bone (bench/anchoring.py).

Engines: cholespy (CHOLMOD's factor on the stitcher's device: right-hand side, solve and
positions stay device arrays, :meth:`PoissonStitcher.stitch_device`); "dense", a small
system's inverse on the device applied by one multiply (on CUDA "auto" takes it up to
DENSE_AUTO_MAX_FREE free vertices); without either, SuperLU back-substitutes on the host.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import scipy.sparse as sp
import warp as wp

from warpskin.kernels import faces as kf

from . import device as dev
from .mesh import Mesh
from .operators import cotangent_edges, cotangent_laplacian_blocks, face_pieces, hat_gradients
from .sparse_solve import CHOLESPY_MAX_COLUMNS, DenseInverse, device_cholesky, superlu_spd

#: Per-face anchoring (select_anchors): "bones" or "root".
ANCHORINGS = ("bones", "root")
DEFAULT_ANCHORING = "bones"
#: Per-face screening mu (screening_strengths): a free vertex is pulled toward its DQS position
#: with weight mu_i K_ii, mu_i from 0 mid joint band to mu where one bone owns it. Stronger pulls
#: import DQS's flipped faces at a sharp fold; bench/anchoring.py's sweep chose this balance.
DEFAULT_SCREENING = 0.03

#: On the CPU, "auto" uses cholespy from this many free vertices on (see PoissonStitcher).
CHOLESPY_MIN_FREE = 50_000
#: On CUDA, "auto" uses the dense inverse up to this many free vertices: the largest system
#: measured (bench/context.py) plus a margin; above it cholespy (the dense setup grows as f^3).
DENSE_AUTO_MAX_FREE = 4500
#: The solve engines; "cholespy" and "dense" solve on the stitcher's device.
STITCH_ENGINES = ("auto", "cholespy", "dense", "superlu")


def _auto_engine(device, free: int) -> str:
    """The engine "auto" picks for ``free`` free vertices on a Warp device (measured:
    CHOLESPY_MIN_FREE, DENSE_AUTO_MAX_FREE)."""
    if device.is_cpu:
        return "cholespy" if free >= CHOLESPY_MIN_FREE else "superlu"
    return "dense" if free <= DENSE_AUTO_MAX_FREE else "cholespy"


class PoissonStitcher:
    """Prefactored stitching solve for one mesh and one set of fixed vertices.

    mesh : Mesh (n vertices, m faces)
    constrained : (c,) int vertex ids whose positions each frame prescribes;
        every connected piece must hold at least one (else ValueError).
    device : Warp device for the right-hand-side kernel (and the solve, engines
        "cholespy" and "dense").
    engine : "auto", "cholespy", "dense" (the inverse of the free system on the device,
        up to DENSE_MAX_FREE free vertices) or "superlu". "auto" takes the dense inverse
        on CUDA up to DENSE_AUTO_MAX_FREE free vertices, cholespy (where installed) on
        CUDA above that and on the CPU from CHOLESPY_MIN_FREE free vertices; below that
        SuperLU's host solve is faster (bench/faces.py compares the engines on the CPU:
        cholespy's setup costs more than it saves on small meshes).
    threads : CPU threads for chunked launches (None: every core)
    screening : mu >= 0, a number or (n,) per vertex; where mu_i > 0 the free vertex i
        is pulled toward a target position (given with each frame) with weight
        mu_i K_ii (module docstring)

    Attributes: ``constrained`` (c,), ``free`` (f,) vertex ids, ``free_system`` the
    (f, f) scipy matrix factored (K restricted to the free vertices), ``engine``,
    ``launcher`` (the device and threads its kernels run with), ``screening`` (True
    when any free vertex is pulled toward a target).
    """

    def __init__(
        self,
        mesh: Mesh,
        constrained,
        *,
        device=None,
        engine: str = "auto",
        threads: int | None = None,
        screening: float = 0.0,
    ):
        if engine not in STITCH_ENGINES:
            raise ValueError(f"engine must be one of {STITCH_ENGINES}, found {engine!r}")
        n = mesh.num_vertices
        mu = (
            np.broadcast_to(np.asarray(screening, dtype=np.float64), (n,))
            if np.ndim(screening) == 0
            else np.asarray(screening, np.float64)
        )
        if mu.shape != (n,) or not np.all(np.isfinite(mu)) or np.any(mu < 0):
            raise ValueError(
                f"screening must be finite numbers >= 0, one or one per vertex ({n},); found shape {mu.shape}, "
                f"min {np.min(mu) if mu.size else 'none'}"
            )
        self.mesh = mesh
        self.launcher = dev.Launcher(device, threads)
        self.device = self.launcher.device
        c = np.unique(np.asarray(constrained, dtype=np.int64))
        if c.size == 0:
            raise ValueError("Poisson stitching needs at least one constrained vertex (translation is free otherwise)")
        if c.min() < 0 or c.max() >= n:
            raise ValueError(f"constrained vertex ids must lie in 0..{n - 1}, found {c.min()}..{c.max()}")
        edges = cotangent_edges(mesh.vertices, mesh.faces)  # one pass for the pieces and the Laplacian
        pieces = face_pieces(n, mesh.faces, edges=edges)
        loose = np.setdiff1d(np.unique(pieces), pieces[c])
        if loose.size:
            example = int(np.flatnonzero(pieces == loose[0])[0])
            raise ValueError(
                f"Poisson stitching: {loose.size} connected pieces have no constrained vertex "
                f"(e.g. the piece of vertex {example}); their position would be undefined"
            )
        self.constrained = c
        is_free = np.ones(n, dtype=bool)
        is_free[c] = False
        self.free = np.flatnonzero(is_free)
        L_ff, L_fc = cotangent_laplacian_blocks(mesh.vertices, mesh.faces, is_free, edges=edges)
        self._K_fc = sp.csr_matrix(-L_fc)
        d = self.device
        K_ff = sp.csr_matrix(-L_ff)
        # screening weights lambda_i = mu_i K_ii on the free rows, 0 on the constrained ones
        lam = np.zeros(n)
        lam[self.free] = mu[self.free] * K_ff.diagonal()
        self.screening = bool(np.any(lam > 0))
        self._screening_weights = (
            dev.to_warp(lam, wp.float32, device=d, name="screening weights") if self.screening else None
        )
        # factored once, back-substituted every frame (sparse_solve.py): CHOLMOD on the
        # device (a GPU, or a large system on the CPU), a dense inverse for a small system
        # on a GPU, else SuperLU
        self.free_system = (K_ff + sp.diags(lam[self.free])).tocsr() if self.screening else K_ff
        f = self.free.size
        wanted = engine if engine != "auto" else _auto_engine(d, f)
        self._device_factor = None
        if f and wanted == "dense":
            self._device_factor = DenseInverse(self.free_system, device=d)
        elif f and wanted == "cholespy":
            self._device_factor = device_cholesky(self.free_system, device=d)
            if engine == "cholespy" and self._device_factor is None:
                raise ValueError("engine='cholespy' needs cholespy (pip install cholespy)")
        self._factor = superlu_spd(self.free_system) if (f and self._device_factor is None) else None
        self.engine = wanted if self._device_factor is not None else "superlu"
        self._free_ids = dev.to_warp(self.free, wp.int32, device=d)
        self._constrained_ids = dev.to_warp(c, wp.int32, device=d)
        self._coupling = (
            dev.to_warp(self._K_fc.indptr, wp.int32, device=d),
            dev.to_warp(self._K_fc.indices, wp.int32, device=d),
            wp.array(self._K_fc.data.astype(np.float64), dtype=wp.float64, device=d),
        )

        # corner vectors c_(f,i) = A_f sum_j (grad phi_i . grad phi_j) v0_j, in CSR by vertex
        grads, areas = hat_gradients(mesh.vertices, mesh.faces)
        stiffness = areas[:, None, None] * np.einsum("fid,fjd->fij", grads, grads)  # (m, 3, 3)
        corner_vectors = np.einsum("fij,fjd->fid", stiffness, mesh.vertices[mesh.faces])  # (m, 3, 3)
        vertex_of_corner = mesh.faces.reshape(-1)
        order = np.argsort(vertex_of_corner, kind="stable")
        offsets = np.zeros(n + 1, dtype=np.int64)
        np.cumsum(np.bincount(vertex_of_corner, minlength=n), out=offsets[1:])
        self._offsets = dev.to_warp(offsets, wp.int32, device=d)
        self._corner_faces = dev.to_warp(order // 3, wp.int32, device=d)
        self._corner_vectors = dev.to_warp(corner_vectors.reshape(-1, 3)[order], wp.vec3, device=d)

    @property
    def solves_on_device(self) -> bool:
        """True when the solve runs on the stitcher's device (engines cholespy and dense)."""
        return self.engine in ("cholespy", "dense")

    @property
    def graph_capturable(self) -> bool:
        """True when a stitch is Warp launches only (engine dense), so a CUDA graph can
        record it (warpskin.replay); cholespy's solve launches kernels of its own and
        SuperLU's runs on the host."""
        return self.engine == "dense"

    def right_hand_side(self, face_transforms: wp.array, num_frames: int, targets=None) -> wp.array:
        """(L*n,) vec3 device array G^T A T for per-face rotations ((L*m,) wp.quat)
        or general per-face linear maps ((L*m,) wp.mat33), on the device; with
        screening, plus Lambda p for the targets p, host (L, n, 3) or device (L*n,) vec3."""
        n, m = self.mesh.num_vertices, self.mesh.num_faces
        if face_transforms.shape != (num_frames * m,):
            raise ValueError(
                f"stitch: expected {num_frames} x {m} face transforms, found shape {face_transforms.shape}"
            )
        if self.screening and targets is None:
            raise ValueError("stitch: this stitcher pulls vertices toward targets (screening); pass targets")
        if not self.screening and targets is not None:
            raise ValueError(
                "stitch: targets were given to a stitcher without screening (PoissonStitcher(..., screening=mu))"
            )
        rhs = wp.empty(num_frames * n, dtype=wp.vec3, device=self.device)
        self.launcher.launch(
            kf.gather_poisson_rhs,
            num_frames * n,
            [self._offsets, self._corner_faces, self._corner_vectors, face_transforms, m],
            [rhs],
        )
        if self.screening:
            self.launcher.launch(
                kf.add_screening,
                num_frames * n,
                [self._device_targets(targets, num_frames), self._screening_weights],
                [rhs],
            )
        return rhs

    def _device_targets(self, targets, num_frames: int) -> wp.array:
        """Screening targets as a (L*n,) vec3 device array (host (L, n, 3) uploaded)."""
        n = self.mesh.num_vertices
        if isinstance(targets, wp.array):
            if targets.shape != (num_frames * n,) or targets.dtype != wp.vec3:
                raise ValueError(f"stitch: expected ({num_frames * n},) vec3 screening targets, found {targets.shape}")
            return targets
        p = np.asarray(targets, dtype=np.float64)
        if p.shape != (num_frames, n, 3):
            raise ValueError(f"stitch: expected screening targets ({num_frames}, {n}, 3), found {p.shape}")
        return dev.to_warp(p.reshape(-1, 3), wp.vec3, device=self.device, name="screening targets")

    def solve(self, rhs, fixed_positions) -> np.ndarray:
        """Back-substitute: rhs (L, n, 3) and fixed positions (L, c, 3) -> (L, n, 3) float64."""
        rhs = np.asarray(rhs, dtype=np.float64)
        fixed = np.asarray(fixed_positions, dtype=np.float64)
        L, n = rhs.shape[0], self.mesh.num_vertices
        if rhs.shape != (L, n, 3) or fixed.shape != (L, self.constrained.size, 3):
            raise ValueError(
                f"stitch: expected rhs ({L}, {n}, 3) and fixed ({L}, {self.constrained.size}, 3), found "
                f"{rhs.shape}, {fixed.shape}"
            )
        if self.solves_on_device:
            return (
                self.solve_device(dev.to_warp(rhs.reshape(-1, 3), wp.vec3, device=self.device, name="rhs"), fixed)
                .numpy()
                .astype(np.float64)
                .reshape(L, n, 3)
            )
        out = np.empty((L, n, 3))
        out[:, self.constrained] = fixed
        if self._factor is not None:
            # frames and coordinates side by side as the columns of one right-hand side
            Bf = rhs[:, self.free].transpose(1, 0, 2).reshape(self.free.size, 3 * L)
            Bc = fixed.transpose(1, 0, 2).reshape(self.constrained.size, 3 * L)
            X = self._factor.solve(np.ascontiguousarray(Bf - self._K_fc @ Bc))
            out[:, self.free] = X.reshape(self.free.size, L, 3).transpose(1, 0, 2)
        return out

    def solve_device(self, rhs: wp.array, fixed_positions) -> wp.array:
        """Back-substitute on the device (engines "cholespy", "dense"): rhs (L*n,) vec3 device array
        and fixed positions, host (L, c, 3) or a (L*c,) vec3 device array -> positions
        (L*n,) vec3 device array."""
        if not self.solves_on_device:
            raise ValueError(
                "solve_device needs a device engine (cholespy or dense); this stitcher solves with SuperLU on the host"
            )
        n, c, f = self.mesh.num_vertices, self.constrained.size, self.free.size
        d = self.device
        if isinstance(fixed_positions, wp.array):
            fixed_dev = fixed_positions
            L = rhs.shape[0] // n
            found = fixed_dev.shape
            ok = fixed_dev.shape == (L * c,) and fixed_dev.dtype == wp.vec3
        else:
            fixed = np.asarray(fixed_positions, dtype=np.float64)
            L = fixed.shape[0]
            found = fixed.shape
            ok = fixed.shape == (L, c, 3)
            fixed_dev = dev.to_warp(fixed.reshape(-1, 3), wp.vec3, device=d, name="fixed positions") if ok else None
        if not ok or rhs.shape != (L * n,):
            raise ValueError(
                f"stitch: expected rhs ({L * n},) and fixed ({L}, {c}, 3) or ({L * c},) vec3, found "
                f"{rhs.shape}, {found}"
            )
        out = wp.empty(L * n, dtype=wp.vec3, device=d)
        self.launcher.launch(kf.place_constrained, L * c, [fixed_dev, self._constrained_ids, n], [out])
        block = CHOLESPY_MAX_COLUMNS // 3  # frames per solve call
        for first in range(0, L, block):
            frames = min(block, L - first)
            packed = wp.empty((f, 3 * frames), dtype=wp.float64, device=d)
            solution = wp.zeros((f, 3 * frames), dtype=wp.float64, device=d)
            self.launcher.launch(
                kf.pack_free_rhs, f * frames, [rhs, fixed_dev, self._free_ids, *self._coupling, n, c, first], [packed]
            )
            self._device_factor.solve(packed, solution)
            self.launcher.launch(kf.unpack_free_solution, f * frames, [solution, self._free_ids, n, first], [out])
        return out

    def stitch_device(self, face_transforms, fixed_positions, targets=None) -> wp.array:
        """Positions (L*n,) vec3 on the device from per-face transforms (see :meth:`stitch`)."""
        fixed = np.asarray(fixed_positions, dtype=np.float64)
        face_transforms = self._face_transforms(face_transforms, fixed.shape[0])
        rhs = self.right_hand_side(face_transforms, fixed.shape[0], targets)
        return self.solve_device(rhs, fixed)

    def stitch(self, face_transforms, fixed_positions, targets=None) -> np.ndarray:
        """Positions (L, n, 3) float64 from per-face rotations (L, m, 4) xyzw or linear
        maps (L, m, 3, 3) on the host, or their flat device arrays (L*m,); targets
        (L, n, 3) (or (L*n,) vec3 on the device) only with screening."""
        fixed = np.asarray(fixed_positions, dtype=np.float64)
        L = fixed.shape[0]
        if self.solves_on_device:
            return (
                self.stitch_device(face_transforms, fixed, targets)
                .numpy()
                .astype(np.float64)
                .reshape(L, self.mesh.num_vertices, 3)
            )
        face_transforms = self._face_transforms(face_transforms, L)
        rhs = self.right_hand_side(face_transforms, L, targets).numpy().reshape(L, self.mesh.num_vertices, 3)
        return self.solve(rhs, fixed)

    def _face_transforms(self, face_transforms, L: int) -> wp.array:
        """Host (L, m, 4) / (L, m, 3, 3) face transforms as a flat device array; device arrays pass."""
        m = self.mesh.num_faces
        if not isinstance(face_transforms, wp.array):
            a = np.asarray(face_transforms, dtype=np.float64)
            if a.shape == (L, m, 4):
                face_transforms = dev.to_warp(a.reshape(-1, 4), wp.quat, device=self.device, name="face_rotations")
            elif a.shape == (L, m, 3, 3):
                face_transforms = dev.to_warp(a.reshape(-1, 3, 3), wp.mat33, device=self.device, name="face_matrices")
            else:
                raise ValueError(
                    f"face transforms: expected ({L}, {m}, 4) quaternions or ({L}, {m}, 3, 3) matrices, found {a.shape}"
                )
        return face_transforms


# ------------------------------------------------------------ anchors and screening
class Anchors(NamedTuple):
    """Vertices the Poisson stitching fixes: ``vertices`` (c,) int64 ids and ``bones``
    (c,) int64 the bone whose transform places each."""

    vertices: np.ndarray
    bones: np.ndarray


def screening_strengths(weights, screening: float) -> np.ndarray:
    """(n,) mu_i = screening * ramp: 0 where a vertex's heaviest weight is 1/2 or less
    (the middle of a joint band stays free for the per-face rotations), rising
    linearly to ``screening`` for a vertex one bone owns. weights (n, K)."""
    heaviest = np.asarray(weights, dtype=np.float64).max(axis=1)
    return screening * np.clip(2.0 * heaviest - 1.0, 0.0, 1.0)


def select_anchors(mesh: Mesh, weights, skeleton, anchoring: str = DEFAULT_ANCHORING) -> Anchors:
    """The vertices per-face stitching fixes, each placed by its bone's transform.

    anchoring "root" (the handout's formulation): in each connected piece, the
    vertices fully owned (weight 1) by the shallowest bone that fully owns any.
    "bones": the fully owned vertices of every bone, so that blending and stitching
    act in the joint bands only and limbs stay on their bones; a bone that owns no
    vertex fully (artist weights often split a whole limb 0.6 / 0.4) is held at the
    vertices it dominates with its largest weight. Either way a piece with no fully
    owned vertex is held by its single heaviest vertex.
    """
    W = np.asarray(weights, dtype=np.float64)
    dominant = W.argmax(axis=1)
    heaviest = W[np.arange(W.shape[0]), dominant]
    full = heaviest >= 1.0 - 1e-9
    if anchoring == "bones":
        full |= most_owned_by_unanchored_bones(dominant, heaviest, full)
    depth = skeleton.depths()
    pieces = face_pieces(mesh.num_vertices, mesh.faces, mesh.vertices)
    order = np.argsort(pieces, kind="stable")
    bounds = np.flatnonzero(np.diff(pieces[order])) + 1
    anchors = []
    for members in np.split(order, bounds):
        owned = members[full[members]]
        if owned.size and anchoring == "bones":
            anchors.append(owned)
        elif owned.size:
            shallow = depth[dominant[owned]].min()
            anchors.append(owned[depth[dominant[owned]] == shallow])
        else:
            anchors.append(members[[np.argmax(W[members].max(axis=1))]])
    vertices = np.sort(np.concatenate(anchors))
    return Anchors(vertices, dominant[vertices])


def most_owned_by_unanchored_bones(dominant, heaviest, full, *, tolerance: float = 1e-3) -> np.ndarray:
    """(n,) bool: for each bone that dominates some vertex but owns none fully, the
    vertices it dominates with (within ``tolerance`` relative) its largest weight.
    dominant (n,) each vertex's heaviest bone, heaviest (n,) that weight, full (n,) bool.
    On Fox.glb (legs weighted 0.6 / 0.4 from hip to paw) this holds 8 more bones and
    brings per-face closer to DQS (bench/anchoring.py)."""
    K = int(dominant.max()) + 1 if dominant.size else 0
    anchored = np.bincount(dominant[full], minlength=K) > 0
    best = np.zeros(K)
    np.maximum.at(best, dominant, heaviest)
    return ~anchored[dominant] & (heaviest >= (1.0 - tolerance) * best[dominant])
