"""warpskin benchmark: CPU and GPU skinning, weights and stitching against peers.

    python bench/run.py [--quick] [--devices cpu,cuda:0] [--out bench/results/NAME]

Every timing: warm-up first (Warp compiles on first launch), synchronize before
reading the clock, median of repeats. GPU skinning rows time 20 launches back
to back (host launch cost overlaps the kernels, as for the copy baseline) and
note one synchronized call's latency beside. Ratios compare against peers measured in
the same run: NumPy dense LBS, PyTorch dense LBS in the smplx style (when torch
is installed), igl.harmonic, and one scipy back-substitution of the prefactored
Poisson system. Bytes count inputs read once and outputs written once, float32:
LBS/DQS per vertex and frame 12 (rest) + 8k (ids, weights) + 12 (out).
Writes NAME.md (a table).

The cases live by concept: skinning.py, faces.py, context.py, weights.py; the timers
and the table in harness.py.
"""

from __future__ import annotations

import argparse

import context
import faces
import harness
import skinning
import warp as wp
import weights

import warpskin as ws
from warpskin import device as dev


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument(
        "--devices", default=None, help="comma-separated Warp devices (default: cpu, and cuda:0 when present)"
    )
    parser.add_argument("--quick", action="store_true", help="small sizes only (a minute on a laptop)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument(
        "--out", default=None, help="results path without suffix (default bench/results/run-<device label>)"
    )
    parser.add_argument("--gpu-sizes", default="1000000,4000000,16000000")
    parser.add_argument("--cpu-sizes", default="1000000")
    parser.add_argument("--bones", default="20,50,100")
    parser.add_argument("--weights-vertices", type=int, default=300000)
    args = parser.parse_args()
    dev.init()
    harness.RESULTS.start_progress(not args.no_progress)
    devices = harness.devices_from(args.devices)
    bones = [int(b) for b in args.bones.split(",")]
    have_shared = harness.SHARED.is_dir()
    chars = [harness.load(n) for n in ("hand", "cylinder", "context-aware")] if have_shared else []
    chars.append(ws.demo_character(examples=True))
    print(harness.TABLE_HEADER)
    for device in devices:
        is_cpu = wp.get_device(device).is_cpu
        if not is_cpu:
            harness.bench_copy(device)
        # the headline cases first; tables are rewritten after each part
        skinning.bench_small_batched(device, chars[0])
        sizes = [20000] if args.quick else [int(s) for s in (args.cpu_sizes if is_cpu else args.gpu_sizes).split(",")]
        for n in sizes:
            for K in bones if not args.quick else bones[:1]:
                for L in (1, 8):
                    if is_cpu and L > 1 and n * L > 8e6:
                        continue
                    skinning.bench_skinning(
                        device, n, K, L, label="synthetic", peers=(K == 50 or len(bones) == 1 or args.quick) and L == 1
                    )
                if not is_cpu and n >= 4_000_000:
                    skinning.bench_skinning(
                        device, n, K, 1, label="synthetic, coherent bones", peers=False, coherent=True
                    )
            harness.write(args, devices)
        for c in chars if not args.quick else chars[-1:]:
            sk, pose = skinning.bench_character(device, c)
            faces.bench_faces(device, c.name, sk, pose)
            if c.examples:
                context.bench_context(device, c)
        harness.write(args, devices)
        if is_cpu:
            skinning.bench_threads("cpu", sizes[-1], bones[0])
        harness.write(args, devices)  # after each device: a run stopped later still leaves its tables
    try:
        import igl  # noqa: F401
    except ImportError:
        igl = None
    if have_shared and not args.quick:
        hand = chars[0]
        if igl is not None:
            big = weights.bench_weights(hand, args.weights_vertices)
        else:  # no libigl (the GPU machine): the same mesh, without the weights race
            big = ws.Mesh(*ws.mesh.upsample(hand.mesh.vertices, hand.mesh.faces, args.weights_vertices))
        W = ws.harmonic_weights(big, ws.select_handles(big, hand.skeleton), num_bones=hand.skeleton.num_bones)
        for device in devices:
            sk = ws.Skinner(big, W, skeleton=hand.skeleton, device=device)
            R, t = ws.forward_kinematics(hand.skeleton, hand.animation.rotations[1:2], device=device)
            faces.bench_faces(device, "hand upsampled", sk, sk.pose(R, t))
    harness.write(args, devices)


if __name__ == "__main__":
    main()
