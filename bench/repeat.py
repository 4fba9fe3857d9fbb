"""Repeated calls: ws.animate of one frame on a freshly loaded character (the first call
builds the weights, the Skinner, per-face's factorization) against the same call again
(what the character keeps: nothing is built twice), on Soldier (LBS, DQS, per-face),
Fox (per-face) and the hand (per-face, harmonic weights from its handles).

    python bench/repeat.py [--devices cpu,cuda:0] [--out bench/results/NAME]

ms_per_frame: the call's time for its one frame; on the second-call rows, ratio = the
first call's time / the second's. #46's targets for the second call on the CPU:
Soldier LBS <= 2 ms, per-face <= 10 ms.
"""

from __future__ import annotations

import time

import harness
import warp as wp

import warpskin as ws

CASES = (
    ("gltf/Soldier.glb", "lbs"),
    ("gltf/Soldier.glb", "dqs"),
    ("gltf/Soldier.glb", "face"),
    ("gltf/Fox.glb", "face"),
    ("hand", "face"),
)


def main():
    args, devices = harness.command_line(__doc__, "repeat")
    for device in devices:
        for name, method in CASES:  # Warp loads its kernel modules once a process: not counted
            ws.animate(harness.load(name), method=method, times=[0.0], device=device)
        for name, method in CASES:
            c = harness.load(name)  # fresh: nothing built yet
            start = time.perf_counter()
            ws.animate(c, method=method, times=[0.1], device=device)
            wp.synchronize_device(device)
            first = time.perf_counter() - start
            second = harness.timeit(
                lambda c=c, method=method: ws.animate(c, method=method, times=[0.2], device=device),
                device=device,
                warmup=1,
            )
            common = {
                "device": str(device),
                "case": c.name,
                "vertices": c.mesh.num_vertices,
                "bones": c.skeleton.num_bones,
                "frames": 1,
            }
            harness.record(
                **common,
                method=f"ws.animate {method}, first call",
                ms_per_frame=1e3 * first,
                note="a freshly loaded character (kernels already loaded): weights, Skinner and factorization built",
            )
            harness.record(
                **common,
                method=f"ws.animate {method}, second call",
                ms_per_frame=1e3 * second,
                ratio=first / second,
                note="median of 7 calls on the same character; ratio = first / second",
            )
    harness.write(args, devices)


if __name__ == "__main__":
    main()
