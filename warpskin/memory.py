"""Whether planned work fits this machine, asked before anything is allocated: frames
of (vertices, 3) values for a video, a bake or an animate call, and bytes for a file."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

#: Share of physical memory that planned frames may take.
MEMORY_SHARE = 0.8


class TooLarge(ValueError):
    """Planned work that would not fit this machine's memory or disk."""


def physical_memory() -> int | None:
    """Bytes of physical memory, or None where the system does not say."""
    try:
        return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def check_frames_fit(num_frames: int, num_vertices: int, copies: float, what: str, *, bytes_per_value: int = 8) -> None:
    """TooLarge when ``copies`` arrays of (num_frames, num_vertices, 3) values of
    ``bytes_per_value`` bytes would not fit in MEMORY_SHARE of this machine's memory
    (a --duration of 1e9 s, a keyframe at 1e7 s); ``what`` names the output or call."""
    need = float(num_frames) * num_vertices * 3 * bytes_per_value * copies
    check_bytes_fit(need, f"{what}: {num_frames} frames of {num_vertices} vertices")


def check_bytes_fit(nbytes: float, what: str) -> None:
    """TooLarge when ``nbytes`` would not fit in MEMORY_SHARE of this machine's memory."""
    have = physical_memory()
    if have is not None and nbytes > MEMORY_SHARE * have:
        raise TooLarge(
            f"{what} would need {nbytes / 2**30:.3g} GiB, this machine has {have / 2**30:.3g} GiB; "
            "shorten the duration or lower the fps"
        )


def check_file_fits(path, nbytes: float, what: str) -> None:
    """TooLarge when a file of about ``nbytes`` would not fit on the disk that holds ``path``'s folder."""
    folder = Path(path).parent if str(Path(path).parent) else Path(".")
    try:
        free = shutil.disk_usage(folder).free
    except OSError:
        return
    if nbytes > free:
        raise TooLarge(
            f"{what}: would write about {nbytes / 2**30:.3g} GiB, the disk holding {folder} has "
            f"{free / 2**30:.3g} GiB free; shorten the duration or lower the fps"
        )
