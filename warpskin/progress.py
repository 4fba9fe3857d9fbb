"""Long work: progress bars (tqdm, drawn only on a terminal and when not turned off
with ``--no-progress``) and Ctrl-C that is never lost.

Python raises KeyboardInterrupt wherever the main thread is; raised inside a
destructor (VTK's objects have them) it is printed and dropped, and the render
went on to exit 0. The command line's handler also sets :data:`interrupted`, which
long loops test between steps (:func:`check_interrupt`).
"""
from __future__ import annotations

import sys
import threading

#: Set once Ctrl-C was pressed (by warpskin.cli's SIGINT handler).
interrupted = threading.Event()


def check_interrupt() -> None:
    """Raise KeyboardInterrupt if Ctrl-C was pressed, even if the first one was swallowed."""
    if interrupted.is_set():
        raise KeyboardInterrupt


def bar(total: int | None, desc: str, *, unit: str = "frame", enabled: bool = True):
    """A tqdm bar (``update(k)``, ``close()``), silent unless ``enabled`` and stderr is a terminal."""
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit=unit, leave=False, disable=not (enabled and sys.stderr.isatty()))
