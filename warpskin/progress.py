"""Long work: progress bars (tqdm, drawn only on a terminal and when not turned off
with ``--no-progress``) and Ctrl-C that is never lost.

Python raises KeyboardInterrupt wherever the main thread is; raised inside a
destructor (VTK's objects have them) it is printed and dropped, and the render
went on to exit 0. The command line's handler also sets :data:`interrupted`, which
long loops test between steps (:func:`check_interrupt`). Inside
:func:`deferred_interrupt` (the import of VTK's native modules, which segfaults when a
KeyboardInterrupt lands mid-initialization, and the render's plotter setup, which
imports more of them) the handler only sets the flag, and the block raises at its end.
"""

from __future__ import annotations

import sys
import threading
from contextlib import contextmanager

#: Set once Ctrl-C was pressed (by warpskin.cli's SIGINT handler).
interrupted = threading.Event()


#: Depth of nested deferred_interrupt blocks (signal handlers run in the main thread).
_deferring = 0


@contextmanager
def deferred_interrupt():
    """A Ctrl-C inside the block takes effect at its end, not in the middle."""
    global _deferring
    _deferring += 1
    try:
        yield
    finally:
        _deferring -= 1
    check_interrupt()


def interrupt_now() -> bool:
    """Whether a Ctrl-C may raise KeyboardInterrupt at once (outside deferred_interrupt)."""
    return _deferring == 0


def check_interrupt() -> None:
    """Raise KeyboardInterrupt if Ctrl-C was pressed, even if the first one was swallowed."""
    if interrupted.is_set():
        raise KeyboardInterrupt


def bar(total: int | None, desc: str, *, unit: str = "frame", enabled: bool = True):
    """A tqdm bar (``update(k)``, ``close()``), silent unless ``enabled`` and stderr is a terminal."""
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit=unit, leave=False, disable=not (enabled and sys.stderr.isatty()))
