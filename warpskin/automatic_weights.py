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
from typing import NamedTuple

import numpy as np
import scipy.sparse as sp

from .handles import handles_by_distance, segment_distances, select_handles
from .mesh import Mesh, weld
from .operators import CotangentEdges, cotangent_edges
from .skeleton import Skeleton
from .weights import HarmonicSolver
from .winding import winding_numbers

#: A leaf bone shorter than this share of its parent is a stub to extend (step 1).
STUB_RATIO = 0.25
#: Points sampled along each bone for the inside test.
SEGMENT_SAMPLES = 33
#: select_handles' factor and margin for automatic weights, swept on Fox, Soldier
#: (LBS against the artist weights) and hand, context-aware (Jaccard with the
#: reference handles): factor 1.25/1.5/2/3 x margin 1.05/1.1/1.2; (2.0, 1.05) was
#: best or within 0.05% of the size of the best on all four.
AUTO_FACTOR = 2.0
AUTO_MARGIN = 1.05
#: a short bone between two others fails the margin test everywhere; give it its
#: nearest vertices anyway (Fox's hip and paws had no handle without it: mean 0.66% -> 0.55%)
ENSURE_EVERY_BONE = True
#: Step 2's rules, measured together on Fox and Soldier (LBS against the artist weights,
#: mean / p99 / max of the size) and hand and context-aware (Jaccard with the reference
#: handles); all rules: Fox 0.304 / 3.86 / 10.9, Soldier 0.243 / 1.93 / 4.99, Jaccard
#: 0.649 and 0.482 (0.601 with CO_HEADED_RADII's rule, which leaves Fox and Soldier as
#: they are); without any joint rule: Fox 0.510 / 4.08 / 11.2, Soldier 0.484 / 4.12 /
#: 8.50; with step 3's joint vertices as well (JOINT_REACH, the default): Fox 0.274 /
#: 3.23 / 6.82, Soldier 0.220 / 1.93 / 5.87, Jaccard unchanged (they are not handles).
#: Each constant says what leaving its rule out (or changing it) gives. These figures are
#: of the harmonic weights before step 4 (NEIGHBOUR_BLEND = 0).
#:
#: a vertex whose two nearest bones are siblings (children of one bone: the legs at the
#: hips) joins neither handle unless the second is this much farther. Soldier's crotch
#: vertices sit 1.06-1.08 apart between the legs; without the rule Soldier's max is 10.7%
SIBLING_MARGIN = 1.1
#: at a branching joint the parent's body reaches this share of each child's length past
#: the child's head (pelvis below the hip joints, chest around the shoulders). At 0:
#: Fox 0.303 / 3.63 / 9.86, Soldier 0.265 / 2.17 / 8.19; 0.05: Soldier max 7.26; 0.15:
#: 5.18 (Fox as at 0.1)
BRANCH_REACH = 0.1
#: a joint with one child counts as bent when its two bones meet at this angle or more
#: (degrees); Fox's knees, ankles and neck bend by 43-156, Soldier's shoulders by 13 and
#: its spine not at all. With every joint treated as bent Soldier's chest loses its
#: armpits to the arms (0.266 / 2.27 / 6.02); with none, Fox loses its knees and snout
#: (0.453 / 4.11 / 13.1); 20 and 30 give the same rows, 45 loses Fox's 43-degree joints
BEND_MIN_DEGREES = 30.0
#: a free vertex whose two nearest bones are a bone and its child (not a leaf), and whose
#: nearest points on both lie within this share of their lengths from the joint between
#: them, is held at half of each (step 3): the artist's split at Fox's knees, elbows and
#: tail (0.4 / 0.6, 0.8 / 0.2, 0.5 / 0.5) that a free harmonic vertex there missed, giving
#: its weight to the hip. A leaf child (head, paw) is left out: the artist gives Fox's
#: vertex at the neck-head joint all to the head, and holding it at half spread the neck
#: into the head (p99 3.23% -> 3.56%). Fox / Soldier mean / p99 / max at 0.03: 0.304 /
#: 3.86 / 10.9 and 0.233 / 2.04 / 5.87; 0.05: 0.273 / 3.23 / 6.82 and 0.226 / 1.95 / 5.87;
#: 0.1: 0.274 / 3.23 / 6.82 and 0.220 / 1.93 / 5.87; 0.15: 0.265 / 3.23 / 6.82 and 0.218 /
#: 1.96 / 5.87; without the rule 0.304 / 3.86 / 10.9 and 0.243 / 1.93 / 4.99
JOINT_REACH = 0.1
#: bones that share a head (a joint with several bones out of it, as a course skeleton
#: draws the pelvis and the chest) and are all no longer than this many times the
#: distance from that head to the surface lie inside one blob of the body that the surface
#: cannot split between them: they act as one bone (:func:`co_headed_groups`). Context-aware's
#: pelvis (three roots, 1.2 radii) and chest (neck and clavicles, 2.4 radii) are such
#: groups; the hand's five metacarpals out of the wrist (2.6-4.5 radii) and the cylinder's
#: two roots (8.0) are not, as their reference handles have it (one handle per bone). Without
#: the rule context-aware's Jaccard is 0.482; merged without the children (no branching rule
#: at the merged bone), 0.583
CO_HEADED_RADII = 3.0
#: step 4: each vertex's weights move this share of the way to its neighbours' average.
#: Swept on Fox / Soldier (mean / p99 / max of the size, LBS against the artist weights), the
#: neighbours weighted by clamped cotangents: 0 (harmonic weights alone): 0.274 / 3.23 / 6.82
#: and 0.220 / 1.93 / 5.87; 0.5: 0.278 / 2.77 / 6.77 and 0.208 / 1.85 / 4.28; 0.75: 0.293 /
#: 2.72 / 6.75 and 0.204 / 1.83 / 4.06; 1: 0.315 / 2.81 / 6.72 and 0.202 / 1.79 / 4.00. The
#: intrinsic Delaunay Laplacian's weights gave the same rows within 0.1% of the size (0.5:
#: Fox p99 2.86) at about twice the cost; uniform
#: weights spread Fox's coarse, uneven triangles (0.5: 0.367 / 3.09 / 7.91); an implicit heat
#: step at a fixed share of the size (0.02: Fox 0.309 / 2.87 / 6.81, Soldier 0.248 / 1.51 /
#: 3.38) factors the whole mesh, several times the cost of the weights themselves
NEIGHBOUR_BLEND = 0.5
#: handle rules of auto_weights
HANDLE_RULES = ("inside", "nearest")


def extend_stub_bones(skeleton: Skeleton, *, ratio: float = STUB_RATIO) -> np.ndarray:
    """Tails (K, 3): each leaf bone shorter than ``ratio`` times its parent reaches
    on along the parent's direction (parent head -> its head) by the parent's length."""
    heads, tails, parents = skeleton.heads, skeleton.tails.copy(), skeleton.parents
    length = np.linalg.norm(skeleton.tails - heads, axis=1)
    for k in np.flatnonzero((skeleton.child_counts() == 0) & (parents >= 0)):
        p = parents[k]
        direction = heads[k] - heads[p]
        norm = np.linalg.norm(direction)
        if length[k] < ratio * length[p] and norm > 0:
            tails[k] = heads[k] + length[p] * direction / norm
    return tails


def co_headed_groups(skeleton: Skeleton, vertices, *, radii: float = CO_HEADED_RADII) -> list[np.ndarray]:
    """The groups (each an int64 array of >= 2 bone ids, lowest first) of bones of
    ``skeleton`` that share a head and are each no longer than ``radii`` times the
    distance from that head to the nearest of ``vertices`` (n, 3)."""
    heads = skeleton.heads
    length = np.linalg.norm(skeleton.tails - heads, axis=1)
    V = np.asarray(vertices, dtype=np.float64)
    groups, grouped = [], np.zeros(skeleton.num_bones, dtype=bool)
    for k in range(skeleton.num_bones):
        if grouped[k]:
            continue
        same = np.flatnonzero(np.linalg.norm(heads - heads[k], axis=1) <= 1e-9 * skeleton.size)
        grouped[same] = True
        if same.size < 2 or V.size == 0:
            continue
        radius = np.min(np.linalg.norm(V - heads[k], axis=1))
        if np.all(length[same] <= radii * radius):
            groups.append(same)
    return groups


def merge_co_headed(plain, param, skeleton: Skeleton, groups) -> tuple[np.ndarray, np.ndarray, Skeleton]:
    """Each group of :func:`co_headed_groups` as its first bone: (plain, param) (n, K)
    with the first's columns the nearest member's and the others' at infinity, and a
    Skeleton whose bones hanging from any member hang from the first."""
    plain, param = np.array(plain, dtype=np.float64), np.array(param, dtype=np.float64)
    parents = skeleton.parents.copy()
    rows = np.arange(plain.shape[0])
    for group in groups:
        first, others = group[0], group[1:]
        nearest = group[plain[:, group].argmin(axis=1)]
        plain[:, first], param[:, first] = plain[rows, nearest], param[rows, nearest]
        plain[:, others] = np.inf
        parents[np.isin(parents, others)] = first
    return plain, param, Skeleton(skeleton.heads, skeleton.tails, parents, source=skeleton.source)


class InsideSegments(NamedTuple):
    """Bones clipped to the inside of a mesh (K bones): ``heads``, ``tails`` (K, 3) the
    first and last inside samples, ``inside`` (K,) whether any sample is inside,
    ``head_inside`` (K,) whether the bone's own head (its joint) is."""

    heads: np.ndarray
    tails: np.ndarray
    inside: np.ndarray
    head_inside: np.ndarray


def inside_segments(mesh: Mesh, heads, tails, *, samples: int = SEGMENT_SAMPLES) -> InsideSegments:
    """Each segment [head, tail] (K of them) clipped to its samples inside the mesh."""
    H, T = np.asarray(heads, dtype=np.float64), np.asarray(tails, dtype=np.float64)
    s = np.linspace(0.0, 1.0, samples)
    points = H[:, None] + s[None, :, None] * (T - H)[:, None]
    # the generalized winding number (robust to holes and several pieces), far triangles
    # clustered: the same inside/outside decisions as libigl's fast winding number
    # (tests/test_winding.py), and faster on large meshes
    winding = winding_numbers(mesh.vertices, mesh.faces, points.reshape(-1, 3)).reshape(points.shape[:2])
    inside = np.abs(winding) > 0.5
    any_inside = inside.any(axis=1)
    first = np.where(any_inside, inside.argmax(axis=1), 0)
    last = np.where(any_inside, samples - 1 - inside[:, ::-1].argmax(axis=1), samples - 1)
    D = T - H
    return InsideSegments(H + s[first, None] * D, H + s[last, None] * D, any_inside, inside[:, 0])


def joint_aware_distances(dist, param, skeleton: Skeleton) -> np.ndarray:
    """(n, K) distances to the bones for handle selection, changed at the joints.

    dist, param : (n, K) from :func:`warpskin.handles.segment_distances` (with_parameter)
        to the bones of ``skeleton``
    skeleton : Skeleton (K bones), the segments measured to

    Plain distances tie at a joint: a point near it is as near the parent's tail as
    the child's head. Two rules decide who carries it:
    - at a branching joint (a bone p with two or more children), a vertex that projects
      onto child k before BRANCH_REACH of its length (param_k <= BRANCH_REACH) lies in
      the body around the joint (the pelvis around the hips, the chest around the
      shoulders): it counts for p, at its distance to k, and not for k;
    - at a bent joint with one child (the bones meet at BEND_MIN_DEGREES or more), a
      vertex past p's tail (param_p >= 1) and behind k's head (the outside of the bend:
      a knee's front, the snout beyond the neck) is not p's.
    Measured on Fox and Soldier (bench/auto_weights.py) against their artist weights.
    """
    P = skeleton.parents
    out = np.array(dist, dtype=np.float64)
    children = skeleton.child_counts()
    direction = skeleton.tails - skeleton.heads
    direction /= np.maximum(np.linalg.norm(direction, axis=1, keepdims=True), 1e-300)
    # children before parents (deepest first), so a vertex near two nested joints ends at the outer parent
    for k in np.argsort(-skeleton.depths(), kind="stable"):
        p = P[k]
        if p < 0:
            continue
        if children[p] >= 2:
            near_joint = param[:, k] <= BRANCH_REACH
            out[near_joint, p] = np.minimum(out[near_joint, p], dist[near_joint, k])
            out[near_joint, k] = np.inf
        elif np.degrees(np.arccos(np.clip(direction[p] @ direction[k], -1.0, 1.0))) >= BEND_MIN_DEGREES:
            out[(param[:, k] <= 0) & (param[:, p] >= 1), p] = np.inf
    return out


def free_between_siblings(handles, dist, parents, margin: float = SIBLING_MARGIN) -> np.ndarray:
    """(n,) handles with -1 where a vertex's two nearest bones (by ``dist``, (n, K)) are
    siblings and the second is less than ``margin`` times as far."""
    P = np.asarray(parents)
    out = np.array(handles, dtype=np.int64)
    held = np.flatnonzero(out >= 0)
    if dist.shape[1] < 2 or held.size == 0:
        return out
    d = np.array(dist[held], dtype=np.float64)
    rows = np.arange(held.size)
    first = d.argmin(axis=1)
    d_first = d[rows, first]
    d[rows, first] = np.inf
    second = d.argmin(axis=1)
    siblings = (P[first] == P[second]) & (P[first] >= 0)
    close = d[rows, second] < margin * d_first
    out[held[siblings & close & (out[held] == first)]] = -1
    return out


class JointVertices(NamedTuple):
    """Free vertices held at half of each bone of a joint (step 3): ``vertices`` (j,)
    ids, ``parents`` and ``children`` (j,) the two bones."""

    vertices: np.ndarray
    parents: np.ndarray
    children: np.ndarray


def joint_vertices(handles, dist, param, skeleton: Skeleton, *, reach: float = JOINT_REACH) -> JointVertices:
    """The free vertices (``handles`` (n,) < 0) whose two nearest bones by ``dist`` (n, K)
    are a bone and its child, the child not a leaf, both nearest points within ``reach``
    of the joint between them (``param`` (n, K): the child's <= reach, the parent's
    >= 1 - reach); ``skeleton`` (K bones) gives the parents."""
    P = skeleton.parents
    free = np.flatnonzero(np.asarray(handles) < 0)
    if dist.shape[1] < 2 or free.size == 0:
        empty = np.zeros(0, dtype=np.int64)
        return JointVertices(empty, empty, empty)
    d, t = dist[free], param[free]
    two = np.argpartition(d, 1, axis=1)[:, :2]  # the nearest, then the second
    a, b = two[:, 0], two[:, 1]
    rows = np.arange(free.size)
    a_is_child = P[a] == b
    related = a_is_child | (P[b] == a)
    child = np.where(a_is_child, a, b)
    parent = np.where(a_is_child, b, a)
    at_joint = (t[rows, child] <= reach) & (t[rows, parent] >= 1.0 - reach)
    has_children = skeleton.child_counts() > 0  # leaf extremities move rigidly
    chosen = np.flatnonzero(related & at_joint & np.isfinite(d[rows, b]) & has_children[child])
    return JointVertices(free[chosen], parent[chosen], child[chosen])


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
    # a leaf's handle reaches to the end of its extremity (context-aware's Jaccard without it: 0.457)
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
    # nothing to it: the body it reaches into is its child's (Fox without this: 0.342 / 4.28 / 9.89)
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
