"""Every Warp kernel module compiles for CUDA, even on a machine without a GPU.

Warp generates separate C++ for the CPU and CUDA, so a kernel that runs on the
CPU can still fail to build for a GPU. NVRTC ships inside warp-lang, so
``wp.compile_aot_module`` builds a cubin here without a driver; the launches
themselves are tested on CUDA by the device-parametrized tests when a GPU is
present.
"""

import importlib
import pkgutil

import pytest
import warp as wp

import warpskin.kernels
from warpskin import device as dev

#: sm_90 is the H100/H200 of the benchmark machine
CUDA_ARCH = 90


def _kernel_modules():
    names = [f"warpskin.kernels.{m.name}" for m in pkgutil.iter_modules(warpskin.kernels.__path__)]
    modules = [importlib.import_module(name) for name in names]
    # modules of @wp.func helpers only (quaternion.py) compile inside the modules that use them
    return [m for m in modules if wp.get_module(m.__name__).kernels]


def _toolkit_version():
    if hasattr(wp, "get_cuda_toolkit_version"):
        return wp.get_cuda_toolkit_version()
    return wp.context.runtime.toolkit_version  # warp-lang < 1.10


@pytest.mark.parametrize("module", _kernel_modules(), ids=lambda m: m.__name__.rsplit(".", 1)[-1])
def test_kernel_module_compiles_for_cuda(module, tmp_path):
    if not hasattr(wp, "compile_aot_module"):
        pytest.skip(f"warp-lang {wp.config.version} has no compile_aot_module (the CUDA tests on a GPU cover it)")
    dev.init()
    if not any(_toolkit_version() or ()):
        pytest.skip("this warp-lang build has no NVRTC (CPU-only build)")
    wp.compile_aot_module(module, arch=CUDA_ARCH, module_dir=tmp_path)
    cubins = list(tmp_path.glob(f"*.sm{CUDA_ARCH}.cubin")) + list(tmp_path.glob(f"*.sm{CUDA_ARCH}.ptx"))
    assert cubins, f"no CUDA binary for {module.__name__} in {sorted(p.name for p in tmp_path.iterdir())}"
    assert cubins[0].stat().st_size > 0


def test_source_checkout_imports_kernels_as_a_submodule():
    """Run from a checkout with nothing installed (the benchmark machine), kernels/
    beside warpskin/ must still import as ``warpskin.kernels`` and be bound on the package."""
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    script = (
        "import sys\n"
        # hide an editable install's finder, so the checkout is found as a plain source tree
        "sys.meta_path[:] = [f for f in sys.meta_path if 'editable' not in repr(f).lower()]\n"
        f"sys.path.insert(0, {str(root)!r})\n"
        "import warpskin.kernels, warpskin.kernels.skinning\n"
        "print(warpskin.__file__)\n"
        "print(warpskin.kernels.__path__[0])\n"
        "print(warpskin.kernels.skinning.skin_lbs.key)\n"
    )
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    package, kernels, key = r.stdout.split()
    assert Path(package).resolve() == root / "warpskin" / "__init__.py"
    assert Path(kernels).resolve() == root / "kernels"
    assert key == "skin_lbs"
