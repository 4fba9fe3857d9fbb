"""A clip's pose in fit_pose's terms, and a fitted pose back as a clip of the rig.

:func:`warpskin.fit_pose` works on the bone forest (docs/math.md, section 2): each
bone's rotation about its own head relative to its parent, and where the first
root's head lands. A character's clips move its rig's nodes instead (glTF's local
translation, rotation and scale of every node). :func:`clip_pose` samples a clip into
fit_pose's terms, to start a fit from it; :func:`pose_clip` turns a fitted pose into a
KeyframeClip of the rig, which animate, render, export and batch play like any other.

The two meet in the skinning transforms M_k (bind space to posed space, one per
bone): a pose gives every M_k, and node k's world transform is M_k B_k with B_k its
bind transform (the inverse of the inverse bind matrix). Bones are rigid in fit_pose's
terms, so a clip whose bones scale, or translate away from their parent's joint, comes
back without that part.
"""

from __future__ import annotations

import numpy as np

from .clips import KeyframeClip, Track
from .rotations import matrix_to_quaternion, quaternion_conjugate, quaternion_multiply, quaternion_to_matrix


def clip_pose(character, animation=None, times=None) -> tuple[np.ndarray, np.ndarray]:
    """A clip's pose at ``times`` (T,) in fit_pose's terms: relative rotations (T, K, 4)
    xyzw (each bone about its own head, relative to its parent) and the first root's
    head position (T, 3), as PoseFit.rotations and PoseFit.root_position give them.
    ``animation``: a name, an index or a clip (None: the first); ``times`` None: the
    clip's frame_times."""
    from .playback import bone_pose, checked_times, frame_times

    clip = character.clip(animation)
    t = frame_times(clip) if times is None else checked_times(times)
    skeleton = character.skeleton
    pose = bone_pose(character, clip, t, device="cpu")  # the skinning transforms, split into rigid and scale parts
    q = pose.host_rotations  # (T, K, 4) each bone's rigid part, from float32
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    parents = skeleton.parents
    local = q.copy()
    has_parent = parents >= 0
    local[:, has_parent] = quaternion_multiply(quaternion_conjugate(q[:, parents[has_parent]]), q[:, has_parent])
    root = int(skeleton.roots[0])
    root_position = (
        np.einsum("tij,j->ti", pose.host_linear[:, root], skeleton.heads[root]) + pose.host_translations[:, root]
    )
    return local, root_position


def pose_clip(character, rotations, root_positions, times, *, base=None, name: str = "fitted") -> KeyframeClip:
    """A KeyframeClip of the character's rig playing a pose in fit_pose's terms.

    rotations : (T, K, 4) xyzw relative rotations (PoseFit.rotations of a sequence)
    root_positions : (T, 3) where the first root's head lands (PoseFit.root_position)
    times : (T,) increasing seconds, one key per frame (LINEAR between them)
    base : a clip (or its name) whose nodes that are not bones keep their transforms
        (None: the rig's default pose)
    """
    from .kinematics import forward_kinematics
    from .playback import checked_times

    t = checked_times(times)
    q = np.asarray(rotations, dtype=np.float64)
    K = character.skeleton.num_bones
    if q.shape != (t.size, K, 4):
        raise ValueError(f"rotations: expected ({t.size}, {K}, 4) for {t.size} times and {K} bones, found {q.shape}")
    if np.any(np.diff(t) <= 0):
        raise ValueError("times: expected increasing seconds")
    rig = character.rig
    R, shift = forward_kinematics(character.skeleton, q, root_positions, root_motion="root_head", device="cpu")
    skinning = np.zeros((t.size, K, 4, 4))
    skinning[..., :3, :3] = quaternion_to_matrix(R)
    skinning[..., :3, 3] = shift
    skinning[..., 3, 3] = 1.0
    bone_world = skinning @ np.linalg.inv(_inverse_binds(rig))  # W_k = M_k B_k
    pose = rig.default_pose(t.size) if base is None else character.clip(base).local_pose(rig, t)
    world = rig.world_matrices(pose)
    bone_of = np.full(rig.num_nodes, -1)
    bone_of[rig.bone_nodes] = np.arange(rig.num_bones)
    local = np.empty_like(world)
    for node in rig.order:  # parents first: a node's new world needs its parent's
        parent = rig.parents[node]
        if bone_of[node] >= 0:
            world[:, node] = bone_world[:, bone_of[node]]
        elif parent >= 0:
            world[:, node] = world[:, parent] @ _trs(pose, node)
        local[:, node] = world[:, node] if parent < 0 else np.linalg.solve(world[:, parent], world[:, node])
    scales = np.linalg.norm(local[..., :3, :3], axis=-2)  # (T, N, 3) column lengths
    node_rotations = matrix_to_quaternion(local[..., :3, :3] / scales[..., None, :])
    tracks = []
    for node in range(rig.num_nodes):
        tracks.append(Track("translation", t, local[:, node, :3, 3], "LINEAR", node=node))
        tracks.append(Track("rotation", t, node_rotations[:, node], "LINEAR", node=node))
        tracks.append(Track("scale", t, scales[:, node], "LINEAR", node=node))
    return KeyframeClip(name, tracks)


def _inverse_binds(rig) -> np.ndarray:
    """(K, 4, 4) each bone's inverse bind matrix as a 4x4 (IBM_k = B_k^-1)."""
    ibm = np.zeros((rig.num_bones, 4, 4))
    ibm[:, :3] = rig.inverse_bind
    ibm[:, 3, 3] = 1.0
    return ibm


def _trs(pose, node: int) -> np.ndarray:
    """(T, 4, 4) the local transform of ``node`` in a LocalPose."""
    from .rig import trs_matrices

    q = pose.rotations[:, node]
    return trs_matrices(pose.translations[:, node], q / np.linalg.norm(q, axis=-1, keepdims=True), pose.scales[:, node])
