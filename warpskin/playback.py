"""Playing a character's animation: one call from a character (folder or glTF) to
deformed frames, through the rig's FK kernel and the Skinner's kernels.

    frames = ws.animate(c, method="dqs", animation="Run", fps=30)   # (L, n, 3)
"""
from __future__ import annotations

import warnings

import numpy as np

from .animation import DEFAULT_FPS, Animation
from .kinematics import root_offsets
from .skinning import BonePose, Skinner

METHODS = ("lbs", "dqs", "face")


def frame_times(clip, *, fps: float = DEFAULT_FPS, duration: float | None = None) -> np.ndarray:
    """(L,) float64 times on the clip's own clock for playback at ``fps``.

    The clip's time range [start, end] plays over ``duration`` seconds (default: its
    own length), as round(duration * fps) + 1 frames; a stretched clip is sampled
    at the matching times of its own clock.
    """
    if not (np.isfinite(fps) and fps > 0):
        raise ValueError(f"fps must be positive, found {fps}")
    start, end = _time_range(clip)
    length = end - start
    play = length if duration is None else float(duration)
    if not (np.isfinite(play) and play >= 0):
        raise ValueError(f"duration must be non-negative, found {duration}")
    frames = int(round(play * fps)) + 1
    return np.linspace(start, end, frames) if frames > 1 else np.array([start])


def _time_range(clip):
    if isinstance(clip, Animation):
        return 0.0, clip.duration
    return clip.start, clip.end


def bone_pose(character, clip, times, *, device=None) -> BonePose:
    """Skinning transforms of every bone at ``times`` (T,) on the clip's clock, through
    the rig's FK kernel (warpskin.rig): a BonePose of T frames on ``device``."""
    t = _checked_times(times)
    rig = character.rig
    if isinstance(clip, Animation):
        q, r = clip.sample(t, device=device)
        local = rig.relative_pose(q, root_offsets(character.skeleton, r, t.size))
    else:
        local = clip.local_pose(rig, t)
    transforms = rig.skinning_transforms(local, device=device)
    return BonePose.from_matrices(transforms, rig.bind_positions, device=device)


def rest_shapes(character, clip, times) -> np.ndarray | None:
    """(T, n, 3) rest shapes with the morph targets applied at ``times``, or None when
    the character has none or every weight is zero (then the mesh's rest serves)."""
    deltas = character.morph_targets
    if deltas is None or deltas.shape[0] == 0:
        return None
    t = _checked_times(times)
    if isinstance(clip, Animation):
        w = np.repeat(character.morph_default_weights[None], t.size, axis=0)
    else:
        w = clip.morph_weights(t, character.morph_default_weights)
    if not np.any(w):
        return None
    return character.mesh.vertices[None] + np.einsum("tm,mnd->tnd", w, deltas)


def default_weights(character, *, progress=None) -> np.ndarray:
    """The character's own weights: the file's (glTF), or harmonic weights from its
    handles for a folder (pieces without a handle attached to their nearest bone,
    as the command line does). A folder without any handle (no handles.dmat) gets
    handles selected geometrically (warpskin.select_handles), with a warning.
    progress: as for HarmonicSolver.solve."""
    if character.weights is not None:
        return character.weights
    from .handles import select_handles
    from .weights import harmonic_weights

    handles = character.handles
    if not np.any(handles >= 0):
        warnings.warn(f"{character.name}: no handle vertices (no handles.dmat); the weights use handles selected "
                      "geometrically (warpskin.select_handles, or `warpskin weights FOLDER --select --out w.npz`)", stacklevel=2)
        handles = select_handles(character.mesh, character.skeleton)
    return harmonic_weights(character.mesh, handles, skeleton=character.skeleton, unhandled="nearest", progress=progress)


def influence_count(weights) -> int:
    """How many influences keep every nonzero weight (at least 1), for file weights;
    harmonic weights are dense, and the Skinner's default of 4 applies to them."""
    W = np.asarray(weights)
    return max(1, int((W > 0).sum(axis=1).max(initial=1)))


def animate(character, *, method: str = "lbs", animation=None, times=None, fps: float = DEFAULT_FPS, duration: float | None = None,
            weights=None, max_influences: int | None = None, device=None, dtype=np.float64) -> np.ndarray:
    """Deform ``character`` over an animation: (L, n, 3) float64 (or ``dtype`` float32:
    the kernels' own precision, without a conversion pass over every frame).

    method : "lbs", "dqs" or "face" (per-face blending with Poisson stitching)
    animation : a name or index of ``character.animations`` (None: the first)
    times : (L,) seconds on the animation's clock; None plays it at ``fps`` over
        ``duration`` seconds (default: its own length; see :func:`frame_times`)
    weights : (n, K) overriding the character's own (:func:`default_weights`)
    max_influences : per vertex (None: every nonzero weight of file weights, 4 for
        harmonic weights)
    """
    skinner, clip, t = _prepare(character, method, animation, times, fps, duration, weights, max_influences, device)
    return deform(skinner, character, clip, t, method, dtype=dtype)


def iter_frames(character, *, method: str = "lbs", animation=None, times=None, fps: float = DEFAULT_FPS, duration: float | None = None,
                weights=None, max_influences: int | None = None, device=None, chunk: int = 16, dtype=np.float64):
    """The frames of :func:`animate` as (l, n, 3) chunks of at most ``chunk`` frames,
    so that long animations of big meshes stream (to a file, say) in bounded memory."""
    skinner, clip, t = _prepare(character, method, animation, times, fps, duration, weights, max_influences, device)
    for start in range(0, t.size, max(1, int(chunk))):
        yield deform(skinner, character, clip, t[start:start + chunk], method, dtype=dtype)


def _prepare(character, method, animation, times, fps, duration, weights, max_influences, device):
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, found {method!r}")
    clip = character.clip(animation)
    t = frame_times(clip, fps=fps, duration=duration) if times is None else _checked_times(times)
    own = weights is None
    W = default_weights(character) if own else np.asarray(weights, dtype=np.float64)
    if max_influences is None:
        max_influences = influence_count(W) if (own and character.weights is not None) else 4
    skinner = Skinner(character.mesh, W, skeleton=character.skeleton, max_influences=max_influences, device=device)
    return skinner, clip, t


def deform(skinner: Skinner, character, clip, times, method: str, pose: BonePose | None = None, dtype=np.float64) -> np.ndarray:
    """(L, n, 3) frames of ``method`` with a ready Skinner (see :func:`animate`);
    ``pose``: the bone_pose of these times, when the caller has it already."""
    pose = bone_pose(character, clip, times, device=skinner.device) if pose is None else pose
    rest = rest_shapes(character, clip, times)
    if method == "lbs":
        return skinner.lbs(pose, rest_frames=rest, dtype=dtype)
    if method == "dqs":
        return skinner.dqs(pose, rest_frames=rest, dtype=dtype)
    if rest is not None:
        raise ValueError(f"{character.name}: per-face blending stitches against one rest shape; "
                         "this animation drives morph targets (use lbs or dqs)")
    return skinner.faces(pose, dtype=dtype)


def posed_joints(skeleton, pose: BonePose):
    """Posed heads and tails (L, K, 3) of a skeleton whose heads/tails are in bind space."""
    A, t = pose.host_linear, pose.host_translations
    heads = np.einsum("lkij,kj->lki", A, skeleton.heads) + t
    tails = np.einsum("lkij,kj->lki", A, skeleton.tails) + t
    return heads, tails


def _checked_times(times) -> np.ndarray:
    t = np.atleast_1d(np.asarray(times, dtype=np.float64))
    if t.ndim != 1:
        raise ValueError(f"times must be 1-D, found shape {t.shape}")
    if not np.all(np.isfinite(t)):
        raise ValueError("times contain NaN or infinite values")
    return t
