"""Per-face blending with Poisson stitching on the hand (4.8k vertices) and the hand
upsampled to 306k: rotation and right-hand-side kernels, the solve, the whole frame
with the current engine (CHOLMOD through cholespy, on the device) against the host
SuperLU engine, and 32 frames in one call.

    python bench/faces.py [--devices cpu,cuda:0] [--vertices 300000] [--out NAME]
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import run as harness  # noqa: E402
import warp as wp  # noqa: E402

import warpskin as ws  # noqa: E402
from warpskin import device as dev  # noqa: E402


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--devices", default=None)
    parser.add_argument("--vertices", type=int, default=300000)
    parser.add_argument("--out", default=None)
    args = parser.parse_args()
    dev.init()
    devices = args.devices.split(",") if args.devices else ["cpu"] + (["cuda:0"] if wp.is_cuda_available() else [])
    if args.out is None:
        args.out = str(harness.results_dir() / f"{time.strftime('%Y-%m-%d')}-faces")
    hand = harness.load("hand")
    W = ws.harmonic_weights(hand.mesh, hand.handles, skeleton=hand.skeleton, unhandled="nearest")
    big = ws.Mesh(*ws.mesh.upsample(hand.mesh.vertices, hand.mesh.faces, args.vertices))
    W_big = ws.harmonic_weights(big, ws.select_handles(big, hand.skeleton), num_bones=hand.skeleton.num_bones)
    print("device | case | method | vertices | bones | frames | ms/frame | Mvert/s | GB/s | %copy | ratio | note")
    for device in devices:
        R, t = ws.forward_kinematics(hand.skeleton, hand.animation.rotations[1:2], device=device)
        for label, mesh, weights in (("hand", hand.mesh, W), ("hand upsampled", big, W_big)):
            sk = ws.Skinner(mesh, weights, skeleton=hand.skeleton, device=device)
            harness.bench_faces(device, label, sk, sk.pose(R, t))
            harness.write(args, devices)


if __name__ == "__main__":
    main()
