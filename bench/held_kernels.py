"""Batched 4-influence skinning that holds each slot's bone transform in registers
across a run of vertices (skin_lbs_held4, skin_lbs_held_rigid4, skin_dqs_held4):
research kernels for bench/layout_probe.py, not dispatched by the Skinner.

Why they were tried: kernels/skinning.py's batched variants take one vertex through a
tile of frames, so every (vertex, frame) loads its bones again (4 x 32 bytes of rigid
rows or dual quaternions, 4 x 48 of affine rows), and bench/store_probe.py showed those
loads into registers, not memory, bounding the frame tiles. Here a thread stays in one
frame and walks a run of vertices; a slot's bone is loaded only when its id differs
from the one the thread holds (and its weight is not zero), so on a mesh sorted by bone
a point costs its vertex's rest point, ids and weights (44 bytes) and almost no bone
loads. :func:`held_bone_reloads` gives how often a vertex order reloads.
Not dispatched: on the GPU they measured several times slower than the frame tiles on
every mesh, sorted or not (bench/results/layout-probe-h200.md), and on the CPU slower
too (the batched-cpu table of the tree that had them, in git history). They live here,
with the probe that measures them, not in the package.

Launch layout: 1-D over ``ceil(n / (32 M)) * L`` warps of 32 threads (the count is 32
times that, :func:`held_launch_count`), ``M`` = ``vertices_per_thread``, plus the
``start`` offset of chunked CPU launches. Thread t: lane = t % 32, warp = t // 32,
frame = warp % L, run = warp // L; it skins vertices ``32 M run + lane + 32 j`` (j < M)
in ``frame``: each warp's stores cover 32 consecutive points, and the warps of one
run's frames are consecutive, so they read the run's vertices while those are in cache.

Arguments as kernels/skinning.py's batched variants, ``vertices_per_thread`` in place
of ``frames_per_thread``: LBS ``(rest, bone_ids, weights, rows, M, start, posed)``,
rows affine (L, 3K) or rigid (L, 2K) (kernels/packed.py); DQS ``(rest, bone_ids,
weights, dual_real, dual_dual, hemisphere_check, M, start, posed)``. ``rest`` holds n
points or L*n (one rest shape per frame); ids and weights are contiguous (n, 4),
heaviest first, as warpskin's Skinner keeps them.
"""

import numpy as np
import warp as wp

from warpskin.kernels import packed as kp
from warpskin.kernels.quaternion import blended_dual_quat_transform_point
from warpskin.kernels.skinning import rest_point
from warpskin.kernels.stores import store_streaming

#: Threads of a warp: the lanes of one run.
WARP_LANES = 32


@wp.func_native("""
#if defined(__CUDA_ARCH__)
    const int* p = bone_ids.data + 4 * i;
    int x, y, z, w;
    asm("ld.global.nc.v4.s32 {%0, %1, %2, %3}, [%4];" : "=r"(x), "=r"(y), "=r"(z), "=r"(w) : "l"(p));
    return wp::vec4i(x, y, z, w);
#else
    const int* p = bone_ids.data + 4 * i;
    return wp::vec4i(p[0], p[1], p[2], p[3]);
#endif
""")
def load_four_ids(bone_ids: wp.array2d(dtype=wp.int32), i: int) -> wp.vec4i:
    """Row i of a contiguous (n, 4) id array, in one 128-bit read-only load on CUDA."""
    ...


@wp.func_native("""
#if defined(__CUDA_ARCH__)
    const float* p = weights.data + 4 * i;
    float x, y, z, w;
    asm("ld.global.nc.v4.f32 {%0, %1, %2, %3}, [%4];" : "=f"(x), "=f"(y), "=f"(z), "=f"(w) : "l"(p));
    return wp::vec4(x, y, z, w);
#else
    const float* p = weights.data + 4 * i;
    return wp::vec4(p[0], p[1], p[2], p[3]);
#endif
""")
def load_four_weights(weights: wp.array2d(dtype=wp.float32), i: int) -> wp.vec4:
    """Row i of a contiguous (n, 4) weight array, in one 128-bit read-only load on CUDA."""
    ...


@wp.func
def held_run_start(index: int, vertices_per_thread: int, num_frames: int):
    """Flat thread index -> (frame, the thread's first vertex) of the module's layout."""
    lane = index % WARP_LANES
    warp = index // WARP_LANES
    run = warp // num_frames
    return warp - run * num_frames, run * WARP_LANES * vertices_per_thread + lane


@wp.func
def affine_bone(rows: wp.array2d(dtype=wp.vec4), frame: int, bone: int):
    """Bone ``bone``'s [M | t] in ``frame`` as its 3 rows: 3 row loads."""
    return (
        kp.load_bone_row(rows, frame, bone, 3, 0),
        kp.load_bone_row(rows, frame, bone, 3, 1),
        kp.load_bone_row(rows, frame, bone, 3, 2),
    )


@wp.func
def rigid_bone(rows: wp.array2d(dtype=wp.vec4), frame: int, bone: int):
    """Rigid bone ``bone``'s [R(q) | t] in ``frame`` as 3 rows, from its 2 rows (q, t)."""
    q = kp.load_bone_row(rows, frame, bone, 2, 0)
    t = kp.load_bone_row(rows, frame, bone, 2, 1)
    R = wp.quat_to_matrix(wp.quat(q[0], q[1], q[2], q[3]))
    return (
        wp.vec4(R[0, 0], R[0, 1], R[0, 2], t[0]),
        wp.vec4(R[1, 0], R[1, 1], R[1, 2], t[1]),
        wp.vec4(R[2, 0], R[2, 1], R[2, 2], t[2]),
    )


@wp.func
def needs_load(bone: int, weight: float, held: int):
    """Whether a slot must load ``bone``: it weighs something and is not the one held."""
    return weight != 0.0 and bone != held


@wp.func
def hold_rows(
    rows: wp.array2d(dtype=wp.vec4),
    frame: int,
    bone: int,
    weight: float,
    held: int,
    rows_per_bone: int,
    r0: wp.vec4,
    r1: wp.vec4,
    r2: wp.vec4,
):
    """One slot's [M | t] rows for a vertex: ``bone``'s, loaded when :func:`needs_load`
    (rows_per_bone 3: affine rows, 2: rigid rows), else the held r0..r2; and the id
    held after it. Returns (r0, r1, r2, held)."""
    if needs_load(bone, weight, held):
        if rows_per_bone == 2:
            n0, n1, n2 = rigid_bone(rows, frame, bone)
            return n0, n1, n2, bone
        n0, n1, n2 = affine_bone(rows, frame, bone)
        return n0, n1, n2, bone
    return r0, r1, r2, held


@wp.func
def hold_duals(
    dual_real: wp.array2d(dtype=wp.quat),
    dual_dual: wp.array2d(dtype=wp.quat),
    frame: int,
    bone: int,
    weight: float,
    held: int,
    real: wp.quat,
    dual: wp.quat,
):
    """One slot's dual quaternion for a vertex: ``bone``'s, loaded when :func:`needs_load`,
    else the held (real, dual); and the id held after it. Returns (real, dual, held)."""
    if needs_load(bone, weight, held):
        return kp.load_quat(dual_real, frame, bone), kp.load_quat(dual_dual, frame, bone), bone
    return real, dual, held


@wp.func
def zero_quat():
    """(0, 0, 0, 0): a held dual quaternion before its slot first loads."""
    return wp.quat(0.0, 0.0, 0.0, 0.0)


def held_lbs_kernel(rigid: bool):
    """LBS, v = sum_j w_j (M_j v0 + t_j), with the bones held across a run (module
    docstring); ``rigid``: rows are (quaternion, translation) pairs, turned into a
    matrix when loaded."""
    rows_per_bone = 2 if rigid else 3

    def skin(
        rest: wp.array(dtype=wp.vec3),  # (n,) or (L*n,)
        bone_ids: wp.array2d(dtype=wp.int32),  # (n, 4) contiguous
        weights: wp.array2d(dtype=wp.float32),  # (n, 4) contiguous
        rows: wp.array2d(dtype=wp.vec4),  # (L, 3K) affine or (L, 2K) rigid rows
        vertices_per_thread: int,  # M
        start: int,
        posed: wp.array(dtype=wp.vec3),  # out (L*n,)
    ):
        n = bone_ids.shape[0]
        per_bone = wp.static(rows_per_bone)
        frame, i = held_run_start(wp.tid() + start, vertices_per_thread, rows.shape[0])
        # the held bones start as zero transforms with no id: a slot whose weight is 0
        # never loads, and adds 0 times a finite row
        h0, h1, h2, h3 = int(-1), int(-1), int(-1), int(-1)
        a0, a1, a2 = wp.vec4(0.0), wp.vec4(0.0), wp.vec4(0.0)
        b0, b1, b2 = wp.vec4(0.0), wp.vec4(0.0), wp.vec4(0.0)
        c0, c1, c2 = wp.vec4(0.0), wp.vec4(0.0), wp.vec4(0.0)
        d0, d1, d2 = wp.vec4(0.0), wp.vec4(0.0), wp.vec4(0.0)
        for _ in range(vertices_per_thread):
            if i < n:
                ids = load_four_ids(bone_ids, i)
                w = load_four_weights(weights, i)
                a0, a1, a2, h0 = hold_rows(rows, frame, ids[0], w[0], h0, per_bone, a0, a1, a2)
                b0, b1, b2, h1 = hold_rows(rows, frame, ids[1], w[1], h1, per_bone, b0, b1, b2)
                c0, c1, c2, h2 = hold_rows(rows, frame, ids[2], w[2], h2, per_bone, c0, c1, c2)
                d0, d1, d2, h3 = hold_rows(rows, frame, ids[3], w[3], h3, per_bone, d0, d1, d2)
                v = rest_point(rest, n, i, frame * n + i)
                p = wp.vec4(v[0], v[1], v[2], 1.0)
                r0 = w[0] * a0 + w[1] * b0 + w[2] * c0 + w[3] * d0
                r1 = w[0] * a1 + w[1] * b1 + w[2] * c1 + w[3] * d1
                r2 = w[0] * a2 + w[1] * b2 + w[2] * c2 + w[3] * d2
                store_streaming(posed, frame * n + i, wp.vec3(wp.dot(r0, p), wp.dot(r1, p), wp.dot(r2, p)))
            i += WARP_LANES

    skin.__name__ = skin.__qualname__ = "skin_lbs_held_rigid4" if rigid else "skin_lbs_held4"
    return wp.kernel(enable_backward=False)(skin)


def held_dqs_kernel():
    """DQS with the bones' dual quaternions held across a run (module docstring): blend
    (sign-aligned to slot 0, the heaviest), normalize, apply, as kernels/packed.dqs_point."""

    def skin(
        rest: wp.array(dtype=wp.vec3),  # (n,) or (L*n,)
        bone_ids: wp.array2d(dtype=wp.int32),  # (n, 4) contiguous, heaviest first (the pivot)
        weights: wp.array2d(dtype=wp.float32),  # (n, 4) contiguous
        dual_real: wp.array2d(dtype=wp.quat),  # (L, K)
        dual_dual: wp.array2d(dtype=wp.quat),  # (L, K)
        hemisphere_check: int,  # 1: align each influence with the pivot; 0: blend as given
        vertices_per_thread: int,  # M
        start: int,
        posed: wp.array(dtype=wp.vec3),  # out (L*n,)
    ):
        n = bone_ids.shape[0]
        frame, i = held_run_start(wp.tid() + start, vertices_per_thread, dual_real.shape[0])
        h0, h1, h2, h3 = int(-1), int(-1), int(-1), int(-1)
        # each held quaternion its own zero (a call, not x = y: Warp names one variable
        # for both, and the loop writes a held value back into its variable)
        r0, r1, r2, r3 = zero_quat(), zero_quat(), zero_quat(), zero_quat()
        e0, e1, e2, e3 = zero_quat(), zero_quat(), zero_quat(), zero_quat()
        for _ in range(vertices_per_thread):
            if i < n:
                ids = load_four_ids(bone_ids, i)
                w = load_four_weights(weights, i)
                r0, e0, h0 = hold_duals(dual_real, dual_dual, frame, ids[0], w[0], h0, r0, e0)
                r1, e1, h1 = hold_duals(dual_real, dual_dual, frame, ids[1], w[1], h1, r1, e1)
                r2, e2, h2 = hold_duals(dual_real, dual_dual, frame, ids[2], w[2], h2, r2, e2)
                r3, e3, h3 = hold_duals(dual_real, dual_dual, frame, ids[3], w[3], h3, r3, e3)
                real, dual = kp.blend_four_duals(r0, r1, r2, r3, e0, e1, e2, e3, w, hemisphere_check)
                v = rest_point(rest, n, i, frame * n + i)
                store_streaming(posed, frame * n + i, blended_dual_quat_transform_point(real, dual, v))
            i += WARP_LANES

    skin.__name__ = skin.__qualname__ = "skin_dqs_held4"
    return wp.kernel(enable_backward=False)(skin)


skin_lbs_held4 = held_lbs_kernel(rigid=False)
skin_lbs_held_rigid4 = held_lbs_kernel(rigid=True)
skin_dqs_held4 = held_dqs_kernel()


def held_launch_count(n: int, num_frames: int, vertices_per_thread: int) -> int:
    """Threads of a held-bone launch over n vertices and L frames (module docstring)."""
    runs = -(-n // (WARP_LANES * vertices_per_thread))
    return runs * num_frames * WARP_LANES


def held_bone_reloads(bone_ids: np.ndarray, weights: np.ndarray, vertices_per_thread: int) -> float:
    """The share of a mesh's weighted (vertex, slot) pairs at which a held-bone thread
    loads the slot's bone: its weight is not zero and its id differs from the one the
    thread holds -- the last id of nonzero weight in that slot among the thread's earlier
    vertices (32 apart, M of them a run). 0 for a mesh sorted so that 32 M consecutive
    vertices share their bones, 1 when no two do.

    bone_ids, weights: (n, 4), heaviest first. Returns a float in [0, 1] (0 for no
    weighted slot)."""
    ids = np.asarray(bone_ids)
    weighted = np.asarray(weights) != 0
    n, k = ids.shape
    run = WARP_LANES * vertices_per_thread
    pad = -n % run
    # (runs, M, 32, k): step j of lane l in a run is vertex 32 M run + 32 j + l
    ids = np.pad(ids, ((0, pad), (0, 0))).reshape(-1, vertices_per_thread, WARP_LANES, k)
    weighted = np.pad(weighted, ((0, pad), (0, 0))).reshape(ids.shape)
    steps = np.arange(vertices_per_thread)[None, :, None, None]
    last_loaded = np.maximum.accumulate(np.where(weighted, steps, -1), axis=1)
    # what the thread holds before step j: the id at its last weighted step before j
    before = np.concatenate([np.full_like(last_loaded[:, :1], -1), last_loaded[:, :-1]], axis=1)
    held = np.take_along_axis(ids, np.maximum(before, 0), axis=1)
    reloads = weighted & ((before < 0) | (held != ids))
    total = int(weighted.sum())
    return float(reloads.sum()) / total if total else 0.0
