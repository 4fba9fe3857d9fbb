"""Exports: the glTF rig of hand (2 frames) and context-aware (394 frames), and a
200-frame DQS bake of a 1M-vertex mesh to .usdc with its peak memory.

    python bench/export.py [--bake-vertices 1000000] [--bake-frames 200] [--out bench/results/NAME]

Uses the timing harness and table writer of bench/run.py. The bake runs in a
child process so that its peak resident memory is its own.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import harness

import warpskin as ws
from warpskin import device as dev

BAKE = r"""
import json, resource, sys, time
import numpy as np
import warpskin as ws
from warpskin.mesh import upsample
n, frames, out = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3]
hand = ws.load_character(sys.argv[4])
V, F = upsample(hand.mesh.vertices, hand.mesh.faces, n)
mesh = ws.Mesh(V, F)
W = ws.harmonic_weights(mesh, ws.select_handles(mesh, hand.skeleton), num_bones=hand.skeleton.num_bones)
sk = ws.Skinner(mesh, W, skeleton=hand.skeleton, device="cpu")
del W
anim = hand.animation.resample(duration=(frames - 1) / 30.0, fps=30.0)
R, t = ws.forward_kinematics(hand.skeleton, anim.rotations, anim.root_positions)
base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
def chunks(size=8):
    for i in range(0, frames, size):
        yield sk.dqs(R[i:i + size], t[i:i + size])
start = time.perf_counter()
ws.save_usd(out, chunks(), mesh, fps=30.0)
seconds = time.perf_counter() - start
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
print(json.dumps(dict(vertices=len(V), frames=frames, seconds=seconds, peak=peak, before=base)))
"""


def bench_gltf_export(c, weights):
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / f"{c.name}.glb"
        seconds = harness.host_time(lambda: ws.save_gltf(path, c, weights=weights), repeats=5)
        size = path.stat().st_size
    harness.record(
        device="cpu",
        case=c.name,
        method="save_gltf (.glb)",
        vertices=c.mesh.num_vertices,
        bones=c.skeleton.num_bones,
        frames=c.animation.num_frames,
        ms_per_frame=1e3 * seconds / c.animation.num_frames,
        note=f"whole export {1e3 * seconds:.3g} ms after weights (target <= 1 s), {size / 1e6:.2f} MB, median of 5",
    )


def bench_usd_bake(n, frames, hand_folder):
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "bake.usdc"
        r = subprocess.run(
            [sys.executable, "-c", BAKE, str(n), str(frames), str(out), str(hand_folder)],
            capture_output=True,
            text=True,
        )
        if r.returncode:
            print(r.stderr[-2000:], file=sys.stderr)
            return
        res = json.loads(r.stdout.strip().splitlines()[-1])
        size = out.stat().st_size
    all_frames = res["vertices"] * res["frames"] * 12
    harness.record(
        device="cpu",
        case="hand upsampled",
        method="save_usd (.usdc), DQS streamed in chunks of 8 frames",
        vertices=res["vertices"],
        frames=res["frames"],
        ms_per_frame=1e3 * res["seconds"] / res["frames"],
        ratio=(res["peak"] - res["before"]) / all_frames,
        note=f"ratio = peak memory growth during the bake ({(res['peak'] - res['before']) / 1e9:.2f} GB) / all "
        "frames once in float32 "
        f"({all_frames / 1e9:.2f} GB); process peak {res['peak'] / 1e9:.2f} GB; file {size / 1e9:.2f} GB; "
        f"{res['seconds']:.1f} s (DQS and writing)",
    )


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--bake-vertices", type=int, default=1_000_000)
    parser.add_argument("--bake-frames", type=int, default=200)
    parser.add_argument("--out", default=None)
    args = parser.parse_args()
    dev.init()
    args.out = args.out or harness.default_out("export")
    print(harness.TABLE_HEADER)
    for name in ("hand", "context-aware"):
        c = harness.load(name)
        W = ws.harmonic_weights(c.mesh, c.handles, skeleton=c.skeleton, unhandled="nearest")
        bench_gltf_export(c, W)
    bench_usd_bake(args.bake_vertices, args.bake_frames, harness.SHARED / "hand")
    harness.write(args, ["cpu"])


if __name__ == "__main__":
    main()
