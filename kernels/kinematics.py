"""Forward kinematics and animation sampling kernels."""
import warp as wp

from .quaternion import rotate_point, slerp_shortest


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
    """One thread per frame walks the bones parents-first: x -> R_k x + t_k."""
    frame = wp.tid()
    for j in range(order.shape[0]):
        k = order[j]
        p = parents[k]
        head = heads[k]
        q = wp.normalize(relative[frame, k])
        t = head - rotate_point(q, head) + root_offsets[frame]
        if p >= 0:
            parent_q = rotations[frame, p]
            q = wp.normalize(parent_q * q)
            # the head follows the parent: R_k h + t_k = R_p h + t_p
            t = rotate_point(parent_q, head) + translations[frame, p] - rotate_point(q, head)
        rotations[frame, k] = q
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
