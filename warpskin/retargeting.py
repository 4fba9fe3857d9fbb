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
displacement in the target's axes, scaled by the ratio of the hip heights. Local
rotations follow from the parents' world rotations; the result is an ordinary
KeyframeClip over the character's rig.

    clip = ws.retarget(ws.load_motion("walk.bvh"), c)     # names matched automatically
    frames = ws.animate(c, animation=clip, method="dqs")
"""
from __future__ import annotations

import functools
import re
import warnings
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from .clips import KeyframeClip, Track
from .rotations import quaternion_conjugate, quaternion_multiply, rotate_vectors

SIDES = ("left", "right")
#: Joint names a side's limb roles go by (after prefixes, the side and separators are stripped).
LIMB_SYNONYMS = {
    "upperarm": ("upperarm", "arm", "shldr", "uparm"),
    "forearm": ("forearm", "lowerarm", "elbow", "lowarm", "forearmroll"),
    "hand": ("hand", "wrist"),
    "collar": ("collar", "clavicle"),
    "thigh": ("upleg", "upperleg", "thigh", "hip"),
    "shin": ("leg", "lowerleg", "shin", "knee", "calf", "lowleg"),
    "foot": ("foot", "ankle"),
    "toe": ("toebase", "toe", "toes"),
}
CENTRE_SYNONYMS = {"hips": ("hips", "hip", "pelvis"), "head": ("head",)}
#: Chains matched by order along the body, from the hips up.
CHAIN_SYNONYMS = {"spine": ("spine", "chest", "abdomen", "abdomen2", "torso", "upperchest", "back"), "neck": ("neck",)}
PREFIX = re.compile(r"^(?:.*[:|])?(?:bip0*1[ _]?)?", re.IGNORECASE)


def split_name(name: str):
    """(side or None, base) of a joint name: prefixes (``mixamorig:``, ``Armature|``,
    ``Bip01 ``) and separators dropped, lowercase; the side from ``Left``/``Right``,
    ``L``/``R`` prefixes (``L_Arm``, ``lShldr``, ``L UpperArm``) or suffixes (``.L``,
    ``_l``)."""
    bare = PREFIX.sub("", name.strip())
    side = None
    for word, s in (("left", "left"), ("right", "right")):
        if bare.lower().startswith(word):
            side, bare = s, bare[len(word):]
            break
        if bare.lower().endswith(word):
            side, bare = s, bare[: -len(word)]
            break
    if side is None:
        m = re.match(r"^([LRlr])(?:[ ._-]+|(?=[A-Z]))(.+)$", bare) or re.match(r"^(.+?)[ ._-]+([LRlr])$", bare)
        if m:
            letter, rest = (m.group(1), m.group(2)) if len(m.group(1)) == 1 else (m.group(2), m.group(1))
            side, bare = ("left" if letter.lower() == "l" else "right"), rest
    return side, re.sub(r"[^a-z0-9]", "", bare.lower())


def _without_common_prefix(names: list) -> list:
    """Names less a prefix they all share up to a separator (Fox's ``b_``, ``DEF-``)."""
    if len(names) < 2:
        return list(names)
    common = names[0]
    for n in names[1:]:
        while not n.startswith(common):
            common = common[:-1]
    cut = max(common.rfind(c) for c in "_:|-. ") + 1
    return [n[cut:] for n in names] if cut > 0 else list(names)


@dataclass(frozen=True)
class Skeleton3:
    """What matching and alignment need of a skeleton: names, parents, rest world positions (J, 3)."""

    names: list
    parents: np.ndarray
    positions: np.ndarray


def roles(skeleton: Skeleton3) -> dict:
    """role -> joint: "hips", "head", (side, limb role), ("spine", i) / ("neck", i) up the
    body, and (side, base name) for every other joint."""
    return dict(_roles(tuple(skeleton.names), tuple(int(p) for p in skeleton.parents)))


@functools.lru_cache(maxsize=64)
def _roles(names: tuple, parents: tuple) -> tuple:
    """roles() of a skeleton by its names and parents, once per skeleton (as (key, joint) pairs)."""
    skeleton = Skeleton3(list(names), np.asarray(parents, dtype=np.int64), np.zeros((len(names), 3)))
    J = len(skeleton.names)
    names = _without_common_prefix(skeleton.names)
    depth = np.zeros(J, dtype=np.int64)
    for j in range(J):
        p = skeleton.parents[j]
        depth[j] = depth[p] + 1 if p >= 0 else 0
    parsed = [split_name(n) for n in names]
    found, chains = {}, {"spine": [], "neck": []}

    def claim(key, j):
        """The shallowest joint takes a role; another one keeps its own name as its key."""
        if key in found and depth[found[key]] <= depth[j]:
            j, key = j, (parsed[j][0], parsed[j][1])
        elif key in found:
            loser = found[key]
            found[key] = j
            j, key = loser, (parsed[loser][0], parsed[loser][1])
        if key not in found:
            found[key] = j

    for j, (side, base) in enumerate(parsed):
        stem = re.sub(r"\d+$", "", base)
        if side is None:
            role = next((r for r, names in CENTRE_SYNONYMS.items() if base in names), None)
            chain = next((c for c, names in CHAIN_SYNONYMS.items() if stem in names or base in names), None)
            if role:
                claim(role, j)
            elif chain:
                chains[chain].append(j)
            else:
                claim((None, base), j)
            continue
        limb = next((r for r, names in LIMB_SYNONYMS.items() if base in names or stem in names), None)
        if base == "shoulder" or stem == "shoulder":
            limb = "shoulder"  # the collar, or the upper arm where the side has no other (resolved below)
        claim((side, limb or base), j)
    for side in SIDES:  # "Shoulder": the collar beside an Arm/UpperArm, else the upper arm itself
        if (side, "shoulder") in found:
            j = found.pop((side, "shoulder"))
            claim((side, "collar") if (side, "upperarm") in found else (side, "upperarm"), j)
    for chain, joints in chains.items():
        for i, j in enumerate(sorted(joints, key=lambda j: (depth[j], j))):
            found[(chain, i)] = j
    return tuple(found.items())


def match_joints(source: Skeleton3, target: Skeleton3, mapping=None) -> dict:
    """target joint -> source joint. ``mapping`` (target name or joint index -> source
    name) wins; then roles (:func:`roles`), chains matched by order along the body
    (ends to ends, the rest spread evenly; target joints between matched ones are left
    to share the chain's rotation)."""
    matched = {}
    if mapping:
        for key, value in mapping.items():
            t = _joint_index(target, key, "mapping key (a target joint)")
            matched[t] = _joint_index(source, value, "mapping value (a source joint)")
    src, tgt = roles(source), roles(target)
    for key, t in tgt.items():
        if t in matched or isinstance(key, tuple) and key[0] in CHAIN_SYNONYMS:
            continue
        if key in src:
            matched[t] = src[key]
    for chain in CHAIN_SYNONYMS:
        s_chain = [src[(chain, i)] for i in range(len(src)) if (chain, i) in src]
        t_chain = [tgt[(chain, i)] for i in range(len(tgt)) if (chain, i) in tgt]
        if not s_chain or not t_chain:
            continue
        if len(t_chain) <= len(s_chain):  # every target joint takes the source joint at its place along the chain
            picks = np.round(np.linspace(0, len(s_chain) - 1, len(t_chain))).astype(int) if len(t_chain) > 1 else [0]
            pairs = zip(t_chain, (s_chain[i] for i in picks))
        else:  # every source joint lands on one target joint; the others share the rotation between them
            picks = np.round(np.linspace(0, len(t_chain) - 1, len(s_chain))).astype(int) if len(s_chain) > 1 else [0]
            pairs = zip((t_chain[i] for i in picks), s_chain)
        for t, s in pairs:
            matched.setdefault(t, s)
    used = {}
    for t, s in sorted(matched.items(), key=lambda ts: ts[0]):
        if s in used and mapping is None:
            continue  # one source joint drives one target joint, unless the user said otherwise
        used[s] = t
    return {t: s for s, t in used.items()} if mapping is None else matched


def _joint_index(skeleton: Skeleton3, key, what: str) -> int:
    if isinstance(key, (int, np.integer)) and not isinstance(key, bool):
        if not 0 <= key < len(skeleton.names):
            raise ValueError(f"{what} {key} is out of range 0..{len(skeleton.names) - 1}")
        return int(key)
    if key in skeleton.names:
        return skeleton.names.index(key)
    if isinstance(key, str) and re.fullmatch(r"(?:bone )?\d+", key):
        return _joint_index(skeleton, int(key.split()[-1]), what)
    raise ValueError(f"{what} {key!r} is not a joint name; the joints are {skeleton.names}")


# ---------------------------------------------------------------- alignment
@dataclass(frozen=True)
class Alignment:
    """How the source's frame maps onto the target's.

    rotation : (3, 3) G, the source's axes onto the target's
    root_scale : the target's hip height over the source's (root displacements scale by it)
    up_source, up_target, forward_source, forward_target : (3,) unit axes detected
    """

    rotation: np.ndarray
    root_scale: float
    up_source: np.ndarray
    up_target: np.ndarray
    forward_source: np.ndarray
    forward_target: np.ndarray


def _axis(v: np.ndarray) -> np.ndarray:
    """The signed principal axis nearest to v."""
    k = int(np.argmax(np.abs(v)))
    out = np.zeros(3)
    out[k] = np.sign(v[k]) or 1.0
    return out


def detect_axes(skeleton: Skeleton3, role_of: dict):
    """(up, forward) unit principal axes of a rest skeleton: up from the feet (or hips)
    to the head, forward = (left - right) x up from the thighs or upper arms."""
    P = skeleton.positions

    def at(*keys):
        js = [role_of[k] for k in keys if k in role_of]
        return P[js].mean(axis=0) if js else None

    top = at("head") if "head" in role_of else at(("neck", 0), ("spine", 0))
    bottom = at(("left", "foot"), ("right", "foot"))
    bottom = at("hips") if bottom is None else bottom
    if top is None or bottom is None or np.linalg.norm(top - bottom) < 1e-12:
        extent = P.max(0) - P.min(0)
        up = np.eye(3)[int(np.argmax(extent))]
    else:
        up = _axis(top - bottom)
    left, right = at(("left", "thigh")), at(("right", "thigh"))
    if left is None or right is None:
        left, right = at(("left", "upperarm")), at(("right", "upperarm"))
    forward = None
    if left is not None and right is not None:
        across = (left - right) - up * ((left - right) @ up)
        if np.linalg.norm(across) > 1e-12:
            forward = _axis(np.cross(across, up))
    if forward is None:
        forward = np.eye(3)[2] if abs(up[2]) < 0.5 else np.eye(3)[1]
    return up, forward


def leg_height(skeleton: Skeleton3, role_of: dict, up: np.ndarray) -> float:
    """The hips' height above the feet along ``up`` at rest (the skeleton's height when it has no such joints)."""
    P = skeleton.positions
    feet = [role_of[k] for k in (("left", "foot"), ("right", "foot")) if k in role_of]
    if "hips" in role_of and feet:
        h = float((P[role_of["hips"]] - P[feet].mean(0)) @ up)
        if h > 0:
            return h
    return float(np.ptp(P @ up)) or 1.0


#: (unit, metres per unit, the hip heights of an adult in that unit) for guessing a capture's unit.
UNITS = (("metres", 1.0, 0.4, 1.4), ("inches", 0.0254, 15.0, 55.0), ("centimetres", 0.01, 55.0, 140.0),
         ("millimetres", 0.001, 400.0, 1400.0))


def describe(motion) -> dict:
    """What ``warpskin info`` says of a motion's rest skeleton: its up and forward axes
    (as "+Y", "-Z", ...), its hip height and the unit that height suggests (a human's
    hips stand 0.4-1.4 m high; None when no unit fits)."""
    skeleton = Skeleton3(motion.joint_names, motion.parents, motion.rest_transforms()[:, :3, 3])
    found = roles(skeleton)
    up, forward = detect_axes(skeleton, found)
    height = leg_height(skeleton, found, up)
    unit = next(((name, scale) for name, scale, lo, hi in UNITS if lo <= height <= hi), (None, None))

    def axis(v):
        k = int(np.argmax(np.abs(v)))
        return ("+" if v[k] > 0 else "-") + "XYZ"[k]

    return {"up": axis(up), "forward": axis(forward), "hip_height": height, "unit": unit[0], "metres_per_unit": unit[1],
            "roles": found}


def align(source: Skeleton3, target: Skeleton3) -> Alignment:
    """The :class:`Alignment` of two rest skeletons (their roles found by name)."""
    rs, rt = roles(source), roles(target)
    up_s, fwd_s = detect_axes(source, rs)
    up_t, fwd_t = detect_axes(target, rt)
    basis_s = np.column_stack([fwd_s, up_s, np.cross(fwd_s, up_s)])
    basis_t = np.column_stack([fwd_t, up_t, np.cross(fwd_t, up_t)])
    G = basis_t @ basis_s.T
    return Alignment(G, leg_height(target, rt, up_t) / leg_height(source, rs, up_s), up_s, up_t, fwd_s, fwd_t)


def _best_rotation(from_dirs: np.ndarray, to_dirs: np.ndarray) -> np.ndarray:
    """(3, 3) rotation taking unit directions (m, 3) onto others: the shortest arc for one, Kabsch for several."""
    if len(from_dirs) == 1:
        a, b = from_dirs[0], to_dirs[0]
        axis = np.cross(a, b)
        s, c = np.linalg.norm(axis), float(a @ b)
        if s < 1e-12:
            if c > 0:
                return np.eye(3)
            perp = np.cross(a, np.eye(3)[int(np.argmin(np.abs(a)))])  # a half turn about any axis across a
            return Rotation.from_rotvec(np.pi * perp / np.linalg.norm(perp)).as_matrix()
        return Rotation.from_rotvec(axis / s * np.arctan2(s, c)).as_matrix()
    H = from_dirs.T @ to_dirs
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(Vt.T @ U.T)) or 1.0
    return Vt.T @ np.diag([1.0, 1.0, d]) @ U.T


def _unit(v):
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.where(n > 0, n, 1.0)


def retarget(motion, character, *, mapping=None, times=None, warn: bool = True) -> KeyframeClip:
    """A KeyframeClip over ``character``'s rig that plays ``motion`` (a warpskin.motion.Motion).

    mapping : {target joint name or bone index: source joint name} overriding the
        automatic match (module docstring); unmatched target joints keep their rest
        rotation, and a warning lists the joints left unmatched on each side
    times : (L,) source times to sample (default: the motion's own frame times); the
        clip keys the target at these times
    """
    rig = character.rig
    target = Skeleton3(character.joint_names, character.skeleton.parents, character.rig.world_matrices(rig.rest_pose())[0][rig.bone_nodes, :3, 3])
    src_rest = motion.rest_transforms()
    source = Skeleton3(motion.joint_names, motion.parents, src_rest[:, :3, 3])
    matched = match_joints(source, target, mapping)
    if not matched:
        raise ValueError(f"{character.name}: no joint of the motion {motion.name!r} matches a joint of the character by name; "
                         f"pass mapping={{target joint: source joint}} (the motion's joints: {source.names[:12]}...)")
    if warn:
        missing_t = [target.names[k] for k in range(len(target.names)) if k not in matched]
        missing_s = [source.names[j] for j in range(len(source.names)) if j not in set(matched.values())]
        if missing_t or missing_s:
            warnings.warn(f"retarget {motion.name!r} -> {character.name}: {len(matched)} joints matched; unmatched on the "
                          f"character ({len(missing_t)}): {_listed(missing_t)}; unmatched in the motion ({len(missing_s)}): "
                          f"{_listed(missing_s)}", stacklevel=2)
    al = align(source, target)
    t = motion.frame_times() if times is None else np.asarray(times, dtype=np.float64).reshape(-1)
    return _retargeted_clip(motion, character, matched, al, t, target, source)


def _retargeted_clip(motion, character, matched: dict, al: Alignment, t: np.ndarray, target: Skeleton3, source: Skeleton3) -> KeyframeClip:
    """The clip of :func:`retarget` (module docstring): the per-node constants on the host,
    then kernels/retarget.py's retarget_frames, one thread per frame."""
    import warp as wp

    from . import device as dev
    from warpskin.kernels import retarget as kr

    rig, parents = character.rig, np.asarray(character.skeleton.parents)
    src_rig = motion.rig
    L, N = t.size, rig.num_nodes
    g = Rotation.from_matrix(al.rotation).as_quat()
    rest_q, rest_p, rest_s = (a[:, 0] for a in src_rig.world_rotations(src_rig.rest_pose()))  # (Ns, ...) source nodes at rest
    tq0, tp0, _ = (a[:, 0] for a in rig.world_rotations(rig.rest_pose()))  # (N, ...) target nodes at rest
    from_rest = quaternion_multiply(quaternion_conjugate(rest_q), quaternion_conjugate(g))
    align_q = _alignments(parents, matched, target, source, al.rotation)
    node_of = motion.joints  # source joint -> source rig node

    modes = np.zeros(N, dtype=np.int32)
    sources, upper, fractions = np.zeros(N, dtype=np.int32), np.zeros(N, dtype=np.int32), np.zeros(N)
    fixed = np.tile([0.0, 0.0, 0.0, 1.0], (N, 1))
    for b, s in matched.items():
        k = rig.bone_nodes[b]
        modes[k], sources[k] = kr.FROM_SOURCE, node_of[s]
        fixed[k] = quaternion_multiply(from_rest[node_of[s]], quaternion_multiply(align_q[b], tq0[k]))
    for b, (lo, hi, f) in _between_matched(parents, matched).items():  # a share of the chain's rotation
        k = rig.bone_nodes[b]
        modes[k], sources[k], upper[k], fractions[k] = kr.BETWEEN, node_of[matched[lo]], node_of[matched[hi]], f
        fixed[k] = quaternion_multiply(align_q[lo], tq0[k])

    # the root moves by the source's displacement, and so does any matched joint the source
    # translates relative to its parent (Fox's hip under its root), each scaled to the target
    src_pose = motion.local_pose(t, dtype=np.float32)  # straight to the kernel
    moves, move_sources, move_parents = np.zeros(N, dtype=np.int32), np.zeros(N, dtype=np.int32), np.zeros(N, dtype=np.int32)
    move_offsets, rest_positions, src_rest_positions = np.zeros((N, 3)), np.zeros((N, 3)), np.zeros((N, 3))
    root_bone = _root_bone(parents, matched, roles(target))
    root = rig.bone_nodes[root_bone]
    moves[root], move_sources[root] = kr.ROOT_DISPLACEMENT, node_of[matched[root_bone]]
    rest_positions[root], src_rest_positions[root] = tp0[root], rest_p[node_of[matched[root_bone]]]
    size = max(float(np.ptp(source.positions, axis=0).max()), 1e-12)
    shifted = _translated_nodes(motion, 1e-6 * size)
    for b, s in matched.items():
        node = node_of[s]
        if b != root_bone and motion.parents[s] >= 0 and node in shifted:
            pnode = node_of[motion.parents[s]]
            k = rig.bone_nodes[b]
            moves[k], move_sources[k], move_parents[k] = kr.EXTRA_DISPLACEMENT, node, pnode
            move_offsets[k] = rotate_vectors(quaternion_conjugate(rest_q[pnode]), rest_p[node] - rest_p[pnode]) / rest_s[pnode]

    device = dev.get_device("cpu")  # initializes Warp quietly
    Ns = src_rig.num_nodes

    def arr(a, dtype):
        return dev.to_warp(np.ascontiguousarray(a), dtype, device=device)

    rest_local_q = rig.rest_rotations / np.linalg.norm(rig.rest_rotations, axis=-1, keepdims=True)
    out_q, out_t = wp.empty((L, N), dtype=wp.quat, device=device), wp.empty((L, N), dtype=wp.vec3, device=device)
    def wrap(a, dtype):  # the sampled pose is float32 and finite (its tracks were checked on load): no copy
        return wp.array(np.ascontiguousarray(a, dtype=np.float32), dtype=dtype, device=device, copy=False)

    inputs = [wrap(src_pose.rotations, wp.quat), wrap(src_pose.translations, wp.vec3), wrap(src_pose.scales.mean(axis=-1), wp.float32), arr(src_rig.parents, wp.int32), arr(src_rig.order, wp.int32),
              wp.quat(*g.astype(np.float32)), arr(from_rest, wp.quat), arr(rig.parents, wp.int32), arr(rig.order, wp.int32),
              arr(modes, wp.int32), arr(sources, wp.int32), arr(upper, wp.int32), arr(fractions, wp.float32), arr(fixed, wp.quat),
              arr(rest_local_q, wp.quat), arr(rig.rest_translations, wp.vec3), arr(rig.rest_scales.mean(axis=-1), wp.float32),
              arr(moves, wp.int32), arr(move_sources, wp.int32), arr(move_parents, wp.int32), arr(move_offsets, wp.vec3),
              arr(rest_positions, wp.vec3), arr(src_rest_positions, wp.vec3), float(al.root_scale)]
    scratch = [wp.empty((L, Ns), dtype=wp.quat, device=device), wp.empty((L, Ns), dtype=wp.vec3, device=device),
               wp.empty((L, Ns), dtype=float, device=device), wp.empty((L, N), dtype=wp.quat, device=device),
               wp.empty((L, N), dtype=wp.vec3, device=device), wp.empty((L, N), dtype=float, device=device)]
    dev.launch(kr.retarget_frames, L, inputs + scratch, [out_q, out_t], device=device, min_items=64)
    rotations, translations = out_q.numpy(), out_t.numpy()  # (L, N, 4), (L, N, 3) float32, the clip's keys as the kernel wrote them
    tracks = []
    for k in range(N):
        turns, shifts = modes[k] != kr.KEEP_REST, moves[k] != kr.REST_OFFSET
        tracks.append(Track("rotation", t if turns else t[:1], rotations[:, k] if turns else rest_local_q[k][None], "LINEAR", node=k))
        tracks.append(Track("translation", t if shifts else t[:1], translations[:, k] if shifts else rig.rest_translations[k][None],
                            "LINEAR", node=k))
        tracks.append(Track("scale", t[:1], rig.rest_scales[k][None], "LINEAR", node=k))
    return KeyframeClip(f"{motion.name} on {character.name}", tracks)


def _listed(names: list, most: int = 10) -> str:
    if not names:
        return "none"
    return ", ".join(names[:most]) + (f" and {len(names) - most} more" if len(names) > most else "")


def _translated_nodes(motion, tolerance: float) -> set:
    """The source rig's nodes whose local translation the clip moves away from their rest
    by more than ``tolerance`` (read from its tracks, without sampling)."""
    rest = motion.rig.rest_translations
    if isinstance(motion.clip, KeyframeClip):
        return {tr.node for tr in motion.clip.tracks if tr.path == "translation" and tr.node >= 0
                and np.abs(tr.values.reshape(-1, tr.values.shape[-1])[..., :3] - rest[tr.node]).max() > tolerance}
    return set(np.flatnonzero(motion.rig.parents < 0).tolist())  # a course animation moves its roots only


def _alignments(parents, matched: dict, target: Skeleton3, source: Skeleton3, G: np.ndarray) -> dict:
    """bone -> (4,) xyzw A: the rotation turning its rest direction(s) to its matched children
    onto the source's (in the target's axes); a leaf takes its nearest matched ancestor's."""
    children = _matched_children(parents, matched)
    align_q = {}
    for b, s in matched.items():
        kids = children.get(b, [])
        align_q[b] = None
        if kids:
            d_t = _unit(np.stack([target.positions[c] - target.positions[b] for c in kids]))
            d_s = _unit(np.stack([(source.positions[matched[c]] - source.positions[s]) @ G.T for c in kids]))
            ok = (np.linalg.norm(d_t, axis=1) > 0) & (np.linalg.norm(d_s, axis=1) > 0)
            if ok.sum() == 1:  # the shortest arc, as a quaternion directly: (a x b, 1 + a.b), normalized
                a, c = d_t[ok][0], d_s[ok][0]
                q = np.append(np.cross(a, c), 1.0 + a @ c)
                align_q[b] = q / np.linalg.norm(q) if np.linalg.norm(q) > 1e-9 else Rotation.from_matrix(_best_rotation(d_t[ok], d_s[ok])).as_quat()
            elif ok.any():
                align_q[b] = Rotation.from_matrix(_best_rotation(d_t[ok], d_s[ok])).as_quat()
    for b in _parents_first(parents):
        if b in align_q and align_q[b] is None:
            p = parents[b]
            while p >= 0 and align_q.get(p) is None:
                p = parents[p]
            align_q[b] = align_q[p] if p >= 0 else np.array([0.0, 0.0, 0.0, 1.0])
    return align_q


def _parents_first(parents) -> list:
    from .skeleton import _topological_order

    return [int(b) for b in _topological_order(np.asarray(parents), "skeleton")]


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


