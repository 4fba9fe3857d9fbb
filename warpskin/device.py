"""Device selection, host <-> Warp conversion, and chunked kernel launches.

A Warp launch on the CPU device runs on one thread. Warp releases the GIL
during a CPU launch, so :func:`launch` splits a large 1-D launch into
contiguous chunks and runs them from a thread pool, one chunk per core.
Kernels that go through it take a final ``start`` input (see kernels/).
"""

from __future__ import annotations

import contextlib
import os
import sys
import threading
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import warp as wp

#: Launches smaller than this run as one chunk (thread start-up would dominate).
CPU_CHUNK_MIN_ITEMS = 32768

_pool: ThreadPoolExecutor | None = None
_pool_lock = threading.Lock()
_initialized = False


@contextlib.contextmanager
def _native_stderr_silenced():
    """Route file descriptor 2 to /dev/null: Warp's native library prints "Could not
    find or load the NVIDIA CUDA driver" on every CPU-only machine, past Python."""
    sys.stderr.flush()
    saved = os.dup(2)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


def init() -> None:
    """Initialize Warp once, quietly (an absent CUDA driver is reported by
    :func:`get_device` when a CUDA device is asked for)."""
    global _initialized
    if not _initialized:
        # Warp < 1.10 has config.quiet; newer releases a log level
        if hasattr(wp.config, "log_level"):
            wp.config.log_level = getattr(wp, "LOG_WARNING", 30)
        else:
            wp.config.quiet = True
        with _native_stderr_silenced():
            wp.init()
        _initialized = True


def get_device(device=None) -> wp.context.Device:
    """The Warp device for ``device`` (None: Warp's default device); an unknown or
    absent device raises ValueError naming what this machine has."""
    init()
    if str(device).startswith("cuda") and not wp.is_cuda_available():
        raise ValueError(
            f"device {device!r} was asked for, but this machine has no usable CUDA driver or GPU (Warp sees: cpu)"
        )
    try:
        return wp.get_device(device)
    except (RuntimeError, ValueError) as err:
        have = ", ".join(d.alias for d in wp.get_devices())
        raise ValueError(f"device {device!r} is not available here (Warp sees: {have}): {err}") from None


def cpu_threads() -> int:
    """Threads for chunked CPU launches: $WARPSKIN_CPU_THREADS, else the usable cores."""
    env = os.environ.get("WARPSKIN_CPU_THREADS")
    if env:
        try:
            value = int(env)
        except ValueError:
            raise ValueError(f"WARPSKIN_CPU_THREADS must be an integer, found {env!r}") from None
        return max(1, value)
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def _thread_pool() -> ThreadPoolExecutor:
    global _pool
    with _pool_lock:
        if _pool is None:
            _pool = ThreadPoolExecutor(max_workers=cpu_threads(), thread_name_prefix="warpskin")
        return _pool


def launch(
    kernel,
    count: int,
    inputs: list,
    outputs: list,
    *,
    device,
    threads: int | None = None,
    min_items: int = CPU_CHUNK_MIN_ITEMS,
    align: int = 1,
) -> None:
    """Launch a 1-D ``kernel`` over ``count`` items, chunked over CPU threads.

    ``inputs`` excludes the trailing ``start`` argument, which this adds.
    ``threads`` (default :func:`cpu_threads`) only matters on the CPU; 1 means a
    single launch. On CUDA it is always one launch. ``min_items``: smaller launches
    run as one chunk (lower it for kernels whose items are heavy, e.g. FK frames).
    ``align``: chunk bounds fall on multiples of it, e.g. the vertex count for a
    kernel whose threads of one frame add into that frame's sums.
    """
    if count <= 0:
        return
    device = get_device(device)
    threads = cpu_threads() if threads is None else max(1, int(threads))
    if not device.is_cpu or threads == 1 or count < min_items:
        wp.launch(kernel, dim=count, inputs=[*inputs, 0], outputs=outputs, device=device)
        return
    # compile/load before the threads race to do it
    wp.load_module(kernel.module, device=device)
    bounds = np.linspace(0, count // align, threads + 1).astype(np.int64) * align
    bounds[-1] = count
    pool = _thread_pool()
    futures = [
        pool.submit(wp.launch, kernel, dim=int(hi - lo), inputs=[*inputs, int(lo)], outputs=outputs, device=device)
        for lo, hi in zip(bounds[:-1], bounds[1:])
        if hi > lo
    ]
    try:
        for f in futures:
            f.result()
    except KeyboardInterrupt:
        # Ctrl-C: let the chunks already running end before the interpreter unwinds
        # (tearing it down under a running native kernel crashes the process)
        for f in futures:
            f.cancel()
        for f in futures:
            if not f.cancelled():
                try:
                    f.result()
                except BaseException:  # noqa: BLE001 (the interrupt is what matters now)
                    pass
        raise


class Launcher:
    """Where a model's kernels run: a Warp device and, on the CPU, how many threads
    split one launch (None: every core). Skinner, PoissonStitcher and ContextDeformer
    each hold one and launch through it."""

    def __init__(self, device=None, threads: int | None = None):
        self.device = get_device(device)
        self.threads = threads

    def launch(
        self, kernel, count: int, inputs: list, outputs: list, *, min_items: int = CPU_CHUNK_MIN_ITEMS, align: int = 1
    ) -> None:
        """:func:`launch` on this device with these threads."""
        launch(
            kernel, count, inputs, outputs, device=self.device, threads=self.threads, min_items=min_items, align=align
        )


def empty_vec3(count: int, *, device) -> wp.array:
    """An uninitialized (count,) wp.vec3 array for large outputs. On the CPU its memory
    comes from NumPy, whose allocator asks Linux for transparent huge pages on large
    arrays: the first write into fresh pages then faults at less cost than into Warp's
    host allocation."""
    device = get_device(device)
    if device.is_cpu:
        return wp.array(np.empty((count, 3), dtype=np.float32), dtype=wp.vec3, device=device, copy=False)
    return wp.empty(count, dtype=wp.vec3, device=device)


def to_warp(array, dtype, *, device, name: str = "array") -> wp.array:
    """Copy a host array to ``device`` as Warp ``dtype``.

    This is where host float64 becomes kernel float32 (int32 for ``wp.int32``).
    NaN or infinite values raise ValueError naming ``name``.
    """
    init()
    host = np.asarray(array)
    if host.dtype.kind == "f" and not np.all(np.isfinite(host)):
        raise ValueError(f"{name} contains NaN or infinite values")
    scalar = np.int32 if dtype is wp.int32 else np.float32
    return wp.array(np.ascontiguousarray(host, dtype=scalar), dtype=dtype, device=device)
