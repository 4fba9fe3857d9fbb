"""The benchmarks' timing harness and results table (every bench/*.py uses it).

Every timing: warm-up first (Warp compiles on first launch), synchronize before
reading the clock, median of repeats; :func:`paired` alternates two calls so that a
machine whose speed drifts affects both sides of a ratio alike. Rows go to
:data:`RESULTS`, which writes NAME.md (a table: the run's metadata, then its rows).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import re
import statistics
import subprocess
import sys
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import warp as wp

import warpskin as ws
from warpskin import device as dev

SHARED = Path(
    os.environ.get("WARPSKIN_SHARED_DATA") or Path(__file__).resolve().parent.parent.parent / "shared" / "data"
)
#: GPU skinning rows time this many launches back to back, then synchronize
STREAMED_LAUNCHES = 20


def devices_from(option: str | None) -> list[str]:
    """Warp devices from a --devices value ("cpu,cuda:0"); default: cpu, and cuda:0 when present."""
    if option:
        return option.split(",")
    return ["cpu"] + (["cuda:0"] if wp.is_cuda_available() else [])


#: In a default results path, replaced by the run's device label when the table is written.
DEVICE_FIELD = "{device}"


def default_out(name: str) -> str:
    """Results path without suffix for a benchmark: bench/results/<name>-<device label>
    (:func:`device_label`), one current table per benchmark and device that the next run
    overwrites; the table's header gives its date, command and commit, and git its history."""
    return str(results_dir() / f"{name}-{DEVICE_FIELD}")


def device_label(devices) -> str:
    """ "cpu", or the first GPU's model in lower case ("h100", "h200"; "gpu" if none is found)."""
    for d in devices:
        device = wp.get_device(d)
        if not device.is_cpu:
            found = re.search(r"\b([A-Z]+\d+)\b", device.name)
            return found.group(1).lower() if found else "gpu"
    return "cpu"


def git_commit() -> str | None:
    """The short commit of the source checkout the benchmark runs from (None outside one);
    WARPSKIN_COMMIT overrides it where the checkout's git is not the tree's (a device copy)."""
    if os.environ.get("WARPSKIN_COMMIT"):
        return os.environ["WARPSKIN_COMMIT"]
    try:
        out = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"],
            cwd=Path(__file__).resolve().parent,
            capture_output=True,
            text=True,
            timeout=10,
            check=False,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None


#: The header line of every table a benchmark prints.
TABLE_HEADER = "device | case | method | vertices | bones | frames | ms/frame | Mvert/s | GB/s | %copy | ratio | note"


def command_line(doc: str, name: str, configure=None):
    """A device benchmark's command line: --devices and --out, plus what configure(parser)
    adds. Returns (args, devices) with args.out defaulting to bench/results/<name>-<device label>,
    Warp initialized and the table header printed."""
    parser = argparse.ArgumentParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument(
        "--devices", default=None, help="comma-separated Warp devices (default: cpu, and cuda:0 when present)"
    )
    parser.add_argument(
        "--out", default=None, help="results path without suffix (default bench/results/<name>-<device label>)"
    )
    if configure is not None:
        configure(parser)
    args = parser.parse_args()
    dev.init()
    args.out = args.out or default_out(name)
    print(TABLE_HEADER)
    return args, devices_from(args.devices)


def results_dir() -> Path:
    """bench/results in a source checkout; ./warpskin-bench-results for an installed package."""
    here = Path(__file__).resolve().parent
    if (here.parent / "pyproject.toml").is_file():
        return here / "results"
    return Path.cwd() / "warpskin-bench-results"


def timeit(fn, *, device, repeats=7, warmup=2, inner=1):
    """Median seconds of one call of fn (synchronized), over repeats of ``inner`` calls."""
    for _ in range(warmup):
        fn()
    wp.synchronize_device(device)
    samples = []
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(inner):
            fn()
        wp.synchronize_device(device)
        samples.append((time.perf_counter() - start) / inner)
    return statistics.median(samples)


def paired(fn_a, fn_b, *, device, repeats=11, warmup=2, inner=1):
    """Median seconds of fn_a and fn_b, and the median of their paired ratios
    b / a. The two are timed alternately, so a machine whose speed drifts (a
    shared or throttled CPU) affects both sides of each ratio alike."""
    for _ in range(warmup):
        fn_a()
        fn_b()
    wp.synchronize_device(device)

    def once(fn):
        start = time.perf_counter()
        for _ in range(inner):
            fn()
        wp.synchronize_device(device)
        return (time.perf_counter() - start) / inner

    a, b = [], []
    for _ in range(repeats):
        a.append(once(fn_a))
        b.append(once(fn_b))
    return statistics.median(a), statistics.median(b), statistics.median([y / x for x, y in zip(a, b)])


def host_time(fn, repeats=5, warmup=1, before=None):
    """Median seconds of one call of fn, not synchronized; ``before`` (untimed) runs ahead
    of every call, e.g. a device synchronize so each call starts on an idle GPU."""
    samples = []
    for i in range(warmup + repeats):
        if before is not None:
            before()
        start = time.perf_counter()
        fn()
        if i >= warmup:
            samples.append(time.perf_counter() - start)
    return statistics.median(samples)


def record_frames(device, case: str, method: str, n: int, K: int, L: int, sec: float, nbytes: float, note: str):
    """A row of one launch skinning n vertices over L frames in ``sec`` seconds, moving
    ``nbytes`` (its share of copy bandwidth), the note after "<ms> ms for all L frames; "."""
    gbs = nbytes / sec / 1e9
    return record(
        device=str(device),
        case=case,
        method=method,
        vertices=n,
        bones=K,
        frames=L,
        ms_per_frame=1e3 * sec / L,
        mvert_per_s=n * L / sec / 1e6,
        gb_per_s=gbs,
        pct_copy=RESULTS.pct_copy(device, gbs),
        note=f"{1e3 * sec:.3g} ms for all {L} frames; {note}",
    )


def failure_note(error: BaseException) -> str:
    """The note of a row whose measurement raised: "failed: Type: first line of the message"."""
    message = str(error).splitlines()[0][:160] if str(error) else ""
    return f"failed: {type(error).__name__}: {message}"


@dataclass
class Row:
    """One line of a results table (None: the column is blank)."""

    device: str
    case: str
    method: str
    vertices: int | None = None
    bones: int | None = None
    frames: int | None = None
    ms_per_frame: float | None = None
    mvert_per_s: float | None = None
    gb_per_s: float | None = None
    pct_copy: float | None = None
    ratio: float | None = None
    note: str | None = None

    def cells(self) -> list[str]:
        return [
            f"{v:.4g}" if isinstance(v, float) else ("" if v is None else str(v)) for v in dataclasses.astuple(self)
        ]


COLUMNS = tuple(f.name for f in dataclasses.fields(Row))


class Results:
    """The rows of one benchmark run, the copy bandwidth of each device (for the
    %-of-copy column) and a row counter at the foot of the terminal."""

    def __init__(self):
        self.rows: list[Row] = []
        self.copy_bandwidth: dict[str, float] = {}
        self.progress = None

    def start_progress(self, enabled: bool = True):
        """Count rows on a bar at the foot of the terminal while the table prints above it."""
        from warpskin.progress import bar

        self.progress = bar(None, "benchmark", unit="row", enabled=enabled)

    def pct_copy(self, device, gb_per_s: float) -> float | None:
        """gb_per_s as a percentage of the device's copy bandwidth, when measured."""
        bw = self.copy_bandwidth.get(str(device))
        return 100 * gb_per_s / bw if bw else None

    def record(self, **fields) -> Row:
        row = Row(**fields)
        self.rows.append(row)
        line = " | ".join(row.cells())
        if self.progress is not None and not self.progress.disable:
            self.progress.write(line)
            self.progress.update(1)
        else:
            print(line, flush=True)
        return row

    def write(self, args, devices):
        """NAME.md at args.out (default bench/results/run-<device label>), written whole or not at all."""
        names = []
        for d in devices:
            dd = wp.get_device(d)
            names.append(dd.name if not dd.is_cpu else _cpu_name())
        stamp = time.strftime("%Y-%m-%d")
        label = device_label(devices)
        out = Path(args.out.replace(DEVICE_FIELD, label)) if args.out else results_dir() / f"run-{label}"
        out.parent.mkdir(parents=True, exist_ok=True)
        meta = dict(
            date=stamp,
            devices=devices,
            device_names=names,
            warp=wp.config.version,
            numpy=np.__version__,
            torch=getattr(torch_or_none(), "__version__", None),
            cpu_threads=dev.cpu_threads(),
            command=" ".join(sys.argv),
            python=platform.python_version(),
            commit=git_commit(),
        )
        lines = [
            f"# warpskin benchmark, {stamp}",
            "",
            "| " + " | ".join(f"{k}: {v}" for k, v in meta.items()) + " |",
            "",
            "| " + " | ".join(COLUMNS) + " |",
            "|" + "---|" * len(COLUMNS),
        ]
        lines += ["| " + " | ".join(r.cells()) + " |" for r in self.rows]
        table = out.with_suffix(".md")
        partial = table.with_name(table.name + ".partial")
        partial.write_text("\n".join(lines) + "\n")
        partial.replace(table)  # an interrupted write leaves no table that looks complete
        print(f"wrote {table}")


#: The run's results: every bench module records here.
RESULTS = Results()
record = RESULTS.record
write = RESULTS.write


def bench_copy(device):
    """Device-to-device copy bandwidth (bytes read + written) for the %-of-copy column."""
    n = 256 * 1024 * 1024 // 4
    a = wp.zeros(n, dtype=wp.float32, device=device)
    b = wp.empty(n, dtype=wp.float32, device=device)
    sec = timeit(lambda: wp.copy(b, a), device=device, repeats=11, inner=5)
    bw = 2 * n * 4 / sec / 1e9
    RESULTS.copy_bandwidth[str(device)] = bw
    record(
        device=str(device), case="copy 256 MiB", method="wp.copy", gb_per_s=bw, note="device-to-device, read + write"
    )


def torch_or_none():
    """The torch module, or None where it is not installed (a peer, never a dependency)."""
    try:
        import torch
    except ImportError:
        return None
    return torch


def run_blender(script: str, *args: str, timeout: float = 900):
    """Run ``script`` (Python source using bpy) in Blender's interpreter ($WARPSKIN_BPY_PYTHON,
    else this one), its arguments last on the command line; returns (the JSON object of its
    last line that starts with "{", None) or (None, why it did not run). Blender is a peer
    to measure against, never a dependency."""
    import subprocess
    import tempfile

    python = os.environ.get("WARPSKIN_BPY_PYTHON", sys.executable)
    with tempfile.NamedTemporaryFile("w", suffix=".py", delete=False) as f:
        f.write(script)
    try:
        r = subprocess.run([python, f.name, *args], capture_output=True, text=True, timeout=timeout)
    except (OSError, subprocess.TimeoutExpired) as err:
        return None, f"Blender peer did not run: {err}"
    finally:
        os.unlink(f.name)
    lines = [line for line in r.stdout.splitlines() if line.startswith("{")]
    if r.returncode or not lines:
        return (
            None,
            f"Blender peer unavailable ({python}: {(r.stderr.strip().splitlines() or ['no output'])[-1][:120]})",
        )
    return json.loads(lines[-1]), None


def load(name):
    """A shared character by folder or file name, its loading warnings silenced."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return ws.load_character(SHARED / name)


_CHARACTER_WEIGHTS: dict[str, np.ndarray] = {}


def character_weights(c):
    """Harmonic weights of a character from its handles, solved once per run."""
    if c.name not in _CHARACTER_WEIGHTS:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            _CHARACTER_WEIGHTS[c.name] = ws.harmonic_weights(
                c.mesh, c.handles, skeleton=c.skeleton, unhandled="nearest"
            )
    return _CHARACTER_WEIGHTS[c.name]


def _cpu_name() -> str:
    """The processor's model name (platform.processor() is often empty on Linux)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "cpu"
