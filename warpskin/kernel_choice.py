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
- bones that scale: DQS blends their scale parts first (skin_dqs_scaled), whatever else.
"""

from __future__ import annotations

from dataclasses import dataclass

from warpskin.kernels import skinning as ks

#: Batched LBS/DQS: each thread skins its vertex in this many consecutive frames
#: (the ``skin_*_tiled*`` variants), reading its ids, weights and rest point once for all of them;
#: on the CPU that beats one thread per (frame, vertex) (bench/batched.py measures it).
FRAMES_PER_THREAD = 8
#: The same for the four-influence variants on a GPU: more frames a
#: thread pay at 64 frames and cost nothing at 8, while all frames in one thread leave
#: too few threads to hide memory latency (bench/batched.py, GPU rows).
PACKED_FRAMES_PER_THREAD = 16

#: What a kernel reads of a BonePose: "rows" (BonePose.lbs_rows, each bone's [M | t] as
#: 3 rows), "rigid rows" (BonePose.rigid_rows, its quaternion and translation), "duals"
#: (dual quaternions, hemisphere check), "scaled duals" (scale parts, then the duals).
BONE_INPUTS = ("rows", "rigid rows", "duals", "scaled duals")


@dataclass(frozen=True)
class KernelChoice:
    """A skinning kernel, the bone inputs it reads (BONE_INPUTS) and the frames one of
    its threads skins (0: one thread per (frame, vertex))."""

    kernel: object
    bones: str
    frames_per_thread: int = 0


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


def skinning_kernel(
    method: str, num_frames: int, num_influences: int, on_gpu: bool, scaled: bool = False, rigid: bool = False
) -> KernelChoice:
    """The table's entry for ``method`` ("lbs" or "dqs") on a pose of ``num_frames``
    frames; ``scaled``: some bone scales (DQS); ``rigid``: the pose is rigid by
    construction (LBS; BonePose.exactly_rigid)."""
    key = (num_frames > 1, num_influences == 4, bool(on_gpu))
    if method == "lbs":
        return LBS[(*key, bool(rigid))]
    return DQS_SCALED if scaled else DQS[key]
