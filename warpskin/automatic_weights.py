"""Automatic skinning weights: surface-aware bone handles plus harmonic weights.

For a rig without weights (a course skeleton without handles, a glTF file whose
weights you would rather not use), in three steps:

1. **Bones as the mesh sees them.** A leaf bone much shorter than its parent (the
   stub at a hand, a foot or the head of many rigs) is extended along its parent's
   direction by the parent's length, and every bone is clipped to the part of its
   segment that lies inside the mesh (generalized winding number, libigl): a root
   bone from the floor to the hips then competes only inside the body, and a bone
   wholly outside the mesh gets no handle (a zero column: it deforms nothing).
2. **Handles** from :func:`warpskin.select_handles` on those segments, every bone
   inside the mesh getting at least its nearest vertices (``ensure_every_bone``).
3. **Harmonic weights** on the welded surface (glTF meshes are split at seams, which
   would cut the solve into pieces) with the intrinsic Delaunay Laplacian, whose
   weights stay in [0, 1]; pieces without a handle are attached to their nearest bone.

Measured against the artist weights of the shared glTF files (bench/auto_weights.py).
"""
from __future__ import annotations

import warnings

import numpy as np

from .handles import select_handles
from .mesh import Mesh, weld
from .skeleton import Skeleton
from .weights import harmonic_weights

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
#: handle rules of auto_weights
HANDLE_RULES = ("inside", "nearest")


def extend_stub_bones(skeleton: Skeleton, *, ratio: float = STUB_RATIO) -> np.ndarray:
    """Tails (K, 3): each leaf bone shorter than ``ratio`` times its parent reaches
    on along the parent's direction (parent head -> its head) by the parent's length."""
    heads, tails, parents = skeleton.heads, skeleton.tails.copy(), skeleton.parents
    length = np.linalg.norm(skeleton.tails - heads, axis=1)
    has_child = np.zeros(skeleton.num_bones, dtype=bool)
    has_child[parents[parents >= 0]] = True
    for k in np.flatnonzero(~has_child & (parents >= 0)):
        p = parents[k]
        direction = heads[k] - heads[p]
        norm = np.linalg.norm(direction)
        if length[k] < ratio * length[p] and norm > 0:
            tails[k] = heads[k] + length[p] * direction / norm
    return tails


def inside_segments(mesh: Mesh, heads, tails, *, samples: int = SEGMENT_SAMPLES):
    """Each segment [head, tail] (K of them) clipped to its samples inside the mesh:
    (heads (K, 3), tails (K, 3), inside (K,) bool: False where no sample is inside)."""
    import igl  # libigl: generalized winding number (robust to holes and several pieces)

    H, T = np.asarray(heads, dtype=np.float64), np.asarray(tails, dtype=np.float64)
    s = np.linspace(0.0, 1.0, samples)
    points = H[:, None] + s[None, :, None] * (T - H)[:, None]
    # the fast (Barnes-Hut) winding number: 7x faster at 306k vertices, the same inside/outside
    # decisions on the upsampled hand and Fox (2,000 random points each); older libigl lacks it
    winding_number = getattr(igl, "fast_winding_number", igl.winding_number)
    winding = winding_number(np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64),
                             points.reshape(-1, 3)).reshape(points.shape[:2])
    inside = np.abs(winding) > 0.5
    any_inside = inside.any(axis=1)
    first = np.where(any_inside, inside.argmax(axis=1), 0)
    last = np.where(any_inside, samples - 1 - inside[:, ::-1].argmax(axis=1), samples - 1)
    D = T - H
    return H + s[first, None] * D, H + s[last, None] * D, any_inside


def surface_aware_handles(mesh: Mesh, skeleton: Skeleton, *, factor: float = AUTO_FACTOR, margin: float = AUTO_MARGIN) -> np.ndarray:
    """(n,) int64 bone handle per vertex (-1 free) from the bones of step 1 (module
    docstring); falls back to the plain segments when no bone reaches inside the mesh
    (an open sheet, say)."""
    extended = extend_stub_bones(skeleton)
    heads, tails, inside = inside_segments(mesh, skeleton.heads, extended)
    if not inside.any():
        warnings.warn(f"{skeleton.source}: no bone lies inside the mesh (is it closed?); handles use the whole bones", stacklevel=2)
        heads, tails, inside = skeleton.heads, extended, np.ones(skeleton.num_bones, dtype=bool)
    return select_handles(mesh, Skeleton(heads, tails, skeleton.parents, source=skeleton.source), factor=factor, margin=margin,
                          bones=np.flatnonzero(inside), ensure_every_bone=ENSURE_EVERY_BONE)


def _welded_handles(welded: Mesh, skeleton: Skeleton, rule: str, factor, margin) -> np.ndarray:
    """(n',) handles of a welded mesh by ``rule`` (see auto_weights)."""
    if rule not in HANDLE_RULES:
        raise ValueError(f"handles must be one of {HANDLE_RULES}, found {rule!r}")
    if rule == "inside":
        return surface_aware_handles(welded, skeleton, factor=AUTO_FACTOR if factor is None else factor,
                                     margin=AUTO_MARGIN if margin is None else margin)
    given = {"factor": factor, "margin": margin}
    return select_handles(welded, skeleton, **{key: value for key, value in given.items() if value is not None})


def auto_handles(mesh: Mesh, skeleton: Skeleton, *, handles: str = "inside", factor: float | None = None,
                 margin: float | None = None) -> np.ndarray:
    """(n,) int64 the handles auto_weights solves with (-1 free), per vertex of ``mesh``;
    arguments as for auto_weights (to draw them, say)."""
    welded, vertex_map, _ = weld(mesh)
    return _welded_handles(welded, skeleton, handles, factor, margin)[vertex_map]


def auto_weights(mesh: Mesh, skeleton: Skeleton, *, handles: str = "inside", laplacian: str = "intrinsic", factor: float | None = None,
                 margin: float | None = None, progress=None) -> np.ndarray:
    """(n, K) float64 automatic weights (module docstring), rows summing to 1.

    mesh : Mesh (n vertices), in the skeleton's rest (bind) space
    skeleton : Skeleton (K bones), e.g. character.skeleton of a folder or a glTF file
    handles : "inside" (surface-aware bones, the default) or "nearest" (today's
        :func:`warpskin.select_handles` on the bones as given)
    laplacian : "intrinsic" (default: weights in [0, 1]) or "cotan" (as igl.harmonic)
    factor, margin : of :func:`warpskin.select_handles` (defaults: AUTO_FACTOR and
        AUTO_MARGIN for "inside", select_handles' own for "nearest")
    progress : called with the number of bones solved, as for harmonic_weights
    """
    welded, vertex_map, _ = weld(mesh)
    h = _welded_handles(welded, skeleton, handles, factor, margin)
    with warnings.catch_warnings():
        # bones outside the mesh get no handle by design; say it once, below, in our words
        warnings.filterwarnings("ignore", message="bones without handle vertices")
        W = harmonic_weights(welded, h, num_bones=skeleton.num_bones, skeleton=skeleton, unhandled="nearest",
                             laplacian=laplacian, progress=progress)
    unused = np.flatnonzero(~W.any(axis=0))
    if unused.size:
        warnings.warn(f"{skeleton.source}: {unused.size} of {skeleton.num_bones} bones get no weight (no vertex near them inside "
                      f"the mesh): {unused[:8].tolist()}{' ...' if unused.size > 8 else ''}", stacklevel=2)
    return W[vertex_map]
