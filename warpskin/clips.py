"""Keyframe animation clips as glTF stores them: per-node tracks of translation,
rotation, scale (and morph target weights), each with its own keyframe times and
LINEAR, STEP or CUBICSPLINE interpolation (glTF 2.0, "Animations" and Appendix C).

Sampling is host NumPy, vectorized over the requested times per track: a clip has
a few hundred tracks at most, while the per-frame work over joints and vertices
runs in the kernels.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .rig import LocalPose, Rig


@dataclass(frozen=True)
class Track:
    """One channel of a clip.

    path : "translation", "rotation", "scale" or "weights"
    times : (k,) float64 strictly increasing keyframe times (seconds)
    values : (k, c) float64, or (k, 3, c) for CUBICSPLINE (in-tangent, value, out-tangent)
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

    def sample(self, t: np.ndarray) -> np.ndarray:
        """(T, c) values at times t (T,); times outside the keyframes clamp to the ends.
        LINEAR rotations SLERP along the shortest arc; CUBICSPLINE rotations are normalized."""
        key_t, interp = self.times, self.interpolation
        values = self.values[:, 1] if interp == "CUBICSPLINE" else self.values
        if key_t.size == 1:
            out = np.repeat(values[:1], t.size, axis=0)
            return _unit(out) if self.path == "rotation" else out
        tc = np.clip(t, key_t[0], key_t[-1])
        if interp == "STEP":
            return values[np.searchsorted(key_t, tc, side="right") - 1].copy()
        seg = np.clip(np.searchsorted(key_t, tc, side="right") - 1, 0, key_t.size - 2)
        dt = key_t[seg + 1] - key_t[seg]
        s = ((tc - key_t[seg]) / dt)[:, None]
        v0, v1 = values[seg], values[seg + 1]
        if interp == "LINEAR":
            return slerp(v0, v1, s[:, 0]) if self.path == "rotation" else v0 * (1 - s) + v1 * s
        # cubic Hermite with the tangents scaled by the segment's length (spec, Appendix C)
        m0 = self.values[seg, 2] * dt[:, None]
        m1 = self.values[seg + 1, 0] * dt[:, None]
        s2, s3 = s * s, s * s * s
        out = (2 * s3 - 3 * s2 + 1) * v0 + (s3 - 2 * s2 + s) * m0 + (-2 * s3 + 3 * s2) * v1 + (s3 - s2) * m1
        return _unit(out) if self.path == "rotation" else out


def _unit(q: np.ndarray) -> np.ndarray:
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def slerp(q0: np.ndarray, q1: np.ndarray, s: np.ndarray) -> np.ndarray:
    """(T, 4) shortest-arc SLERP between rows of q0 and q1 (xyzw) at fractions s (T,)."""
    a, b = _unit(q0), _unit(q1)
    b = np.where((np.sum(a * b, axis=-1) < 0)[:, None], -b, b)
    omega = 2.0 * np.arctan2(np.linalg.norm(b - a, axis=-1), np.linalg.norm(b + a, axis=-1))
    small = omega < 1e-6
    sin_omega = np.where(small, 1.0, np.sin(omega))
    wa = np.where(small, 1.0 - s, np.sin((1.0 - s) * omega) / sin_omega)
    wb = np.where(small, s, np.sin(s * omega) / sin_omega)
    return _unit(wa[:, None] * a + wb[:, None] * b)


class KeyframeClip:
    """A named animation: tracks over rig nodes (and morph weights).

    start, end : first and last keyframe time over all tracks (seconds);
    duration : end - start.
    """

    def __init__(self, name: str, tracks: list):
        self.name = name
        self.tracks = list(tracks)
        if self.tracks:
            self.start = float(min(tr.times[0] for tr in self.tracks))
            self.end = float(max(tr.times[-1] for tr in self.tracks))
        else:
            self.start = self.end = 0.0

    @property
    def duration(self) -> float:
        return self.end - self.start

    def __repr__(self):
        return f"KeyframeClip({self.name!r}, {len(self.tracks)} tracks, {self.start:g}..{self.end:g} s)"

    def local_pose(self, rig: Rig, times) -> LocalPose:
        """Every rig node's local transform at ``times`` (T,) seconds (the file's clock):
        animated channels from their tracks, the rest from the rig's rest transforms."""
        t = np.asarray(times, dtype=np.float64).reshape(-1)
        pose = rig.rest_pose(t.size)
        fields = {"translation": pose.translations, "rotation": pose.rotations, "scale": pose.scales}
        for track in self.tracks:
            if track.path in fields and track.node >= 0:
                fields[track.path][:, track.node] = track.sample(t)
        return pose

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
