"""The kernels of bench/layout_probe.py: batched 4-influence LBS (rigid and affine rows)
and DQS built with one change each against kernels/skinning.py's dispatched variants,
so their time says what the change is worth.

- ``interleaved``: the frame tiles of each run of 32 vertices in consecutive warps
  (:func:`warp_interleaved_tile`) instead of frame-major (kernels/indexing.frame_tile):
  the warps that read a vertex's rest point, ids and weights for its other frame tiles
  run beside the first, so those reads hit cache instead of DRAM once per tile.
- ``streaming``: the points stored with the evict-first hint (``st.global.cs``,
  kernels/stores.py, as the dispatched kernels now do); without it, plain stores.
- ``coalesced``: a full warp's 32 points stored as 24 16-byte stores, gathered by
  shuffles (bench/traffic_kernels.store_vec3_coalesced), instead of 96 4-byte stores.
- ``all_slots`` (LBS): all four slots' bones loaded with no branch on the used slots
  (the rig must have four nonzero weights a vertex: the probe's synthetic rig has).
- ``quadratic`` (rigid LBS): sum_j w_j R(q_j) blended as the ten products of each
  quaternion's components (:func:`quadratic_rigid_point`), R built once from the sums,
  instead of rotating the point by each bone's quaternion: about half the arithmetic
  per bone for the same 2 row loads.
bench/shared_tile_kernels.py has the Warp-tile variants (a module of their own: warp-lang
1.5 builds tiles for CUDA only).
"""

from __future__ import annotations

import warp as wp
from traffic_kernels import store_vec3_coalesced

from warpskin.kernels import packed as kp
from warpskin.kernels.indexing import frame_tile
from warpskin.kernels.skinning import influences_in_registers
from warpskin.kernels.stores import store_streaming

WARP = 32


@wp.func
def warp_interleaved_tile(index: int, n: int, frames_per_thread: int, num_frames: int):
    """Flat index of a tiled launch (ceil(L / T) * n threads) -> (vertex i, first frame,
    one past the last): the tiles of vertices 32g..32g+31 are the consecutive warps
    g*tiles .. g*tiles + tiles - 1; the last n % 32 vertices form a short run the same way."""
    tiles = (num_frames + frames_per_thread - 1) // frames_per_thread
    full = (n // WARP) * WARP
    i = int(0)
    tile = int(0)
    if index < full * tiles:
        group = index // (WARP * tiles)
        rest = index - group * WARP * tiles
        tile = rest // WARP
        i = group * WARP + rest - tile * WARP
    else:
        short = n - full
        rest = index - full * tiles
        tile = rest // short
        i = full + rest - tile * short
    first = tile * frames_per_thread
    return i, first, wp.min(first + frames_per_thread, num_frames)


@wp.func
def add_rigid_bone(
    rows: wp.array2d(dtype=wp.vec4),
    frame: int,
    bone: int,
    weight: float,
    squares: wp.vec4,
    products: wp.vec3,
    scalar_products: wp.vec3,
    offset: wp.vec3,
):
    """The sums of :func:`quadratic_rigid_point` with one more bone: weight times its
    quaternion's (x x, y y, z z, w w), (x y, x z, y z), (w x, w y, w z) and translation."""
    q = kp.load_bone_row(rows, frame, bone, 2, 0)
    t = kp.load_bone_row(rows, frame, bone, 2, 1)
    wq = weight * q
    squares = squares + wp.cw_mul(wq, q)
    products = products + wp.vec3(wq[0] * q[1], wq[0] * q[2], wq[1] * q[2])
    scalar_products = scalar_products + wq[3] * wp.vec3(q[0], q[1], q[2])
    offset = offset + weight * wp.vec3(t[0], t[1], t[2])
    return squares, products, scalar_products, offset


@wp.func
def quadratic_rigid_point(rows: wp.array2d(dtype=wp.vec4), frame: int, b: wp.vec4i, w: wp.vec4, used: int, v: wp.vec3):
    """sum_j w_j (R_j v + t_j) over the first ``used`` rigid bones, the entries of a unit
    quaternion's rotation being linear in the products of its components:
    sum_j w_j R(q_j) = R of the weighted sums of those ten products."""
    squares = wp.vec4(0.0)
    products = wp.vec3(0.0)
    scalar_products = wp.vec3(0.0)
    offset = wp.vec3(0.0)
    squares, products, scalar_products, offset = add_rigid_bone(
        rows, frame, b[0], w[0], squares, products, scalar_products, offset
    )
    if used > 1:
        squares, products, scalar_products, offset = add_rigid_bone(
            rows, frame, b[1], w[1], squares, products, scalar_products, offset
        )
    if used > 2:
        squares, products, scalar_products, offset = add_rigid_bone(
            rows, frame, b[2], w[2], squares, products, scalar_products, offset
        )
    if used > 3:
        squares, products, scalar_products, offset = add_rigid_bone(
            rows, frame, b[3], w[3], squares, products, scalar_products, offset
        )
    xx, yy, zz, ww = squares[0], squares[1], squares[2], squares[3]
    xy, xz, yz = products[0], products[1], products[2]
    wx, wy, wz = scalar_products[0], scalar_products[1], scalar_products[2]
    v2 = 2.0 * v
    return offset + wp.vec3(
        (ww + xx - yy - zz) * v[0] + (xy - wz) * v2[1] + (xz + wy) * v2[2],
        (xy + wz) * v2[0] + (ww - xx + yy - zz) * v[1] + (yz - wx) * v2[2],
        (xz - wy) * v2[0] + (yz + wx) * v2[1] + (ww - xx - yy + zz) * v[2],
    )


def probe_name(method, interleaved, streaming, all_slots, quadratic=False, coalesced=False):
    return (
        f"probe_{method}{'_interleaved' if interleaved else ''}{'_streaming' if streaming else ''}"
        f"{'_all_slots' if all_slots else ''}{'_quadratic' if quadratic else ''}{'_coalesced' if coalesced else ''}"
    )


@wp.func
def store_plain(out: wp.array(dtype=wp.vec3), index: int, value: wp.vec3):
    """out[index] = value (three 4-byte stores on CUDA)."""
    out[index] = value


def store_of(streaming: bool, coalesced: bool):
    """The point store a probe kernel uses."""
    if coalesced:
        return store_vec3_coalesced
    return store_streaming if streaming else store_plain


def lbs_probe(
    rigid: bool,
    interleaved: bool,
    streaming: bool,
    all_slots: bool = False,
    quadratic: bool = False,
    coalesced: bool = False,
):
    """skin_lbs_tiled4 / skin_lbs_tiled_rigid4 with the module docstring's changes;
    the same arguments (rest, ids, weights, rows, frames_per_thread, start, posed)."""
    tile_of = warp_interleaved_tile if interleaved else frame_tile
    store = store_of(streaming, coalesced)
    point = (quadratic_rigid_point if quadratic else kp.rigid_point) if rigid else kp.lbs_point

    def skin(
        rest: wp.array(dtype=wp.vec3),
        bone_ids: wp.array2d(dtype=wp.int32),
        weights: wp.array2d(dtype=wp.float32),
        rows: wp.array2d(dtype=wp.vec4),
        frames_per_thread: int,
        start: int,
        posed: wp.array(dtype=wp.vec3),
    ):
        n = bone_ids.shape[0]
        i, first, last = wp.static(tile_of)(wp.tid() + start, n, frames_per_thread, rows.shape[0])
        b, w, used = influences_in_registers(bone_ids, weights, i)
        if wp.static(all_slots):
            used = 4
        v = rest[i]
        for frame in range(first, last):
            wp.static(store)(posed, frame * n + i, wp.static(point)(rows, frame, b, w, used, v))

    skin.__name__ = skin.__qualname__ = probe_name(
        "lbs_rigid" if rigid else "lbs", interleaved, streaming, all_slots, quadratic, coalesced
    )
    return wp.kernel(enable_backward=False)(skin)


def dqs_probe(interleaved: bool, streaming: bool, coalesced: bool = False):
    """skin_dqs_tiled4 with the module docstring's changes; its arguments."""
    tile_of = warp_interleaved_tile if interleaved else frame_tile
    store = store_of(streaming, coalesced)

    def skin(
        rest: wp.array(dtype=wp.vec3),
        bone_ids: wp.array2d(dtype=wp.int32),
        weights: wp.array2d(dtype=wp.float32),
        dual_real: wp.array2d(dtype=wp.quat),
        dual_dual: wp.array2d(dtype=wp.quat),
        hemisphere_check: int,
        frames_per_thread: int,
        start: int,
        posed: wp.array(dtype=wp.vec3),
    ):
        n = bone_ids.shape[0]
        i, first, last = wp.static(tile_of)(wp.tid() + start, n, frames_per_thread, dual_real.shape[0])
        b, w, used = influences_in_registers(bone_ids, weights, i)
        v = rest[i]
        for frame in range(first, last):
            p = kp.dqs_point(dual_real, dual_dual, frame, b, w, hemisphere_check, v)
            wp.static(store)(posed, frame * n + i, p)

    skin.__name__ = skin.__qualname__ = probe_name("dqs", interleaved, streaming, False, coalesced=coalesced)
    return wp.kernel(enable_backward=False)(skin)
