"""Per-vertex skinning kernels: linear blend (LBS) and dual quaternion (DQS), each
method's variants built by one factory (:func:`lbs_kernel`, :func:`dqs_kernel`).

A variant is fixed by what its loop does, chosen at code generation (``wp.static``):
- ``frames_loop``: one thread takes a vertex through ``frames_per_thread`` consecutive
  frames and reads its rest point, ids and weights once for all of them (batched
  frames); otherwise one thread per (frame, vertex);
- ``four``: exactly 4 influences, read into registers once per thread, the bones' loads
  unrolled; otherwise a loop over the k influences in memory;
- ``rigid`` (LBS, four only): rigid bones read as a quaternion and a translation row,
  2 loads a bone instead of the 3 rows of an affine bone.
Every variant of a method has the same arguments, so warpskin.kernel_choice picks one
by a table and warpskin's Skinner launches any of them the same way:
LBS ``(rest, bone_ids, weights, rows, frames_per_thread, start, posed)``, rows from
kernels/packed.py (pack_lbs_rows, or pack_rigid_rows for ``rigid``);
DQS ``(rest, bone_ids, weights, dual_real, dual_dual, hemisphere_check,
frames_per_thread, start, posed)``. The variants are built when this module is
imported (``LBS_KERNELS``, ``DQS_KERNELS``), so its compiled module is the same
whichever a program launches first.

Stores: the ``frames_loop`` variants take their point's address once, step it a frame
at a time and write evict-first on CUDA (kernels/stores.py; bench/layout_probe.py
measures evict-first against plain stores).

Launch layout: 1-D over ``ceil(frames / frames_per_thread) * n`` (frame-major; n
threads a frame without ``frames_loop``), plus a ``start`` offset for chunked CPU
launches. ``rest`` holds n points shared by every frame, or L*n (one rest shape per
frame: morph targets applied before skinning). Influences are ``(n, k)`` bone ids and
weights, heaviest first (as :func:`warpskin.prune_influences` returns them), so the DQS
pivot -- the influence of largest weight -- is column 0.

Bytes per vertex and frame (k influences, float32): rest point 12, ids 4k, weights 4k,
output 12; the per-bone transforms are small and stay in cache.
"""

import warp as wp

from . import packed as kp
from .indexing import frame_tile, split_index
from .quaternion import blended_dual_quat_transform_point
from .stores import frame_bytes, point_address, store_streaming_at


@wp.func
def rest_point(rest: wp.array(dtype=wp.vec3), n: int, i: int, index: int):
    """Vertex i's rest position for flat index ``index``: shared, or one per frame."""
    if rest.shape[0] == n:
        return rest[i]
    return rest[index]


@wp.func
def four_influences(bone_ids: wp.array2d(dtype=wp.int32), weights: wp.array2d(dtype=wp.float32), i: int):
    """Vertex i's 4 bone ids and weights as (wp.vec4i, wp.vec4), read once into registers
    by the kernels that loop over frames."""
    return (
        wp.vec4i(bone_ids[i, 0], bone_ids[i, 1], bone_ids[i, 2], bone_ids[i, 3]),
        wp.vec4(weights[i, 0], weights[i, 1], weights[i, 2], weights[i, 3]),
    )


@wp.func
def influences_in_registers(bone_ids: wp.array2d(dtype=wp.int32), weights: wp.array2d(dtype=wp.float32), i: int):
    """The ``four`` variants' per-thread read: ids, weights and the slots LBS loads."""
    b, w = four_influences(bone_ids, weights, i)
    return b, w, kp.used_slots(w)


@wp.func
def influences_in_memory(bone_ids: wp.array2d(dtype=wp.int32), weights: wp.array2d(dtype=wp.float32), i: int):
    """The k-influence variants read ids and weights inside their blend: nothing here."""
    return wp.vec4i(0, 0, 0, 0), wp.vec4(0.0, 0.0, 0.0, 0.0), int(0)


@wp.func
def blend_affine(
    i: int,
    frame: int,
    bone_ids: wp.array2d(dtype=wp.int32),
    weights: wp.array2d(dtype=wp.float32),
    matrices: wp.array2d(dtype=wp.mat33),
    translations: wp.array2d(dtype=wp.vec3),
):
    """T(P, w(i)) = sum_j w_j [A_j | t_j] of vertex i in ``frame``, as (linear part, offset),
    from (L, K) matrices and translations (DQS's scale parts, kernels/context.py).
    Zero weights (padding of vertices with fewer influences) are skipped."""
    blended = wp.mat33(0.0)
    offset = wp.vec3(0.0)
    for j in range(bone_ids.shape[1]):
        w = weights[i, j]
        if w != 0.0:
            b = bone_ids[i, j]
            blended = blended + w * matrices[frame, b]
            offset = offset + w * translations[frame, b]
    return blended, offset


# ---------------------------------------------------------------- LBS
@wp.func
def blend_rows(
    rows: wp.array2d(dtype=wp.vec4),
    frame: int,
    i: int,
    bone_ids: wp.array2d(dtype=wp.int32),
    weights: wp.array2d(dtype=wp.float32),
):
    """The 3 rows of sum_j w_j [M_j | t_j] over vertex i's k influences in ``frame``
    (zero weights, the padding of vertices with fewer influences, skipped)."""
    r0 = wp.vec4(0.0)
    r1 = wp.vec4(0.0)
    r2 = wp.vec4(0.0)
    for j in range(bone_ids.shape[1]):
        w = weights[i, j]
        if w != 0.0:
            b = bone_ids[i, j]
            r0 = r0 + w * kp.load_bone_row(rows, frame, b, 3, 0)
            r1 = r1 + w * kp.load_bone_row(rows, frame, b, 3, 1)
            r2 = r2 + w * kp.load_bone_row(rows, frame, b, 3, 2)
    return r0, r1, r2


@wp.func
def lbs_any(
    rows: wp.array2d(dtype=wp.vec4),
    frame: int,
    i: int,
    bone_ids: wp.array2d(dtype=wp.int32),
    weights: wp.array2d(dtype=wp.float32),
    b: wp.vec4i,
    w: wp.vec4,
    used: int,
    v: wp.vec3,
):
    """LBS of rest point v, k influences read from memory (b, w, used unused)."""
    r0, r1, r2 = blend_rows(rows, frame, i, bone_ids, weights)
    p = wp.vec4(v[0], v[1], v[2], 1.0)
    return wp.vec3(wp.dot(r0, p), wp.dot(r1, p), wp.dot(r2, p))


@wp.func
def lbs_four(
    rows: wp.array2d(dtype=wp.vec4),
    frame: int,
    i: int,
    bone_ids: wp.array2d(dtype=wp.int32),
    weights: wp.array2d(dtype=wp.float32),
    b: wp.vec4i,
    w: wp.vec4,
    used: int,
    v: wp.vec3,
):
    """LBS of rest point v over the 4 influences in registers (kernels/packed.lbs_point)."""
    return kp.lbs_point(rows, frame, b, w, used, v)


@wp.func
def lbs_rigid_four(
    rows: wp.array2d(dtype=wp.vec4),
    frame: int,
    i: int,
    bone_ids: wp.array2d(dtype=wp.int32),
    weights: wp.array2d(dtype=wp.float32),
    b: wp.vec4i,
    w: wp.vec4,
    used: int,
    v: wp.vec3,
):
    """LBS of rest point v over 4 rigid bones in registers (kernels/packed.rigid_point)."""
    return kp.rigid_point(rows, frame, b, w, used, v)


def variant_name(method: str, frames_loop: bool, four: bool, rigid: bool = False) -> str:
    """The kernel's name: skin_<method>[_tiled][_rigid][4]."""
    return f"skin_{method}{'_tiled' if frames_loop else ''}{'_rigid' if rigid else ''}{'4' if four else ''}"


def lbs_kernel(frames_loop: bool, four: bool, rigid: bool = False):
    """The LBS kernel variant (module docstring): v = sum_j w_j (M_j v0 + t_j)."""
    if rigid and not four:
        raise ValueError("lbs_kernel: the rigid-bone variant reads exactly 4 influences (four=True)")
    influences = influences_in_registers if four else influences_in_memory
    point = lbs_rigid_four if rigid else (lbs_four if four else lbs_any)

    def skin(
        rest: wp.array(dtype=wp.vec3),  # (n,) or (L*n,)
        bone_ids: wp.array2d(dtype=wp.int32),  # (n, k)
        weights: wp.array2d(dtype=wp.float32),  # (n, k)
        rows: wp.array2d(dtype=wp.vec4),  # (L, 3K) affine or (L, 2K) rigid rows
        frames_per_thread: int,  # T (frames_loop variants; the others read it as 1)
        start: int,
        posed: wp.array(dtype=wp.vec3),  # out (L*n,)
    ):
        n = bone_ids.shape[0]
        index = wp.tid() + start
        if wp.static(frames_loop):
            i, first, last = frame_tile(index, n, frames_per_thread, rows.shape[0])
            b, w, used = wp.static(influences)(bone_ids, weights, i)
            address = point_address(posed, first * n + i)  # stepped a frame at a time (kernels/stores.py)
            step = frame_bytes(posed, n)
            if rest.shape[0] == n:  # one rest shape for all frames: no branch inside the frame loop
                v = rest[i]
                for frame in range(first, last):
                    store_streaming_at(address, wp.static(point)(rows, frame, i, bone_ids, weights, b, w, used, v))
                    address += step
            else:
                for frame in range(first, last):
                    v = rest[frame * n + i]
                    store_streaming_at(address, wp.static(point)(rows, frame, i, bone_ids, weights, b, w, used, v))
                    address += step
        else:
            frame, i = split_index(index, n)
            b, w, used = wp.static(influences)(bone_ids, weights, i)
            v = rest_point(rest, n, i, index)
            posed[index] = wp.static(point)(rows, frame, i, bone_ids, weights, b, w, used, v)

    skin.__name__ = skin.__qualname__ = variant_name("lbs", frames_loop, four, rigid)
    return wp.kernel(enable_backward=False)(skin)


def lbs_normals_kernel(frames_loop: bool):
    """LBS of k influences (rows as lbs_kernel's), and each rest normal through the
    blended linear part, renormalized: arguments (rest, rest_normals (n,), bone_ids,
    weights, rows, frames_per_thread, start, posed, normals (L*n,))."""

    def skin(
        rest: wp.array(dtype=wp.vec3),  # (n,) or (L*n,)
        rest_normals: wp.array(dtype=wp.vec3),  # (n,)
        bone_ids: wp.array2d(dtype=wp.int32),  # (n, k)
        weights: wp.array2d(dtype=wp.float32),  # (n, k)
        rows: wp.array2d(dtype=wp.vec4),  # (L, 3K)
        frames_per_thread: int,
        start: int,
        posed: wp.array(dtype=wp.vec3),  # out (L*n,)
        normals: wp.array(dtype=wp.vec3),  # out (L*n,) unit normals
    ):
        n = bone_ids.shape[0]
        index = wp.tid() + start
        if wp.static(frames_loop):
            i, first, last = frame_tile(index, n, frames_per_thread, rows.shape[0])
        else:
            first, i = split_index(index, n)
            last = first + 1
        normal = rest_normals[i]
        rest_normal = wp.vec4(normal[0], normal[1], normal[2], 0.0)
        for frame in range(first, last):
            r0, r1, r2 = blend_rows(rows, frame, i, bone_ids, weights)
            v = rest_point(rest, n, i, frame * n + i)
            p = wp.vec4(v[0], v[1], v[2], 1.0)
            posed[frame * n + i] = wp.vec3(wp.dot(r0, p), wp.dot(r1, p), wp.dot(r2, p))
            normals[frame * n + i] = wp.normalize(
                wp.vec3(wp.dot(r0, rest_normal), wp.dot(r1, rest_normal), wp.dot(r2, rest_normal))
            )

    skin.__name__ = skin.__qualname__ = "skin_lbs_with_normals" + ("_tiled" if frames_loop else "")
    return wp.kernel(enable_backward=False)(skin)


# ---------------------------------------------------------------- DQS
@wp.func
def blend_dual_quats(
    dual_real: wp.array2d(dtype=wp.quat),
    dual_dual: wp.array2d(dtype=wp.quat),
    hemisphere_check: int,
    frame: int,
    i: int,
    bone_ids: wp.array2d(dtype=wp.int32),
    weights: wp.array2d(dtype=wp.float32),
):
    """The DQS blend of vertex i in ``frame`` over its k influences: (real, dual),
    unnormalized (blended_dual_quat_transform_point normalizes as it applies). Column 0,
    the heaviest influence, is the pivot; each other influence's weight is negated when
    its rotation lies across the pivot's hemisphere (hemisphere_check != 0)."""
    pivot = bone_ids[i, 0]
    w0 = weights[i, 0]
    pivot_real = kp.load_quat(dual_real, frame, pivot)
    real = w0 * pivot_real
    dual = w0 * kp.load_quat(dual_dual, frame, pivot)
    for j in range(1, bone_ids.shape[1]):
        b = bone_ids[i, j]
        r = kp.load_quat(dual_real, frame, b)
        s = kp.signed_weight(weights[i, j], r, pivot_real, hemisphere_check)
        real = real + s * r
        dual = dual + s * kp.load_quat(dual_dual, frame, b)
    return real, dual


@wp.func
def dqs_any(
    dual_real: wp.array2d(dtype=wp.quat),
    dual_dual: wp.array2d(dtype=wp.quat),
    hemisphere_check: int,
    frame: int,
    i: int,
    bone_ids: wp.array2d(dtype=wp.int32),
    weights: wp.array2d(dtype=wp.float32),
    b: wp.vec4i,
    w: wp.vec4,
    v: wp.vec3,
):
    """DQS of rest point v, k influences read from memory (b, w unused)."""
    real, dual = blend_dual_quats(dual_real, dual_dual, hemisphere_check, frame, i, bone_ids, weights)
    return blended_dual_quat_transform_point(real, dual, v)


@wp.func
def dqs_four(
    dual_real: wp.array2d(dtype=wp.quat),
    dual_dual: wp.array2d(dtype=wp.quat),
    hemisphere_check: int,
    frame: int,
    i: int,
    bone_ids: wp.array2d(dtype=wp.int32),
    weights: wp.array2d(dtype=wp.float32),
    b: wp.vec4i,
    w: wp.vec4,
    v: wp.vec3,
):
    """DQS of rest point v over the 4 influences in registers (kernels/packed.dqs_point)."""
    return kp.dqs_point(dual_real, dual_dual, frame, b, w, hemisphere_check, v)


def dqs_kernel(frames_loop: bool, four: bool):
    """The DQS kernel variant (module docstring): blend the unit dual quaternions
    (sign-aligned to the heaviest influence), normalize, apply."""
    influences = influences_in_registers if four else influences_in_memory
    point = dqs_four if four else dqs_any

    def skin(
        rest: wp.array(dtype=wp.vec3),  # (n,) or (L*n,)
        bone_ids: wp.array2d(dtype=wp.int32),  # (n, k), heaviest first (the pivot)
        weights: wp.array2d(dtype=wp.float32),  # (n, k)
        dual_real: wp.array2d(dtype=wp.quat),  # (L, K)
        dual_dual: wp.array2d(dtype=wp.quat),  # (L, K)
        hemisphere_check: int,  # 1: align each influence with the pivot; 0: blend as given
        frames_per_thread: int,
        start: int,
        posed: wp.array(dtype=wp.vec3),  # out (L*n,)
    ):
        n = bone_ids.shape[0]
        index = wp.tid() + start
        check = hemisphere_check
        if wp.static(frames_loop):
            i, first, last = frame_tile(index, n, frames_per_thread, dual_real.shape[0])
            b, w, used = wp.static(influences)(bone_ids, weights, i)
            address = point_address(posed, first * n + i)  # stepped a frame at a time (kernels/stores.py)
            step = frame_bytes(posed, n)
            if rest.shape[0] == n:
                v = rest[i]
                for frame in range(first, last):
                    p = wp.static(point)(dual_real, dual_dual, check, frame, i, bone_ids, weights, b, w, v)
                    store_streaming_at(address, p)
                    address += step
            else:
                for frame in range(first, last):
                    v = rest[frame * n + i]
                    p = wp.static(point)(dual_real, dual_dual, check, frame, i, bone_ids, weights, b, w, v)
                    store_streaming_at(address, p)
                    address += step
        else:
            frame, i = split_index(index, n)
            b, w, used = wp.static(influences)(bone_ids, weights, i)
            v = rest_point(rest, n, i, index)
            posed[index] = wp.static(point)(dual_real, dual_dual, check, frame, i, bone_ids, weights, b, w, v)

    skin.__name__ = skin.__qualname__ = variant_name("dqs", frames_loop, four)
    return wp.kernel(enable_backward=False)(skin)


@wp.kernel
def skin_dqs_scaled(
    rest: wp.array(dtype=wp.vec3),  # (n,) or (L*n,)
    bone_ids: wp.array2d(dtype=wp.int32),  # (n, k)
    weights: wp.array2d(dtype=wp.float32),  # (n, k)
    scale_linear: wp.array2d(dtype=wp.mat33),  # (L, K) S of each bone
    scale_offset: wp.array2d(dtype=wp.vec3),  # (L, K) h - S h
    dual_real: wp.array2d(dtype=wp.quat),  # (L, K) rigid parts
    dual_dual: wp.array2d(dtype=wp.quat),  # (L, K)
    hemisphere_check: int,
    frames_per_thread: int,  # read as 1 (one thread per (frame, vertex)): the factories' argument order
    start: int,
    posed: wp.array(dtype=wp.vec3),  # out (L*n,)
):
    """DQS for bones that scale: blend the scale/shear parts linearly and apply them,
    then blend the rigid parts as dual quaternions. With one influence this is the
    bone's affine map exactly; with rigid bones (S = I) it is plain DQS."""
    index = wp.tid() + start
    n = bone_ids.shape[0]
    frame, i = split_index(index, n)
    blended, offset = blend_affine(i, frame, bone_ids, weights, scale_linear, scale_offset)
    scaled = blended * rest_point(rest, n, i, index) + offset
    real, dual = blend_dual_quats(dual_real, dual_dual, hemisphere_check, frame, i, bone_ids, weights)
    posed[index] = blended_dual_quat_transform_point(real, dual, scaled)


#: (frames_loop, four, rigid) -> the LBS kernel; built here, once (module docstring).
LBS_KERNELS = {
    (frames_loop, four, rigid): lbs_kernel(frames_loop, four, rigid)
    for frames_loop in (False, True)
    for four in (False, True)
    for rigid in (False, True)
    if four or not rigid
}
#: (frames_loop, four) -> the DQS kernel.
DQS_KERNELS = {
    (frames_loop, four): dqs_kernel(frames_loop, four) for frames_loop in (False, True) for four in (False, True)
}
#: frames_loop -> LBS with normals.
LBS_NORMALS_KERNELS = {frames_loop: lbs_normals_kernel(frames_loop) for frames_loop in (False, True)}

# the variants by name, as the tests, the benchmarks and older callers spell them
skin_lbs = LBS_KERNELS[(False, False, False)]
skin_lbs_tiled = LBS_KERNELS[(True, False, False)]
skin_lbs_tiled4 = LBS_KERNELS[(True, True, False)]
skin_lbs_tiled_rigid4 = LBS_KERNELS[(True, True, True)]
skin_dqs = DQS_KERNELS[(False, False)]
skin_dqs4 = DQS_KERNELS[(False, True)]
skin_dqs_tiled = DQS_KERNELS[(True, False)]
skin_dqs_tiled4 = DQS_KERNELS[(True, True)]
skin_lbs_with_normals = LBS_NORMALS_KERNELS[False]
skin_lbs_with_normals_tiled = LBS_NORMALS_KERNELS[True]
