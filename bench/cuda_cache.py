"""Prebuild Warp's CUDA kernel cache on a machine without a GPU, for a GPU run elsewhere.

The device machine runs warp-lang 1.5.1 (its bundle of packages carries no newer one), which compiles
every module with NVRTC on first use, and 1.5.1 has no ``wp.compile_aot_module``. This
runs a workload (a bench script, or pytest) on the CPU with that Warp and, each time a
module loads, also compiles its CUDA code into the same cache folder: an sm_90 cubin
(H100, H200) and sm_75 PTX (what 1.5.1 loads when the driver is newer than its
toolkit). Warp names a cached module by a hash of its kernels and options, not of the
device, so the GPU run finds each module built. Developer tool: it calls Warp 1.5.1's
internal module builder (``warp.context.ModuleBuilder``), not a public API.

    mkdir -p /tmp/w151 && tar -xJf .devbundle/warp.tar.xz -C /tmp/w151
    export PYTHONPATH=/tmp/w151 WARP_CACHE_PATH=/tmp/kc
    python bench/cuda_cache.py bench/faces.py --devices cpu --vertices 2000
    python bench/cuda_cache.py pytest -q tests
    python bench/cuda_cache.py --pack .kcache.tar.xz      # meta, cubin and PTX only

On the device: extract it to a folder and point WARP_CACHE_PATH at the .kcache inside.
"""

from __future__ import annotations

import json
import os
import runpy
import sys
import tarfile
from pathlib import Path

#: (architecture, output kind) written for every module.
TARGETS = ((90, "cubin"), (75, "ptx"))
#: The first bytes of each output: cubin is ELF, PTX text opens with a comment.
OUTPUT_STARTS = {".cubin": b"\x7fELF", ".ptx": b"//"}


def binary_name(arch: int, kind: str) -> str:
    """Warp 1.5.1's file name for a module's binary, e.g. module_codegen.sm90.cubin."""
    return f"module_codegen.sm{arch}.{kind}"


#: The files of a module's cache folder that a GPU load reads.
GPU_FILES = ("module_codegen.meta", *(binary_name(arch, kind) for arch, kind in TARGETS))


def cache_root() -> Path:
    """The cache folder named by WARP_CACHE_PATH (SystemExit when it is unset)."""
    if os.environ.get("WARP_CACHE_PATH") is None:
        raise SystemExit("set WARP_CACHE_PATH to the cache folder to fill or pack")
    return Path(os.environ["WARP_CACHE_PATH"])


def build_cuda(module) -> None:
    """Write ``module``'s CUDA binaries for TARGETS into its cache folder (Warp 1.5.1 layout)."""
    import warp as wp
    import warp.build
    import warp.context as wc

    if module.hasher is None:
        module.hasher = wc.ModuleHasher(module)
    folder = Path(wp.config.kernel_cache_dir) / f"wp_{module.name}_{module.hasher.module_hash.hex()[:7]}"
    missing = [
        (arch, folder / binary_name(arch, kind))
        for arch, kind in TARGETS
        if not (folder / binary_name(arch, kind)).exists()
    ]
    if not missing:  # Warp calls load before every launch
        return
    folder.mkdir(parents=True, exist_ok=True)
    for arch, binary in missing:
        builder = wc.ModuleBuilder(module, {**module.options, "output_arch": arch}, hasher=module.hasher)
        source = folder / "module_codegen.cu"
        source.write_text(builder.codegen("cuda"))
        # written under a temporary name, renamed once whole; Warp's compiler picks PTX or
        # cubin by the name's last suffix, so the temporary name keeps it
        partial = binary.with_name(f"{binary.stem}.partial{os.getpid()}{binary.suffix}")
        warp.build.build_cuda(
            str(source),
            arch,
            str(partial),
            config=module.options["mode"],
            fast_math=module.options["fast_math"],
            verify_fp=wp.config.verify_fp,
            ltoirs=builder.ltoirs.values(),
        )
        expected = OUTPUT_STARTS[binary.suffix]
        start = partial.read_bytes()[: len(expected)]
        if start != expected:
            raise RuntimeError(f"{partial} starts with {start!r}, not {expected!r} as {binary.suffix} should")
        os.replace(partial, binary)
    meta = folder / GPU_FILES[0]
    if not meta.exists():  # Warp's own CPU load has written it, unless build_cuda runs alone
        meta.write_text(json.dumps(builder.build_meta()))
    print(f"[cuda_cache] built {folder.name}", file=sys.stderr, flush=True)


def run_with_cuda_builds(target: str, args: list[str]) -> int:
    """Run ``target`` (a script path, or "pytest") with every module load also building CUDA."""
    import warp as wp
    import warp.context as wc

    cache_root()
    if hasattr(wp, "compile_aot_module"):
        print(
            f"note: warp-lang {wp.config.version} has wp.compile_aot_module; this tool is written for 1.5.1",
            file=sys.stderr,
        )
    load = wc.Module.load
    failed = {}  # module name -> the build's error: reported at the end, the workload goes on

    def load_and_build(self, device, block_dim=None):
        loaded = load(self, device, block_dim)
        if self.name not in failed:
            try:
                build_cuda(self)
            except Exception as error:
                failed[self.name] = str(error).splitlines()[0] if str(error) else type(error).__name__
                print(
                    f"[cuda_cache] CUDA build of module {self.name} failed: {failed[self.name]}",
                    file=sys.stderr,
                    flush=True,
                )
        return loaded

    wc.Module.load = load_and_build
    wp.init()
    if target == "pytest":
        import pytest

        status = int(pytest.main(args))
    else:
        sys.argv = [target, *args]
        status = 0
        try:
            runpy.run_path(target, run_name="__main__")
        except SystemExit as done:
            status = done.code if isinstance(done.code, int) else (0 if done.code is None else 1)
    if failed:
        print(
            f"[cuda_cache] {len(failed)} module(s) have no CUDA binaries: {', '.join(sorted(failed))}", file=sys.stderr
        )
        return status or 1
    return status


def pack(archive: str) -> None:
    """Write WARP_CACHE_PATH's folders as ``.kcache/<module>/`` with only what a GPU load reads."""
    with tarfile.open(archive, "w:xz") as tar:
        for folder in sorted(cache_root().glob("wp_*")):
            # a folder named ..._p<pid> is a build Warp never moved into place; only the
            # exact names are packed, so no interrupted build's .partial file comes along
            if folder.name.rsplit("_", 1)[-1].startswith("p"):
                continue
            for name in GPU_FILES:
                if (folder / name).exists():
                    tar.add(folder / name, arcname=f".kcache/{folder.name}/{name}")
    print(f"wrote {archive} ({os.path.getsize(archive) / 2**20:.2f} MiB)")


if __name__ == "__main__":
    if len(sys.argv) < 2:
        raise SystemExit(__doc__)
    if sys.argv[1] == "--pack":
        if len(sys.argv) != 3:
            raise SystemExit("usage: python bench/cuda_cache.py --pack ARCHIVE.tar.xz")
        pack(sys.argv[2])
    else:
        sys.exit(run_with_cuda_builds(sys.argv[1], sys.argv[2:]))
