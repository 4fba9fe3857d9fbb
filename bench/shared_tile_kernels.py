"""Warp-tile variants of batched 4-influence skinning for bench/layout_probe.py: each
block loads its frame tile's bone quaternions (DQS) or rigid rows (LBS) into shared
memory with ``wp.tile_load``, and its threads gather them from there
(``wp.tile_extract``) instead of from L1. The bone count and the frames a tile are
constants of the kernel, and the frame count must be a multiple of the latter. On
warp-lang 1.5, tiles build for CUDA only, hence a module apart from bench/layout_kernels.py.
"""

from __future__ import annotations

import warp as wp

from warpskin.kernels import packed as kp
from warpskin.kernels.quaternion import blended_dual_quat_transform_point
from warpskin.kernels.skinning import influences_in_registers
from warpskin.kernels.stores import store_streaming

#: warp-lang 1.5 spells a tile load (a, i, j, m=, n=) with offsets in tiles; later
#: releases (a, shape=, offset=) with offsets in elements.
SHAPE_KEYWORD_TILES = tuple(int(p) for p in wp.config.version.split(".")[:2]) >= (1, 6)


@wp.func
def tile_and_vertex(tile_block: int, lane: int, n: int, block: int):
    """Block index of a launch_tiled grid (ceil(n / block) blocks a frame tile) and a
    thread's lane -> (frame tile, vertex), the vertex n or more in a tile's last block."""
    blocks_a_tile = (n + block - 1) // block
    tile = tile_block // blocks_a_tile
    return tile, (tile_block - tile * blocks_a_tile) * block + lane


def dqs_shared_tile(num_bones: int, frames_per_tile: int, block: int):
    """DQS of 4 influences, a block's frame tile of dual quaternions staged in shared memory.
    Launch: wp.launch_tiled over (ceil(n / block) * L / frames_per_tile,) with block_dim=block;
    arguments (rest, ids, weights, dual_real, dual_dual, hemisphere_check, posed)."""
    K, T = num_bones, frames_per_tile

    def skin(
        rest: wp.array(dtype=wp.vec3),
        bone_ids: wp.array2d(dtype=wp.int32),
        weights: wp.array2d(dtype=wp.float32),
        dual_real: wp.array2d(dtype=wp.quat),
        dual_dual: wp.array2d(dtype=wp.quat),
        hemisphere_check: int,
        posed: wp.array(dtype=wp.vec3),
    ):
        tile_block, lane = wp.tid()
        n = bone_ids.shape[0]
        tile, i = tile_and_vertex(tile_block, lane, n, wp.static(block))
        if wp.static(SHAPE_KEYWORD_TILES):
            reals = wp.tile_load(dual_real, shape=(T, K), offset=(tile * T, 0), storage="shared")
            duals = wp.tile_load(dual_dual, shape=(T, K), offset=(tile * T, 0), storage="shared")
        else:
            reals = wp.tile_load(dual_real, tile, 0, m=wp.static(T), n=wp.static(K), storage="shared")
            duals = wp.tile_load(dual_dual, tile, 0, m=wp.static(T), n=wp.static(K), storage="shared")
        if i < n:
            b, w, used = influences_in_registers(bone_ids, weights, i)
            v = rest[i]
            for f in range(wp.static(T)):
                r0 = wp.tile_extract(reals, f, b[0])
                r1 = wp.tile_extract(reals, f, b[1])
                r2 = wp.tile_extract(reals, f, b[2])
                r3 = wp.tile_extract(reals, f, b[3])
                s1 = kp.signed_weight(w[1], r1, r0, hemisphere_check)
                s2 = kp.signed_weight(w[2], r2, r0, hemisphere_check)
                s3 = kp.signed_weight(w[3], r3, r0, hemisphere_check)
                real = w[0] * r0 + s1 * r1 + s2 * r2 + s3 * r3
                dual = (
                    w[0] * wp.tile_extract(duals, f, b[0])
                    + s1 * wp.tile_extract(duals, f, b[1])
                    + s2 * wp.tile_extract(duals, f, b[2])
                    + s3 * wp.tile_extract(duals, f, b[3])
                )
                store_streaming(
                    posed, (tile * wp.static(T) + f) * n + i, blended_dual_quat_transform_point(real, dual, v)
                )

    skin.__name__ = skin.__qualname__ = f"probe_dqs_shared_tile_{K}_{T}_{block}"
    return wp.kernel(enable_backward=False)(skin)


def rigid_shared_tile(num_bones: int, frames_per_tile: int, block: int):
    """LBS of 4 rigid bones (quaternion and (t, 0) rows), a block's frame tile of rows
    staged in shared memory; launched as :func:`dqs_shared_tile`, arguments
    (rest, ids, weights, rows, posed)."""
    K, T = num_bones, frames_per_tile
    K2 = 2 * K  # rows a frame

    def skin(
        rest: wp.array(dtype=wp.vec3),
        bone_ids: wp.array2d(dtype=wp.int32),
        weights: wp.array2d(dtype=wp.float32),
        rows: wp.array2d(dtype=wp.vec4),
        posed: wp.array(dtype=wp.vec3),
    ):
        tile_block, lane = wp.tid()
        n = bone_ids.shape[0]
        tile, i = tile_and_vertex(tile_block, lane, n, wp.static(block))
        if wp.static(SHAPE_KEYWORD_TILES):
            staged = wp.tile_load(rows, shape=(T, K2), offset=(tile * T, 0), storage="shared")
        else:
            staged = wp.tile_load(rows, tile, 0, m=wp.static(T), n=wp.static(K2), storage="shared")
        if i < n:
            b, w, used = influences_in_registers(bone_ids, weights, i)
            v = rest[i]
            for f in range(wp.static(T)):
                p = wp.vec3(0.0)
                for s in range(4):
                    q = wp.tile_extract(staged, f, 2 * b[s])
                    t = wp.tile_extract(staged, f, 2 * b[s] + 1)
                    p += w[s] * (wp.quat_rotate(wp.quat(q[0], q[1], q[2], q[3]), v) + wp.vec3(t[0], t[1], t[2]))
                store_streaming(posed, (tile * wp.static(T) + f) * n + i, p)

    skin.__name__ = skin.__qualname__ = f"probe_rigid_shared_tile_{K}_{T}_{block}"
    return wp.kernel(enable_backward=False)(skin)
