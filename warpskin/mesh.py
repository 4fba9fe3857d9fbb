"""Triangle meshes and their connected pieces."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components


@dataclass(frozen=True)
class Mesh:
    """A triangle mesh.

    vertices : (n, 3) float64
    faces : (m, 3) int64, counter-clockwise vertex ids
    uvs : (t, 2) float64 or None      texture coordinates, when the file has them
    face_uvs : (m, 3) int64 or None   per-corner ids into ``uvs``
    """

    vertices: np.ndarray
    faces: np.ndarray
    uvs: np.ndarray | None = None
    face_uvs: np.ndarray | None = None
    source: str = "mesh"

    def __post_init__(self):
        V = np.asarray(self.vertices, dtype=np.float64)
        F = np.asarray(self.faces, dtype=np.int64)
        if V.ndim != 2 or V.shape[1] != 3:
            raise ValueError(f"{self.source}: vertices must be (n, 3), found {V.shape}")
        if F.ndim != 2 or F.shape[1] != 3:
            raise ValueError(f"{self.source}: faces must be (m, 3) triangles, found {F.shape}")
        if not np.all(np.isfinite(V)):
            raise ValueError(f"{self.source}: vertices contain NaN or infinite values")
        if F.size and (F.min() < 0 or F.max() >= V.shape[0]):
            raise ValueError(
                f"{self.source}: face vertex ids must lie in 0..{V.shape[0] - 1}, found {F.min()}..{F.max()}"
            )
        object.__setattr__(self, "vertices", V)
        object.__setattr__(self, "faces", F)

    @property
    def num_vertices(self) -> int:
        return int(self.vertices.shape[0])

    @property
    def num_faces(self) -> int:
        return int(self.faces.shape[0])

    @property
    def size(self) -> float:
        """Bounding box diagonal."""
        return float(np.linalg.norm(self.vertices.max(0) - self.vertices.min(0)))


def connected_pieces(num_vertices: int, faces: np.ndarray) -> np.ndarray:
    """(n,) int64 piece id per vertex; a vertex in no face is a piece of its own."""
    F = np.asarray(faces, dtype=np.int64)
    # two edges of each face already join its three corners
    rows = np.concatenate([F[:, 0], F[:, 1]])
    cols = np.concatenate([F[:, 1], F[:, 2]])
    adjacency = sp.csr_matrix((np.ones(rows.size, dtype=bool), (rows, cols)), shape=(num_vertices, num_vertices))
    _, labels = connected_components(adjacency, directed=False)
    return labels.astype(np.int64)


def face_normals_and_areas(vertices: np.ndarray, faces: np.ndarray):
    """Unit face normals (m, 3) (zero for degenerate faces) and areas (m,)."""
    V = np.asarray(vertices, dtype=np.float64)
    F = np.asarray(faces, dtype=np.int64)
    cross = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    norm = np.linalg.norm(cross, axis=1)
    normals = np.divide(cross, norm[:, None], out=np.zeros_like(cross), where=norm[:, None] > 0)
    return normals, 0.5 * norm


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(n, 3) area-weighted unit vertex normals (zero where no face has area)."""
    V = np.asarray(vertices, dtype=np.float64)
    F = np.asarray(faces, dtype=np.int64)
    cross = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    acc = np.zeros_like(V)
    for c in range(3):
        np.add.at(acc, F[:, c], cross)
    norm = np.linalg.norm(acc, axis=1, keepdims=True)
    return np.divide(acc, norm, out=np.zeros_like(acc), where=norm > 0)


def upsample(vertices: np.ndarray, faces: np.ndarray, target_vertices: int):
    """Loop-free midpoint subdivision until the mesh has at least ``target_vertices``.

    Returns (vertices (n', 3), faces (m', 3)); each triangle splits into four.
    Used to build large benchmark meshes from the shared characters.
    """
    V = np.asarray(vertices, dtype=np.float64)
    F = np.asarray(faces, dtype=np.int64)
    while V.shape[0] < target_vertices:
        n = V.shape[0]
        edges = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
        edges.sort(axis=1)
        unique, inverse = np.unique(edges, axis=0, return_inverse=True)
        inverse = inverse.reshape(-1)
        mid = 0.5 * (V[unique[:, 0]] + V[unique[:, 1]])
        m = F.shape[0]
        e01, e12, e20 = (inverse[:m] + n, inverse[m : 2 * m] + n, inverse[2 * m :] + n)
        F = np.concatenate(
            [
                np.stack([F[:, 0], e01, e20], 1),
                np.stack([F[:, 1], e12, e01], 1),
                np.stack([F[:, 2], e20, e12], 1),
                np.stack([e01, e12, e20], 1),
            ]
        )
        V = np.vstack([V, mid])
    return V, F


def weld(mesh: Mesh):
    """Merge vertices at identical positions (glTF files duplicate them at UV seams
    and hard edges; a flat-shaded file may share none): the connected surface that
    topology-based solves need.

    Returns (welded Mesh (n', 3) with faces (m, 3) in the same order, vertex_map (n,)
    int64 welded id of each vertex, representatives (n',) int64 one original vertex
    of each welded vertex). A mesh without duplicates comes back as it is.
    """
    V = np.asarray(mesh.vertices)
    # what np.unique(V, axis=0, return_index=True, return_inverse=True) gives, faster (no
    # structured-row comparisons): a stable lexicographic sort by x, then y, then z,
    # so each group of equal rows starts at its lowest original id
    order = np.lexsort((V[:, 2], V[:, 1], V[:, 0]))
    ordered = V[order]
    starts = np.ones(len(order), dtype=bool)
    starts[1:] = np.any(ordered[1:] != ordered[:-1], axis=1)
    if starts.all():
        ids = np.arange(mesh.num_vertices)
        return mesh, ids, ids
    inverse = np.empty(len(order), dtype=np.int64)
    inverse[order] = np.cumsum(starts) - 1
    first = order[starts].astype(np.int64)
    return Mesh(V[first], inverse[mesh.faces], source=f"{mesh.source} (welded)"), inverse, first
