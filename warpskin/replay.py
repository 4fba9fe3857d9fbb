"""Replaying one frame's device work as a CUDA graph.

A per-face frame on a GPU is a chain of about ten small kernels (face rotations, DQS
targets, anchors, right-hand side, the dense solve, the copy to split vertices); on
a small character their launches, not their work, set the frame time (bench/faces.py,
"launch floor"). A CUDA graph records the chain once and replays it with one launch.

The work must read only arrays that stay in place: a :class:`warpskin.BonePose`
changed with :meth:`~warpskin.BonePose.update`, pose weights written with
``array.assign``. Each replay overwrites one output array. Recorded only on CUDA
with Warp's memory pool (the chain allocates its temporaries) and only where every
kernel is Warp's own (an external solver's launches, cholespy's, cannot join a
graph); elsewhere :meth:`FrameReplay.launch` runs the work again, with the same result.
On a small character the replay removes nearly all of the host time a frame spends
launching (bench/faces.py, "replayed" rows), and it equals faces_device exactly
(tests/test_replay.py).
"""

from __future__ import annotations

import warnings
from collections.abc import Callable

import warp as wp


class FrameReplay:
    """``compute()`` (device work returning one Warp array) recorded once, replayed by
    :meth:`launch`.

    compute : callable, no arguments, returning a Warp array on ``device`` (say
        ``lambda: skinner.faces_device(pose)``); called twice while building (once to
        load its kernels and build what it caches, once to record)
    device : the Warp device compute runs on
    record : False to never record (``launch`` then calls compute each time)

    Attributes: ``output`` (the array each launch writes, shaped as compute's
    result), ``recorded`` (True when launches replay a CUDA graph).
    """

    def __init__(self, compute: Callable[[], wp.array], *, device, record: bool = True):
        self.device = wp.get_device(device)
        self._compute = compute
        first = compute()
        if not isinstance(first, wp.array) or first.device != self.device:
            raise ValueError(
                f"FrameReplay: compute must return a Warp array on {self.device}, found {type(first).__name__}"
                f"{' on ' + str(first.device) if isinstance(first, wp.array) else ''}"
            )
        self.output = wp.empty_like(first)
        wp.copy(self.output, first)
        del first
        self._graph = None
        if record and self.device.is_cuda and wp.is_mempool_enabled(self.device):
            try:
                with wp.ScopedCapture(device=self.device, force_module_load=False) as capture:
                    self._record_once()
                self._graph = capture.graph
            except RuntimeError as error:  # the capture ended on exit; launches run the work again
                warnings.warn(
                    f"FrameReplay: recording a CUDA graph on {self.device} failed "
                    f"({str(error).splitlines()[0][:200]}); "
                    "each launch runs the work again",
                    stacklevel=2,
                )

    def _record_once(self) -> None:
        # the result is copied out and dropped inside the capture, so every allocation
        # the chain makes is also freed inside the graph
        result = self._compute()
        wp.copy(self.output, result)
        del result

    @property
    def recorded(self) -> bool:
        return self._graph is not None

    def launch(self) -> wp.array:
        """Run the work for the inputs' current contents; returns :attr:`output`."""
        if self._graph is not None:
            wp.capture_launch(self._graph)
        else:
            wp.copy(self.output, self._compute())
        return self.output
