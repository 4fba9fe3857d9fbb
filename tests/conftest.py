"""Shared fixtures: devices to run on, and the real characters of the shared data folder."""

import os
from pathlib import Path

import numpy as np
import pytest

# the shared data folder (shared/data beside the checkout); WARPSKIN_SHARED_DATA, when set and not empty,
# points elsewhere (the GPU machine)
SHARED_DATA = Path(
    os.environ.get("WARPSKIN_SHARED_DATA") or Path(__file__).resolve().parent.parent.parent / "shared" / "data"
)
CHARACTERS = ["hand", "cylinder", "sphere", "context-aware"]


def _devices():
    import warp as wp

    from warpskin import device as dev

    dev.init()
    names = ["cpu"]
    if wp.is_cuda_available():
        names.append("cuda:0")
    return names


DEVICES = _devices()


@pytest.fixture(params=DEVICES)
def device(request):
    """Every test that launches kernels runs on the CPU and, when present, on CUDA."""
    return request.param


@pytest.fixture
def rng(request):
    """Fresh random inputs each run; the seed is printed on failure."""
    seed = np.random.SeedSequence().entropy % (2**32)
    request.node.user_properties.append(("seed", seed))
    print(f"random seed: {seed}")
    return np.random.default_rng(seed)


def shared_folder(name: str) -> Path:
    folder = SHARED_DATA / name  # a character folder, or a file such as "gltf/Fox.glb"
    if not folder.exists():
        pytest.skip(f"{folder} is absent (the shared characters are not in this checkout)")
    return folder


_loaded = {}


def load_shared(name: str):
    """A shared character (a folder name, or "gltf/Fox.glb"), loaded once per test session."""
    import warnings

    from warpskin import load_character

    folder = shared_folder(name)
    if name not in _loaded:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            _loaded[name] = load_character(folder)
    return _loaded[name]


def random_quaternions(rng, shape):
    q = rng.normal(size=tuple(shape) + (4,))
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def random_forest(rng, num_bones: int, num_roots: int = 1):
    """A random bone forest: heads, tails, parents (parents appear in shuffled order)."""
    from warpskin import Skeleton

    perm = rng.permutation(num_bones)
    parents = np.full(num_bones, -1)
    for pos in range(num_roots, num_bones):
        parents[perm[pos]] = perm[rng.integers(0, pos)]
    heads = rng.normal(size=(num_bones, 3))
    tails = heads + rng.normal(size=(num_bones, 3)) * 0.3
    return Skeleton(heads, tails, parents)


def _skip_reason(report) -> str:
    longrepr = getattr(report, "longrepr", None)
    reason = longrepr[2] if isinstance(longrepr, tuple) and len(longrepr) == 3 else str(longrepr)
    return reason.removeprefix("Skipped: ")


def pytest_terminal_summary(terminalreporter):
    """The skips, briefly (pyproject's -r leaves them out): one line for every test the
    absent shared data folder (or a file of it) skips, one line per other reason."""
    skipped = terminalreporter.stats.get("skipped", [])
    reasons = [_skip_reason(r) for r in skipped]
    absent = [r for r in reasons if "absent" in r and str(SHARED_DATA) in r]
    if absent:
        where = "which is absent here" if not SHARED_DATA.is_dir() else "which lacks some of them"
        terminalreporter.write_line(
            f"{len(absent)} tests skipped: they read real characters from {SHARED_DATA}, {where} "
            "(WARPSKIN_SHARED_DATA names another folder)"
        )
    others = {}
    for reason in reasons:
        if reason not in absent:
            others[reason] = others.get(reason, 0) + 1
    for reason, count in sorted(others.items(), key=lambda item: -item[1]):
        terminalreporter.write_line(f"{count} skipped: {reason}")
