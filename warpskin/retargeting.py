"""Retargeting a motion onto a character: joints matched by name, the two skeletons'
frames aligned (up axis, facing, scale), and every matched bone turned to point where
the source's bone points, with its twist.

With R_s(t) a source joint's world rotation, R_s0 its rest rotation, G the rotation
that carries the source's axes onto the target's, and A the rotation that turns the
target bone's rest direction(s) onto the source bone's (the shortest arc for one child
bone; the best fit over several, as at the hips), the target joint's world rotation is

    R_t(t) = [G R_s(t) R_s0^-1 G^-1] A R_t0.

A target joint between matched joints (an extra spine joint, a collar the source
lacks) takes its share of the chain's rotation; other unmatched joints keep their
rest rotation relative to their parent. The root (hips) moves by the source's
displacement in the target's axes, scaled by the ratio of the hip heights, measured
from where the source stands (a BVH file's rest often floats the feet below hips at
the origin: its clip's floor is found first, :func:`_floor_shift`). Local
rotations follow from the parents' world rotations; the result is an ordinary
KeyframeClip over the character's rig.

    clip = ws.retarget(ws.load_motion("walk.bvh"), c)     # names matched automatically
    frames = ws.animate(c, animation=clip, method="dqs")
"""

from __future__ import annotations

import warnings

import numpy as np
from scipy.spatial.transform import Rotation

from .alignment import Alignment, align, best_rotation, unit_vectors
from .clips import KeyframeClip, Track
from .joint_matching import Skeleton3, match_joints, roles
from .rig import LocalPose
from .rotations import quaternion_conjugate, quaternion_multiply, rotate_vectors


def retarget(motion, character, *, mapping=None, times=None, warn: bool = True) -> KeyframeClip:
    """A KeyframeClip over ``character``'s rig that plays ``motion`` (a warpskin.motion.Motion).

    mapping : {target joint name or bone index: source joint name} overriding the
        automatic match (module docstring); unmatched target joints keep their rest
        rotation, and a warning lists the joints left unmatched on each side
    times : (L,) source times to sample (default: the motion's own frame times); the
        clip keys the target at these times
    """
    rig = character.rig
    target = Skeleton3(
        character.joint_names,
        character.skeleton.parents,
        rig.bind_positions,  # the rest pose is the bind pose
    )
    src_rest = motion.rest_transforms()
    source = Skeleton3(motion.joint_names, motion.parents, src_rest[:, :3, 3])
    matched = match_joints(source, target, mapping)
    if not matched:
        raise ValueError(
            f"{character.name}: no joint of the motion {motion.name!r} matches a joint of the character by name; "
            f"pass mapping={{target joint: source joint}} (the motion's joints: {source.names[:12]}...)"
        )
    if warn:
        missing_t = [target.names[k] for k in range(len(target.names)) if k not in matched]
        missing_s = [source.names[j] for j in range(len(source.names)) if j not in set(matched.values())]
        if missing_t or missing_s:
            warnings.warn(
                f"retarget {motion.name!r} -> {character.name}: {len(matched)} joints matched; unmatched on the "
                f"character ({len(missing_t)}): {_listed(missing_t)}; unmatched in the motion ({len(missing_s)}): "
                f"{_listed(missing_s)}",
                stacklevel=2,
            )
    al = align(source, target)
    t = motion.frame_times() if times is None else np.asarray(times, dtype=np.float64).reshape(-1)
    return _retargeted_clip(motion, character, matched, al, t, target, source)


def _retargeted_clip(
    motion, character, matched: dict, al: Alignment, t: np.ndarray, target: Skeleton3, source: Skeleton3
) -> KeyframeClip:
    """The clip of :func:`retarget` (module docstring): the per-node constants on the host,
    then kernels/retarget.py's retarget_frames, one thread per frame."""
    import warp as wp

    from warpskin.kernels import retarget as kr

    from . import device as dev

    rig, parents = character.rig, np.asarray(character.skeleton.parents)
    src_rig = motion.rig
    L, N = t.size, rig.num_nodes
    g = Rotation.from_matrix(al.rotation).as_quat()
    rest_q, rest_p, rest_s = (
        a[:, 0] for a in src_rig.world_rotations(src_rig.rest_pose())
    )  # (Ns, ...) source nodes at rest
    tq0, tp0, _ = (a[:, 0] for a in rig.world_rotations(rig.rest_pose()))  # (N, ...) target nodes at rest
    from_rest = quaternion_multiply(quaternion_conjugate(rest_q), quaternion_conjugate(g))
    align_q = _alignments(parents, matched, target, source, al.rotation)
    node_of = motion.joints  # source joint -> source rig node

    modes = np.zeros(N, dtype=np.int32)
    sources, upper, fractions = np.zeros(N, dtype=np.int32), np.zeros(N, dtype=np.int32), np.zeros(N)
    fixed = np.tile([0.0, 0.0, 0.0, 1.0], (N, 1))
    bones = np.fromiter(matched, dtype=np.int64, count=len(matched))
    k, s = rig.bone_nodes[bones], node_of[[matched[b] for b in bones]]
    modes[k], sources[k] = kr.FROM_SOURCE, s
    aligns = np.array([align_q[b] for b in bones]).reshape(-1, 4)
    fixed[k] = quaternion_multiply(from_rest[s], quaternion_multiply(aligns, tq0[k]))
    between = _between_matched(parents, matched)  # a share of the chain's rotation
    if between:
        ends = np.array([(b, lo, hi) for b, (lo, hi, _) in between.items()])
        k = rig.bone_nodes[ends[:, 0]]
        modes[k], fractions[k] = kr.BETWEEN, [f for _, _, f in between.values()]
        sources[k], upper[k] = node_of[[matched[b] for b in ends[:, 1]]], node_of[[matched[b] for b in ends[:, 2]]]
        fixed[k] = quaternion_multiply(np.array([align_q[b] for b in ends[:, 1]]), tq0[k])

    # the root moves by the source's displacement, and so does any matched joint the source
    # translates relative to its parent (Fox's hip under its root), each scaled to the target
    src_pose = motion.local_pose(t, dtype=np.float32)  # straight to the kernel
    moves, move_sources, move_parents = (
        np.zeros(N, dtype=np.int32),
        np.zeros(N, dtype=np.int32),
        np.zeros(N, dtype=np.int32),
    )
    move_offsets, rest_positions, src_rest_positions = np.zeros((N, 3)), np.zeros((N, 3)), np.zeros((N, 3))
    root_bone = _root_bone(parents, matched, roles(target))
    root = rig.bone_nodes[root_bone]
    moves[root], move_sources[root] = kr.ROOT_DISPLACEMENT, node_of[matched[root_bone]]
    rest_positions[root], src_rest_positions[root] = tp0[root], rest_p[node_of[matched[root_bone]]]
    src_rest_positions[root] += _floor_shift(motion, src_pose, source, al)
    size = max(float(np.ptp(source.positions, axis=0).max()), 1e-12)
    shifted = _translated_nodes(motion, 1e-6 * size)
    for b, s in matched.items():
        node = node_of[s]
        if b != root_bone and motion.parents[s] >= 0 and node in shifted:
            pnode = node_of[motion.parents[s]]
            k = rig.bone_nodes[b]
            moves[k], move_sources[k], move_parents[k] = kr.EXTRA_DISPLACEMENT, node, pnode
            move_offsets[k] = (
                rotate_vectors(quaternion_conjugate(rest_q[pnode]), rest_p[node] - rest_p[pnode]) / rest_s[pnode]
            )

    tgt_order, src_order = _nodes_to_compute(rig, src_rig, modes, moves, sources, upper, move_sources, move_parents)
    device = dev.get_device("cpu")  # initializes Warp quietly
    Ns = src_rig.num_nodes

    def arr(a, dtype):
        return dev.to_warp(np.ascontiguousarray(a), dtype, device=device)

    rest_local_q = rig.rest_rotations / np.linalg.norm(rig.rest_rotations, axis=-1, keepdims=True)
    out_q, out_t = wp.empty((N, L), dtype=wp.quat, device=device), wp.empty((N, L), dtype=wp.vec3, device=device)

    def wrap(a, dtype):  # the sampled pose is float32 and finite (its tracks were checked on load): no copy
        return wp.array(np.ascontiguousarray(a, dtype=np.float32), dtype=dtype, device=device, copy=False)

    inputs = [
        wrap(src_pose.rotations, wp.quat),
        wrap(src_pose.translations, wp.vec3),
        # a BVH file's keyed pose has no scale
        wrap(np.ones((L, Ns)) if src_pose is motion.keyed_pose else src_pose.scales.mean(axis=-1), wp.float32),
        arr(src_rig.parents, wp.int32),
        arr(src_order, wp.int32),
        wp.quat(*g.astype(np.float32)),
        arr(from_rest, wp.quat),
        arr(rig.parents, wp.int32),
        arr(tgt_order, wp.int32),
        arr(modes, wp.int32),
        arr(sources, wp.int32),
        arr(upper, wp.int32),
        arr(fractions, wp.float32),
        arr(fixed, wp.quat),
        arr(rest_local_q, wp.quat),
        arr(rig.rest_translations, wp.vec3),
        arr(rig.rest_scales.mean(axis=-1), wp.float32),
        arr(moves, wp.int32),
        arr(move_sources, wp.int32),
        arr(move_parents, wp.int32),
        arr(move_offsets, wp.vec3),
        arr(rest_positions, wp.vec3),
        arr(src_rest_positions, wp.vec3),
        float(al.root_scale),
    ]
    scratch = [
        wp.empty((L, Ns), dtype=wp.quat, device=device),
        wp.empty((L, Ns), dtype=wp.vec3, device=device),
        wp.empty((L, Ns), dtype=float, device=device),
        wp.empty((L, N), dtype=wp.quat, device=device),
        wp.empty((L, N), dtype=wp.vec3, device=device),
        wp.empty((L, N), dtype=float, device=device),
    ]
    dev.launch(kr.retarget_frames, L, inputs + scratch, [out_q, out_t], device=device, min_items=64)
    # (N, L, 4), (N, L, 3) float32: the kernel's keys, node-major so each track's are contiguous
    rotations, translations = out_q.numpy(), out_t.numpy()
    tracks = []
    for k in range(N):
        turns, shifts = modes[k] != kr.KEEP_REST, moves[k] != kr.REST_OFFSET
        tracks.append(
            Track("rotation", t if turns else t[:1], rotations[k] if turns else rest_local_q[k][None], "LINEAR", node=k)
        )
        tracks.append(
            Track(
                "translation",
                t if shifts else t[:1],
                translations[k] if shifts else rig.rest_translations[k][None],
                "LINEAR",
                node=k,
            )
        )
        tracks.append(Track("scale", t[:1], rig.rest_scales[k][None], "LINEAR", node=k))
    return KeyframeClip(f"{motion.name} on {character.name}", tracks)


#: A source whose clip stands more than this many hip heights above or below its rest pose has a
#: rest pose off its clip's floor (see _floor_shift).
OFF_FLOOR_HIP_HEIGHTS = 0.5
#: _floor_shift samples the clip's lowest joint at this many times at most.
FLOOR_SAMPLES = 200


def _floor_shift(motion, pose: LocalPose, source: Skeleton3, al: Alignment) -> np.ndarray:
    """(3,) how far the source's clip stands from its rest pose, along its up axis, where
    that is more than OFF_FLOOR_HIP_HEIGHTS of its hip height (else zero). A BVH file's
    OFFSETs often put the hips at the origin and the feet below it, while its motion keys
    the hips at their height above the floor: measured from the rest hips, the root's
    displacement would lift the character by a hip height. The clip's floor is its
    lowest joint over the clip (``pose``, the source's sampled pose, at FLOOR_SAMPLES of
    its frames); the rest's, its lowest rest joint."""
    from .motion import node_positions

    up = np.asarray(al.up_source, dtype=np.float64)
    heights = source.positions @ up
    hips = roles(source).get("hips")
    hip_height = (heights[hips] if hips is not None else heights.max()) - heights.min()
    L = pose.num_frames
    picked = np.unique(np.linspace(0, L - 1, min(L, FLOOR_SAMPLES)).round().astype(int))
    sampled = LocalPose(
        *(np.asarray(a[picked], dtype=np.float64) for a in (pose.translations, pose.rotations, pose.scales))
    )
    shift = float((node_positions(motion.rig, sampled, motion.joints) @ up).min() - heights.min())
    return shift * up if abs(shift) > OFF_FLOOR_HIP_HEIGHTS * max(hip_height, 1e-12) else np.zeros(3)


def _nodes_to_compute(rig, src_rig, modes, moves, sources, upper, move_sources, move_parents):
    """(nt,), (ns,) int32 parents-first orders of the target nodes the kernel must pose (those
    that turn or move, and their ancestors) and the source nodes their FK reads (and theirs).
    The others keep constant tracks, so a finger the source lacks costs nothing per frame."""
    from warpskin.kernels import retarget as kr

    moving = (modes != kr.KEEP_REST) | (moves != kr.REST_OFFSET)
    read = np.zeros(src_rig.num_nodes, dtype=bool)
    read[sources[moving & (modes != kr.KEEP_REST)]] = True
    read[upper[modes == kr.BETWEEN]] = True
    read[move_sources[moves != kr.REST_OFFSET]] = True
    read[move_parents[moves == kr.EXTRA_DISPLACEMENT]] = True

    def with_ancestors(wanted, parents, order):
        for k in order[::-1]:  # children first: each marks its parent
            if wanted[k] and parents[k] >= 0:
                wanted[parents[k]] = True
        return np.asarray([k for k in order if wanted[k]], dtype=np.int32)

    return (
        with_ancestors(moving.copy(), rig.parents, rig.order),
        with_ancestors(read, src_rig.parents, src_rig.order),
    )


def _listed(names: list, most: int = 10) -> str:
    if not names:
        return "none"
    return ", ".join(names[:most]) + (f" and {len(names) - most} more" if len(names) > most else "")


def _translated_nodes(motion, tolerance: float) -> set:
    """The source rig's nodes whose local translation the clip moves away from their rest
    by more than ``tolerance`` (read from its tracks, without sampling)."""
    rest = motion.rig.rest_translations
    return {
        tr.node
        for tr in motion.clip.tracks
        if tr.path == "translation"
        and tr.node >= 0
        and np.abs(tr.values.reshape(-1, tr.values.shape[-1])[..., :3] - rest[tr.node]).max() > tolerance
    }


def _alignments(parents, matched: dict, target: Skeleton3, source: Skeleton3, G: np.ndarray) -> dict:
    """bone -> (4,) xyzw A: the rotation turning its rest direction(s) to its matched children
    onto the source's (in the target's axes); a leaf takes its nearest matched ancestor's."""
    children = _matched_children(parents, matched)
    pairs = [(b, c) for b in matched for c in children.get(b, [])]
    align_q = {b: None for b in matched}
    if pairs:  # every (bone, child) direction at once, then each bone's own
        bones = np.array([b for b, _ in pairs])
        kids = np.array([c for _, c in pairs])
        d_t = unit_vectors(target.positions[kids] - target.positions[bones])
        src = np.array([matched[b] for b in bones]), np.array([matched[c] for c in kids])
        d_s = unit_vectors((source.positions[src[1]] - source.positions[src[0]]) @ G.T)
        ok = (np.abs(d_t).sum(axis=1) > 0) & (np.abs(d_s).sum(axis=1) > 0)
        # one child: the shortest arc as a quaternion directly, (a x b, 1 + a.b) normalized
        arcs = np.concatenate([np.cross(d_t, d_s), 1.0 + np.sum(d_t * d_s, axis=1, keepdims=True)], axis=1)
        lengths = np.linalg.norm(arcs, axis=1)
        for b in matched:
            rows = np.flatnonzero((bones == b) & ok)
            if rows.size == 1 and lengths[rows[0]] > 1e-9:
                align_q[b] = arcs[rows[0]] / lengths[rows[0]]
            elif rows.size:
                align_q[b] = Rotation.from_matrix(best_rotation(d_t[rows], d_s[rows])).as_quat()
    for b in _parents_first(parents):
        if b in align_q and align_q[b] is None:
            p = parents[b]
            while p >= 0 and align_q.get(p) is None:
                p = parents[p]
            align_q[b] = align_q[p] if p >= 0 else np.array([0.0, 0.0, 0.0, 1.0])
    return align_q


def _parents_first(parents) -> list:
    from .skeleton import topological_order

    return [int(b) for b in topological_order(np.asarray(parents), "skeleton")]


def _matched_children(parents, matched: dict) -> dict:
    """bone -> the nearest matched bones below it, one per child subtree."""
    parents = np.asarray(parents)
    kids = {}
    for b in matched:
        a = parents[b]
        while a >= 0 and a not in matched:
            a = parents[a]
        if a >= 0:
            kids.setdefault(int(a), []).append(b)
    return kids


def _between_matched(parents, matched: dict) -> dict:
    """unmatched bone -> (matched ancestor, matched descendant, fraction along the chain)
    for bones on a single path between two matched bones."""
    parents = np.asarray(parents)
    out = {}
    for d in matched:
        chain, a = [], parents[d]
        while a >= 0 and a not in matched:
            chain.append(int(a))
            a = parents[a]
        if a < 0 or not chain:
            continue
        n = len(chain) + 1
        for i, b in enumerate(reversed(chain)):
            out.setdefault(b, (int(a), int(d), (i + 1) / n))
    return out


def _root_bone(parents, matched: dict, target_roles: dict) -> int:
    hips = target_roles.get("hips")
    if hips is not None and hips in matched:
        return hips
    depth = {}
    for b in matched:
        d, a = 0, parents[b]
        while a >= 0:
            d, a = d + 1, parents[a]
        depth[b] = d
    return min(matched, key=lambda b: (depth[b], b))
