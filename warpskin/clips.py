"""Keyframe animation clips as glTF stores them: per-node tracks of translation,
rotation, scale (and morph target weights), each with its own keyframe times and
LINEAR, STEP or CUBICSPLINE interpolation (glTF 2.0, "Animations" and Appendix C).

Sampling is host NumPy, vectorized over the requested times and over the tracks
that share keyframe times: a clip has a few hundred tracks at most, while the
per-frame work over joints and vertices runs in the kernels.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from .rig import LocalPose, Rig

#: Relative difference below which two scales count as equal (KeyframeClip.scales_constant),
#: far under the rigid tolerance of a bone's scale part (warpskin.pose.RIGID_TOLERANCE).
SCALE_TOLERANCE = 2e-6


@dataclass(frozen=True)
class Track:
    """One channel of a clip.

    path : "translation", "rotation", "scale" or "weights"
    times : (k,) float64 strictly increasing keyframe times (seconds)
    values : (k, c) float64 (float32 where a kernel made them: ws.retarget), or (k, 3, c)
        for CUBICSPLINE (in-tangent, value, out-tangent)
    interpolation : "LINEAR", "STEP" or "CUBICSPLINE"
    node : rig node it moves (-1 for "weights")
    targets : (c,) int64 global morph target ids, for "weights"
    """

    path: str
    times: np.ndarray
    values: np.ndarray
    interpolation: str
    node: int = -1
    targets: np.ndarray | None = None

    def __post_init__(self):
        if self.path == "rotation":  # unit keys, once: sampling at the keys themselves then copies nothing
            values = np.asarray(self.values)
            values = values if values.dtype in (np.float32, np.float64) else values.astype(np.float64)
            keys = values[:, 1] if self.interpolation == "CUBICSPLINE" else values
            lengths = np.sqrt(np.square(keys) @ np.ones(keys.shape[-1], keys.dtype))  # faster than einsum on float32
            if keys.size and np.abs(lengths - 1.0).max() > 1e-6:  # float32 keys stay as they are
                values = values.copy()
                (values[:, 1] if self.interpolation == "CUBICSPLINE" else values)[...] /= lengths[..., None]
            object.__setattr__(self, "values", values)

    def sample(self, t: np.ndarray) -> np.ndarray:
        """(T, c) values at times t (T,); times outside the keyframes clamp to the ends.
        LINEAR rotations SLERP along the shortest arc; CUBICSPLINE rotations are normalized."""
        values = self.values[:, :, None] if self.interpolation == "CUBICSPLINE" else self.values[:, None]
        return sample_keyframes(self.times, values, self.interpolation, self.path == "rotation", t)[:, 0]


def sample_keyframes(
    key_t: np.ndarray, values: np.ndarray, interpolation: str, rotation: bool, t: np.ndarray
) -> np.ndarray:
    """(T, G, c) values of G tracks that share keyframe times key_t (k,), at times t (T,).

    values : (k, G, c), or (k, 3, G, c) for CUBICSPLINE (in-tangent, value, out-tangent)
    rotation : the values are xyzw quaternions (LINEAR: shortest-arc SLERP; others
        normalized; at the keyframe times themselves the keys, which a Track keeps unit)
    The result may be ``values`` itself (at the keyframe times): copy before editing it.
    """
    points = values[:, 1] if interpolation == "CUBICSPLINE" else values
    if t.shape == key_t.shape and np.array_equal(t, key_t):  # at the keyframes themselves (a BVH at its own rate)
        return points  # a Track's rotation keys are unit already; the caller copies what it keeps
    if key_t.size == 1:
        out = np.repeat(points[:1], t.size, axis=0)
        return _unit(out) if rotation else out
    tc = np.clip(t, key_t[0], key_t[-1])
    if interpolation == "STEP":
        return points[np.searchsorted(key_t, tc, side="right") - 1].copy()
    seg = np.clip(np.searchsorted(key_t, tc, side="right") - 1, 0, key_t.size - 2)
    dt = key_t[seg + 1] - key_t[seg]
    s = ((tc - key_t[seg]) / dt)[:, None, None]
    if interpolation == "LINEAR" and rotation:
        return slerp_segments(points, seg, s[..., 0])
    v0, v1 = points[seg], points[seg + 1]
    if interpolation == "LINEAR":
        return v0 * (1 - s) + v1 * s
    # cubic Hermite with the tangents scaled by the segment's length (spec, Appendix C)
    m0 = values[seg, 2] * dt[:, None, None]
    m1 = values[seg + 1, 0] * dt[:, None, None]
    s2, s3 = s * s, s * s * s
    out = (2 * s3 - 3 * s2 + 1) * v0 + (s3 - 2 * s2 + s) * m0 + (-2 * s3 + 3 * s2) * v1 + (s3 - s2) * m1
    return _unit(out) if rotation else out


def _unit(q: np.ndarray) -> np.ndarray:
    return q / np.sqrt(np.einsum("...i,...i->...", q, q))[..., None]


def slerp_segments(keys: np.ndarray, seg: np.ndarray, s: np.ndarray) -> np.ndarray:
    """(T, G, 4) shortest-arc SLERP inside keyframe segments: keys (k, G, 4) xyzw,
    seg (T,) the segment of each time, s (T, 1) the fraction into it. Each segment's
    arc (endpoints on one hemisphere, angle, sine) is computed once for the keys,
    so the per-time work is two sines and a blend."""
    a = _unit(keys[:-1])
    b = _unit(keys[1:])
    b = np.where((np.sum(a * b, axis=-1) < 0)[..., None], -b, b)
    angle = 2.0 * np.arctan2(np.linalg.norm(b - a, axis=-1), np.linalg.norm(b + a, axis=-1))  # (k-1, G)
    small = angle < 1e-6
    sine = np.where(small, 1.0, np.sin(angle))
    omega, sin_omega, near = angle[seg], sine[seg], small[seg]
    wa = np.where(near, 1.0 - s, np.sin((1.0 - s) * omega) / sin_omega)
    wb = np.where(near, s, np.sin(s * omega) / sin_omega)
    return _unit(wa[..., None] * a[seg] + wb[..., None] * b[seg])


@dataclass(frozen=True)
class TrackGroup:
    """Node tracks of one path and interpolation that share keyframe times, sampled
    together: nodes (G,) int64, values (k, G, c) or (k, 3, G, c) for CUBICSPLINE."""

    path: str
    interpolation: str
    times: np.ndarray
    nodes: np.ndarray
    values: np.ndarray


def group_tracks(tracks) -> list:
    """The node tracks (translation, rotation, scale) grouped by path, interpolation
    and keyframe times (exporters such as Blender's and Mixamo's key every channel
    at the same times, so a clip of a few hundred tracks samples as a few groups)."""
    groups = {}
    for track in tracks:
        if track.path in ("translation", "rotation", "scale") and track.node >= 0:
            key = (track.path, track.interpolation, track.times.size, track.times.tobytes())
            groups.setdefault(key, []).append(track)
    # the group axis goes after the keyframe axis (and after CUBICSPLINE's tangent axis)
    return [
        TrackGroup(
            path,
            interp,
            members[0].times,
            np.array([m.node for m in members], dtype=np.int64),
            np.stack([m.values for m in members], axis=2 if interp == "CUBICSPLINE" else 1),
        )
        for (path, interp, _, _), members in groups.items()
    ]


class KeyframeClip:
    """A named animation: tracks over rig nodes (and morph weights). Every clip warpskin
    plays is one: a glTF animation, a BVH or retargeted motion, and a course folder's
    pose.dmat (:func:`animation_clip`).

    start, end : first and last keyframe time over all tracks (seconds), unless given;
    duration : end - start.
    animation : the course Animation this clip plays (:func:`animation_clip`), else None:
        context-aware deformation reads its rotations and root positions
    """

    def __init__(self, name: str, tracks: list, *, end: float | None = None, animation=None):
        self.name = name
        self.tracks = list(tracks)
        self.animation = animation
        if self.tracks:
            self.start = float(min(tr.times[0] for tr in self.tracks))
            self.end = float(max(tr.times[-1] for tr in self.tracks))
        else:
            self.start = self.end = 0.0
        if end is not None:
            self.end = max(self.start, float(end))

    @property
    def duration(self) -> float:
        return self.end - self.start

    def __repr__(self):
        return f"KeyframeClip({self.name!r}, {len(self.tracks)} tracks, {self.start:g}..{self.end:g} s)"

    def local_pose(self, rig: Rig, times, dtype=np.float64) -> LocalPose:
        """Every rig node's local transform at ``times`` (T,) seconds (the file's clock):
        animated channels from their tracks, the others from the rig's default transforms
        (a glTF file's node transforms, as the spec plays them); ``dtype`` float32 for
        the kernels."""
        t = np.asarray(times, dtype=np.float64).reshape(-1)
        defaults = {
            "translation": rig.default_translations,
            "rotation": rig.default_rotations,
            "scale": rig.default_scales,
        }
        fields = {path: np.empty((t.size,) + d.shape, dtype=dtype) for path, d in defaults.items()}
        for path, field in fields.items():  # the channels no track drives keep their default, written once
            free = np.ones(rig.num_nodes, dtype=bool)
            for group in self.track_groups:
                if group.path == path:
                    free[group.nodes] = False
            field[:, free] = defaults[path][free]
        for group in self.track_groups:
            n = group.nodes
            # nodes in one run (a BVH's every joint) take a slice: a plain copy, not a scatter
            where = (
                slice(int(n[0]), int(n[-1]) + 1) if n.size and np.array_equal(n, np.arange(n[0], n[0] + n.size)) else n
            )
            fields[group.path][:, where] = sample_keyframes(
                group.times, group.values, group.interpolation, group.path == "rotation", t
            )
        return LocalPose(fields["translation"], fields["rotation"], fields["scale"])

    def scales_constant(self, rig: Rig) -> bool:
        """Whether every node's scale is uniform and the same at every time of this clip
        (no scale track, or keys all equal to one uniform scale, to SCALE_TOLERANCE: the
        float32 keys of real files differ from 1 by a few ulps): then each bone's skinning
        matrix is c R(t) A_b with c and A_b fixed, so whether it scales
        (:attr:`warpskin.pose.BonePose.scaled`) is one answer for the whole clip."""
        if not _uniform(rig.default_scales):
            return False
        for track in self.tracks:
            if track.path != "scale":
                continue
            if track.interpolation == "CUBICSPLINE":
                return False
            keys = np.asarray(track.values, dtype=np.float64)
            spread = np.ptp(keys, axis=0).max(initial=0.0)
            if not _uniform(keys) or spread > SCALE_TOLERANCE * np.abs(keys).max(initial=1.0):
                return False
        return True

    @cached_property
    def track_groups(self) -> list:
        """The node tracks grouped for sampling (:func:`group_tracks`)."""
        return group_tracks(self.tracks)

    def morph_weights(self, times, defaults) -> np.ndarray:
        """(T, M) morph target weights at ``times``: animated where a track drives them,
        else the mesh's defaults (M,)."""
        t = np.asarray(times, dtype=np.float64).reshape(-1)
        d = np.asarray(defaults, dtype=np.float64)
        out = np.repeat(d[None], t.size, axis=0)
        for track in self.tracks:
            if track.path == "weights":
                out[:, track.targets] = track.sample(t)
        return out


def _uniform(scales: np.ndarray) -> bool:
    """Whether each (..., 3) scale is uniform (x = y = z to SCALE_TOLERANCE, relative)."""
    s = np.asarray(scales, dtype=np.float64)
    return bool(np.all(np.abs(s - s[..., :1]) <= SCALE_TOLERANCE * np.abs(s[..., :1])))


def animation_clip(animation, skeleton, rig: Rig, *, key_times=None, name: str | None = None) -> KeyframeClip:
    """A course animation (warpskin.animation.Animation, L frames of K bone rotations and
    root positions) as the keyframe clip it is on its rig (Rig.from_skeleton: node k is
    bone k, rest rotations the identity): bone k's rotation keys, LINEAR (SLERP on the
    shortest arc, as the course playback), and, where the root positions move the roots
    (warpskin.kinematics.root_offsets, "auto" over all frames), every root's translation
    keys, LINEAR; the clip ends at the animation's duration.

    key_times : (L,) the keys' times, default the animation's own (``animation.times``)
    name : the clip's name, default the animation's
    """
    from .kinematics import root_offsets

    L, K = animation.num_frames, animation.num_bones
    if rig.num_nodes != K:
        raise ValueError(f"{animation.name}: {K} bones, the rig has {rig.num_nodes} nodes")
    t = animation.times if key_times is None else np.asarray(key_times, dtype=np.float64).reshape(L)
    tracks = [Track("rotation", t, animation.rotations[:, k], "LINEAR", node=k) for k in range(K)]
    offsets = root_offsets(skeleton, animation.root_positions, L)
    if np.any(offsets):
        for root in np.flatnonzero(rig.parents < 0):
            tracks.append(Track("translation", t, rig.default_translations[root] + offsets, "LINEAR", node=int(root)))
    end = animation.duration if key_times is None else float(t[-1])
    return KeyframeClip(animation.name if name is None else name, tracks, end=end, animation=animation)
