"""The cases of bench/store_probe.py (a real rig's influences in file order or sorted by
bone, repeated to n vertices), the gather measures their names give (distinct bones per
warp load, L1 lines per warp and frame), and the registers each kernel compiled to."""

from __future__ import annotations

import ctypes
import functools
from pathlib import Path

import harness
import numpy as np
import warp as wp

import warpskin as ws

CU_FUNC_ATTRIBUTE_LOCAL_SIZE_BYTES, CU_FUNC_ATTRIBUTE_NUM_REGS = 3, 4  # the driver API's CUfunction_attribute
REGISTERS_RECORDED: set[str] = set()
CASE_NAMES: dict[tuple[str, int], str] = {}


def record_registers(device, kernels):
    """A "registers" row per kernel of kernels ({label: Warp kernel}, each launched on
    device already), read from its compiled CUDA module (Warp's kernel cache, PTX or
    CUBIN) loaded again through the driver: registers per thread, local (spill) bytes,
    and the warps per SM they allow at Warp's 256-thread blocks."""
    threads_per_block = 256
    cuda = ctypes.CDLL("libcuda.so.1")
    cuda.cuCtxSetCurrent(ctypes.c_void_p(device.context))
    labels = {f"{kernel.get_mangled_name()}_cuda_kernel_forward".encode(): label for label, kernel in kernels.items()}
    for module_name in sorted({kernel.module.name for kernel in kernels.values()}):
        for path in sorted(Path(wp.config.kernel_cache_dir).glob(f"wp_{module_name}_*/*")):
            module = ctypes.c_void_p()
            if (
                path.suffix not in (".ptx", ".cubin")
                or cuda.cuModuleLoad(ctypes.byref(module), str(path).encode()) != 0
            ):
                continue
            count = ctypes.c_uint()
            cuda.cuModuleGetFunctionCount(ctypes.byref(count), module)
            functions = (ctypes.c_void_p * count.value)()
            cuda.cuModuleEnumerateFunctions(functions, count, module)
            for function in functions:
                name = ctypes.c_char_p()
                cuda.cuFuncGetName(ctypes.byref(name), ctypes.c_void_p(function))
                if name.value not in labels:
                    continue
                registers, local_bytes = ctypes.c_int(), ctypes.c_int()
                cuda.cuFuncGetAttribute(ctypes.byref(registers), CU_FUNC_ATTRIBUTE_NUM_REGS, ctypes.c_void_p(function))
                cuda.cuFuncGetAttribute(
                    ctypes.byref(local_bytes), CU_FUNC_ATTRIBUTE_LOCAL_SIZE_BYTES, ctypes.c_void_p(function)
                )
                # registers are allotted 8 per thread at a time; an SM has 65,536 and holds 64 warps at most
                blocks = min(65536 // (-(-registers.value // 8) * 8 * threads_per_block), 2048 // threads_per_block)
                harness.record(
                    device=str(device),
                    case="registers",
                    method=labels[name.value],
                    note=f"{registers.value} registers per thread, {local_bytes.value} local bytes, "
                    f"{blocks * threads_per_block // 32} warps per SM at {threads_per_block}-thread blocks "
                    f"({path.parent.name}/{path.name})",
                )
            cuda.cuModuleUnload(module)


def distinct_per_warp(values: np.ndarray) -> np.ndarray:
    """(warps,) distinct entries of each warp's 32 consecutive values (n,) (a tail warp dropped)."""
    warps = np.sort(values[: values.shape[0] // 32 * 32].reshape(-1, 32), axis=1)
    return 1 + (np.diff(warps, axis=1) != 0).sum(axis=1)


def rows_per_warp_load(ids: np.ndarray) -> float:
    """Mean over warps (32 consecutive vertices) and influence slots of the distinct bones
    a warp's load of one slot reads: 1 when the warp's vertices agree, up to 32. ids (n, 4)."""
    return float(np.mean([distinct_per_warp(ids[:, s]).mean() for s in range(ids.shape[1])]))


def lines_per_warp_frame(ids: np.ndarray) -> tuple[float, float]:
    """(LBS, DQS): mean over warps of the 128-byte L1 lines one warp's bone loads touch
    in one frame (frame 0's offsets), the count that sets a gather's L1 cost: packed4
    LBS loads rows[3 b + r] (16-byte rows, 8 a line) for its 4 slots and 3 rows, DQS
    dual_real[b] and dual_dual[b] (16-byte quaternions) for its 4 slots. A coherent warp
    needs 12 and 8 lines. ids (n, 4) int."""
    bones = ids.astype(np.int64)
    slots = range(ids.shape[1])
    lbs = sum(distinct_per_warp((3 * bones[:, s] + r) // 8) for s in slots for r in range(3))
    dqs = 2 * sum(distinct_per_warp(bones[:, s] // 8) for s in slots)  # the real and the dual part alike
    return float(lbs.mean()), float(dqs.mean())


def case_name(description: str, ids: np.ndarray) -> str:
    """A case's name with its gather counts: distinct bones a warp load, L1 lines a warp and
    frame. Counted once per (description, n): a case's influences do not depend on the frame
    count (synthetic_rig reuses them across L), and counting 4M vertices takes seconds."""
    key = (description, ids.shape[0])
    if key not in CASE_NAMES:
        lbs, dqs = lines_per_warp_frame(ids)
        CASE_NAMES[key] = (
            f"{description} ({rows_per_warp_load(ids):.2f} rows a warp load; L1 lines a warp and frame: LBS "
            f"{lbs:.1f}, DQS {dqs:.1f})"
        )
    return CASE_NAMES[key]


@functools.cache
def file_influences(name: str):
    """(ids (n0, 4) int32, weights (n0, 4) float32) of a shared character as its Skinner
    packs them (heaviest first), in the file's vertex order, read once; None without the
    shared data."""
    if not (harness.SHARED / name).exists():
        return None
    c = harness.load(name)
    _, ids, w = ws.Skinner(c.mesh, c.weights, skeleton=c.skeleton, device="cpu").device_arrays()
    return ids.numpy(), w.numpy()


def repeated_influences(name: str, n: int, *, sort_by_bone: bool = False):
    """:func:`file_influences` repeated in order to n vertices; with sort_by_bone, the
    file's vertices sorted by their four bone ids (slot 0 first) before repeating. None
    without the shared data."""
    influences = file_influences(name)
    if influences is None:
        return None
    ids, w = influences
    if sort_by_bone:
        order = np.lexsort(ids.T[::-1])  # lexsort's last key is its primary one
        ids, w = ids[order], w[order]
    repeats = -(-n // ids.shape[0])
    return np.tile(ids, (repeats, 1))[:n], np.tile(w, (repeats, 1))[:n]
