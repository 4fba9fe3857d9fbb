"""Playing a character's animation: one call from a character (folder or glTF) to
deformed frames, through the rig's FK kernel and the Skinner's kernels.

    frames = ws.animate(c, method="dqs", animation="Run", fps=30)   # (L, n, 3)
"""

from __future__ import annotations

import warnings

import numpy as np

from .animation import DEFAULT_FPS
from .memory import TooLarge, check_frames_fit
from .pose import BonePose, NonFiniteError
from .skinning import Skinner

METHODS = ("lbs", "dqs", "face")
#: Most frames one animate / iter_frames call or bake plays: a day of animation at 100 fps
#: (a keyframe at 1e7 s would otherwise make hours of work, or a disk's worth of file).
MAX_FRAMES = 8_640_000


def frame_times(clip, *, fps: float = DEFAULT_FPS, duration: float | None = None) -> np.ndarray:
    """(L,) float64 times on the clip's own clock for playback at ``fps``.

    The clip's time range [start, end] plays over ``duration`` seconds (default: its
    own length), as round(duration * fps) + 1 frames; a stretched clip is sampled
    at the matching times of its own clock.
    """
    frames = frame_count(clip, fps=fps, duration=duration)  # at most MAX_FRAMES: their times always fit
    start, end = clip.start, clip.end
    return np.linspace(start, end, frames) if frames > 1 else np.array([start])


def frame_count(clip, *, fps: float = DEFAULT_FPS, duration: float | None = None) -> int:
    """How many frames :func:`frame_times` gives, computed without allocating them."""
    if not (np.isfinite(fps) and fps > 0):
        raise ValueError(f"fps must be positive, found {fps}")
    start, end = clip.start, clip.end
    play = end - start if duration is None else float(duration)
    if not (np.isfinite(play) and play >= 0):
        raise ValueError(f"duration must be non-negative, found {duration}")
    frames = play * fps + 1
    if frames > MAX_FRAMES:
        raise TooLarge(
            f"{getattr(clip, 'name', 'the clip')}: {play:.6g} s at {fps:g} fps is {frames:.6g} frames, more than "
            f"warpskin plays in one call ({MAX_FRAMES:,}; the clip runs {start:.6g}..{end:.6g} s): "
            "shorten the duration, lower the fps or pass times"
        )
    return int(round(play * fps)) + 1


def bone_pose(character, clip, times, *, device=None, check_finite: bool = True) -> BonePose:
    """Skinning transforms of every bone at ``times`` (T,) on the clip's clock, through
    the rig's FK kernel (warpskin.rig): a BonePose of T frames on ``device``.

    check_finite : a NaN or infinite matrix is a ValueError naming the bone and the time
        now; False leaves that to the caller (:func:`check_pose_and_frames` on the
        results), so that a GPU sends back nothing but the frames
    Whether the bones scale is asked of the device once per clip whose scales cannot
    change (KeyframeClip.scales_constant) and remembered in the character's cache."""
    t = checked_times(times)
    rig = character.rig
    clip = character.clip(clip)  # a folder's Animation plays as its keyframe clip
    local = clip.local_pose(rig, t)
    transforms = rig.skinning_transforms(local, device=device)
    try:
        return BonePose.from_matrices(
            transforms,
            rig.device_arrays(device).bind_positions,
            device=device,
            check_finite=check_finite,
            scaled=_known_scaling(character, clip),
        )
    except NonFiniteError as err:
        raise _non_finite_bone_error(character, err.frame, err.bone, t) from None


def _non_finite_bone_error(character, frame: int, bone: int, times) -> ValueError:
    return ValueError(
        f"{character.name}: the skinning matrix of bone {bone} ({bone_name(character, bone)}) "
        f"is NaN or infinite at t = {times[frame]:g} s"
    )


#: Clips per character whose answer to "do the bones scale" is remembered.
SCALINGS_KEPT = 16


def _known_scaling(character, clip) -> bool | None:
    """Whether ``clip``'s bones scale, when an earlier pose of it answered (None if not)."""
    held = character.cache.get("scalings", {}).get(id(clip))
    return held[1] if held is not None and held[0] is clip else None


def remember_scaling(character, clip, pose: BonePose) -> None:
    """Keep the answer ``pose`` found to whether the bones scale, for later poses of a clip
    whose scales cannot change; nothing is asked of the device here."""
    known = pose.known_scaled
    kept = character.cache.setdefault("scalings", {})
    held = kept.get(id(clip))
    if known is None or (held is not None and held[0] is clip) or not clip.scales_constant(character.rig):
        return  # nothing to say, said already, or not one answer for the clip
    kept[id(clip)] = (clip, known)  # the clip kept alive, so that its id names it while the entry lives
    while len(kept) > SCALINGS_KEPT:
        kept.pop(next(iter(kept)))


def check_pose_and_frames(frames: np.ndarray, pose: BonePose, times, weights, character, method: str) -> np.ndarray:
    """``frames`` as they are when every value is finite; else the ValueError of the first
    NaN or infinite bone matrix of ``pose`` (bone and time), or, when the matrices are
    finite, :func:`check_finite_frames`'s (vertex and time)."""
    if np.isfinite(np.sum(frames, dtype=np.float64)):
        return frames
    bad = pose.non_finite_bone()
    if bad is not None:
        raise _non_finite_bone_error(character, bad[0], bad[1], times)
    return check_finite_frames(frames, times, weights, character, method)


def bone_name(character, bone: int) -> str:
    """The name of a bone's node (glTF joint), or "bone k"."""
    rig = character.rig
    return repr(rig.node_names[rig.bone_nodes[bone]]) if rig is not None else f"bone {bone}"


def check_finite_frames(frames: np.ndarray, times, weights, character, method: str) -> np.ndarray:
    """``frames`` (L, n, 3) as they are when every value is finite, else ValueError naming
    the first frame's time, vertex and its heaviest bone, before any file is written."""
    if np.isfinite(np.sum(frames, dtype=np.float64)):
        return frames
    frame, vertex = (int(i) for i in np.argwhere(~np.isfinite(frames).all(axis=-1))[0])
    bone = int(np.argmax(np.asarray(weights)[vertex]))
    raise ValueError(
        f"{character.name}: {method} gives vertex {vertex} a NaN or infinite position at t = {times[frame]:g} s "
        f"(its heaviest bone: {bone}, {bone_name(character, bone)})"
    )


def rest_shapes(character, clip, times) -> np.ndarray | None:
    """(T, n, 3) rest shapes with the morph targets applied at ``times``, or None when
    the character has none or every weight is zero (then the mesh's rest serves)."""
    deltas = character.morph_targets
    if deltas is None or deltas.shape[0] == 0:
        return None
    t = checked_times(times)
    w = character.clip(clip).morph_weights(t, character.morph_default_weights)
    if not np.any(w):
        return None
    return character.mesh.vertices[None] + np.einsum("tm,mnd->tnd", w, deltas)


def default_weights(character, *, progress=None) -> np.ndarray:
    """The character's own weights: the file's (glTF), or harmonic weights from its
    handles for a folder, on the intrinsic Laplacian so that they stay in [0, 1] on any
    mesh (pieces without a handle attached to their nearest bone, as the command line
    does; ``harmonic_weights``' own default is the cotan Laplacian, as igl.harmonic).
    A folder without any handle (no handles.dmat) gets handles selected geometrically
    (warpskin.select_handles), with a warning. Solved once per character: later calls
    return the same array while its mesh, skeleton and handles stay the same.
    progress: as for HarmonicSolver.solve."""
    if character.weights is not None:
        return character.weights
    from .handles import select_handles
    from .weights import harmonic_weights

    handles = character.handles
    key = (
        "default_weights",
        id(character.mesh),
        id(character.skeleton),
        character.mesh.vertices.tobytes(),
        handles.tobytes(),
    )
    cached = character.cache.get("default_weights")
    if cached is not None and cached[0] == key:
        return cached[1]
    if not np.any(handles >= 0):
        warnings.warn(
            f"{character.name}: no handle vertices (no handles.dmat); the weights use handles selected "
            "geometrically (warpskin.select_handles, or `warpskin weights FOLDER --select --out w.npz`)",
            stacklevel=2,
        )
        handles = select_handles(character.mesh, character.skeleton)
    W = harmonic_weights(
        character.mesh,
        handles,
        skeleton=character.skeleton,
        unhandled="nearest",
        progress=progress,
        laplacian="intrinsic",
    )
    W.setflags(write=False)  # shared by every later call
    character.cache["default_weights"] = (key, W)
    return W


def influence_count(weights) -> int:
    """How many influences keep every nonzero weight (at least 1), for file weights;
    harmonic weights are dense, and the Skinner's default of 4 applies to them."""
    W = np.asarray(weights)
    return max(1, int((W > 0).sum(axis=1).max(initial=1)))


def animate(
    character,
    *,
    method: str = "lbs",
    animation=None,
    times=None,
    fps: float = DEFAULT_FPS,
    duration: float | None = None,
    weights=None,
    max_influences: int | None = None,
    device=None,
    dtype=np.float64,
) -> np.ndarray:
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
    skinner, clip, t = _prepare(
        character, method, animation, times, fps, duration, weights, max_influences, device, dtype, None
    )
    return deform(skinner, character, clip, t, method, dtype=dtype)


def iter_frames(
    character,
    *,
    method: str = "lbs",
    animation=None,
    times=None,
    fps: float = DEFAULT_FPS,
    duration: float | None = None,
    weights=None,
    max_influences: int | None = None,
    device=None,
    chunk: int = 16,
    dtype=np.float64,
):
    """The frames of :func:`animate` as (l, n, 3) chunks of at most ``chunk`` frames,
    so that long animations of big meshes stream (to a file, say) in bounded memory."""
    skinner, clip, t = _prepare(
        character, method, animation, times, fps, duration, weights, max_influences, device, dtype, max(1, int(chunk))
    )
    for start in range(0, t.size, max(1, int(chunk))):
        yield deform(skinner, character, clip, t[start : start + chunk], method, dtype=dtype)


def _prepare(character, method, animation, times, fps, duration, weights, max_influences, device, dtype, frames_held):
    """(Skinner, clip, times) for animate / iter_frames, after checking that the frames
    held at once (``frames_held``, None: all) fit in memory, before any is allocated."""
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, found {method!r}")
    clip = character.clip(animation)
    count = frame_count(clip, fps=fps, duration=duration) if times is None else np.size(times)
    held = count if frames_held is None else min(count, frames_held)
    # the result, and about as much again inside (kernel outputs, per-face's stitch)
    check_frames_fit(
        held, character.mesh.num_vertices, 2, f"{character.name}: {method}", bytes_per_value=np.dtype(dtype).itemsize
    )
    t = frame_times(clip, fps=fps, duration=duration) if times is None else checked_times(times)
    own = weights is None
    W = default_weights(character) if own else np.asarray(weights, dtype=np.float64)
    if max_influences is None and own and character.weights is not None:
        key = ("influences", id(W))  # the file's weights are read-only: counted once
        if key not in character.cache:
            character.cache[key] = influence_count(W)
        max_influences = character.cache[key]
    elif max_influences is None:
        max_influences = 4
    return cached_skinner(character, W, max_influences, device), clip, t


#: Skinners a Character keeps for repeated calls (per device, weights and influences), most recent first.
SKINNERS_KEPT = 4


def cached_skinner(character, weights, max_influences: int, device=None) -> Skinner:
    """The Skinner of ``character`` with ``weights`` (n, K), built once and kept in
    ``character.cache`` with what it builds later (per-face factorizations): a second
    animate on the same character, device and weights does no setup. Weights are known
    by identity when read-only (the character's own), else by content; the mesh likewise."""
    import hashlib
    from collections import OrderedDict

    from . import device as dev

    W = np.asarray(weights)
    mesh = character.mesh

    def digest(*arrays):
        h = hashlib.blake2b(digest_size=16)
        for a in arrays:
            h.update(np.ascontiguousarray(a).tobytes())
        return h.hexdigest()

    weights_key = ("id", id(W)) if not W.flags.writeable else ("bytes", W.shape, digest(W))
    fixed = not (mesh.vertices.flags.writeable or mesh.faces.flags.writeable)
    mesh_key = (id(mesh), id(mesh.vertices), id(mesh.faces)) if fixed else (id(mesh), digest(mesh.vertices, mesh.faces))
    key = (str(dev.get_device(device)), int(max_influences), mesh_key, weights_key)
    kept = character.cache.setdefault("skinners", OrderedDict())
    if key in kept:
        kept.move_to_end(key)
        return kept[key][0]
    skinner = Skinner(mesh, W, skeleton=character.skeleton, max_influences=max_influences, device=device)
    kept[key] = (skinner, W)  # W kept alive, so that its id names it while the entry lives
    while len(kept) > SKINNERS_KEPT:
        kept.popitem(last=False)
    return skinner


def deform(
    skinner: Skinner, character, clip, times, method: str, pose: BonePose | None = None, dtype=np.float64
) -> np.ndarray:
    """(L, n, 3) frames of ``method`` with a ready Skinner (see :func:`animate`);
    ``pose``: the bone_pose of these times, when the caller has it already. Per-face
    frames stitched on the host (the SuperLU engine) are made FACE_CHUNKS slices at a
    time; every slice's pose is checked through its frames (:func:`check_pose_and_frames`)."""
    clip = character.clip(clip)
    rest = rest_shapes(character, clip, times)
    if method == "face" and rest is not None:
        raise ValueError(
            f"{character.name}: per-face blending stitches against one rest shape; "
            "this animation drives morph targets (use lbs or dqs)"
        )
    if pose is not None:
        return check_pose_and_frames(
            _skin(skinner, method, pose, rest, dtype), pose, times, skinner.weights, character, method
        )
    chunked = method == "face" and len(times) > 1 and not skinner.face_blender.face_stitcher.solves_on_device
    step = -(-len(times) // FACE_CHUNKS) if chunked else max(len(times), 1)
    out = None
    for start in range(0, max(len(times), 1), step):
        part_times = times[start : start + step]
        part_pose = bone_pose(character, clip, part_times, device=skinner.device, check_finite=False)
        part = _skin(skinner, method, part_pose, rest, dtype)
        remember_scaling(character, clip, part_pose)
        part = check_pose_and_frames(part, part_pose, part_times, skinner.weights, character, method)
        if not chunked:
            return part
        if out is None:
            out = np.empty((len(times),) + part.shape[1:], dtype=part.dtype)
        out[start : start + step] = part
    return out


def _skin(skinner: Skinner, method: str, pose: BonePose, rest, dtype) -> np.ndarray:
    if method == "lbs":
        return skinner.lbs(pose, rest_frames=rest, dtype=dtype)
    if method == "dqs":
        return skinner.dqs(pose, rest_frames=rest, dtype=dtype)
    return skinner.faces(pose, dtype=dtype)


#: The host stitch's temporaries (face transforms, targets, solves) take several times a
#: frame's output; in FACE_CHUNKS pieces they stay under the output's own size.
FACE_CHUNKS = 8


def posed_joints(skeleton, pose: BonePose):
    """Posed heads and tails (L, K, 3) of a skeleton whose heads/tails are in bind space."""
    A, t = pose.host_linear, pose.host_translations
    heads = np.einsum("lkij,kj->lki", A, skeleton.heads) + t
    tails = np.einsum("lkij,kj->lki", A, skeleton.tails) + t
    return heads, tails


def checked_times(times) -> np.ndarray:
    """(T,) float64 finite times from ``times``, else a ValueError saying what is wrong."""
    t = np.atleast_1d(np.asarray(times, dtype=np.float64))
    if t.ndim != 1:
        raise ValueError(f"times must be 1-D, found shape {t.shape}")
    if not np.all(np.isfinite(t)):
        raise ValueError("times contain NaN or infinite values")
    return t
