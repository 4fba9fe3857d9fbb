"""A dense symmetric matrix times a block of columns: the solve of the small Poisson
systems whose inverse is kept on the device (warpskin.sparse_solve.DenseInverse)."""

import warp as wp

from .indexing import split_index


@wp.kernel(enable_backward=False)
def multiply_symmetric_chunks(
    matrix: wp.array2d(dtype=wp.float32),  # (f, f) symmetric
    columns: wp.array2d(dtype=wp.float64),  # (f, k), k a multiple of 3 (frames' x, y, z)
    chunk: int,  # rows j summed by one thread
    start: int,
    product: wp.array2d(dtype=wp.float64),  # in/out (f, k): += matrix @ columns
):
    """Thread (c, i) adds sum_j matrix[j, i] columns[j, :] over the rows j of chunk c
    into row i of the product. Reading matrix[j, i] (= matrix[i, j]) makes a warp's
    threads (consecutive i) read neighbouring entries, and columns[j] is the same for the
    whole warp; a frame's three columns share each loaded entry. Sums over a chunk run
    in float32, the chunks meet in float64 atomics."""
    f = matrix.shape[0]
    c, i = split_index(wp.tid() + start, f)
    lo = c * chunk
    hi = wp.min(lo + chunk, f)
    for g in range(columns.shape[1] // 3):
        total = wp.vec3(0.0)
        for j in range(lo, hi):
            total += matrix[j, i] * wp.vec3(
                float(columns[j, 3 * g]), float(columns[j, 3 * g + 1]), float(columns[j, 3 * g + 2])
            )
        wp.atomic_add(product, i, 3 * g, wp.float64(total[0]))
        wp.atomic_add(product, i, 3 * g + 1, wp.float64(total[1]))
        wp.atomic_add(product, i, 3 * g + 2, wp.float64(total[2]))
