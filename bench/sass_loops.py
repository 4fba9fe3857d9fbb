"""Machine instructions in each loop of the batched skinning kernels, from their sm_90
code built on this machine (no GPU needed), and the share of copy bandwidth that
instruction issue alone would allow on a card.

Why: on the H200 the dispatched frame tiles reach a lower share of copy bandwidth than
on the H100 though both cards have 132 SMs at about the same clock; the H200 has more
bandwidth to fill, so something that does not scale with bandwidth bounds them. One
candidate is instruction issue: a warp's frame of a tile writes 32 points (384 bytes),
and an SM issues at most 4 warp instructions a clock, so a loop body of I instructions
writes at most 4 x 384 / I bytes a clock and SM. ``issue_bound_pct`` is that rate over
all SMs at ``--clock-ghz``, as a share of ``--copy-gbps`` (the card's wp.copy row in the
same table the kernel's measured share comes from).

Each row: one frame loop of a kernel (the innermost loops that store; the dispatched
tiles have two, one rest shape a frame, then one rest shape for all, in code order,
the research kernels only the second), its static instruction count (both sides of a
hemisphere-check branch; an IEEE division's slow path, a call out of the loop, counted
as its few call instructions), and its loads and stores.

    pip install nvidia-cuda-nvcc nvidia-cuda-nvdisasm   # ptxas and nvdisasm, CUDA 13
    python bench/sass_loops.py [--kernels NAMES] [--clock-ghz 1.98] [--sms 132]
                               [--copy-gbps 4059] [--out NAME]

Developer tool: Warp's ahead-of-time build (``wp.compile_aot_module``, warp-lang 1.10
or newer) writes PTX for sm_90, ptxas assembles it and nvdisasm prints it. The device
machine's warp-lang 1.5.1 compiles the same kernel source with its own NVRTC, so its
code may differ in detail.
"""

from __future__ import annotations

import importlib
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import harness
import warp as wp

#: (module, kernel) pairs counted by default: the dispatched 4-influence frame tiles and
#: the research variants of bench/layout_probe.py that change their loop.
DEFAULT_KERNELS = (
    ("warpskin.kernels.skinning", "skin_lbs_tiled_rigid4"),
    ("warpskin.kernels.skinning", "skin_lbs_tiled4"),
    ("warpskin.kernels.skinning", "skin_dqs_tiled4"),
    ("prefetch_kernels", "skin_lbs_rigid_prefetch4"),
    ("prefetch_kernels", "skin_dqs_prefetch4"),
    ("signbit_kernels", "skin_dqs_signbit4"),
)
#: Bytes of output a warp writes in one frame of a tile: 32 points of 12 bytes.
WARP_FRAME_BYTES = 32 * 12
#: Warp instructions an SM issues a clock at most (4 schedulers, 1 each).
ISSUE_PER_CLOCK = 4

INSTRUCTION = re.compile(r"/\*[0-9a-f]{4,}\*/\s+(.*?)\s*;")
LABEL = re.compile(r"^\s*(\.L_x_\d+):")
BACK_BRANCH = re.compile(r"BRA\s+`\((\.L_x_\d+)\)")


def tool(name: str) -> str:
    """The path of a CUDA tool: on PATH, or in the nvidia-cuda-* wheels' bin folder."""
    try:
        import nvidia

        for root in nvidia.__path__:
            for found in Path(root).glob(f"*/bin/{name}"):
                return str(found)
    except ImportError:
        pass
    found = shutil.which(name)
    if found is None:
        sys.exit(f"sass_loops: {name} not found (pip install nvidia-cuda-nvcc nvidia-cuda-nvdisasm)")
    return found


def function_sass(text: str, kernel_key: str) -> list[str]:
    """The lines of nvdisasm's ``text`` in the one function whose name starts with ``kernel_key``."""
    lines, inside = [], False
    for line in text.splitlines():
        if line.startswith(".text."):
            inside = line[len(".text.") :].startswith(kernel_key + "_")
        elif inside:
            lines.append(line)
    if not lines:
        raise ValueError(f"sass_loops: no function {kernel_key} in the disassembly")
    return lines


def loops(lines: list[str]) -> list[list[str]]:
    """The instructions of each innermost loop that stores (a frame loop): from a label
    to a later branch back to it, holding no such loop inside (not the grid-stride loop
    around the whole body, nor the trap that branches to itself)."""
    spans, labels, body = [], {}, []
    for line in lines:
        label = LABEL.match(line)
        if label:
            labels[label.group(1)] = len(body)
            continue
        instruction = INSTRUCTION.search(line)
        if instruction is None:
            continue
        body.append(instruction.group(1))
        branch = BACK_BRANCH.search(instruction.group(1))
        if branch and branch.group(1) in labels:
            spans.append((labels[branch.group(1)], len(body)))
    storing = [(a, b) for a, b in spans if any("STG" in op for op in body[a:b])]
    innermost = [(a, b) for a, b in storing if not any(a <= c and d <= b and (c, d) != (a, b) for c, d in storing)]
    return [body[a:b] for a, b in innermost]


def disassembly(module_name: str, folder: Path) -> str:
    """nvdisasm's text of the module's sm_90 code, built in ``folder`` through Warp's PTX and ptxas."""
    module = importlib.import_module(module_name)
    (ptx,) = wp.compile_aot_module(module, arch=90, module_dir=str(folder), use_ptx=True)
    cubin = Path(ptx).with_suffix(".cubin")
    subprocess.run([tool("ptxas"), "-arch=sm_90", "-O3", str(ptx), "-o", str(cubin)], check=True)
    return subprocess.run([tool("nvdisasm"), "-c", str(cubin)], check=True, capture_output=True, text=True).stdout


def issue_bound_pct(instructions: int, clock_ghz: float, sms: int, copy_gbps: float) -> float:
    """The share of copy bandwidth a loop of this many instructions a warp frame allows."""
    bytes_per_clock = ISSUE_PER_CLOCK * WARP_FRAME_BYTES / instructions
    return 100.0 * bytes_per_clock * sms * clock_ghz / copy_gbps


def options(parser):
    parser.add_argument("--kernels", default=None, help="comma-separated kernel names (default: all listed)")
    parser.add_argument("--clock-ghz", type=float, default=1.98, help="SM clock (H100 and H200 SXM boost: 1.98)")
    parser.add_argument("--sms", type=int, default=132)
    parser.add_argument("--copy-gbps", type=float, default=4059.0, help="the card's wp.copy GB/s (H200: 4059)")


def main():
    args, _ = harness.command_line(__doc__, "sass-loops", options)
    chosen = set(args.kernels.split(",")) if args.kernels else None
    with tempfile.TemporaryDirectory() as tmp:
        disassembled = {}
        for module_name, kernel in DEFAULT_KERNELS:
            if chosen and kernel not in chosen:
                continue
            if module_name not in disassembled:
                disassembled[module_name] = disassembly(module_name, Path(tmp) / module_name)
            key = getattr(importlib.import_module(module_name), kernel).key
            found = loops(function_sass(disassembled[module_name], key))
            # the dispatched tiles branch on the rest shapes before their loops: per frame first
            cases = ["one rest shape a frame", "one rest shape for all"][-len(found) :] if len(found) <= 2 else None
            for number, body in enumerate(found):
                loads = sum("LDG" in op for op in body)
                stores = sum("STG" in op for op in body)
                harness.RESULTS.record(
                    device="sm_90, built here",
                    case=cases[number] if cases else f"loop {number + 1}",
                    method=kernel,
                    pct_copy=issue_bound_pct(len(body), args.clock_ghz, args.sms, args.copy_gbps),
                    note=f"{len(body)} instructions a warp frame: {loads} global loads, {stores} stores; "
                    f"issue bound at {args.clock_ghz} GHz x {args.sms} SMs against {args.copy_gbps:.0f} GB/s copy",
                )
    harness.RESULTS.write(args, ["cpu"])


if __name__ == "__main__":
    main()
