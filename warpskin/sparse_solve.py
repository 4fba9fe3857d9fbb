"""Factorizations of the symmetric positive definite systems warpskin solves.

Two engines, each where it wins. Measured on the 109k free vertices of the hand
upsampled to 306k (bench/run.py, 20 right-hand sides):

- SuperLU (scipy), pivoting on the diagonal with minimum-degree ordering:
  factor 0.35 s, then the fastest back-substitution (0.13 s for 20 columns).
  Poisson stitching factors once and back-substitutes every frame, so it uses
  :func:`superlu_spd`.
- Sparse Cholesky: Eigen's SimplicialLLT through libigl's min_quad_with_fixed,
  factor 0.20 s (half the arithmetic of an LU), 20 columns in 0.19 s. Weights
  factor once and solve once, so :func:`cholesky` serves them; it falls back to
  SuperLU where libigl lacks that API.

- CHOLMOD (supernodal Cholesky) through cholespy, for Poisson stitching: on the
  2-core CPU and the 306k-vertex hand (10% of the vertices fixed), 2.7x faster
  back-substitution than SuperLU for one frame (3 columns, 37 vs 98 ms) and 3.1x
  for 32 frames; it solves where its arrays live (CPU, or CUDA with the factor on
  the GPU) and takes Warp arrays through DLPack, so frames never leave the device.
  :func:`device_cholesky`; SuperLU where cholespy is not installed.

superlu_spd and cholesky return an object with ``solve(rhs)`` for rhs (f,) or
(f, k) float64.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla


def superlu_spd(A: sp.spmatrix, *, ordering: str = "MMD_AT_PLUS_A"):
    """SuperLU LU of a symmetric positive definite (f, f) matrix, pivoting on the diagonal.

    ordering: SuperLU's column ordering. "MMD_AT_PLUS_A" (minimum degree on
    A + A^T) gives the least fill and the fastest factorization: on the system
    above 6.0M entries in L + U and 0.35 s, against COLAMD 7.5M / 0.45 s and
    MMD_ATA 8.3M / 0.52 s; a larger ``relax`` only slows it down.
    """
    return spla.splu(A.tocsc(), permc_spec=ordering, diag_pivot_thresh=0.0, relax=1, panel_size=10, options={"SymmetricMode": True})


class _LibiglCholesky:
    """A = L L^T by libigl's min_quad_with_fixed (Eigen SimplicialLLT, AMD ordering)."""

    def __init__(self, igl, A: sp.spmatrix):
        self._igl = igl
        self.shape = A.shape
        self._data = igl.min_quad_with_fixed_data()
        try:
            # with nothing known and no equality rows, this factors A itself
            igl.min_quad_with_fixed_precompute(A.tocsc(), np.zeros(0, dtype=np.int64), sp.csc_matrix((0, A.shape[0])), True, self._data)
        except RuntimeError as error:
            raise ValueError(f"sparse Cholesky failed on a {A.shape[0]}x{A.shape[0]} system: it is not positive definite ({error})") from None

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        rhs = np.asarray(rhs, dtype=np.float64)
        B = rhs.reshape(rhs.shape[0], -1)
        k = B.shape[1]
        # min_quad_with_fixed minimizes 1/2 z^T A z + z^T B, so A z = -B
        Z = self._igl.min_quad_with_fixed_solve(self._data, np.ascontiguousarray(-B), np.zeros((0, k)), np.zeros((0, k)))
        return Z.reshape(rhs.shape)


def cholesky(A: sp.spmatrix):
    """Factor a symmetric positive definite (f, f) matrix for one-off solves:
    sparse Cholesky through libigl when it offers min_quad_with_fixed_data
    (libigl >= 2.6), else :func:`superlu_spd`."""
    try:
        import igl
    except ImportError:
        igl = None
    if igl is None or not all(hasattr(igl, name) for name in ("min_quad_with_fixed_data", "min_quad_with_fixed_precompute", "min_quad_with_fixed_solve")):
        return superlu_spd(A)
    try:
        return _LibiglCholesky(igl, A)
    except TypeError:  # a libigl whose bindings take other arguments
        return superlu_spd(A)


#: cholespy solves at most this many right-hand-side columns per call.
CHOLESPY_MAX_COLUMNS = 126


def device_cholesky(A: sp.spmatrix, *, device):
    """CHOLMOD factor of a symmetric positive definite (f, f) matrix held on the Warp
    ``device``, for ``solve(B, X)`` on (f, k <= CHOLESPY_MAX_COLUMNS) float64 Warp
    arrays there; None when cholespy is not installed (then use superlu_spd)."""
    try:
        from cholespy import CholeskySolverD, MatrixType
    except ImportError:
        return None
    import warp as wp

    coo = sp.coo_matrix(A)
    try:
        return CholeskySolverD(
            A.shape[0],
            wp.array(coo.row.astype(np.int32), dtype=wp.int32, device=device),
            wp.array(coo.col.astype(np.int32), dtype=wp.int32, device=device),
            wp.array(coo.data.astype(np.float64), dtype=wp.float64, device=device),
            MatrixType.COO,
        )
    except (RuntimeError, ValueError) as error:
        raise ValueError(f"sparse Cholesky failed on a {A.shape[0]}x{A.shape[0]} system: it is not positive definite ({error})") from None
