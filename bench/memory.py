"""Peak memory of building a Skinner from dense weights (4M vertices x 50 bones),
against its inputs and outputs, each case in a child process of its own.

    python bench/memory.py [--vertices 4000000] [--bones 50] [--out NAME]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys

import harness

CASE = r"""
import json, resource, sys, numpy as np
n, K, case = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3]
W = np.random.default_rng(0).random((n, K))
W /= W.sum(1, keepdims=True)
V = np.random.default_rng(1).normal(size=(n, 3))
import warpskin as ws
from warpskin.weights import prune_influences
mesh = ws.Mesh(V, np.zeros((0, 3), dtype=np.int64))
before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
if case == "prune":
    ids, w = prune_influences(W, 4)
    outputs = ids.nbytes + w.nbytes
else:
    sk = ws.Skinner(mesh, W, device="cpu")
    outputs = n * (12 + 4 * 8)  # the device copies: rest points, 4 ids and 4 weights per vertex
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
print(json.dumps(dict(before=before, peak=peak, inputs=W.nbytes + V.nbytes, outputs=outputs)))
"""


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--vertices", type=int, default=4_000_000)
    parser.add_argument("--bones", type=int, default=50)
    parser.add_argument("--out", default=None)
    args = parser.parse_args()
    args.out = args.out or harness.default_out("memory")
    print(harness.TABLE_HEADER)
    for case, label in (("prune", "prune_influences(W, 4)"), ("skinner", "Skinner(mesh, W)")):
        r = subprocess.run(
            [sys.executable, "-c", CASE, str(args.vertices), str(args.bones), case], capture_output=True, text=True
        )
        if r.returncode:
            print(r.stderr[-1500:], file=sys.stderr)
            continue
        res = json.loads(r.stdout.strip().splitlines()[-1])
        io = res["inputs"] + res["outputs"]
        harness.record(
            device="cpu",
            case=f"dense weights {args.vertices} x {args.bones}",
            method=label,
            vertices=args.vertices,
            bones=args.bones,
            ratio=res["peak"] / io,
            note=f"ratio = process peak {res['peak'] / 1e9:.2f} GB / inputs + outputs {io / 1e9:.2f} GB "
            f"(target <= 1.3); {res['before'] / 1e9:.2f} GB before the call",
        )
    harness.write(args, ["cpu"])


if __name__ == "__main__":
    main()
