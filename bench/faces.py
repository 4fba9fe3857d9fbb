"""Per-face blending with Poisson stitching on the hand (4.8k vertices) and the hand
upsampled to 306k: rotation and right-hand-side kernels, the solve, the whole frame
with the current engine (on a GPU the dense inverse for small systems, else CHOLMOD
through cholespy, on the device) against the host SuperLU engine and the other device
engine, and 32 frames in one call.

    python bench/faces.py [--devices cpu,cuda:0] [--vertices 300000] [--out NAME]
"""

from __future__ import annotations

import harness
import numpy as np
import warp as wp

import warpskin as ws
from warpskin import sparse_solve


@wp.kernel(enable_backward=False)
def do_nothing(x: wp.array(dtype=float)):
    """An empty kernel: what one launch costs before any work (the launch floor row)."""
    pass


def launch_floor(device, label, sk, pose):
    """How many kernels one faces_device frame launches, and how long that many empty
    launches take: the frame's floor without CUDA graphs, whatever the kernels do."""
    count = [0]
    real_launch = wp.launch

    def counting_launch(*args, **kwargs):
        count[0] += 1
        return real_launch(*args, **kwargs)

    wp.launch = counting_launch
    try:
        sk.faces_device(pose)
        wp.synchronize_device(device)
    finally:
        wp.launch = real_launch
    dummy = wp.zeros(1, dtype=float, device=device)
    empty = harness.timeit(
        lambda: [wp.launch(do_nothing, 1, inputs=[dummy], device=device) for _ in range(count[0])], device=device
    )
    harness.record(
        device=str(device),
        case=label,
        method="face: launch floor of one frame",
        vertices=sk.mesh.num_vertices,
        frames=1,
        ms_per_frame=1e3 * empty,
        note=f"faces_device launches {count[0]} kernels per frame ({sk.face_blender.face_stitcher.engine} engine; "
        f"an external solver's own launches not counted); as many empty launches take this long",
    )


def replay_rows(device, label, sk, pose, resident):
    """The frame of faces_device as a FrameReplay (one CUDA graph with the dense engine):
    the replay alone, and a new pose uploaded (BonePose.update) before it."""
    own = sk.pose(pose.host_rotations, pose.host_translations)  # updated in place below; the caller's pose stays
    replay = sk.faces_replay(own)
    diff = np.abs(replay.launch().numpy() - sk.faces_device(pose).numpy()).max() / sk.mesh.size
    how = "one CUDA graph" if replay.recorded else "not recorded: faces_device each launch"
    replayed = harness.timeit(replay.launch, device=device)
    harness.record(
        device=str(device),
        case=label,
        method="face: whole frame, replayed",
        vertices=sk.mesh.num_vertices,
        frames=pose.num_frames,
        ms_per_frame=1e3 * replayed / pose.num_frames,
        ratio=resident / replayed,
        note=f"Skinner.faces_replay, {how}; ratio = faces_device / replay; max difference {diff:.1e} of the size",
    )

    def new_pose_then_replay():
        own.update(pose.host_rotations, pose.host_translations)
        return replay.launch()

    uploaded = harness.timeit(new_pose_then_replay, device=device)
    harness.record(
        device=str(device),
        case=label,
        method="face: whole frame, new pose + replayed",
        vertices=sk.mesh.num_vertices,
        frames=pose.num_frames,
        ms_per_frame=1e3 * uploaded / pose.num_frames,
        ratio=resident / uploaded,
        note=f"BonePose.update (host transforms uploaded, converted) + the replay ({how}); ratio = faces_device / this",
    )


def bench_faces(device, label, sk, pose):
    """Per-face: rotation kernel, rhs kernel, and the solve, against one back-substitution."""
    st = sk.face_blender.face_stitcher
    m, n = sk.mesh.num_faces, sk.mesh.num_vertices
    face_q = wp.empty(m, dtype=wp.quat, device=sk.device)
    rot = harness.timeit(lambda: sk.face_blender.face_rotations_device(pose, face_q), device=sk.device)
    # screening (the default) pulls toward DQS positions: their kernel is timed in the whole-frame rows
    targets = sk.face_blender.screening_targets_device(pose)
    rhs = harness.timeit(lambda: st.right_hand_side(face_q, 1, targets), device=sk.device)
    fixed = sk.face_blender.anchor_positions(pose)
    rhs_host = st.right_hand_side(face_q, 1, targets).numpy().reshape(1, n, 3).astype(np.float64)
    solve = harness.host_time(lambda: st.solve(rhs_host, fixed))
    B = np.random.default_rng(0).normal(size=(st.free.size, 3))
    superlu = sparse_solve.superlu_spd(st.free_system)
    backsub = harness.host_time(lambda: superlu.solve(B))
    whole = harness.host_time(lambda: sk.faces(pose))
    harness.record(
        device=str(device),
        case=label,
        method="face: rotations kernel",
        vertices=n,
        frames=1,
        ms_per_frame=1e3 * rot,
        note=f"{m} faces",
    )
    harness.record(
        device=str(device),
        case=label,
        method="face: rhs kernel",
        vertices=n,
        frames=1,
        ms_per_frame=1e3 * rhs,
        note=f"with the screening term (mu = {sk.screening:g})" if sk.screening else "",
    )
    harness.record(
        device=str(device),
        case=label,
        method="face: solve",
        vertices=n,
        frames=1,
        ms_per_frame=1e3 * solve,
        ratio=solve / backsub,
        note=f"ratio = solve / one back-substitution ({1e3 * backsub:.3g} ms)",
    )
    harness.record(
        device=str(device),
        case=label,
        method="face: whole frame",
        vertices=n,
        frames=1,
        ms_per_frame=1e3 * whole,
        ratio=whole / backsub,
        note=f"kernels (DQS targets included) + transfers + solve ({st.engine}), host float64 result; ratio vs "
        "one SuperLU back-substitution",
    )
    if st.solves_on_device:
        resident = harness.timeit(lambda: sk.faces_device(pose), device=sk.device)
        harness.record(
            device=str(device),
            case=label,
            method="face: whole frame, result on the device",
            vertices=n,
            frames=1,
            ms_per_frame=1e3 * resident,
            ratio=whole / resident,
            note="faces_device: rotations, anchors, rhs, solve, all on the device; ratio = host-result frame / this",
        )
        launch_floor(device, label, sk, pose)
        if wp.get_device(device).is_cuda:  # CPU launches run their kernels before returning: no host-only time to take
            host = harness.host_time(
                lambda: sk.faces_device(pose), repeats=7, warmup=2, before=lambda: wp.synchronize_device(device)
            )
            harness.record(
                device=str(device),
                case=label,
                method="face: host side of one frame",
                vertices=n,
                frames=1,
                ms_per_frame=1e3 * host,
                note="faces_device returning on an idle GPU, its launches queued and nothing synchronized: the "
                "Python and "
                "driver time a CUDA graph replaces",
            )
        try:
            replay_rows(device, label, sk, pose, resident)
        except Exception as error:  # a row that says why, and the other rows still written
            harness.record(
                device=str(device),
                case=label,
                method="face: whole frame, replayed",
                vertices=n,
                frames=1,
                note=harness.failure_note(error),
            )
    # the same frame with the host SuperLU engine (the stitch before cholespy)
    lu_stitcher = ws.Skinner(
        sk.mesh,
        sk.weights,
        skeleton=sk.skeleton,
        device=sk.device,
        anchoring=sk.anchoring,
        stitch_engine="superlu",
        screening=sk.screening,
    ).face_blender.face_stitcher

    def superlu_frame():
        return lu_stitcher.stitch(
            sk.face_blender.face_transforms_device(pose), fixed, sk.face_blender.screening_targets_device(pose)
        )

    whole_lu = harness.host_time(superlu_frame)
    harness.record(
        device=str(device),
        case=label,
        method="face: whole frame, SuperLU engine",
        vertices=n,
        frames=1,
        ms_per_frame=1e3 * whole_lu,
        ratio=whole / whole_lu,
        note=f"ratio = {st.engine} whole frame / SuperLU whole frame",
    )
    if pose.num_frames == 1 and st.solves_on_device:
        batch = 32
        R = np.repeat(pose.host_rotations, batch, axis=0)
        t = np.repeat(pose.host_translations, batch, axis=0)
        pose32 = sk.pose(R, t)
        whole32 = harness.host_time(lambda: sk.faces(pose32), repeats=3)
        harness.record(
            device=str(device),
            case=label,
            method="face: 32 frames in one call",
            vertices=n,
            frames=batch,
            ms_per_frame=1e3 * whole32 / batch,
            note=f"{1e3 * whole32:.4g} ms for all {batch} frames ({st.engine}), host float64 result",
        )
        resident32 = harness.timeit(lambda: sk.faces_device(pose32), device=sk.device, repeats=5)
        harness.record(
            device=str(device),
            case=label,
            method="face: 32 frames in one call, result on the device",
            vertices=n,
            frames=batch,
            ms_per_frame=1e3 * resident32 / batch,
            ratio=whole32 / resident32,
            note=f"{1e3 * resident32:.4g} ms for all {batch} frames (faces_device); ratio = host-result call / this",
        )
        # the other device engine where it applies, on the same frames: what "auto" chose against
        for other in {"dense", "cholespy"} - {st.engine}:
            if other == "dense" and st.free.size > sparse_solve.DENSE_MAX_FREE:
                continue
            twin = ws.Skinner(
                sk.mesh,
                sk.weights,
                skeleton=sk.skeleton,
                device=sk.device,
                anchoring=sk.anchoring,
                stitch_engine=other,
                screening=sk.screening,
            )
            for frames, p in ((1, pose), (batch, pose32)):
                sec = harness.timeit(lambda p=p: twin.faces_device(p), device=sk.device, repeats=5)
                mine = resident if frames == 1 else resident32
                diff = np.abs(twin.faces_device(p).numpy() - sk.faces_device(p).numpy()).max() / sk.mesh.size
                harness.record(
                    device=str(device),
                    case=label,
                    method=f"face: {frames} frame{'s' * (frames > 1)}, result on the device, {other} engine",
                    vertices=n,
                    frames=frames,
                    ms_per_frame=1e3 * sec / frames,
                    ratio=sec / mine,
                    note=f"ratio = {other} / {st.engine} (the auto choice, {st.free.size} free vertices); max "
                    f"difference {diff:.1e} of the size",
                )


def main():
    args, devices = harness.command_line(
        __doc__, "faces", lambda p: p.add_argument("--vertices", type=int, default=300000)
    )
    hand = harness.load("hand")
    W = ws.harmonic_weights(hand.mesh, hand.handles, skeleton=hand.skeleton, unhandled="nearest")
    big = ws.Mesh(*ws.mesh.upsample(hand.mesh.vertices, hand.mesh.faces, args.vertices))
    W_big = ws.harmonic_weights(big, ws.select_handles(big, hand.skeleton), num_bones=hand.skeleton.num_bones)
    for device in devices:
        R, t = ws.forward_kinematics(hand.skeleton, hand.animation.rotations[1:2], device=device)
        for label, mesh, weights in (("hand", hand.mesh, W), ("hand upsampled", big, W_big)):
            sk = ws.Skinner(mesh, weights, skeleton=hand.skeleton, device=device)
            bench_faces(device, label, sk, sk.pose(R, t))
            harness.write(args, devices)


if __name__ == "__main__":
    main()
