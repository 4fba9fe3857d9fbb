"""glTF rigs: loading, FK over (frames x joints) in one launch, and a 1,000-frame
LBS animation of Soldier.glb against Blender's armature modifier (bpy, an optional
peer run in its own interpreter: $WARPSKIN_BPY_PYTHON, else this one if it has bpy).

    python bench/gltf.py [--devices cpu,cuda:0] [--out bench/results/NAME]

Uses the timing harness and table writer of bench/run.py.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import harness
import numpy as np
import warp as wp

import warpskin as ws
from warpskin import device as dev
from warpskin.playback import bone_pose, influence_count
from warpskin.rig import FK_CHUNK_MIN_FRAMES

FRAMES = 1000

#: Blender peer: import the file, play the named action, read the evaluated mesh each frame.
BLENDER_SCRIPT = r"""
import json, sys, time
import bpy
path, action, frames = sys.argv[-3], sys.argv[-2], int(sys.argv[-1])
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.import_scene.gltf(filepath=path)
arm = next(o for o in bpy.context.scene.objects if o.type == "ARMATURE")
meshes = [o for o in bpy.context.scene.objects if o.type == "MESH"]
act = next(a for a in bpy.data.actions if a.name.startswith(action))
arm.animation_data.action = act
start, end = act.frame_range
scene = bpy.context.scene
def frame(i):
    # a distinct time each frame (subframes), so that every call evaluates the armature
    f = start + (end - start) * i / max(frames - 1, 1)
    scene.frame_set(int(f), subframe=f - int(f))
    dg = bpy.context.evaluated_depsgraph_get()
    total = 0
    for o in meshes:
        m = o.evaluated_get(dg).to_mesh()
        total += len(m.vertices)
        o.evaluated_get(dg).to_mesh_clear()
    return total
frame(0)
t0 = time.perf_counter()
vertices = [frame(i) for i in range(frames)]
print(json.dumps({"seconds_per_frame": (time.perf_counter() - t0) / frames, "vertices": vertices[0],
"version": bpy.app.version_string}))
"""


def blender_peer(path: Path, action: str, frames: int):
    return harness.run_blender(BLENDER_SCRIPT, str(path), action, str(frames))


def random_chain_rig(num_nodes: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    parents = np.array([-1] + [int(rng.integers(0, k)) for k in range(1, num_nodes)])
    q = rng.normal(size=(num_nodes, 4))
    ibm = np.tile(np.eye(4)[:3], (num_nodes, 1, 1))
    return ws.Rig(
        parents,
        rng.normal(size=(num_nodes, 3)),
        q / np.linalg.norm(q, axis=1, keepdims=True),
        rng.uniform(0.9, 1.1, (num_nodes, 3)),
        np.arange(num_nodes),
        ibm,
    )


def bench_load(path: Path):
    ws.load_character(path)  # the first load imports pygltflib
    seconds = harness.host_time(lambda: ws.load_character(path), repeats=5)
    c = ws.load_character(path)
    harness.record(
        device="cpu",
        case=path.name,
        method="load .glb",
        vertices=c.mesh.num_vertices,
        bones=c.skeleton.num_bones,
        ms_per_frame=1e3 * seconds,
        note=f"whole load (container, accessors, rig, {len(c.animations)} clips), median of 5; target <= 300 ms",
    )


def bench_fk(device, num_nodes=65, frames=FRAMES):
    rig = random_chain_rig(num_nodes)
    rng = np.random.default_rng(1)
    pose = rig.rest_pose(frames)
    pose.rotations[:] = rng.normal(size=pose.rotations.shape)
    whole = harness.timeit(lambda: rig.skinning_transforms(pose, device=device), device=device)
    # the launch alone, inputs already on the device
    from warpskin.kernels import kinematics as kin

    L, N = frames, num_nodes
    args = [
        dev.to_warp(pose.translations, wp.vec3, device=device).reshape((L, N)),
        dev.to_warp(pose.rotations, wp.quat, device=device).reshape((L, N)),
        dev.to_warp(pose.scales, wp.vec3, device=device).reshape((L, N)),
        dev.to_warp(rig.parents, wp.int32, device=device),
        dev.to_warp(rig.order, wp.int32, device=device),
        dev.to_warp(rig.bone_nodes, wp.int32, device=device),
        dev.to_warp(rig.inverse_bind[:, :, :3], wp.mat33, device=device),
        dev.to_warp(rig.inverse_bind[:, :, 3], wp.vec3, device=device),
        wp.empty((L, N), dtype=wp.mat33, device=device),
        wp.empty((L, N), dtype=wp.vec3, device=device),
    ]
    outs = [wp.empty((L, N), dtype=wp.mat33, device=device), wp.empty((L, N), dtype=wp.vec3, device=device)]
    launch = harness.timeit(
        lambda: dev.launch(kin.compose_skinning_matrices, L, args, outs, device=device, min_items=FK_CHUNK_MIN_FRAMES),
        device=device,
    )
    harness.record(
        device=device,
        case=f"random rig, {num_nodes} joints",
        method="FK (compose_skinning_matrices)",
        bones=num_nodes,
        frames=frames,
        ms_per_frame=1e3 * launch / frames,
        note=f"all {frames} frames in one launch ({dev.cpu_threads() if wp.get_device(device).is_cpu else 1} "
        f"chunks): {1e3 * launch:.3g} ms (target <= 2 ms on the CPU); "
        f"with the host upload of the local transforms {1e3 * whole:.3g} ms",
    )


def bench_soldier_run(device, path: Path, frames=FRAMES, blender=None):
    c = ws.load_character(path)
    clip = c.clip("Run")
    times = np.linspace(clip.start, clip.end, frames)
    sk = ws.Skinner(c.mesh, c.weights, skeleton=c.skeleton, max_influences=influence_count(c.weights), device=device)
    pose = bone_pose(c, clip, times, device=device)
    out = wp.empty(frames * c.mesh.num_vertices, dtype=wp.vec3, device=device)
    kernel = harness.timeit(lambda: sk.lbs_device(pose, out), device=device)
    n = c.mesh.num_vertices
    for dtype in (np.float64, np.float32):
        whole = harness.timeit(
            lambda: ws.animate(c, method="lbs", animation="Run", times=times, device=device, dtype=dtype),
            device=device,
            repeats=5,
            warmup=1,
        )
        note = (
            f"{frames} frames in one call, {np.dtype(dtype).name} result: kernel {1e3 * kernel:.3g} ms (into "
            "an output already "
            "written once), the whole ws.animate (clip sampling, FK, upload, skinning into fresh memory, host "
            f"copy) {1e3 * whole:.3g} ms"
        )
        ratio = None
        if blender is not None:
            ratio = blender["seconds_per_frame"] / (whole / frames)
            note += (
                f"; ratio = Blender {blender['version']} armature "
                f"({1e3 * blender['seconds_per_frame']:.3g} ms/frame) / whole ws.animate per frame"
            )
        harness.record(
            device=device,
            case="Soldier.glb Run",
            method=f"lbs (ws.animate, {np.dtype(dtype).name})",
            vertices=n,
            bones=c.skeleton.num_bones,
            frames=frames,
            ms_per_frame=1e3 * whole / frames,
            mvert_per_s=n * frames / whole / 1e6,
            ratio=ratio,
            note=note,
        )


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--devices", default=None)
    parser.add_argument("--out", default=None)
    parser.add_argument("--no-blender", action="store_true", help="skip the Blender peer")
    args = parser.parse_args()
    dev.init()
    devices = harness.devices_from(args.devices)
    soldier = harness.SHARED / "gltf" / "Soldier.glb"
    if not soldier.is_file():
        sys.exit(f"bench/gltf.py needs {soldier} (the shared glTF files)")
    blender, why = (None, "skipped") if args.no_blender else blender_peer(soldier, "Run", FRAMES)
    if why:
        print(f"note: {why}", file=sys.stderr)
    args.out = args.out or harness.default_out("gltf")
    print(harness.TABLE_HEADER)
    bench_load(soldier)
    for device in devices:
        bench_fk(device)
        bench_soldier_run(device, soldier, blender=blender if wp.get_device(device).is_cpu else None)
    harness.write(args, devices)


if __name__ == "__main__":
    main()
