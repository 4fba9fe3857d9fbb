"""Harmonic and biharmonic skinning weights, face weights, pruning, persistence.

For each bone k: L w_k = 0 on free vertices, w_k = 1 on handle H_k and 0 on the
other handles (docs/math.md, section 3). The constrained set is the same
for every bone, so one sparse factorization serves all K right-hand sides.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import scipy.sparse as sp

from .character import validate_handles
from .mesh import Mesh
from .operators import (
    CotangentEdges,
    barycentric_mass,
    cotangent_edges,
    cotangent_laplacian,
    cotangent_laplacian_blocks,
    face_pieces,
    intrinsic_delaunay_edges,
)
from .sparse_solve import cholesky, superlu_spd

UNHANDLED_CHOICES = ("auto", "error", "nearest")


def _first_few(ids, count: int = 5) -> str:
    """'[1, 2, 12] ' or '[1, 2, 12, 13, 14] and 9 more': a summary instead of a full list."""
    ids = [int(i) for i in ids]
    more = f" and {len(ids) - count} more" if len(ids) > count else ""
    return f"{ids[:count]}{more}"


class UnhandledPiecesError(ValueError):
    """Raised when connected pieces of the mesh hold no handle vertex."""


def attach_orphan_pieces(mesh: Mesh, bone_of: np.ndarray, edges, unhandled: str, skeleton) -> list:
    """Connected pieces without any handle vertex: UnhandledPiecesError (unhandled="error"),
    or each attached rigidly to its nearest bone, with a warning: ``bone_of`` (n,) is set
    to that bone on the piece's vertices. Returns the attachments [(vertex ids, bone)]."""
    pieces = face_pieces(mesh.num_vertices, mesh.faces, edges=edges)
    handled = np.zeros(pieces.max() + 1, dtype=bool)
    handled[pieces[bone_of >= 0]] = True
    orphans = np.flatnonzero(~handled)
    if not orphans.size:
        return []
    members = [np.flatnonzero(pieces == p) for p in orphans]
    described = ", ".join(f"{len(v)} vertices (e.g. vertex {v[0]})" for v in members[:10])
    more = "" if len(members) <= 10 else f" and {len(members) - 10} more"
    if unhandled == "error":
        raise UnhandledPiecesError(
            f"{len(members)} connected pieces of the mesh hold no handle vertex, so their weights are "
            f"undefined: {described}{more}. Add handles there, or pass the skeleton (unhandled='nearest') "
            f"to attach each piece rigidly to its nearest bone."
        )
    if skeleton is None:
        raise ValueError("unhandled='nearest' needs the skeleton to find each piece's nearest bone")
    from .handles import segment_distances

    attachments, chosen = [], []
    for v in members:
        bone = int(np.argmin(segment_distances(mesh.vertices[v], skeleton.heads, skeleton.tails).min(axis=0)))
        bone_of[v] = bone
        attachments.append((v, bone))
        chosen.append(f"{len(v)} vertices (vertex {v[0]}) -> bone {bone}")
    warnings.warn(
        f"{len(members)} mesh pieces hold no handle vertex; attached rigidly to the nearest bone: "
        + "; ".join(chosen[:10])
        + more,
        stacklevel=3,
    )
    return attachments


#: Factorizations HarmonicSolver can use.
ENGINES = ("cholesky", "superlu")
#: "cotan": the cotangent Laplacian (agrees with igl.harmonic); "intrinsic": the
#: intrinsic Delaunay Laplacian (warpskin.intrinsic), whose harmonic weights stay in [0, 1].
LAPLACIANS = ("cotan", "intrinsic")


class HarmonicSolver:
    """One factorization of the (bi)harmonic system for a mesh and its handles.

    mesh : Mesh (n vertices)
    handles : (n,) int bone id per vertex, -1 for free vertices
    num_bones : K (default: max handle id + 1)
    order : 1 harmonic (L), 2 biharmonic (L M^-1 L)
    unhandled : what to do with connected pieces that hold no handle vertex:
        "error" raises UnhandledPiecesError naming them; "nearest" attaches each
        rigidly to the bone nearest to it (needs ``skeleton``), with a warning;
        "auto" (default, the API and the command line alike): "nearest" when a
        skeleton is given, else "error".
    skeleton : Skeleton, needed for unhandled="nearest"
    engine : "cholesky" (default: a sparse Cholesky, SuperLU where libigl lacks it) or
        "superlu" (warpskin.sparse_solve)
    laplacian : "cotan" (default) or "intrinsic" (see LAPLACIANS and
        :func:`warpskin.operators.intrinsic_delaunay_edges`)
    edges : the mesh's :func:`warpskin.operators.cotangent_edges`, if already at hand
        (computed here when None)

    Attributes: ``constrained`` (c,) vertex ids with fixed values (handle
    vertices and vertices of attached pieces), ``free`` the rest, and
    ``attachments`` a list of (vertex ids, bone) for the pieces attached rigidly.
    """

    def __init__(
        self,
        mesh: Mesh,
        handles,
        *,
        num_bones: int | None = None,
        order: int = 1,
        unhandled: str = "auto",
        skeleton=None,
        engine: str = "cholesky",
        laplacian: str = "cotan",
        edges: CotangentEdges | None = None,
    ):
        if engine not in ENGINES:
            raise ValueError(f"engine must be one of {ENGINES}, found {engine!r}")
        if laplacian not in LAPLACIANS:
            raise ValueError(f"laplacian must be one of {LAPLACIANS}, found {laplacian!r}")
        if order not in (1, 2):
            raise ValueError(f"order must be 1 (harmonic) or 2 (biharmonic), found {order}")
        if unhandled not in UNHANDLED_CHOICES:
            raise ValueError(f"unhandled must be one of {UNHANDLED_CHOICES}, found {unhandled!r}")
        if unhandled == "auto":
            unhandled = "nearest" if skeleton is not None else "error"
        n = mesh.num_vertices
        h = np.asarray(handles)
        if num_bones is None:
            num_bones = skeleton.num_bones if skeleton is not None else int(np.max(h, initial=-1)) + 1
        self.num_bones = K = int(num_bones)
        if K < 1:
            raise ValueError("harmonic_weights needs at least one bone with handle vertices")
        self.handles = validate_handles(h, n, K, source="handles")
        self.mesh, self.order = mesh, order

        # boundary values: bone id per constrained vertex (attached pieces included)
        bone_of = self.handles.copy()
        # one cotangent pass: it also tells the pieces which faces are degenerate
        if edges is None:
            edges = cotangent_edges(mesh.vertices, mesh.faces)
        elif edges.rows.shape != (3 * mesh.num_faces,):
            raise ValueError(
                f"edges: expected the {3 * mesh.num_faces} entries of this mesh's cotangent_edges, found "
                f"{edges.rows.shape}"
            )
        self.attachments = attach_orphan_pieces(mesh, bone_of, edges, unhandled, skeleton)
        self.empty_bones = np.setdiff1d(np.arange(K), bone_of[bone_of >= 0])
        if self.empty_bones.size:
            warnings.warn(
                f"bones without handle vertices (zero weight everywhere): {self.empty_bones.size} of {K}, "
                f"{_first_few(self.empty_bones)}",
                stacklevel=2,
            )
        self.constrained = np.flatnonzero(bone_of >= 0)
        self.free = np.flatnonzero(bone_of < 0)
        self._bone_of = bone_of
        if laplacian == "intrinsic":
            # a harmonic solve reads only the free vertices' rows (biharmonic: all of L)
            rows = bone_of < 0 if order == 1 else None
            edges = intrinsic_delaunay_edges(mesh.vertices, mesh.faces, edges.nondegenerate, rows=rows)
        Q_ff, self._Q_fc = self._free_system(edges)
        # factored once, solved once: sparse Cholesky beats SuperLU here (sparse_solve.py)
        factor = cholesky if engine == "cholesky" else superlu_spd
        self._factor = factor(Q_ff) if self.free.size else None

    def _free_system(self, edges):
        """The energy's rows at the free vertices, split by column: (Q_ff, Q_fc) CSR."""
        mesh = self.mesh
        if self.order == 1:
            # only the free rows are needed: assemble them alone
            L_ff, L_fc = cotangent_laplacian_blocks(mesh.vertices, mesh.faces, self._bone_of < 0, edges=edges)
            return -L_ff, (-L_fc).tocsr()
        L = cotangent_laplacian(mesh.vertices, mesh.faces, edges=edges)
        mass = barycentric_mass(mesh.vertices, mesh.faces).diagonal()
        # a vertex whose faces all have zero area has no mass; give it a tiny one
        floor = 1e-12 * (mass.mean() if mass.size else 1.0)
        Q = (L @ sp.diags(1.0 / np.maximum(mass, floor)) @ L).tocsr()
        return Q[self.free][:, self.free], Q[self.free][:, self.constrained].tocsr()

    @property
    def factorization(self) -> str | None:
        """Which factorization solves the free system (its class name; None without free vertices)."""
        return None if self._factor is None else type(self._factor).__name__

    def boundary_values(self) -> np.ndarray:
        """(c, K) float64 one-hot values at the constrained vertices."""
        B = np.zeros((self.constrained.size, self.num_bones))
        B[np.arange(self.constrained.size), self._bone_of[self.constrained]] = 1.0
        return B

    def solve(self, boundary=None, *, progress=None) -> np.ndarray:
        """(n, K') weights for boundary values (c, K') (default: the one-hot handles).

        progress: None, or a callable told how many bones' columns were just solved
        (they go in blocks of SOLVE_BLOCK; both engines solve column by column
        inside, so blocks cost nothing extra)."""
        B = self.boundary_values() if boundary is None else np.asarray(boundary, dtype=np.float64)
        if B.ndim != 2 or B.shape[0] != self.constrained.size:
            raise ValueError(f"boundary: expected ({self.constrained.size}, K) values, found {B.shape}")
        W = np.zeros((self.mesh.num_vertices, B.shape[1]))
        W[self.constrained] = B
        if self._factor is not None:
            rhs = -(self._Q_fc @ B)
            step = B.shape[1] if progress is None else SOLVE_BLOCK
            for lo in range(0, B.shape[1], step):
                W[self.free, lo : lo + step] = self._factor.solve(np.ascontiguousarray(rhs[:, lo : lo + step]))
                if progress is not None:
                    progress(min(step, B.shape[1] - lo))
        if not np.all(np.isfinite(W)):
            raise ValueError("harmonic solve produced non-finite weights; the mesh may have degenerate regions")
        return W


#: Bones solved per call when a progress callback watches (HarmonicSolver.solve).
SOLVE_BLOCK = 4


def harmonic_weights(
    mesh: Mesh,
    handles,
    *,
    num_bones: int | None = None,
    order: int = 1,
    unhandled: str = "auto",
    skeleton=None,
    progress=None,
    engine: str = "cholesky",
    laplacian: str = "cotan",
) -> np.ndarray:
    """(n, K) float64 harmonic (order=1) or biharmonic (order=2) skinning weights.

    Rows sum to 1; a bone without handle vertices gets a zero column and a
    warning. See :class:`HarmonicSolver` for the arguments.
    """
    return HarmonicSolver(
        mesh,
        handles,
        num_bones=num_bones,
        order=order,
        unhandled=unhandled,
        skeleton=skeleton,
        engine=engine,
        laplacian=laplacian,
    ).solve(progress=progress)


def face_weights(faces, weights) -> np.ndarray:
    """(m, K) mean of the vertex weights (n, K) over each face's three vertices."""
    F = np.asarray(faces, dtype=np.int64)
    W = np.asarray(weights, dtype=np.float64)
    return W[F].mean(axis=1)


#: Rows per block in prune_influences: the (b, K) temporaries stay small.
PRUNE_BLOCK_ROWS = 65536


def prune_influences(weights, k: int = 4):
    """Top-k influences per row, renormalized to sum to 1.

    weights : (n, K) float64
    Returns (bone ids (n, k') int32, weights (n, k') float32), heaviest first,
    with k' = min(k, K) (keeping all K loses nothing). Rows go in blocks of
    PRUNE_BLOCK_ROWS, so memory beyond the input and the outputs stays small
    (a 4M x 50 input no longer needs two more dense copies).
    """
    W = np.asarray(weights)
    if W.ndim != 2:
        raise ValueError(f"weights must be (n, K), found {W.shape}")
    if int(k) < 1:
        raise ValueError(f"k must be at least 1, found {k}")
    n, K = W.shape
    k = min(int(k), K)
    ids = np.empty((n, k), dtype=np.int32)
    out = np.empty((n, k), dtype=np.float32)
    for lo in range(0, n, PRUNE_BLOCK_ROWS):
        block = np.asarray(W[lo : lo + PRUNE_BLOCK_ROWS], dtype=np.float64)
        if k < K:
            top_ids = np.argpartition(-block, k - 1, axis=1)[:, :k]
        else:
            top_ids = np.broadcast_to(np.arange(K), block.shape)
        top = np.take_along_axis(block, top_ids, axis=1)
        order = np.argsort(-top, axis=1, kind="stable")
        top_ids = np.take_along_axis(top_ids, order, axis=1)
        top = np.take_along_axis(top, order, axis=1)
        total = top.sum(axis=1, keepdims=True)
        bad = np.flatnonzero(~(total[:, 0] > 0))
        if bad.size:
            row = lo + int(bad[0])
            raise ValueError(f"weights: row {row}'s top {k} influences sum to {total[bad[0], 0]}, cannot renormalize")
        ids[lo : lo + PRUNE_BLOCK_ROWS] = top_ids
        out[lo : lo + PRUNE_BLOCK_ROWS] = top / total
    return ids, out


def save_weights(path, weights) -> None:
    """Save (n, K) weights as .npz (key "weights", no pickle) or .dmat."""
    from .io import atomic_open, write_dmat

    path = Path(path)
    W = np.asarray(weights, dtype=np.float64)
    if W.ndim != 2:
        raise ValueError(f"weights must be (n, K), found {W.shape}")
    if path.suffix == ".dmat":
        write_dmat(path, W)
    elif path.suffix == ".npz":
        with atomic_open(path, "wb") as fh:
            np.savez(fh, weights=W)
    else:
        raise ValueError(f"{path}: weights are saved as .npz or .dmat, found suffix {path.suffix!r}")


def load_weights(path, *, num_vertices: int | None = None, num_bones: int | None = None) -> np.ndarray:
    """Load (n, K) weights saved by :func:`save_weights`, checking the shape."""
    from .io import read_dmat

    path = Path(path)
    if path.suffix == ".dmat":
        W = read_dmat(path)
    elif path.suffix == ".npz":
        try:
            data = np.load(path, allow_pickle=False)
        except (OSError, EOFError, ValueError) as err:
            raise ValueError(f"{path}: not a readable .npz file ({err})") from None
        if not isinstance(data, np.lib.npyio.NpzFile):
            raise ValueError(f"{path}: expected an .npz archive with a 'weights' array, found a single array")
        with data:
            if "weights" not in data.files:
                raise ValueError(f"{path}: no 'weights' array (found {sorted(data.files)})")
            W = np.asarray(data["weights"], dtype=np.float64)
    else:
        raise ValueError(f"{path}: weights are read from .npz or .dmat, found suffix {path.suffix!r}")
    if W.ndim != 2:
        raise ValueError(f"{path}: weights must be 2-D (n, K), found shape {W.shape}")
    if num_vertices is not None and W.shape[0] != num_vertices:
        raise ValueError(f"{path}: weights have {W.shape[0]} rows, the mesh has {num_vertices} vertices")
    if num_bones is not None and W.shape[1] != num_bones:
        raise ValueError(f"{path}: weights have {W.shape[1]} columns, the skeleton has {num_bones} bones")
    if not np.all(np.isfinite(W)):
        raise ValueError(f"{path}: weights contain NaN or infinite values")
    if np.any(W < 0):
        row, col = (int(i) for i in np.argwhere(W < 0)[0])
        raise ValueError(f"{path}: the weight of vertex {row} for bone {col} is negative ({W[row, col]:g})")
    total = W.sum(axis=1)
    if np.any(total <= 0):
        raise ValueError(f"{path}: the weights of vertex {int(np.flatnonzero(total <= 0)[0])} sum to 0")
    off = np.abs(total - 1.0) > 1e-3
    if off.any():
        farthest = float(total[np.argmax(np.abs(total - 1.0))])
        warnings.warn(
            f"{path}: the weights of {int(off.sum())} vertices do not sum to 1 (the farthest sums to {farthest:.4g}); "
            "normalized",
            stacklevel=2,
        )
        W = W / total[:, None]
    return W
