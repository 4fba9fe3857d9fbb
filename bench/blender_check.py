"""Do other tools play warpskin's glTF exports as warpskin does? Exports the shared
course characters (hand; context-aware with its three roots) and re-exports the
shared glTF files, imports each into Blender (bpy, run in its own interpreter:
$WARPSKIN_BPY_PYTHON), plays it with Blender's armature modifier at several
times, and reports the largest distance to warpskin's LBS as a share of the size.
Then bakes DQS and per-face frames to glTF morph targets and checks Blender's
shape keys show them, and bakes 1,000 Soldier DQS frames streamed in chunks: the
file's size and the writer's peak memory against the frames, and Blender's playback.

    WARPSKIN_BPY_PYTHON=/path/to/python-with-bpy python bench/blender_check.py [--out bench/results/NAME]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import tracemalloc
from pathlib import Path

import harness
import numpy as np

import warpskin as ws
from warpskin.gltf_export import split_by_uv

BLENDER = r"""
import json, sys
import numpy as np
import bpy
path, times = sys.argv[-2], json.loads(sys.argv[-1])
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.import_scene.gltf(filepath=path)
scene = bpy.context.scene
fps = scene.render.fps / scene.render.fps_base
mesh = next(o for o in scene.objects if o.type == "MESH")
out = []
for t in times:
    f = t * fps
    scene.frame_set(int(np.floor(f)), subframe=float(f - np.floor(f)))
    dg = bpy.context.evaluated_depsgraph_get()
    ev = mesh.evaluated_get(dg)
    m = ev.to_mesh()
    co = np.empty(len(m.vertices) * 3)
    m.vertices.foreach_get("co", co)
    M = np.array(ev.matrix_world)
    co = co.reshape(-1, 3) @ M[:3, :3].T + M[:3, 3]
    ev.to_mesh_clear()
    out.append(co[:, [0, 2, 1]] * [1, 1, -1])  # Blender's Z up back to glTF's Y up
print("RESULT" + json.dumps(np.array(out).tolist()))
"""


def blender_frames(path: Path, times):
    python = os.environ.get("WARPSKIN_BPY_PYTHON", sys.executable)
    with tempfile.NamedTemporaryFile("w", suffix=".py", delete=False) as f:
        f.write(BLENDER)
    try:
        r = subprocess.run(
            [python, f.name, str(path), json.dumps([float(t) for t in times])],
            capture_output=True,
            text=True,
            timeout=900,
        )
    finally:
        os.unlink(f.name)
    line = next((ln for ln in r.stdout.splitlines() if ln.startswith("RESULT")), None)
    if line is None:
        raise RuntimeError(f"Blender did not run: {(r.stderr.strip().splitlines() or ['no output'])[-1]}")
    return np.array(json.loads(line[6:]))


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", default=None)
    args = parser.parse_args()
    args.out = args.out or harness.default_out("blender-check")
    cases = []
    for name in ("hand", "context-aware"):
        c = harness.load(name)
        W = ws.harmonic_weights(c.mesh, c.handles, skeleton=c.skeleton, unhandled="nearest")
        cases.append((f"{name} (course folder)", c, W))
    for name in ("Fox.glb", "Soldier.glb"):
        cases.append((f"{name} (re-exported)", ws.load_character(harness.SHARED / "gltf" / name), None))
    print(harness.TABLE_HEADER)
    with tempfile.TemporaryDirectory() as tmp:
        for label, c, W in cases:
            path = ws.save_gltf(Path(tmp) / "export.glb", c, weights=W)
            back = ws.load_character(path)
            clip = back.clip()
            # at keyframes: between keys Blender lerps quaternion components where glTF asks for SLERP
            keys = clip.tracks[0].times
            times = keys[np.unique(np.linspace(0, keys.size - 1, 5).round().astype(int))]
            ours = ws.animate(back, method="lbs", times=times, device="cpu")
            theirs = blender_frames(path, times)
            if theirs.shape != ours.shape:
                harness.record(
                    device="cpu",
                    case=label,
                    method="Blender armature vs warpskin LBS",
                    vertices=back.mesh.num_vertices,
                    note=f"Blender's mesh has {theirs.shape[1]} vertices, ours {ours.shape[1]}: not comparable "
                    "vertex by vertex",
                )
                continue
            err = np.linalg.norm(theirs - ours, axis=-1) / back.mesh.size
            harness.record(
                device="cpu",
                case=label,
                method="Blender armature vs warpskin LBS",
                vertices=back.mesh.num_vertices,
                bones=back.skeleton.num_bones,
                frames=len(times),
                ratio=float(err.max()),
                note=f"ratio = largest vertex distance / size over {len(times)} keyframe times of "
                f"{clip.name!r}; mean {err.mean():.2g}",
            )
        bake_cases(Path(tmp))
        long_bake_case(Path(tmp))
    harness.write(args, ["cpu"])


def bake_cases(tmp: Path, frames: int = 8, fps: float = 10.0):
    """Baked glTF (warpskin.baked_gltf): DQS and per-face frames of the hand, Fox and Soldier
    as morph targets, played by Blender (shape keys driven by the STEP weights channel)
    halfway between the frames' times, against the frames themselves."""
    for name in ("hand", "gltf/Fox.glb", "gltf/Soldier.glb"):
        c = harness.load(name) if "/" not in name else ws.load_character(harness.SHARED / name)
        clip = c.clip()
        t = np.linspace(*ws.frame_times(clip, fps=1.0)[[0, -1]], frames)
        source = split_by_uv(c.mesh)[0]
        for method in ("dqs", "face"):
            baked = ws.animate(c, method=method, times=t)
            path = ws.save_gltf(tmp / f"baked-{method}.glb", c, frames=baked, fps=fps)
            theirs = blender_frames(path, (np.arange(frames) + 0.5) / fps)  # STEP: each frame held until the next
            label = f"{Path(name).name} baked {method} ({frames} frames)"
            if theirs.shape[1] != source.size:
                harness.record(
                    device="cpu",
                    case=label,
                    method="Blender shape keys vs warpskin's frames",
                    vertices=c.mesh.num_vertices,
                    note=f"Blender's mesh has {theirs.shape[1]} vertices, the file {source.size}: not "
                    "comparable vertex by vertex",
                )
                continue
            err = np.linalg.norm(theirs - baked[:, source], axis=-1) / c.mesh.size
            harness.record(
                device="cpu",
                case=label,
                method="Blender shape keys vs warpskin's frames",
                vertices=c.mesh.num_vertices,
                frames=frames,
                ratio=float(err.max()),
                note="ratio = largest vertex distance / size, at the middle of each frame's time; mean "
                f"{err.mean():.2g}",
            )


def long_bake_case(tmp: Path, frames: int = 1000, fps: float = 30.0, chunk: int = 16):
    """A 1,000-frame Soldier DQS bake streamed in chunks of ``chunk`` frames, as
    ws.iter_frames hands them over (float64): the file's size against the frames in
    float32; the peak memory Python traces while save_gltf writes, the chunk in hand
    included, against one chunk (the frames are made beforehand and each chunk copied
    fresh, so the writer is measured, not DQS); Blender's shape keys at 5 times."""
    c = ws.load_character(harness.SHARED / "gltf" / "Soldier.glb")
    clip = c.clip()
    t = np.linspace(*ws.frame_times(clip, fps=1.0)[[0, -1]], frames)
    baked = ws.animate(c, method="dqs", times=t)
    label = f"Soldier.glb baked dqs ({frames} frames, streamed)"
    n = c.mesh.num_vertices

    def chunks():
        for start in range(0, frames, chunk):
            yield baked[start : start + chunk].copy()

    path = tmp / "baked-long.glb"
    tracemalloc.start()
    try:
        ws.save_gltf(path, c, frames=chunks(), fps=fps)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    float32_frames = frames * n * 3 * 4
    harness.record(
        device="cpu",
        case=label,
        method="file size / float32 frames",
        vertices=n,
        frames=frames,
        ratio=path.stat().st_size / float32_frames,
        note=f"{path.stat().st_size / 1e6:.1f} MB against {float32_frames / 1e6:.1f} MB of float32 positions "
        "(target <= 1.2)",
    )
    one_chunk = baked[:chunk].nbytes
    harness.record(
        device="cpu",
        case=label,
        method="save_gltf peak traced memory / one chunk",
        vertices=n,
        frames=frames,
        ratio=peak / one_chunk,
        note=f"peak {peak / 1e6:.2f} MB, one chunk of {chunk} float64 frames {one_chunk / 1e6:.2f} MB (target <= 1.3)",
    )
    picked = np.unique(np.linspace(0, frames - 1, 5).round().astype(int))
    theirs = blender_frames(path, (picked + 0.5) / fps)
    source = split_by_uv(c.mesh)[0]
    if theirs.shape[1] != source.size:
        harness.record(
            device="cpu",
            case=label,
            method="Blender shape keys vs warpskin's frames",
            vertices=n,
            note=f"Blender's mesh has {theirs.shape[1]} vertices, the file {source.size}: not comparable "
            "vertex by vertex",
        )
        return
    err = np.linalg.norm(theirs - baked[picked][:, source], axis=-1) / c.mesh.size
    harness.record(
        device="cpu",
        case=label,
        method="Blender shape keys vs warpskin's frames",
        vertices=n,
        frames=len(picked),
        ratio=float(err.max()),
        note=f"ratio = largest vertex distance / size at the middle of frames {picked.tolist()} (target 1e-5); "
        f"mean {err.mean():.2g}",
    )


if __name__ == "__main__":
    main()
