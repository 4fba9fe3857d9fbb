"""Progress bars for long work (renders, bakes): tqdm, drawn only on a terminal and
when not turned off (``--no-progress``), so logs and pipes stay clean."""
from __future__ import annotations

import sys


def bar(total: int | None, desc: str, *, unit: str = "frame", enabled: bool = True):
    """A tqdm bar (``update(k)``, ``close()``), silent unless ``enabled`` and stderr is a terminal."""
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit=unit, leave=False, disable=not (enabled and sys.stderr.isatty()))
