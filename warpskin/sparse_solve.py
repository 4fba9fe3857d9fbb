"""Factorizations of the symmetric positive definite systems warpskin solves.

Two engines, each where it wins (bench/run.py measures them on the hand upsampled
to 306k vertices):

- SuperLU (scipy), pivoting on the diagonal with minimum-degree ordering: the
  fastest back-substitution.
  Poisson stitching factors once and back-substitutes every frame, so it uses
  :func:`superlu_spd`.
- Sparse Cholesky: Eigen's SimplicialLLT through libigl's min_quad_with_fixed
  (half the arithmetic of an LU). Weights
  factor once and solve once, so :func:`cholesky` serves them; it falls back to
  SuperLU where libigl lacks that API.

- CHOLMOD (supernodal Cholesky) through cholespy, for Poisson stitching: on large
  meshes a much faster back-substitution than SuperLU's (bench/faces.py); it solves
  where its arrays live (CPU, or CUDA with the factor on
  the GPU) and takes Warp arrays through DLPack, so frames never leave the device.
  :func:`device_cholesky`; SuperLU where cholespy is not installed.

- A dense inverse on the device, for the small systems of per-face skinning on a GPU
  (a character's free vertices with every bone's handle fixed: 1.4k on the hand, 4.2k
  on the context-aware character): cholespy's CUDA solve is a chain of small
  triangular solves, latency-bound, while A^-1 b reads f^2 float32 once in one
  bandwidth-bound product. On such systems the whole per-face frame is faster with
  the dense inverse (bench/faces.py and bench/context.py, GPU rows), so it is the
  "auto" choice on CUDA for small systems (warpskin.stitching.DENSE_AUTO_MAX_FREE).
  :class:`DenseInverse`, up to DENSE_MAX_FREE free vertices.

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
    A + A^T) gave the least fill and the fastest factorization of SuperLU's
    orderings on the system above; a larger ``relax`` only slowed it down.
    """
    return spla.splu(
        A.tocsc(), permc_spec=ordering, diag_pivot_thresh=0.0, relax=1, panel_size=10, options={"SymmetricMode": True}
    )


class _LibiglCholesky:
    """A = L L^T by libigl's min_quad_with_fixed (Eigen SimplicialLLT, AMD ordering)."""

    def __init__(self, igl, A: sp.spmatrix):
        self._igl = igl
        self.shape = A.shape
        self._data = igl.min_quad_with_fixed_data()
        try:
            # with nothing known and no equality rows, this factors A itself
            igl.min_quad_with_fixed_precompute(
                A.tocsc(), np.zeros(0, dtype=np.int64), sp.csc_matrix((0, A.shape[0])), True, self._data
            )
        except RuntimeError as error:
            raise ValueError(
                f"sparse Cholesky failed on a {A.shape[0]}x{A.shape[0]} system: it is not positive definite ({error})"
            ) from None

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        rhs = np.asarray(rhs, dtype=np.float64)
        B = rhs.reshape(rhs.shape[0], -1)
        k = B.shape[1]
        # min_quad_with_fixed minimizes 1/2 z^T A z + z^T B, so A z = -B
        Z = self._igl.min_quad_with_fixed_solve(
            self._data, np.ascontiguousarray(-B), np.zeros((0, k)), np.zeros((0, k))
        )
        return Z.reshape(rhs.shape)


def cholesky(A: sp.spmatrix):
    """Factor a symmetric positive definite (f, f) matrix for one-off solves:
    sparse Cholesky through libigl when it offers min_quad_with_fixed_data
    (libigl >= 2.6), else :func:`superlu_spd`."""
    try:
        import igl
    except ImportError:
        igl = None
    if igl is None or not all(
        hasattr(igl, name)
        for name in ("min_quad_with_fixed_data", "min_quad_with_fixed_precompute", "min_quad_with_fixed_solve")
    ):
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
        raise ValueError(
            f"sparse Cholesky failed on a {A.shape[0]}x{A.shape[0]} system: it is not positive definite ({error})"
        ) from None


#: The dense engine's largest system: its float32 inverse takes 4 f^2 bytes (144 MB).
DENSE_MAX_FREE = 6000
#: Rows summed per thread in the dense multiply (kernels/dense.py).
DENSE_CHUNK = 32


class DenseInverse:
    """A^-1 of a symmetric positive definite (f, f) matrix, held on a Warp device as
    float32 (f, f), for ``solve(B, X)``: X += A^-1 B on (f, k) float64 Warp arrays
    there, k a multiple of 3, X zeroed by the caller. Factored on the host (LAPACK
    potrf, then potri for the inverse)."""

    def __init__(self, A: sp.spmatrix, *, device):
        from scipy.linalg import lapack

        f = A.shape[0]
        if f > DENSE_MAX_FREE:
            raise ValueError(f"the dense engine takes at most {DENSE_MAX_FREE} free vertices, found {f}")
        upper, info = lapack.dpotrf(sp.csr_matrix(A).toarray(), lower=False)
        if info != 0:
            raise ValueError(
                f"dense Cholesky failed on a {f}x{f} system: it is not positive definite (leading minor {info})"
            )
        inverse, info = lapack.dpotri(upper, lower=False)  # the upper triangle of A^-1
        inverse = np.triu(inverse) + np.triu(inverse, 1).T
        import warp as wp

        self.device = wp.get_device(device)
        self.inverse = wp.array(inverse.astype(np.float32), dtype=wp.float32, device=self.device)

    def solve(self, B, X) -> None:
        import warp as wp

        from warpskin.kernels import dense as kd

        f = self.inverse.shape[0]
        # one launch, also on the CPU: the chunks of a row meet in atomics
        wp.launch(
            kd.multiply_symmetric_chunks,
            dim=-(-f // DENSE_CHUNK) * f,
            inputs=[self.inverse, B, DENSE_CHUNK, 0],
            outputs=[X],
            device=self.device,
        )
