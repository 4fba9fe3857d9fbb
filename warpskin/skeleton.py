"""Skeletons: bones with head and tail, and a parent forest (several roots allowed)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Skeleton:
    """K bones.

    heads : (K, 3) float64  rest position of each bone's head (its joint)
    tails : (K, 3) float64  rest position of each bone's tail
    parents : (K,) int64    parent bone id, -1 for a root
    """

    heads: np.ndarray
    tails: np.ndarray
    parents: np.ndarray
    source: str = "skeleton"
    order: np.ndarray = field(init=False, repr=False)

    def __post_init__(self):
        heads = np.asarray(self.heads, dtype=np.float64)
        tails = np.asarray(self.tails, dtype=np.float64)
        parents = np.asarray(self.parents, dtype=np.int64)
        K = parents.shape[0] if parents.ndim == 1 else -1
        if heads.shape != (K, 3) or tails.shape != (K, 3) or parents.ndim != 1:
            raise ValueError(
                f"{self.source}: heads and tails must be (K, 3) and parents (K,), "
                f"found heads {heads.shape}, tails {tails.shape}, parents {parents.shape}"
            )
        if K == 0:
            raise ValueError(f"{self.source}: a skeleton needs at least one bone")
        if not (np.all(np.isfinite(heads)) and np.all(np.isfinite(tails))):
            raise ValueError(f"{self.source}: bone heads or tails contain NaN or infinite values")
        bad = np.flatnonzero((parents < -1) | (parents >= K))
        if bad.size:
            raise ValueError(f"{self.source}: bone {bad[0]} has parent {parents[bad[0]]}, expected -1 or 0..{K - 1}")
        object.__setattr__(self, "heads", heads)
        object.__setattr__(self, "tails", tails)
        object.__setattr__(self, "parents", parents)
        object.__setattr__(self, "order", topological_order(parents, self.source))

    @property
    def num_bones(self) -> int:
        return int(self.parents.shape[0])

    @property
    def roots(self) -> np.ndarray:
        """(R,) int64 ids of the bones without a parent, ascending."""
        return np.flatnonzero(self.parents < 0)

    @property
    def size(self) -> float:
        """Diagonal of the bounding box of all heads and tails (a length scale)."""
        pts = np.vstack([self.heads, self.tails])
        return float(np.linalg.norm(pts.max(0) - pts.min(0)))

    def child_counts(self) -> np.ndarray:
        """(K,) int64 number of children of each bone (0 for leaves)."""
        return np.bincount(self.parents[self.parents >= 0], minlength=self.num_bones).astype(np.int64)

    def depths(self) -> np.ndarray:
        """(K,) int64 number of ancestors of each bone (0 for roots)."""
        depth = np.zeros(self.num_bones, dtype=np.int64)
        for k in self.order:
            if self.parents[k] >= 0:
                depth[k] = depth[self.parents[k]] + 1
        return depth


def topological_order(parents: np.ndarray, source: str) -> np.ndarray:
    """Bones parents-first (breadth-first from the roots); a cycle raises ValueError."""
    K = parents.shape[0]
    children: list[list[int]] = [[] for _ in range(K)]
    for k, p in enumerate(parents):
        if p >= 0:
            children[p].append(k)
    order = [int(k) for k in np.flatnonzero(parents < 0)]
    i = 0
    while i < len(order):
        order.extend(children[order[i]])
        i += 1
    if len(order) != K:
        seen = np.zeros(K, bool)
        seen[order] = True
        stuck = np.flatnonzero(~seen)
        raise ValueError(f"{source}: parent cycle among bones {stuck.tolist()[:10]} (no root reaches them)")
    return np.asarray(order, dtype=np.int32)
