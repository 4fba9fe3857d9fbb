"""Where each bone of a rig acts on a mesh, steps 1 and 2 of warpskin.automatic_weights:
stub bones extended, segments clipped to the inside of the mesh, distances that know the
joints (a branching joint's body is the parent's, a bent joint's outside the child's),
bones sharing a head merged, the crotch between siblings left free, and the vertices held
between a bone and its child at a joint."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .mesh import Mesh
from .skeleton import Skeleton
from .winding import winding_numbers

#: A leaf bone shorter than this share of its parent is a stub to extend (step 1).
STUB_RATIO = 0.25


#: Points sampled along each bone for the inside test.
SEGMENT_SAMPLES = 33


#: Step 2's rules were chosen together on Fox and Soldier (LBS against the artist weights)
#: and hand and context-aware (Jaccard with the reference handles); each constant says
#: what its rule is for. bench/auto_weights.py measures the weights they give.
#:
#: a vertex whose two nearest bones are siblings (children of one bone: the legs at the
#: hips) joins neither handle unless the second is this much farther: Soldier's crotch
#: vertices lie about as near both legs, and a leg that takes them tears the crotch
SIBLING_MARGIN = 1.1


#: at a branching joint the parent's body reaches this share of each child's length past
#: the child's head (pelvis below the hip joints, chest around the shoulders): without it
#: the legs and arms take the pelvis and chest; much more gives the limbs' tops away
BRANCH_REACH = 0.1


#: a joint with one child counts as bent when its two bones meet at this angle or more
#: (degrees): Fox's knees, ankles and neck bend far more, Soldier's shoulders and spine
#: far less. With every joint bent Soldier's chest loses its armpits to the arms; with
#: none, Fox loses its knees and snout
BEND_MIN_DEGREES = 30.0


#: a free vertex whose two nearest bones are a bone and its child (not a leaf), and whose
#: nearest points on both lie within this share of their lengths from the joint between
#: them, is held at half of each (step 3): the artist's split at Fox's knees, elbows and
#: tail that a free harmonic vertex there missed, giving its weight to the hip. A leaf child
#: (head, paw) is left out: the artist gives Fox's vertex at the neck-head joint all to the
#: head, and holding it at half spread the neck into the head. Shares from half this to half
#: again as much give nearly the same weights; much less misses the joints
JOINT_REACH = 0.1


#: bones that share a head (a joint with several bones out of it, as a course skeleton
#: draws the pelvis and the chest) and are all no longer than this many times the
#: distance from that head to the surface lie inside one blob of the body that the surface
#: cannot split between them: they act as one bone (:func:`co_headed_groups`). Context-aware's
#: pelvis (three roots) and chest (neck and clavicles) are such groups; the hand's five
#: metacarpals out of the wrist and the cylinder's two roots are not, as their reference
#: handles have it (one handle per bone)
CO_HEADED_RADII = 3.0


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
