"""Poisson stitching: vertex positions whose per-face gradients best match the
rest gradients rotated per face (../shared/MATH.md, section 6).

minimize sum_f A_f || G_f V - G_f V0 R_f^T ||^2 with Dirichlet rows, i.e.
K V = G^T A T with K = G^T A G = -L (the cotangent Laplacian). K restricted to
the free vertices is factorized once; each frame builds its right-hand side in
a Warp kernel (a gather over each vertex's corners, no atomics) and
back-substitutes, frames batched as columns of one matrix right-hand side.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import warp as wp

from . import device as dev
from .mesh import Mesh
from .operators import cotangent_edges, cotangent_laplacian_blocks, face_pieces, hat_gradients
from .sparse_solve import superlu_spd
from warpskin.kernels import faces as kf


class PoissonStitcher:
    """Prefactored stitching solve for one mesh and one set of fixed vertices.

    mesh : Mesh (n vertices, m faces)
    constrained : (c,) int vertex ids whose positions each frame prescribes;
        every connected piece must hold at least one (else ValueError).
    device : Warp device for the right-hand-side kernel.
    """

    def __init__(self, mesh: Mesh, constrained, *, device=None):
        self.mesh = mesh
        self.device = dev.get_device(device)
        n, m = mesh.num_vertices, mesh.num_faces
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
        self._K_fc = -L_fc
        # factored once, back-substituted every frame: SuperLU's is the fastest (sparse_solve.py)
        self._factor = superlu_spd(-L_ff) if self.free.size else None

        # corner vectors c_(f,i) = A_f sum_j (grad phi_i . grad phi_j) v0_j, in CSR by vertex
        grads, areas = hat_gradients(mesh.vertices, mesh.faces)
        stiffness = areas[:, None, None] * np.einsum("fid,fjd->fij", grads, grads)  # (m, 3, 3)
        corner_vectors = np.einsum("fij,fjd->fid", stiffness, mesh.vertices[mesh.faces])  # (m, 3, 3)
        vertex_of_corner = mesh.faces.reshape(-1)
        order = np.argsort(vertex_of_corner, kind="stable")
        offsets = np.zeros(n + 1, dtype=np.int64)
        np.cumsum(np.bincount(vertex_of_corner, minlength=n), out=offsets[1:])
        d = self.device
        self._offsets = dev.to_warp(offsets, wp.int32, device=d)
        self._corner_faces = dev.to_warp(order // 3, wp.int32, device=d)
        self._corner_vectors = dev.to_warp(corner_vectors.reshape(-1, 3)[order], wp.vec3, device=d)

    def right_hand_side(self, face_transforms: "wp.array", num_frames: int, *, threads=None) -> "wp.array":
        """(L*n,) vec3 device array G^T A T for per-face rotations ((L*m,) wp.quat)
        or general per-face linear maps ((L*m,) wp.mat33), on the device."""
        n, m = self.mesh.num_vertices, self.mesh.num_faces
        if face_transforms.shape != (num_frames * m,):
            raise ValueError(f"stitch: expected {num_frames} x {m} face transforms, found shape {face_transforms.shape}")
        rhs = wp.empty(num_frames * n, dtype=wp.vec3, device=self.device)
        dev.launch(
            kf.gather_poisson_rhs,
            num_frames * n,
            [self._offsets, self._corner_faces, self._corner_vectors, face_transforms, m],
            [rhs],
            device=self.device,
            threads=threads,
        )
        return rhs

    def solve(self, rhs, fixed_positions) -> np.ndarray:
        """Back-substitute: rhs (L, n, 3) and fixed positions (L, c, 3) -> (L, n, 3) float64."""
        rhs = np.asarray(rhs, dtype=np.float64)
        fixed = np.asarray(fixed_positions, dtype=np.float64)
        L, n = rhs.shape[0], self.mesh.num_vertices
        if rhs.shape != (L, n, 3) or fixed.shape != (L, self.constrained.size, 3):
            raise ValueError(f"stitch: expected rhs ({L}, {n}, 3) and fixed ({L}, {self.constrained.size}, 3), found {rhs.shape}, {fixed.shape}")
        out = np.empty((L, n, 3))
        out[:, self.constrained] = fixed
        if self._factor is not None:
            # frames and coordinates side by side as the columns of one right-hand side
            Bf = rhs[:, self.free].transpose(1, 0, 2).reshape(self.free.size, 3 * L)
            Bc = fixed.transpose(1, 0, 2).reshape(self.constrained.size, 3 * L)
            X = self._factor.solve(np.ascontiguousarray(Bf - self._K_fc @ Bc))
            out[:, self.free] = X.reshape(self.free.size, L, 3).transpose(1, 0, 2)
        return out

    def stitch(self, face_transforms, fixed_positions, *, threads=None) -> np.ndarray:
        """Positions (L, n, 3) from per-face rotations (L, m, 4) xyzw or linear
        maps (L, m, 3, 3) on the host, or their flat device arrays (L*m,)."""
        fixed = np.asarray(fixed_positions, dtype=np.float64)
        L, m = fixed.shape[0], self.mesh.num_faces
        if not isinstance(face_transforms, wp.array):
            a = np.asarray(face_transforms, dtype=np.float64)
            if a.shape == (L, m, 4):
                face_transforms = dev.to_warp(a.reshape(-1, 4), wp.quat, device=self.device, name="face_rotations")
            elif a.shape == (L, m, 3, 3):
                face_transforms = dev.to_warp(a.reshape(-1, 3, 3), wp.mat33, device=self.device, name="face_matrices")
            else:
                raise ValueError(f"face transforms: expected ({L}, {m}, 4) quaternions or ({L}, {m}, 3, 3) matrices, found {a.shape}")
        rhs = self.right_hand_side(face_transforms, L, threads=threads).numpy().reshape(L, -1, 3)
        return self.solve(rhs, fixed)
