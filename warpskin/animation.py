"""Animation playback: reference frames over a duration, sampled by SLERP."""

from __future__ import annotations

import numpy as np
import warp as wp

from warpskin.kernels import kinematics as kin

from . import device as dev
from .rotations import validate_quaternions

DEFAULT_FPS = 30.0


class Animation:
    """L reference frames of K relative bone rotations and a root position.

    rotations : (L, K, 4) float64 unit xyzw (normalized here, with a warning)
    root_positions : (L, 3) float64 (zeros when None)
    duration : time of the last frame; frame l sits at l * duration / (L - 1).
        Default (L - 1) / fps.
    """

    def __init__(
        self,
        rotations,
        root_positions=None,
        *,
        duration: float | None = None,
        fps: float = DEFAULT_FPS,
        name: str = "animation",
    ):
        self.name = name
        q = np.asarray(rotations, dtype=np.float64)
        if q.ndim != 3 or q.shape[2] != 4 or q.shape[0] < 1:
            raise ValueError(f"{name}: rotations must be (L, K, 4) with L >= 1, found {q.shape}")
        # read-only copies: their device copies are kept (_keys_on), so an edit in place
        # would go unseen; assigning new arrays is seen
        self.rotations = np.array(validate_quaternions(q, name=f"{name} rotations"))
        self.rotations.setflags(write=False)
        L = q.shape[0]
        if root_positions is None:
            root_positions = np.zeros((L, 3))
        r = np.asarray(root_positions, dtype=np.float64)
        if r.shape != (L, 3):
            raise ValueError(f"{name}: root_positions must be ({L}, 3) to match {L} rotation frames, found {r.shape}")
        if not np.all(np.isfinite(r)):
            raise ValueError(f"{name}: root_positions contain NaN or infinite values")
        self.root_positions = r.copy()
        self.root_positions.setflags(write=False)
        self._on_device = {}  # device -> (arrays' ids, keyframes on the device)
        if duration is None:
            if fps <= 0:
                raise ValueError(f"{name}: fps must be positive, found {fps}")
            duration = (L - 1) / fps
        if not np.isfinite(duration) or duration < 0 or (L > 1 and duration == 0):
            raise ValueError(f"{name}: duration must be positive (>= 0 for one frame), found {duration}")
        self.duration = float(duration)

    @property
    def num_frames(self) -> int:
        return int(self.rotations.shape[0])

    @property
    def start(self) -> float:
        """The first reference frame's time, 0: the clock a KeyframeClip has (warpskin.clips)."""
        return 0.0

    @property
    def end(self) -> float:
        """The last reference frame's time, the duration."""
        return self.duration

    @property
    def num_bones(self) -> int:
        return int(self.rotations.shape[1])

    @property
    def times(self) -> np.ndarray:
        """(L,) float64 time of each reference frame."""
        if self.num_frames == 1:
            return np.zeros(1)
        return np.linspace(0.0, self.duration, self.num_frames)

    def sample(self, times, *, device=None):
        """Rotations (T, K, 4) and root positions (T, 3) at ``times`` (T,).

        SLERP along the shortest arc between the two reference frames around
        each time (q and -q are one rotation), lerp for root positions; times
        outside [0, duration] clamp to the ends. One Warp thread per (time, bone),
        in float32.
        """
        t = np.atleast_1d(np.asarray(times, dtype=np.float64))
        if t.ndim != 1:
            raise ValueError(f"times must be 1-D, found shape {t.shape}")
        if not np.all(np.isfinite(t)):
            raise ValueError("times contain NaN or infinite values")
        device = dev.get_device(device)
        T, K = t.shape[0], self.num_bones
        out_q = wp.empty((T, K), dtype=wp.quat, device=device)
        out_r = wp.empty(T, dtype=wp.vec3, device=device)
        if T:
            key_rotations, key_roots = self._keys_on(device)
            wp.launch(
                kin.sample_animation,
                dim=(T, K),
                inputs=[
                    key_rotations,
                    key_roots,
                    dev.to_warp(t, wp.float32, device=device),
                    float(self.duration),
                ],
                outputs=[out_q, out_r],
                device=device,
            )
        q = out_q.numpy().astype(np.float64).reshape(T, K, 4)
        q /= np.linalg.norm(q, axis=-1, keepdims=True)
        return q, out_r.numpy().astype(np.float64).reshape(T, 3)

    def __getstate__(self):
        """Pickled (a batch's worker, a copy) without the device copies, made again on use."""
        state = dict(self.__dict__)
        state["_on_device"] = {}
        return state

    def _keys_on(self, device):
        """The keyframes ((L, K) quats flattened, (L,) vec3) on ``device``, uploaded once
        while the same arrays are assigned."""
        ids = (id(self.rotations), id(self.root_positions))
        held = self._on_device.get(str(device))
        if held is None or held[0] != ids:
            held = (
                ids,
                (
                    dev.to_warp(self.rotations, wp.quat, device=device),
                    dev.to_warp(self.root_positions, wp.vec3, device=device),
                ),
            )
            self._on_device[str(device)] = held
        return held[1]

    def resample(self, *, duration: float | None = None, fps: float = DEFAULT_FPS, device=None) -> Animation:
        """The same motion played over ``duration`` (default: this one's) at ``fps``.

        Returns an Animation with round(duration * fps) + 1 frames.
        """
        if fps <= 0 or not np.isfinite(fps):
            raise ValueError(f"fps must be positive, found {fps}")
        new_duration = self.duration if duration is None else float(duration)
        if new_duration < 0 or not np.isfinite(new_duration):
            raise ValueError(f"duration must be non-negative, found {duration}")
        frames = int(round(new_duration * fps)) + 1
        new_times = np.linspace(0.0, new_duration, frames) if frames > 1 else np.zeros(1)
        source_times = new_times * (self.duration / new_duration) if new_duration > 0 else new_times
        q, r = self.sample(source_times, device=device)
        return Animation(q, r, duration=new_duration if frames > 1 else None)
