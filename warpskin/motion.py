"""Motions: a source skeleton with one clip, from a BVH file or from any animation of a
glTF file or a course folder, to look at (joint positions) or to retarget onto a
character (warpskin.retargeting).

    m = ws.load_motion("walk.bvh")                    # or ws.load_motion("Soldier.glb", animation="Run")
    m.joint_names, m.parents, m.fps, m.num_frames, m.duration
    m.joint_positions()                               # (L, J, 3) world joint positions, the file's units and axes
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .animation import DEFAULT_FPS
from .clips import KeyframeClip, Track
from .rig import LocalPose, Rig


class Motion:
    """J joints over a clip.

    rig : Rig the clip plays on (for a BVH file its nodes are the joints)
    clip : KeyframeClip over the rig's nodes
    joints : (J,) int64 the rig node of each joint
    joint_names : J names; parents : (J,) int64 parent joint, -1 for a root
    fps : the frames per second the clip was captured or keyed at
    keyed_pose : the float32 LocalPose at frame_times() where the file keys every frame
        (a BVH file's table), which local_pose returns instead of sampling the clip
    """

    def __init__(
        self,
        rig: Rig,
        clip,
        joints,
        joint_names,
        parents,
        fps: float,
        *,
        name: str = "motion",
        keyed_pose: LocalPose | None = None,
    ):
        self.rig, self.clip = rig, clip
        self.keyed_pose = keyed_pose  # float32 local pose at frame_times(), when the file keys every frame (BVH)
        self.joints = np.asarray(joints, dtype=np.int64)
        self.joint_names = list(joint_names)
        self.parents = np.asarray(parents, dtype=np.int64)
        self.fps = float(fps)
        self.name = name

    def __repr__(self):
        return f"Motion({self.name!r}, {len(self.joint_names)} joints, {self.num_frames} frames at {self.fps:g} fps)"

    @property
    def start(self) -> float:
        return self.clip.start

    @property
    def duration(self) -> float:
        return self.clip.duration

    @property
    def num_frames(self) -> int:
        return int(round(self.duration * self.fps)) + 1

    def frame_times(self) -> np.ndarray:
        """(L,) the clip's own frame times (at ``fps``, from its start; a BVH file's keyframes exactly)."""
        return self.start + np.arange(self.num_frames) * (1.0 / self.fps)

    def local_pose(self, times, dtype=np.float64) -> LocalPose:
        """Every rig node's local transform at ``times`` (T,) seconds (``dtype`` as for
        KeyframeClip.local_pose)."""
        t = np.asarray(times, dtype=np.float64).reshape(-1)
        keyed = self.keyed_pose
        if (
            keyed is not None
            and np.dtype(dtype) == np.float32
            and t.size == keyed.num_frames
            and np.array_equal(t, self.frame_times())
        ):
            return keyed
        return self.clip.local_pose(self.rig, t, dtype)

    def world_transforms(self, times=None) -> np.ndarray:
        """(L, J, 4, 4) float64 world transform of every joint at ``times`` (None: frame_times())."""
        t = self.frame_times() if times is None else np.asarray(times, dtype=np.float64).reshape(-1)
        return self.rig.world_matrices(self.local_pose(t))[:, self.joints]

    def rest_transforms(self) -> np.ndarray:
        """(J, 4, 4) float64 world transform of every joint at the rest pose (a BVH file's
        OFFSETs with no rotation; a glTF rig's bind pose)."""
        return self.rig.world_matrices(self.rig.rest_pose())[0, self.joints]

    def joint_positions(self, times=None) -> np.ndarray:
        """(L, J, 3) float64 world joint positions at ``times`` (None: frame_times())."""
        t = self.frame_times() if times is None else np.asarray(times, dtype=np.float64).reshape(-1)
        return node_positions(self.rig, self.local_pose(t), self.joints)


def load_motion(path, *, animation=None, fps: float | None = None) -> Motion:
    """A Motion from a .bvh file, or from one animation (a name or index; None: the
    first) of a glTF file or a course folder. ``fps``: the rate to sample it at (default:
    a BVH file's own frame time; a glTF clip's keyframe spacing; a folder's 30)."""
    path = Path(path)
    if path.suffix.lower() == ".bvh":
        if animation is not None:
            raise ValueError(f"{path}: a BVH file holds one motion; animation={animation!r} names none")
        return motion_from_bvh(path)
    from .character import load_character

    return motion_from_character(load_character(path), animation=animation, fps=fps)


def motion_from_bvh(path) -> Motion:
    """The Motion of a BVH file: a rig whose nodes are its joints (rest translations the
    OFFSETs), a LINEAR keyframe clip of every joint's rotation and translation."""
    from .bvh import read_bvh

    data = read_bvh(path)
    J = len(data.names)
    rotations, translations = data.local_transforms()
    rest_world = np.repeat(np.eye(4)[None], J, axis=0)
    for j in range(J):  # no rest rotations: a world position is the sum of the OFFSETs above
        rest_world[j, :3, 3] = data.offsets[j] + (rest_world[data.parents[j], :3, 3] if data.parents[j] >= 0 else 0.0)
    rig = Rig(
        data.parents,
        data.offsets,
        np.tile([0.0, 0.0, 0.0, 1.0], (J, 1)),
        np.ones((J, 3)),
        np.arange(J),
        np.linalg.inv(rest_world)[:, :3],
        node_names=data.names,
        source=str(path),
    )
    times = np.arange(max(data.num_frames, 1)) * (1.0 / (1.0 / data.frame_time))  # as Motion.frame_times gives them
    if data.num_frames == 0:
        raise ValueError(f"{path}: the MOTION table has no frames")
    tracks = [Track("rotation", times, rotations[:, j], "LINEAR", node=j) for j in range(J)]
    tracks += [
        Track("translation", times, translations[:, j], "LINEAR", node=j)
        for j in range(J)
        if any(c.endswith("position") for c in data.channels[j])
    ]
    clip = KeyframeClip(Path(path).stem, tracks)
    keyed = LocalPose(
        translations.astype(np.float32),
        rotations.astype(np.float32),
        np.ones((data.num_frames, J, 3), dtype=np.float32),
    )
    return Motion(
        rig, clip, np.arange(J), data.names, data.parents, 1.0 / data.frame_time, name=Path(path).stem, keyed_pose=keyed
    )


def motion_from_character(character, *, animation=None, fps: float | None = None) -> Motion:
    """The Motion of one of a character's animations (its bones are the joints)."""
    clip = character.clip(animation)
    rig = character.rig
    if fps is None:
        fps = keyframe_rate(clip)
    return Motion(
        rig,
        clip,
        rig.bone_nodes,
        character.joint_names,
        character.skeleton.parents,
        fps,
        name=getattr(clip, "name", character.name),
    )


def keyframe_rate(clip: KeyframeClip) -> float:
    """Frames per second of a clip's keyframes (the median spacing of its densest track), 30 without any."""
    gaps = [np.median(np.diff(tr.times)) for tr in clip.tracks if tr.times.size > 1]
    gap = min(gaps, default=0.0)
    return 1.0 / gap if gap > 0 else DEFAULT_FPS


def joint_positions(character, *, animation=None, times=None, fps: float = DEFAULT_FPS) -> np.ndarray:
    """(L, K, 3) float64 world joint positions of a character's bones over an animation
    (a name, an index or a clip; None: the first), in the order of ``character.joint_names``;
    ``times`` None plays it at ``fps``."""
    from .playback import frame_times

    clip = character.clip(animation)
    t = frame_times(clip, fps=fps) if times is None else np.asarray(times, dtype=np.float64).reshape(-1)
    pose = clip.local_pose(character.rig, t)
    return node_positions(character.rig, pose, character.rig.bone_nodes)


def node_positions(rig: Rig, pose: LocalPose, nodes) -> np.ndarray:
    """(L, len(nodes), 3) float64 world positions of rig nodes in a pose: FK in quaternions
    where every node scales uniformly (exact there, and faster), else in 4x4 matrices."""
    if np.ptp(pose.scales, axis=-1).max(initial=0.0) <= 1e-12:
        return rig.world_rotations(pose)[1][nodes].transpose(1, 0, 2)
    return rig.world_matrices(pose)[:, nodes][..., :3, 3]


def save_bvh(path, character, animation=None, *, fps: float | None = None) -> Path:
    """Write one of a character's animations (a name, an index or a clip, as ws.retarget
    makes) as a BVH file whose joints are its bones, sampled at ``fps`` (default: the
    clip's keyframe rate). OFFSETs are the bones' rest (bind) positions relative to their
    parents, in the character's own units and axes; each joint rotates by its world
    rotation relative to rest, expressed in its parent's, so that BVH's FK gives the bones'
    world positions back (a joint the clip translates gets position channels). The first
    frame is the clip's start, the frames span it evenly. BVH holds no scale: a clip that
    scales joints warns.
    Returns the path."""
    from .bvh_writer import write_bvh
    from .playback import frame_times
    from .rotations import quaternion_conjugate, quaternion_multiply, rotate_vectors

    path = Path(path)
    if path.suffix.lower() != ".bvh":
        raise ValueError(f"{path}: a BVH export ends in .bvh, found {path.suffix or 'no extension'!r}")
    if path.is_dir():
        raise ValueError(f"{path}: is a folder; name the BVH file to write")
    clip = character.clip(animation)
    if fps is None:
        fps = keyframe_rate(clip)
    t = frame_times(clip, fps=fps)
    rig = character.rig
    bones = rig.bone_nodes
    parents = np.asarray(character.skeleton.parents)
    q0, p0, s0 = (a[bones, 0] for a in rig.world_rotations(rig.rest_pose()))
    q, p, s = (a[bones] for a in rig.world_rotations(clip.local_pose(rig, t)))
    if np.abs(s / s0[:, None] - 1.0).max() > 1e-5:  # beyond float32 noise in a file's scale keys
        import warnings

        warnings.warn(
            f"{path}: the clip scales joints (up to {np.abs(s / s0[:, None] - 1).max():.3g} off), "
            "which BVH cannot hold; "
            "the file keeps their rotations and positions of the roots",
            stacklevel=2,
        )
    delta = quaternion_multiply(q, quaternion_conjugate(q0)[:, None])  # (K, L, 4) world rotation from rest
    local = delta.copy()
    has_parent = parents >= 0
    local[has_parent] = quaternion_multiply(quaternion_conjugate(delta[parents[has_parent]]), delta[has_parent])
    offsets = p0 - np.where(has_parent[:, None], p0[np.maximum(parents, 0)], 0.0)
    # a joint's BVH translation is in its parent's frame, which turns by the parent's delta
    translations = p.copy()
    translations[has_parent] = rotate_vectors(
        quaternion_conjugate(delta[parents[has_parent]]), p[has_parent] - p[parents[has_parent]]
    )
    size = max(float(np.ptp(p0, axis=0).max()), 1e-12)
    positioned = np.abs(translations - offsets[:, None]).max(axis=(1, 2)) > 1e-6 * size  # joints the clip translates
    names = [name.replace(" ", "_") for name in character.joint_names]
    frame_time = (t[-1] - t[0]) / (t.size - 1) if t.size > 1 else 1.0 / fps  # the frames span the clip exactly
    return write_bvh(
        path,
        names,
        parents,
        offsets,
        local.transpose(1, 0, 2),
        translations.transpose(1, 0, 2),
        frame_time,
        positioned=positioned,
    )
