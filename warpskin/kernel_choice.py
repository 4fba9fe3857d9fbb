"""Which kernel skins a pose: one table per method, keyed by what decides it (several
frames or one, four influences or another count, GPU or CPU, and for LBS whether the
pose is rigid by construction, for DQS whether the bones scale), each entry a variant of
the method's one kernel factory (kernels/skinning.py), the bone transforms it reads and
the frames one of its threads skins. :class:`warpskin.skinning.Skinner` launches what
the table names.

Why each entry (bench/batched.py, bench/store_probe.py and bench/run.py measure them):
- several frames: one thread takes a vertex through ``frames_per_thread`` frames and
  reads its ids, weights and rest point once (the ``*_tiled`` variants);
- four influences and several frames: the ids and weights in registers, the bones'
  loads unrolled (the ``*4`` variants); one frame on a GPU: the same for DQS;
- on a GPU, rigid bones of several frames: LBS reads each bone's quaternion and
  translation, 2 rows instead of the 3 of its matrix;
- on a GPU, several frames, four influences, a vertex order whose neighbours share
  bones (:func:`held_bone_reloads` at most ``HELD_RELOAD_LIMIT``): a thread walks a run
  of vertices in one frame and holds each slot's bone in registers (kernels/held_bones.py,
  bench/layout_probe.py's "held bones" rows);
- bones that scale: DQS blends their scale parts first (skin_dqs_scaled), whatever else.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from warpskin.kernels import held_bones as hb
from warpskin.kernels import skinning as ks

#: Batched LBS/DQS: each thread skins its vertex in this many consecutive frames
#: (the ``skin_*_tiled*`` variants), reading its ids, weights and rest point once for all of them;
#: on the CPU that beats one thread per (frame, vertex) (bench/batched.py measures it).
FRAMES_PER_THREAD = 8
#: The same for the four-influence variants on a GPU: more frames a
#: thread pay at 64 frames and cost nothing at 8, while all frames in one thread leave
#: too few threads to hide memory latency (bench/batched.py, GPU rows).
PACKED_FRAMES_PER_THREAD = 16

#: Held-bone kernels (kernels/held_bones.py): the vertices one thread walks in its frame.
HELD_VERTICES_PER_THREAD = 16
#: On a GPU, batched 4-influence skinning is to hold the bones across runs of vertices
#: when at most this share of a mesh's weighted slots reload (:func:`held_bone_reloads`).
#: None: never dispatched. (bench/layout_probe.py's "held bones" rows give each mesh's
#: share and its time against the frame tiles.)
HELD_RELOAD_LIMIT: float | None = 0.25

#: What a kernel reads of a BonePose: "rows" (BonePose.lbs_rows, each bone's [M | t] as
#: 3 rows), "rigid rows" (BonePose.rigid_rows, its quaternion and translation), "duals"
#: (dual quaternions, hemisphere check), "scaled duals" (scale parts, then the duals).
BONE_INPUTS = ("rows", "rigid rows", "duals", "scaled duals")


@dataclass(frozen=True)
class KernelChoice:
    """A skinning kernel, the bone inputs it reads (BONE_INPUTS) and the frames one of
    its threads skins (0: one thread per (frame, vertex)), or for a held-bone kernel
    the vertices one of its threads skins in its frame."""

    kernel: object
    bones: str
    frames_per_thread: int = 0
    #: > 0: a held-bone kernel's layout (kernels/held_bones.py), this many vertices a thread
    vertices_per_thread: int = 0


#: (several frames, four influences, on a GPU, rigid by construction) -> the LBS kernel.
LBS = {
    (True, True, True, True): KernelChoice(ks.skin_lbs_tiled_rigid4, "rigid rows", PACKED_FRAMES_PER_THREAD),
    (True, True, True, False): KernelChoice(ks.skin_lbs_tiled4, "rows", PACKED_FRAMES_PER_THREAD),
    (True, True, False, True): KernelChoice(ks.skin_lbs_tiled4, "rows", FRAMES_PER_THREAD),
    (True, True, False, False): KernelChoice(ks.skin_lbs_tiled4, "rows", FRAMES_PER_THREAD),
    (True, False, True, True): KernelChoice(ks.skin_lbs_tiled, "rows", FRAMES_PER_THREAD),
    (True, False, True, False): KernelChoice(ks.skin_lbs_tiled, "rows", FRAMES_PER_THREAD),
    (True, False, False, True): KernelChoice(ks.skin_lbs_tiled, "rows", FRAMES_PER_THREAD),
    (True, False, False, False): KernelChoice(ks.skin_lbs_tiled, "rows", FRAMES_PER_THREAD),
    (False, True, True, True): KernelChoice(ks.skin_lbs, "rows"),
    (False, True, True, False): KernelChoice(ks.skin_lbs, "rows"),
    (False, True, False, True): KernelChoice(ks.skin_lbs, "rows"),
    (False, True, False, False): KernelChoice(ks.skin_lbs, "rows"),
    (False, False, True, True): KernelChoice(ks.skin_lbs, "rows"),
    (False, False, True, False): KernelChoice(ks.skin_lbs, "rows"),
    (False, False, False, True): KernelChoice(ks.skin_lbs, "rows"),
    (False, False, False, False): KernelChoice(ks.skin_lbs, "rows"),
}

#: (several frames, four influences, on a GPU) -> the DQS kernel of rigid bones.
DQS = {
    (True, True, True): KernelChoice(ks.skin_dqs_tiled4, "duals", PACKED_FRAMES_PER_THREAD),
    (True, True, False): KernelChoice(ks.skin_dqs_tiled, "duals", FRAMES_PER_THREAD),
    (True, False, True): KernelChoice(ks.skin_dqs_tiled, "duals", FRAMES_PER_THREAD),
    (True, False, False): KernelChoice(ks.skin_dqs_tiled, "duals", FRAMES_PER_THREAD),
    (False, True, True): KernelChoice(ks.skin_dqs4, "duals"),
    (False, True, False): KernelChoice(ks.skin_dqs, "duals"),
    (False, False, True): KernelChoice(ks.skin_dqs, "duals"),
    (False, False, False): KernelChoice(ks.skin_dqs, "duals"),
}

#: DQS of bones that scale, for any frames, influences and device.
DQS_SCALED = KernelChoice(ks.skin_dqs_scaled, "scaled duals")

#: On a GPU, several frames, four influences, a mesh whose runs hold their bones:
#: (method, rigid by construction) -> the held-bone kernel (kernels/held_bones.py).
HELD = {
    ("lbs", True): KernelChoice(hb.skin_lbs_held_rigid4, "rigid rows", vertices_per_thread=HELD_VERTICES_PER_THREAD),
    ("lbs", False): KernelChoice(hb.skin_lbs_held4, "rows", vertices_per_thread=HELD_VERTICES_PER_THREAD),
    ("dqs", True): KernelChoice(hb.skin_dqs_held4, "duals", vertices_per_thread=HELD_VERTICES_PER_THREAD),
    ("dqs", False): KernelChoice(hb.skin_dqs_held4, "duals", vertices_per_thread=HELD_VERTICES_PER_THREAD),
}


def skinning_kernel(
    method: str,
    num_frames: int,
    num_influences: int,
    on_gpu: bool,
    scaled: bool = False,
    rigid: bool = False,
    held_reloads: Callable[[], float | None] | None = None,
) -> KernelChoice:
    """The table's entry for ``method`` ("lbs" or "dqs") on a pose of ``num_frames``
    frames; ``scaled``: some bone scales (DQS); ``rigid``: the pose is rigid by
    construction (LBS; BonePose.exactly_rigid); ``held_reloads``: gives the mesh's
    :func:`held_bone_reloads` (None: not known), called only where a held-bone kernel
    could be the entry, since it reads every vertex."""
    key = (num_frames > 1, num_influences == 4, bool(on_gpu))
    if method == "dqs" and scaled:
        return DQS_SCALED
    if all(key) and HELD_RELOAD_LIMIT is not None and held_reloads is not None:
        share = held_reloads()
        if share is not None and share <= HELD_RELOAD_LIMIT:
            return HELD[(method, bool(rigid))]
    if method == "lbs":
        return LBS[(*key, bool(rigid))]
    return DQS[key]


def held_bone_reloads(bone_ids: np.ndarray, weights: np.ndarray, vertices_per_thread: int = HELD_VERTICES_PER_THREAD):
    """The share of a mesh's weighted (vertex, slot) pairs at which a held-bone thread
    (kernels/held_bones.py) loads the slot's bone: its weight is not zero and its id
    differs from the one the thread holds -- the last id of nonzero weight in that slot
    among the thread's earlier vertices (32 apart, M of them a run). 0 for a mesh sorted
    so that 32 M consecutive vertices share their bones, 1 when no two do.

    bone_ids, weights: (n, 4), heaviest first. Returns a float in [0, 1] (0 for no
    weighted slot)."""
    ids = np.asarray(bone_ids)
    weighted = np.asarray(weights) != 0
    n, k = ids.shape
    lanes = hb.WARP_LANES
    run = lanes * vertices_per_thread
    pad = -n % run
    # (runs, M, 32, k): step j of lane l in a run is vertex 32 M run + 32 j + l
    ids = np.pad(ids, ((0, pad), (0, 0))).reshape(-1, vertices_per_thread, lanes, k)
    weighted = np.pad(weighted, ((0, pad), (0, 0))).reshape(ids.shape)
    steps = np.arange(vertices_per_thread)[None, :, None, None]
    last_loaded = np.maximum.accumulate(np.where(weighted, steps, -1), axis=1)
    # what the thread holds before step j: the id at its last weighted step before j
    before = np.concatenate([np.full_like(last_loaded[:, :1], -1), last_loaded[:, :-1]], axis=1)
    held = np.take_along_axis(ids, np.maximum(before, 0), axis=1)
    reloads = weighted & ((before < 0) | (held != ids))
    total = int(weighted.sum())
    return float(reloads.sum()) / total if total else 0.0
