"""A viewer page: one self-contained HTML file that shows a character's animation,
skinned by several methods, in any browser, from a file:// URL, with no network.

The page holds three.js (a pinned build bundled in ``viewer_assets/``, MIT, its license
beside it), the character's rig as a glTF (:func:`warpskin.save_gltf`: joints, skin,
weights, the animation), which three.js itself skins for LBS, and for every other method
the frames baked into a glTF of their own (:mod:`warpskin.baked_gltf`), which three.js
plays as morph targets. The glTF files are embedded as base64, so the page is one file
to open or send.

In the page: orbit camera, play/pause, a timeline with the frame time, a method switch or
every method side by side, the skeleton on demand, colour by bone weights or by the
distance to a chosen method. For tests (and scripts) it exposes ``window.warpskin``:
``ready`` (a Promise, resolved once everything is loaded), ``setTime(t)``,
``setMethod(name)`` and ``positions()`` (the displayed vertex positions as three.js
computes them, (m * 3,) in the glTF's vertex order; see :func:`page_vertex_sources`).

    ws.view(c, methods=["lbs", "dqs", "face"], animation="Run", out="run.html")
"""

from __future__ import annotations

import base64
import json
import re
import tempfile
from importlib import resources
from pathlib import Path

import numpy as np

from .io import atomic_open

#: Methods a page can show: "lbs" is the rig skinned by three.js, the others are baked.
VIEW_METHODS = ("lbs", "dqs", "face", "context", "context-face")
#: Most bytes one embedded glTF may hold: a browser keeps its base64 text as one string,
#: which V8 caps at about 2**29 characters.
MAX_EMBEDDED_BYTES = 300 * 2**20
#: Three.js's version in viewer_assets/three.bundle.min.js (tools/three-bundle builds it).
THREE_VERSION = "0.187.0"


def view(
    character,
    *,
    methods=("lbs", "dqs", "face"),
    animation=None,
    fps: float = 30.0,
    duration: float | None = None,
    out="view.html",
    weights=None,
    max_influences: int | None = None,
    device=None,
) -> Path:
    """Write a viewer page of ``character`` playing ``animation`` with each of ``methods``;
    returns the page's path.

    character : a Character, or a path that ws.load_character reads
    methods : names from VIEW_METHODS, the first shown at opening
    animation : a name or index of the character's animations (None: the first), or a
        clip (ws.retarget's)
    fps, duration : the baked frames' timing (frame l at l / fps, as ws.animate plays);
        the rig's LBS plays the clip itself, at any time
    weights : (n, K) overriding the character's own
    max_influences : per vertex, for every method (None: as ws.animate: every nonzero
        weight of file weights, at most 8; 4 for harmonic weights)
    """
    from .baked_gltf import save_baked_gltf
    from .character import load_character
    from .gltf_export import save_gltf
    from .jobs import method_frames
    from .playback import default_weights, frame_times, influence_count

    if not hasattr(character, "clip"):
        character = load_character(character)
    methods = list(methods)
    unknown = [m for m in methods if m not in VIEW_METHODS]
    if not methods or unknown or len(set(methods)) != len(methods):
        raise ValueError(f"methods: expected distinct names from {VIEW_METHODS}, found {methods}")
    out = Path(out)
    if out.suffix.lower() not in (".html", ".htm"):
        raise ValueError(f"{out}: a viewer page ends in .html, found {out.suffix or 'no extension'!r}")
    if not out.parent.is_dir():
        raise ValueError(f"{out}: the folder {out.parent} does not exist")
    clip = character.clip(animation)
    name = animation if isinstance(animation, str) else _clip_name(character, clip)
    times = frame_times(clip, fps=fps, duration=duration)
    baked_bytes = times.size * len(page_vertex_sources(character)) * 12
    if any(m != "lbs" for m in methods) and baked_bytes > MAX_EMBEDDED_BYTES:
        raise ValueError(
            f"{character.name}: {times.size} baked frames of {character.mesh.num_vertices} vertices are "
            f"{baked_bytes / 2**20:.0f} MiB a method, more than a page holds ({MAX_EMBEDDED_BYTES // 2**20} MiB); "
            "lower the fps or the duration"
        )
    W = default_weights(character) if weights is None else np.asarray(weights, dtype=np.float64)
    if max_influences is None:
        max_influences = min(8, influence_count(W)) if weights is None and character.weights is not None else 4

    glbs = {}
    with tempfile.TemporaryDirectory(dir=out.parent) as tmp:
        rig = Path(tmp) / "rig.glb"
        save_gltf(rig, character, weights=W, max_influences=max_influences, animations={name: clip})
        glbs["rig"] = rig.read_bytes()
        for method in methods:
            if method == "lbs":
                continue
            baked = Path(tmp) / f"{method}.glb"
            frames = method_frames(character, method, clip, times, W, max_influences, device=device, dtype=np.float32)
            save_baked_gltf(baked, character.mesh, frames, times=times, name=character.name)
            glbs[method] = baked.read_bytes()
    extent = np.ptp(character.mesh.vertices, axis=0)
    config = {
        "name": character.name,
        "animation": name,
        "methods": methods,
        "times": [float(t) for t in times],
        "size": float(np.linalg.norm(extent)),
        "three": THREE_VERSION,
    }
    page = _page(config, glbs)
    with atomic_open(out, "wb") as fh:
        fh.write(page.encode("utf-8"))
    return out


def page_vertex_sources(character) -> np.ndarray:
    """(m,) int64: the warpskin vertex each of the page's vertices shows (the glTF files
    split a vertex that carries several texture coordinates; see gltf_export.split_by_uv)."""
    from .gltf_export import split_by_uv

    return np.asarray(split_by_uv(character.mesh)[0], dtype=np.int64)


def _clip_name(character, clip) -> str:
    for key, value in character.animations.items():
        if value is clip:
            return key
    return getattr(clip, "name", None) or "motion"


def _asset(name: str) -> str:
    return resources.files("warpskin").joinpath("viewer_assets", name).read_text(encoding="utf-8")


def _script(text: str) -> str:
    # a script element ends at the first "</script", wherever it is: escape it (as "<\/script",
    # the same text inside JavaScript strings and regular expressions)
    return text.replace("</script", "<\\/script")


def _page(config: dict, glbs: dict) -> str:
    payloads = "\n".join(
        f'<script type="application/octet-stream" id="glb-{key}">{base64.b64encode(data).decode()}</script>'
        for key, data in glbs.items()
    )
    parts = {
        "TITLE": f"warpskin: {_html(config['name'])} ({_html(config['animation'])})",
        "STYLE": _asset("viewer.css"),
        "CONFIG": _script(json.dumps(config)),
        "PAYLOADS": payloads,
        "THREE": _script(_asset("three.bundle.min.js")),
        "VIEWER": _script(_asset("viewer.js")),
    }
    # one pass over the template, so that a part's own text is never substituted again
    return re.sub(r"@([A-Z]+)@", lambda m: parts[m.group(1)], _asset("page.html"))


def _html(text: str) -> str:
    return str(text).replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")
