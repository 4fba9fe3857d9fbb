"""Flat-index helpers (@wp.func) shared by the kernels that warpskin.device.launch
runs over a 1-D ``frames x items`` range (and splits into chunks on the CPU)."""

import warp as wp


@wp.func
def split_index(index: int, count: int):
    """Flat index of a (frames x count) launch -> (frame, item)."""
    outer = index // count
    return outer, index - outer * count


@wp.func
def frame_tile(index: int, n: int, frames_per_thread: int, num_frames: int):
    """Flat index of a tiled launch -> (vertex i, first frame, one past the last frame)."""
    tile, i = split_index(index, n)
    first = tile * frames_per_thread
    return i, first, wp.min(first + frames_per_thread, num_frames)
