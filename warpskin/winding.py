"""Generalized winding numbers of a few points with respect to a big mesh.

The winding number (Jacobson et al. 2013) is the triangles' signed solid angles summed
over 4 pi: 1 inside a closed mesh, 0 outside, and in between, gracefully, near holes
and across several pieces. Automatic weights ask it for a few hundred points (samples
along the bones); libigl's fast winding number spends its time building a tree over
all triangles, however few the points.
Here the triangles are grouped by a grid of their centroids (CLUSTER_BALANCE says how
many in each) and a cluster farther than FAR_FACTOR x its radius counts
as one dipole (its area-weighted normal at its center); nearer ones are summed exactly,
in a Warp kernel (:func:`warpskin.kernels.winding.sum_solid_angles`) on the CPU.
Within 0.03 of libigl's exact winding number: tests/test_winding.py.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from warpskin.kernels import winding as kw

from . import device as dev

#: triangles per grid cluster, about sqrt(m / CLUSTER_BALANCE) of a mesh's m (at least 8):
#: a point visits every cluster and the triangles of the near ones, so both counts grow
#: together; on bone samples this matched or beat the best fixed cluster size both on
#: the 611k-face upsampled hand and on Soldier's 11k faces
CLUSTER_BALANCE = 100.0
#: a cluster counts as a dipole beyond this many of its radii (libigl's and HDK's
#: default accuracy is 2 with second-order terms; the dipole alone is first order)
FAR_FACTOR = 3.0


def winding_numbers(vertices, faces, points, *, far_factor: float = FAR_FACTOR) -> np.ndarray:
    """(q,) float64 generalized winding number of each point.

    vertices : (n, 3) float64; faces : (m, 3) int; points : (q, 3) float64
    """
    V = np.ascontiguousarray(vertices, dtype=np.float64)
    F = np.ascontiguousarray(faces, dtype=np.int32)
    Q = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
    if F.shape[0] == 0 or Q.shape[0] == 0:
        return np.zeros(Q.shape[0])
    device = dev.get_device("cpu")
    m = F.shape[0]
    vertices_wp = wp.array(V, dtype=wp.vec3d, device=device)
    faces_wp = wp.array(F, dtype=wp.int32, device=device)
    centroids = wp.empty(m, dtype=wp.vec3d, device=device)
    normals = wp.empty(m, dtype=wp.vec3d, device=device)
    areas = wp.empty(m, dtype=wp.float64, device=device)
    dev.launch(kw.measure_triangles, m, [vertices_wp, faces_wp], [centroids, normals, areas], device=device)
    # clusters: the grid cells of the centroids, sized for per_cluster triangles each
    per_cluster = max(8.0, np.sqrt(m / CLUSTER_BALANCE))
    low, extent = V.min(axis=0), V.max(axis=0) - V.min(axis=0)
    cell = np.sqrt(float(areas.numpy().sum()) / max(1.0, m / per_cluster))
    # at most 1024 cells an axis (a mesh of zero-area triangles would ask for more)
    cell = max(cell, float(extent.max()) / 1024, 1e-300)
    span = (np.floor(extent / cell) + 1).astype(np.int32)
    cells = wp.empty(m, dtype=wp.int64, device=device)
    dev.launch(
        kw.grid_cells,
        m,
        [centroids, wp.vec3d(*low), wp.float64(cell), wp.vec3i(*span.tolist())],
        [cells],
        device=device,
    )
    key = cells.numpy()
    order = np.argsort(key, kind="stable")
    key = key[order]
    starts = np.r_[np.flatnonzero(np.r_[True, key[1:] != key[:-1]]), m].astype(np.int32)
    clusters = starts.size - 1
    order_wp = wp.array(order.astype(np.int32), dtype=wp.int32, device=device)
    starts_wp = wp.array(starts, dtype=wp.int32, device=device)
    centers = wp.empty(clusters, dtype=wp.vec3d, device=device)
    cluster_normals = wp.empty(clusters, dtype=wp.vec3d, device=device)
    radii = wp.empty(clusters, dtype=wp.float64, device=device)
    dev.launch(
        kw.summarize_clusters,
        clusters,
        [vertices_wp, faces_wp, centroids, normals, areas, order_wp, starts_wp],
        [centers, cluster_normals, radii],
        device=device,
    )
    winding = wp.empty(Q.shape[0], dtype=wp.float64, device=device)
    # each point sums over every cluster: heavy items, so split even a few hundred over the threads
    dev.launch(
        kw.sum_solid_angles,
        Q.shape[0],
        [
            wp.array(Q, dtype=wp.vec3d, device=device),
            vertices_wp,
            faces_wp,
            order_wp,
            starts_wp,
            centers,
            cluster_normals,
            radii,
            wp.float64(far_factor),
        ],
        [winding],
        device=device,
        min_items=16,
    )
    return winding.numpy()
