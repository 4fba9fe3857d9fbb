"""Context-aware deformation benchmarks: per vertex against LBS, the pose-space
weights, and per face (unposing the examples once, the blend kernel, whole frames).

bench/run.py runs these among its cases; alone, on the context-aware character only:

    python bench/context.py [--devices cuda:0] [--out NAME]
"""

from __future__ import annotations

import harness
import numpy as np
import warp as wp

import warpskin as ws
from warpskin.kernel_choice import FRAMES_PER_THREAD
from warpskin.kernels import context as kc


def bench_context(device, c):
    """Context-aware deformation of a character with examples: per vertex (one
    frame and the whole animation per launch, against LBS) and per face."""
    W = harness.character_weights(c)
    cd = ws.ContextDeformer(c.mesh, W, c.skeleton, c.examples, device=device)
    n, J = c.mesh.num_vertices, cd.num_examples
    rot, rootpos = c.animation.rotations, c.animation.root_positions
    R, t = ws.forward_kinematics(c.skeleton, rot, rootpos, device=device)
    a = cd.weights_for(rot)
    for frames in (1, len(rot)):
        pose = cd.skinner.pose(R[:frames], t[:frames])
        a_dev = wp.array(a[:frames].astype(np.float32), dtype=wp.float32, device=device)
        out = wp.empty(frames * n, dtype=wp.vec3, device=device)
        lbs, ctx, ratio = harness.paired(
            lambda: cd.skinner.lbs_device(pose, out), lambda: cd.vertices_device(pose, a_dev, out), device=device
        )
        nbytes = n * (12 + 8 * cd.skinner.num_influences + 12 * J) + frames * n * 12
        row = dict(
            device=str(device),
            case=c.name,
            method="context per vertex",
            vertices=n,
            bones=c.skeleton.num_bones,
            frames=frames,
            ms_per_frame=1e3 * ctx / frames,
            mvert_per_s=n * frames / ctx / 1e6,
            gb_per_s=nbytes / ctx / 1e9,
            ratio=ratio,
            note=f"ratio = context / LBS kernel time; {J} examples",
        )
        row["pct_copy"] = harness.RESULTS.pct_copy(device, row["gb_per_s"])
        harness.record(**row)
        if frames > 1:
            # the frame-major kernel (one thread per (frame, vertex)) against the tiled one in use
            args = [*cd.skinner.device_arrays(), pose.matrices, pose.translations, cd.displacements_device, a_dev]
            plain = lambda: cd.skinner.launcher.launch(kc.deform_vertices, frames * n, args, [out])  # noqa: E731
            tiled, plain_t, ratio_t = harness.paired(lambda: cd.vertices_device(pose, a_dev, out), plain, device=device)
            harness.record(
                device=str(device),
                case=c.name,
                method="context per vertex, frame-major kernel",
                vertices=n,
                bones=c.skeleton.num_bones,
                frames=frames,
                ms_per_frame=1e3 * plain_t / frames,
                ratio=ratio_t,
                note=f"ratio = frame-major / tiled ({FRAMES_PER_THREAD} frames per thread) time, median of paired runs",
            )
    host_weights = harness.host_time(lambda: cd.weights_for(rot))
    harness.record(
        device="cpu",
        case=c.name,
        method="context pose-space weights",
        frames=len(rot),
        ms_per_frame=1e3 * host_weights / len(rot),
        note=f"host numpy, {J} examples",
    )
    build = harness.host_time(cd.unpose_examples_per_face, repeats=1, warmup=0)
    harness.record(
        device=str(device),
        case=c.name,
        method="context per face: unpose examples",
        ms_per_frame=1e3 * build,
        note="once per character: face rotations, J Poisson stitches, gradients, polar factors",
    )
    per_face_rows(device, c, cd, R, t, rot, rootpos, a)
    if not wp.get_device(device).is_cpu and cd.skinner.face_blender.stitcher.solves_on_device:
        # the other device engine on the same frames: what "auto" chose against
        other = "cholespy" if cd.skinner.face_blender.stitcher.engine == "dense" else "dense"
        twin = ws.ContextDeformer(c.mesh, W, c.skeleton, c.examples, device=device, stitch_engine=other)
        per_face_rows(device, c, twin, R, t, rot, rootpos, a)
        # the two engines on the same 8 frames: one result to float32 rounding
        frames = slice(0, 8)
        ours, theirs = (d.deform(rot[frames], rootpos[frames], method="face") for d in (cd, twin))
        harness.record(
            device=str(device),
            case=c.name,
            method=f"context per face: {cd.skinner.face_blender.stitcher.engine} against {other}",
            vertices=n,
            frames=ours.shape[0],
            note=f"max difference {np.abs(ours - theirs).max() / c.mesh.size:.1e} of the size",
        )


def per_face_rows(device, c, cd, R, t, rot, rootpos, a):
    """Context per face, one frame: the blend kernel, the whole frame with a host result,
    and (device stitch engines) the whole frame with everything on the device."""
    n = c.mesh.num_vertices
    engine = cd.skinner.face_blender.stitcher.engine
    pose = cd.skinner.pose(R[:1], t[:1])
    face_q = cd.skinner.face_blender.face_rotations_device(pose)
    a1 = a[:1]
    for blend in ("polar", "linear"):
        blend_t = harness.timeit(lambda: cd.face_matrices_device(face_q, a1, face_blend=blend), device=device)
        whole = harness.host_time(lambda: cd.deform(rot[:1], rootpos[:1], method="face", face_blend=blend))
        harness.record(
            device=str(device),
            case=c.name,
            method=f"context per face ({blend}): blend kernel",
            vertices=n,
            frames=1,
            ms_per_frame=1e3 * blend_t,
            note=f"{c.mesh.num_faces} faces",
        )
        harness.record(
            device=str(device),
            case=c.name,
            method=f"context per face ({blend}): whole frame, {engine} engine",
            vertices=n,
            frames=1,
            ms_per_frame=1e3 * whole,
            note=f"FK + weights + kernels + transfers + solve; {cd.skinner.face_blender.stitcher.free.size} "
            "free vertices",
        )
        if cd.skinner.face_blender.stitcher.solves_on_device:
            a_dev1 = wp.array(a1.astype(np.float32), dtype=wp.float32, device=device)
            on_device = harness.timeit(lambda: cd.faces_device(pose, a_dev1, face_blend=blend), device=device)
            harness.record(
                device=str(device),
                case=c.name,
                method=f"context per face ({blend}): whole frame, result on the device, {engine} engine",
                vertices=n,
                frames=1,
                ms_per_frame=1e3 * on_device,
                ratio=whole / on_device,
                note="faces_device: face rotations, blend, anchors, rhs, solve on the device from the frame's "
                "pose and pose weights; "
                "ratio = the host-result frame (FK, weights, float64 result) / this",
            )
            # the same frame recorded once and replayed (one CUDA graph where every kernel is warp's own)
            try:
                replay = ws.replay.FrameReplay(
                    lambda blend=blend: cd.faces_device(pose, a_dev1, face_blend=blend),
                    device=device,
                    record=cd.skinner.face_blender.stitcher.graph_capturable,
                )
                replayed = harness.timeit(replay.launch, device=device)
                diff = (
                    np.abs(replay.launch().numpy() - cd.faces_device(pose, a_dev1, face_blend=blend).numpy()).max()
                    / c.mesh.size
                )
            except Exception as error:  # a row that says why, and the other rows still written
                harness.record(
                    device=str(device),
                    case=c.name,
                    method=f"context per face ({blend}): whole frame, replayed, {engine} engine",
                    vertices=n,
                    frames=1,
                    note=harness.failure_note(error),
                )
                continue
            harness.record(
                device=str(device),
                case=c.name,
                method=f"context per face ({blend}): whole frame, replayed, {engine} engine",
                vertices=n,
                frames=1,
                ms_per_frame=1e3 * replayed,
                ratio=on_device / replayed,
                note=f"FrameReplay of faces_device, {'one CUDA graph' if replay.recorded else 'not recorded'}; "
                f"ratio = faces_device / replay; max difference {diff:.1e} of the size",
            )


def main():
    args, devices = harness.command_line(__doc__, "context")
    c = harness.load("context-aware")
    for device in devices:
        if not wp.get_device(device).is_cpu:
            harness.bench_copy(device)
        bench_context(device, c)
        harness.write(args, devices)


if __name__ == "__main__":
    main()
