"""Automatic skinning weights: surface-aware bone handles plus harmonic weights.

For a rig without weights (a course skeleton without handles, a glTF file whose
weights you would rather not use), in four steps:

1. **Bones as the mesh sees them.** A leaf bone much shorter than its parent (the
   stub at a hand, a foot or the head of many rigs) is extended along its parent's
   direction by the parent's length, and every bone is clipped to the part of its
   segment that lies inside the mesh (generalized winding number, warpskin.winding): a root
   bone from the floor to the hips then competes only inside the body, and a bone
   wholly outside the mesh gets no handle (a zero column: it deforms nothing).
2. **Handles** by the rule of :func:`warpskin.select_handles` on those segments, with
   distances that know the joints (:func:`joint_aware_distances`): the body around a
   branching joint (pelvis, chest) is the parent's, the outside of a bent joint the child's;
   a leaf bone's handle reaches to the end of its extremity; bones that share a head
   inside one blob of the body (a course skeleton's three roots at the pelvis) act as
   the first of them (:func:`co_headed_groups`), the others carrying nothing; a vertex
   about as near two sibling bones (the crotch between the legs) stays free; a root joint
   outside the mesh (a glTF rig's root at the floor) hands its vertices to its only child;
   and every bone inside the mesh gets at least its nearest vertices (``ensure_every_bone``).
3. **Harmonic weights** on the welded surface (glTF meshes are split at seams, which
   would cut the solve into pieces) with the intrinsic Delaunay Laplacian, whose
   weights stay in [0, 1]; pieces without a handle are attached to their nearest bone,
   and a free vertex right at a joint between a bone and its child (both nearest points
   within JOINT_REACH of it; the child not a leaf) is held at half of each
   (:func:`joint_vertices`).
4. **Blending across the handles' edges.** A handle ends between two vertices, so
   harmonic weights step from 1 to their falloff across one edge, where an artist's
   weights spread over the ring; each vertex's weights move NEIGHBOUR_BLEND of the way
   to the average of its neighbours' (:func:`blend_with_neighbours`).

Measured against the artist weights of the shared glTF files (bench/auto_weights.py).
"""

from __future__ import annotations

import warnings

import numpy as np
import scipy.sparse as sp

from .bone_regions import (
    JointVertices,
    co_headed_groups,
    extend_stub_bones,
    free_between_siblings,
    inside_segments,
    joint_aware_distances,
    joint_vertices,
    merge_co_headed,
)
from .handles import handles_by_distance, segment_distances, select_handles
from .mesh import Mesh, weld
from .operators import CotangentEdges, cotangent_edges
from .skeleton import Skeleton
from .weights import HarmonicSolver

#: select_handles' factor and margin for automatic weights: of the grid swept on Fox and
#: Soldier (LBS against the artist weights) and hand and context-aware (Jaccard with the
#: reference handles), the pair best or next to the best on all four.
AUTO_FACTOR = 2.0
AUTO_MARGIN = 1.05
#: a short bone between two others fails the margin test everywhere; give it its
#: nearest vertices anyway (without it Fox's hip and paws get no handle)
ENSURE_EVERY_BONE = True
#: step 4: each vertex's weights move this share of the way to its neighbours' average,
#: neighbours weighted by clamped cotangents. Larger shares smooth Soldier further and start
#: to blur Fox's coarse triangles; the intrinsic Delaunay weights give the same weights at
#: about twice the cost, uniform weights spread Fox's uneven triangles, and an implicit heat
#: step factors the whole mesh (bench/auto_weights.py measures the chosen one).
NEIGHBOUR_BLEND = 0.5
#: handle rules of auto_weights
HANDLE_RULES = ("inside", "nearest")


def surface_aware_handles(
    mesh: Mesh, skeleton: Skeleton, *, factor: float = AUTO_FACTOR, margin: float = AUTO_MARGIN
) -> np.ndarray:
    """(n,) int64 bone handle per vertex (-1 free) by the rules of steps 1 and 2
    (module docstring); falls back to the plain segments when no bone reaches inside
    the mesh (an open sheet, say)."""
    return _surface_aware_handles(mesh, skeleton, factor, margin)[0]


def _surface_aware_handles(mesh: Mesh, skeleton: Skeleton, factor: float, margin: float):
    """(handles (n,), ids of the bones that carry nothing by design (the roots outside the
    mesh that handed their vertices to their child, the later members of co-headed
    groups), JointVertices), for surface_aware_handles."""
    extended = extend_stub_bones(skeleton)
    clipped = inside_segments(mesh, skeleton.heads, extended)
    heads, tails, inside = clipped.heads, clipped.tails, clipped.inside
    if not inside.any():
        warnings.warn(
            f"{skeleton.source}: no bone lies inside the mesh (is it closed?); handles use the whole bones",
            stacklevel=2,
        )
        heads, tails, inside = skeleton.heads, extended, np.ones(skeleton.num_bones, dtype=bool)
    plain, param = segment_distances(mesh.vertices, heads, tails, with_parameter=True)
    # bones that share a head inside one blob of the body act as the first of them
    groups = co_headed_groups(skeleton, mesh.vertices)
    plain, param, segments = merge_co_headed(
        plain, param, Skeleton(heads, tails, skeleton.parents, source=skeleton.source), groups
    )
    merged = np.concatenate([group[1:] for group in groups]) if groups else np.zeros(0, dtype=np.int64)
    inside = inside & ~np.isin(np.arange(skeleton.num_bones), merged)
    parents = segments.parents
    dist = joint_aware_distances(plain, param, segments)
    # bones wholly outside the mesh compete for nothing
    dist[:, ~inside] = np.inf
    plain[:, ~inside] = np.inf
    # a leaf's handle reaches to the end of its extremity (context-aware's hands and feet need it)
    handles = handles_by_distance(
        dist,
        param,
        factor=factor,
        margin=margin,
        bones=np.flatnonzero(inside),
        ensure_every_bone=ENSURE_EVERY_BONE,
        unlimited=segments.child_counts() == 0,
    )
    handles = free_between_siblings(handles, dist, parents)
    # a root joint outside the mesh places the rig (glTF roots at the floor); artists weight
    # nothing to it: the body it reaches into is its child's (Fox's hips need it)
    placed = []
    for root in np.flatnonzero((parents < 0) & ~clipped.head_inside & inside):
        children = np.flatnonzero(parents == root)
        if children.size == 1:
            handles[handles == root] = children[0]
            placed.append(int(root))
    joints = joint_vertices(handles, plain, param, segments)
    # a placement root carries nothing, so its joint with its child is no joint
    keep = ~np.isin(joints.parents, placed)
    return (
        handles,
        placed + merged.tolist(),
        JointVertices(joints.vertices[keep], joints.parents[keep], joints.children[keep]),
    )


def blend_with_neighbours(
    mesh: Mesh, weights, *, share: float = NEIGHBOUR_BLEND, edges: CotangentEdges | None = None
) -> np.ndarray:
    """(n, K) float64 ``weights`` (n, K) of ``mesh`` (n vertices) with each row moved
    ``share`` (in [0, 1]) of the way to the average of its neighbours' rows, an edge
    weighing the cotangents of the corners facing it, each clamped at zero (a corner over
    90 degrees gives none). No weight is negative, so each new row is a convex combination
    of rows: weights stay in [0, 1] and rows keep their sums. A vertex without a neighbour
    of positive weight keeps its row. ``edges``: the mesh's :func:`cotangent_edges`, if at
    hand."""
    W = np.array(weights, dtype=np.float64)
    if not 0.0 <= share <= 1.0:
        raise ValueError(f"share must lie in [0, 1], found {share}")
    n = mesh.num_vertices
    if W.ndim != 2 or W.shape[0] != n:
        raise ValueError(f"weights: expected ({n}, K) rows, one per vertex, found {W.shape}")
    if share == 0.0 or W.size == 0 or mesh.faces.size == 0:
        return W
    i, j, half_cotangents, _ = cotangent_edges(mesh.vertices, mesh.faces) if edges is None else edges
    w = np.maximum(half_cotangents, 0.0)
    # only a vertex next to a different row moves (most of a handle keeps its 1): the average
    # is computed there alone. Rows of at most one nonzero (a handle's) are compared by that
    # entry's column and value; any other row counts as different from its neighbours'
    simple = np.count_nonzero(W, axis=1) <= 1
    column = np.argmax(W != 0, axis=1)
    value = W[np.arange(n), column]
    same = simple[i] & simple[j] & (column[i] == column[j]) & (value[i] == value[j])
    differs = ~same & (w > 0)
    moving = np.zeros(n, dtype=bool)
    moving[i[differs]] = True
    moving[j[differs]] = True
    # each entry in the rows of its moving ends
    from_i, from_j = moving[i], moving[j]
    neighbours = sp.csr_matrix(
        (
            np.concatenate([w[from_i], w[from_j]]),
            (np.concatenate([i[from_i], j[from_j]]), np.concatenate([j[from_i], i[from_j]])),
        ),
        shape=(n, n),
    )
    total = np.asarray(neighbours.sum(axis=1)).ravel()
    ids = np.flatnonzero(total > 0)
    average = (neighbours[ids] @ W) / total[ids, None]
    W[ids] = (1.0 - share) * W[ids] + share * average
    return W


def _welded_handles(welded: Mesh, skeleton: Skeleton, rule: str, factor, margin):
    """(handles (n',) of a welded mesh by ``rule`` (see auto_weights), the bones that
    carry nothing by design, JointVertices: none for "nearest")."""
    if rule not in HANDLE_RULES:
        raise ValueError(f"handles must be one of {HANDLE_RULES}, found {rule!r}")
    if rule == "inside":
        return _surface_aware_handles(
            welded, skeleton, AUTO_FACTOR if factor is None else factor, AUTO_MARGIN if margin is None else margin
        )
    given = {"factor": factor, "margin": margin}
    none = np.zeros(0, dtype=np.int64)
    return (
        select_handles(welded, skeleton, **{key: value for key, value in given.items() if value is not None}),
        [],
        JointVertices(none, none, none),
    )


def auto_handles(
    mesh: Mesh, skeleton: Skeleton, *, handles: str = "inside", factor: float | None = None, margin: float | None = None
) -> np.ndarray:
    """(n,) int64 the handles auto_weights solves with (-1 free), per vertex of ``mesh``;
    arguments as for auto_weights (to draw them, say). The joint vertices that step 3
    holds at half of two bones are not handles: they stay -1 here."""
    welded, vertex_map, _ = weld(mesh)
    return _welded_handles(welded, skeleton, handles, factor, margin)[0][vertex_map]


def auto_weights(
    mesh: Mesh,
    skeleton: Skeleton,
    *,
    handles: str = "inside",
    laplacian: str = "intrinsic",
    factor: float | None = None,
    margin: float | None = None,
    blend: float = NEIGHBOUR_BLEND,
    progress=None,
) -> np.ndarray:
    """(n, K) float64 automatic weights (module docstring), rows summing to 1.

    mesh : Mesh (n vertices), in the skeleton's rest (bind) space
    skeleton : Skeleton (K bones), e.g. character.skeleton of a folder or a glTF file
    handles : "inside" (surface-aware bones, the default) or "nearest" (today's
        :func:`warpskin.select_handles` on the bones as given)
    laplacian : "intrinsic" (default: weights in [0, 1]) or "cotan" (as igl.harmonic)
    factor, margin : of :func:`warpskin.select_handles` (defaults: AUTO_FACTOR and
        AUTO_MARGIN for "inside", select_handles' own for "nearest")
    blend : step 4's share (:func:`blend_with_neighbours`); 0 leaves the harmonic weights
    progress : called with the number of bones solved, as for harmonic_weights
    """
    if not 0.0 <= blend <= 1.0:
        raise ValueError(f"blend must lie in [0, 1], found {blend}")
    welded, vertex_map, _ = weld(mesh)
    h, weightless_by_design, joints = _welded_handles(welded, skeleton, handles, factor, margin)
    held = h.copy()
    held[joints.vertices] = joints.parents  # constrained; their values are set below
    edges = cotangent_edges(welded.vertices, welded.faces)  # for the solve and the blend
    with warnings.catch_warnings():
        # bones outside the mesh get no handle by design; say it once, below, in our words
        warnings.filterwarnings("ignore", message="bones without handle vertices")
        solver = HarmonicSolver(
            welded,
            held,
            num_bones=skeleton.num_bones,
            skeleton=skeleton,
            unhandled="nearest",
            laplacian=laplacian,
            edges=edges,
        )
    boundary = solver.boundary_values()
    # a joint vertex is held at half of each of its two bones
    rows = np.searchsorted(solver.constrained, joints.vertices)
    boundary[rows] = 0.0
    boundary[rows, joints.parents] = 0.5
    boundary[rows, joints.children] = 0.5
    W = blend_with_neighbours(welded, solver.solve(boundary, progress=progress), share=blend, edges=edges)
    # a placement root's or a merged co-headed bone's zero column is by design (step 2), not worth a warning
    unused = np.setdiff1d(np.flatnonzero(~W.any(axis=0)), weightless_by_design)
    if unused.size:
        warnings.warn(
            f"{skeleton.source}: {unused.size} of {skeleton.num_bones} bones get no weight (no vertex near them inside "
            f"the mesh): {unused[:8].tolist()}{' ...' if unused.size > 8 else ''}",
            stacklevel=2,
        )
    return W[vertex_map]
