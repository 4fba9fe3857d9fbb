"""glTF animations decoded into keyframe clips (warpskin.clips): each channel's sampler
checked (times increasing, counts matching, interpolation known) into one Track per
(node, path); morph-weight channels onto the targets of the mesh nodes."""

from __future__ import annotations

import numpy as np

from .clips import KeyframeClip, Track
from .gltf_document import GltfDocument
from .gltf_json import check_magnitude, object_name


def read_clips(doc: GltfDocument, rig_index: dict, morph_targets: dict, fail) -> dict:
    """Clips by name; morph_targets maps a mesh node to its global morph target ids."""
    clips = {}
    for a, anim in enumerate(doc.gltf.animations or []):
        label = object_name(anim, "animation", a)
        samplers = anim.samplers or []
        tracks = []
        for c, channel in enumerate(anim.channels or []):
            where = f"{label} channel {c}"
            target = channel.target
            if target is None or target.node is None:
                continue  # no node: a channel for an extension (KHR_animation_pointer); nothing to skin
            if not 0 <= channel.sampler < len(samplers):
                fail(f"{where} names sampler {channel.sampler}, the animation has {len(samplers)}")
            sampler = samplers[channel.sampler]
            interpolation = sampler.interpolation or "LINEAR"
            if interpolation not in ("LINEAR", "STEP", "CUBICSPLINE"):
                fail(f"{where}: interpolation {interpolation!r} is not LINEAR, STEP or CUBICSPLINE")
            path = target.path
            if path not in ("translation", "rotation", "scale", "weights"):
                fail(f"{where}: target path {path!r} is not translation, rotation, scale or weights")
            node = target.node
            if path == "weights":
                if node not in morph_targets:
                    continue  # morph weights of a mesh we do not deform
                width = morph_targets[node].size
            elif node in rig_index:
                width = 4 if path == "rotation" else 3
            else:
                continue  # a node that moves no bone (a camera, a light): nothing to skin
            times = doc.accessor(sampler.input, f"{where} input")
            values = doc.accessor(sampler.output, f"{where} output")
            if times.ndim != 2 or times.shape[1] != 1 or times.shape[0] == 0:
                fail(f"{where}: input must be a non-empty float SCALAR accessor")
            times = times[:, 0]
            if not np.all(np.isfinite(times)) or np.any(np.diff(times) <= 0):
                fail(f"{where}: keyframe times must be finite and strictly increasing")
            per_key = 3 if interpolation == "CUBICSPLINE" else 1
            if values.size == 0:
                fail(f"{where}: the output accessor is empty; {times.size} keyframes need values")
            values = values.reshape(values.shape[0], -1)
            if path != "weights" and values.shape[1] != width:
                fail(f"{where}: {path} output must be VEC{width}, found {values.shape[1]} components")
            flat = values.reshape(-1).astype(np.float64)
            if flat.size != times.size * per_key * width:
                fail(
                    f"{where}: {flat.size // width} output values for {times.size} keyframes; "
                    f"{interpolation} needs {times.size * per_key}"
                )
            values = flat.reshape((times.size, per_key, width) if per_key == 3 else (times.size, width))
            check_magnitude(values.reshape(times.size, -1), lambda msg: fail(f"{where}: output: {msg}"), "keyframe")
            if path == "rotation":
                key_values = values[:, 1] if per_key == 3 else values
                if np.any(np.linalg.norm(key_values, axis=-1) < 1e-12):
                    fail(f"{where}: a keyframe rotation has zero length")
            tracks.append(
                Track(
                    path,
                    times,
                    values,
                    interpolation,
                    node=rig_index.get(node, -1),
                    targets=morph_targets.get(node) if path == "weights" else None,
                )
            )
        name = anim.name or f"animation {a}"
        if name in clips:
            name = f"{name} ({a})"
        clips[name] = KeyframeClip(name, tracks)
    return clips
