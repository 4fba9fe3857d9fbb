"""Retargeting kernel: a source motion's frames onto a target rig (warpskin.retargeting)."""

import warp as wp

from .quaternion import rotate_point

#: How a target node's rotation is set (retarget_frames' ``modes``).
KEEP_REST, FROM_SOURCE, BETWEEN = 0, 1, 2
#: How a target node's translation is set (``moves``).
REST_OFFSET, ROOT_DISPLACEMENT, EXTRA_DISPLACEMENT = 0, 1, 2


@wp.func
def conjugate(q: wp.quat):
    return wp.quat(-q[0], -q[1], -q[2], q[3])


@wp.kernel
def retarget_frames(
    src_rotations: wp.array2d(dtype=wp.quat),  # (L, Ns) the source rig's local rotations ...
    src_translations: wp.array2d(dtype=wp.vec3),  # (L, Ns) ... translations ...
    src_scales: wp.array2d(dtype=float),  # (L, Ns) ... and uniform scales
    src_parents: wp.array(dtype=wp.int32),  # (Ns,) parent node, -1 for roots
    src_order: wp.array(dtype=wp.int32),  # (ns,) parents first: the source nodes the target reads, and their ancestors
    to_target: wp.quat,  # g: the source's axes onto the target's
    from_rest: wp.array(dtype=wp.quat),  # (Ns,) q_s0^-1 g^-1 per source node
    tgt_parents: wp.array(dtype=wp.int32),  # (Nt,)
    tgt_order: wp.array(dtype=wp.int32),  # (nt,) parents first: the nodes that move, and their ancestors
    modes: wp.array(dtype=wp.int32),  # (Nt,) KEEP_REST, FROM_SOURCE or BETWEEN
    sources: wp.array(dtype=wp.int32),  # (Nt,) FROM_SOURCE: the source node; BETWEEN: the lower end's
    upper_sources: wp.array(dtype=wp.int32),  # (Nt,) BETWEEN: the upper end's source node
    fractions: wp.array(dtype=float),  # (Nt,) BETWEEN: the share of the way from lower to upper
    fixed: wp.array(dtype=wp.quat),  # (Nt,) FROM_SOURCE: q_s0^-1 g^-1 A q_t0; BETWEEN: A q_t0
    rest_rotations: wp.array(dtype=wp.quat),  # (Nt,) unit local rest rotations
    rest_translations: wp.array(dtype=wp.vec3),  # (Nt,)
    rest_scales: wp.array(dtype=float),  # (Nt,) uniform
    moves: wp.array(dtype=wp.int32),  # (Nt,) REST_OFFSET, ROOT_DISPLACEMENT or EXTRA_DISPLACEMENT
    move_sources: wp.array(dtype=wp.int32),  # (Nt,) the source node whose displacement it takes
    move_parents: wp.array(dtype=wp.int32),  # (Nt,) EXTRA: that source node's parent joint node
    move_offsets: wp.array(dtype=wp.vec3),  # (Nt,) EXTRA: its rest offset in the parent joint's frame
    rest_positions: wp.array(dtype=wp.vec3),  # (Nt,) ROOT: the target node's rest world position
    src_rest_positions: wp.array(dtype=wp.vec3),  # (Nt,) ROOT: the source node's rest world position
    root_scale: float,  # target hip height over the source's
    src_world_q: wp.array2d(dtype=wp.quat),  # scratch (L, Ns)
    src_world_p: wp.array2d(dtype=wp.vec3),  # scratch (L, Ns)
    src_world_s: wp.array2d(dtype=float),  # scratch (L, Ns)
    tgt_world_q: wp.array2d(dtype=wp.quat),  # scratch (L, Nt)
    tgt_world_p: wp.array2d(dtype=wp.vec3),  # scratch (L, Nt)
    tgt_world_s: wp.array2d(dtype=float),  # scratch (L, Nt)
    start: int,
    rotations: wp.array2d(dtype=wp.quat),  # out (Nt, L) target local rotations, node-major: each a track's keys
    translations: wp.array2d(dtype=wp.vec3),  # out (Nt, L) target local translations
):
    """One thread per frame: the source's FK, then the target's nodes parents-first, each
    rotated as warpskin.retargeting's docstring says and placed from its parent. Nodes
    left out of the orders are neither read nor written."""
    frame = wp.tid() + start
    for i in range(src_order.shape[0]):
        k = src_order[i]
        p = src_parents[k]
        q = src_rotations[frame, k]  # unit keys (warpskin.clips.Track): their products stay unit to float32 rounding
        t = src_translations[frame, k]
        s = src_scales[frame, k]
        if p >= 0:
            qp = src_world_q[frame, p]
            t = src_world_p[frame, p] + src_world_s[frame, p] * rotate_point(qp, t)
            q = qp * q
            s = src_world_s[frame, p] * s
        src_world_q[frame, k] = q
        src_world_p[frame, k] = t
        src_world_s[frame, k] = s
    g = to_target
    for i in range(tgt_order.shape[0]):
        k = tgt_order[i]
        p = tgt_parents[k]
        qp = wp.quat_identity()
        pp = wp.vec3(0.0)
        sp = float(1.0)
        if p >= 0:
            qp = tgt_world_q[frame, p]
            pp = tgt_world_p[frame, p]
            sp = tgt_world_s[frame, p]
        mode = modes[k]
        world = qp * rest_rotations[k]
        if mode == FROM_SOURCE:
            world = g * src_world_q[frame, sources[k]] * fixed[k]
        elif mode == BETWEEN:
            lo = g * src_world_q[frame, sources[k]] * from_rest[sources[k]]
            hi = g * src_world_q[frame, upper_sources[k]] * from_rest[upper_sources[k]]
            if wp.dot(lo, hi) < 0.0:
                hi = wp.quat(-hi[0], -hi[1], -hi[2], -hi[3])  # (no unary minus on quat in warp-lang 1.5.1)
            f = fractions[k]
            share = wp.normalize(lo * (1.0 - f) + hi * f)  # nlerp: a chain's steps are small
            world = share * fixed[k]
        world = wp.normalize(world)
        local = rest_rotations[k]
        if mode != KEEP_REST:
            local = wp.normalize(conjugate(qp) * world)
        t = rest_translations[k]
        move = moves[k]
        if move != REST_OFFSET:
            sk = move_sources[k]
            wanted = wp.vec3(0.0)
            if move == ROOT_DISPLACEMENT:
                wanted = rest_positions[k] + root_scale * rotate_point(
                    g, src_world_p[frame, sk] - src_rest_positions[k]
                )
            else:  # where the parent carries its rest offset, plus the source's own displacement
                sp_k = move_parents[k]
                carried = src_world_p[frame, sp_k] + src_world_s[frame, sp_k] * rotate_point(
                    src_world_q[frame, sp_k], move_offsets[k]
                )
                wanted = pp + sp * rotate_point(qp, t) + root_scale * rotate_point(g, src_world_p[frame, sk] - carried)
            t = rotate_point(conjugate(qp), wanted - pp) / sp
        rotations[k, frame] = local
        translations[k, frame] = t
        tgt_world_q[frame, k] = world
        tgt_world_p[frame, k] = pp + sp * rotate_point(qp, t)
        tgt_world_s[frame, k] = sp * rest_scales[k]
