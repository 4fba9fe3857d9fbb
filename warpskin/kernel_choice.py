"""Which kernel skins a pose: one table per method, keyed by what decides it (several
frames or one, four influences or another count, GPU or CPU, and for DQS whether the
bones scale), each entry the kernel, the bone transforms it reads and the frames one of
its threads skins. :class:`warpskin.skinning.Skinner` launches what the table names.

Why each entry (bench/batched.py, bench/store_probe.py and bench/run.py measure them):
- several frames: one thread takes a vertex through ``frames_per_thread`` frames and
  reads its ids, weights and rest point once (the ``*_tiled`` kernels);
- four influences on a GPU: the bones' transforms as 16-byte rows (kernels/packed.py),
  fewer and wider loads; LBS packs its [R | t] rows first, DQS reads its dual quaternions;
- four influences, one frame, on a GPU: the unrolled DQS kernel; on the CPU the loop;
- bones that scale: DQS blends their scale parts first (skin_dqs_scaled), whatever else.
"""

from __future__ import annotations

from dataclasses import dataclass

from warpskin.kernels import packed as kp
from warpskin.kernels import skinning as ks

#: Batched LBS/DQS: each thread skins its vertex in this many consecutive frames
#: (kernels skin_*_tiled), reading its ids, weights and rest point once for all of them;
#: on the CPU that beats one thread per (frame, vertex) (bench/batched.py measures it).
FRAMES_PER_THREAD = 8
#: The same for the 16-byte-row kernels (kernels/packed.py) on a GPU: more frames a
#: thread pay at 64 frames and cost nothing at 8, while all frames in one thread leave
#: too few threads to hide memory latency (bench/batched.py, GPU rows).
PACKED_FRAMES_PER_THREAD = 16

#: What a kernel reads of a BonePose: "rows" (LBS's [R | t] packed as 16-byte rows),
#: "matrices" (matrices, translations), "duals" (dual quaternions, hemisphere check),
#: "scaled duals" (scale parts, then the duals).
BONE_INPUTS = ("rows", "matrices", "duals", "scaled duals")


@dataclass(frozen=True)
class KernelChoice:
    """A skinning kernel, the bone inputs it reads (BONE_INPUTS) and the frames one of
    its threads skins (0: one thread per (frame, vertex))."""

    kernel: object
    bones: str
    frames_per_thread: int = 0


#: (several frames, four influences, on a GPU) -> the LBS kernel.
LBS = {
    (True, True, True): KernelChoice(kp.skin_lbs_packed4, "rows", PACKED_FRAMES_PER_THREAD),
    (True, True, False): KernelChoice(ks.skin_lbs_tiled4, "matrices", FRAMES_PER_THREAD),
    (True, False, True): KernelChoice(ks.skin_lbs_tiled, "matrices", FRAMES_PER_THREAD),
    (True, False, False): KernelChoice(ks.skin_lbs_tiled, "matrices", FRAMES_PER_THREAD),
    (False, True, True): KernelChoice(ks.skin_lbs, "matrices"),
    (False, True, False): KernelChoice(ks.skin_lbs, "matrices"),
    (False, False, True): KernelChoice(ks.skin_lbs, "matrices"),
    (False, False, False): KernelChoice(ks.skin_lbs, "matrices"),
}

#: (several frames, four influences, on a GPU) -> the DQS kernel of rigid bones.
DQS = {
    (True, True, True): KernelChoice(kp.skin_dqs_packed4, "duals", PACKED_FRAMES_PER_THREAD),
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
    method: str, num_frames: int, num_influences: int, on_gpu: bool, scaled: bool = False
) -> KernelChoice:
    """The table's entry for ``method`` ("lbs" or "dqs") on a pose of ``num_frames`` frames."""
    if method == "dqs" and scaled:
        return DQS_SCALED
    table = {"lbs": LBS, "dqs": DQS}[method]
    return table[(num_frames > 1, num_influences == 4, bool(on_gpu))]
