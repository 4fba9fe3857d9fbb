"""Forward kinematics and animation sampling kernels."""

import warp as wp

from .quaternion import slerp_shortest


@wp.func
def compose_bone(parent_q: wp.quat, parent_t: wp.vec3, increment: wp.quat, relative: wp.quat, head: wp.vec3):
    """A bone's global transform x -> R_k x + t_k from its parent's (a root's parent: the
    identity placed at the root offset): R_k = increment R_p L_k, and the head follows the
    parent, R_k h + t_k = R_p h + t_p. The one composition of the quaternion FK kernels
    (compose_forward_kinematics here; the pose fitter's, whose increment is exp(w_k))."""
    q = increment * (parent_q * relative)
    return q, wp.quat_rotate(parent_q, head) + parent_t - wp.quat_rotate(q, head)


@wp.kernel
def compose_forward_kinematics(
    relative: wp.array2d(dtype=wp.quat),  # (L, K) rotation of each bone about its head, relative to its parent
    root_offsets: wp.array(dtype=wp.vec3),  # (L,) translation added to every root
    heads: wp.array(dtype=wp.vec3),  # (K,) rest heads
    parents: wp.array(dtype=wp.int32),  # (K,) parent id, -1 for roots
    order: wp.array(dtype=wp.int32),  # (K,) bones in topological order (parents first)
    rotations: wp.array2d(dtype=wp.quat),  # out (L, K) global rotations
    translations: wp.array2d(dtype=wp.vec3),  # out (L, K) global translations
):
    """One thread per frame walks the bones parents-first (:func:`compose_bone`). The
    global rotations keep the signs their products give (a relative rotation with w < 0
    stays on its side), which DQS without the hemisphere check shows; the rig's matrix FK
    (compose_skinning_matrices) has no sign to keep."""
    frame = wp.tid()
    for j in range(order.shape[0]):
        k = order[j]
        p = parents[k]
        parent_q = wp.quat_identity()
        parent_t = root_offsets[frame]
        if p >= 0:
            parent_q = rotations[frame, p]
            parent_t = translations[frame, p]
        q, t = compose_bone(parent_q, parent_t, wp.quat_identity(), wp.normalize(relative[frame, k]), heads[k])
        rotations[frame, k] = wp.normalize(q)
        translations[frame, k] = t


@wp.kernel
def sample_animation(
    key_rotations: wp.array2d(dtype=wp.quat),  # (L, K) unit reference rotations
    key_positions: wp.array(dtype=wp.vec3),  # (L,) reference root positions
    times: wp.array(dtype=float),  # (T,) sample times
    duration: float,  # time of the last reference frame
    rotations: wp.array2d(dtype=wp.quat),  # out (T, K)
    positions: wp.array(dtype=wp.vec3),  # out (T,)
):
    """One thread per (time, bone): SLERP rotations, lerp the root position."""
    i, k = wp.tid()
    last = key_rotations.shape[0] - 1
    u = float(0.0)
    if duration > 0.0:
        u = wp.clamp(times[i] / duration, 0.0, 1.0) * float(last)
    seg = wp.min(int(wp.floor(u)), wp.max(last - 1, 0))
    s = u - float(seg)
    nxt = wp.min(seg + 1, last)
    rotations[i, k] = slerp_shortest(key_rotations[seg, k], key_rotations[nxt, k], s)
    if k == 0:
        positions[i] = key_positions[seg] * (1.0 - s) + key_positions[nxt] * s


@wp.kernel
def compose_skinning_matrices(
    local_translations: wp.array2d(dtype=wp.vec3),  # (L, N) each node's local transform x -> T + R (S * x) ...
    local_rotations: wp.array2d(dtype=wp.quat),  # (L, N) ... its rotation R (xyzw) ...
    local_scales: wp.array2d(dtype=wp.vec3),  # (L, N) ... and its scale S
    parents: wp.array(dtype=wp.int32),  # (N,) parent node, -1 for roots
    order: wp.array(dtype=wp.int32),  # (N,) nodes parents first
    bone_nodes: wp.array(dtype=wp.int32),  # (B,) the node that moves each skinning bone
    inverse_bind_linear: wp.array(dtype=wp.mat33),  # (B,) inverse bind matrix, linear part
    inverse_bind_offset: wp.array(dtype=wp.vec3),  # (B,) and translation
    world_linear: wp.array2d(dtype=wp.mat33),  # out (L, N) global transform of each node
    world_offset: wp.array2d(dtype=wp.vec3),  # out (L, N)
    start: int,
    skin_linear: wp.array2d(dtype=wp.mat33),  # out (L, B) skinning matrix world(node_b) * IBM_b
    skin_offset: wp.array2d(dtype=wp.vec3),  # out (L, B)
):
    """One thread per frame walks the nodes parents-first: world_k = world_p(k) local_k,
    then skin_b = world_(node b) IBM_b as a 3x4 affine map (docs/design.md,
    "One skeleton model"); course skeletons and glTF rigs alike. world_* are
    outputs too, written before the skinning matrices that read them."""
    frame = wp.tid() + start
    for j in range(order.shape[0]):
        k = order[j]
        s = local_scales[frame, k]
        r = wp.quat_to_matrix(wp.normalize(local_rotations[frame, k]))
        # R diag(s): scale the columns
        linear = wp.mat33(
            r[0, 0] * s[0],
            r[0, 1] * s[1],
            r[0, 2] * s[2],
            r[1, 0] * s[0],
            r[1, 1] * s[1],
            r[1, 2] * s[2],
            r[2, 0] * s[0],
            r[2, 1] * s[1],
            r[2, 2] * s[2],
        )
        offset = local_translations[frame, k]
        p = parents[k]
        if p >= 0:
            parent_linear = world_linear[frame, p]
            offset = parent_linear * offset + world_offset[frame, p]
            linear = parent_linear * linear
        world_linear[frame, k] = linear
        world_offset[frame, k] = offset
    for b in range(bone_nodes.shape[0]):
        node = bone_nodes[b]
        linear = world_linear[frame, node]
        skin_linear[frame, b] = linear * inverse_bind_linear[b]
        skin_offset[frame, b] = linear * inverse_bind_offset[b] + world_offset[frame, node]
