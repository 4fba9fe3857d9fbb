"""The ``warpskin`` commands that inspect, convert and batch: info, retarget, export,
view, batch, fit and bench (render, demo and weights are in cli_render)."""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

from .cli_arguments import CommandError, check_output, motion_clip, weights_for
from .cli_render import TITLES


def cmd_info(args):
    from .animation import Animation
    from .character import load_character
    from .mesh import connected_pieces

    if Path(args.folder).suffix.lower() == ".bvh":
        return _info_motion(args.folder)
    c = load_character(args.folder)
    pieces = connected_pieces(c.mesh.num_vertices, c.mesh.faces)
    print(f"character      {c.name}")
    print(f"vertices       {c.mesh.num_vertices}")
    print(f"faces          {c.mesh.num_faces}")
    print(f"pieces         {pieces.max() + 1}")
    if c.primitives:
        meshes = {}
        for p in c.primitives:
            meshes.setdefault(p.mesh, []).append(p)
        listed = ", ".join(
            f"{name} ({len(ps)} primitive{'s' if len(ps) > 1 else ''}, {sum(p.stop - p.start for p in ps)} vertices"
            f"{'' if ps[0].skinned else ', rigid'})"
            for name, ps in meshes.items()
        )
        print(f"meshes         {listed}")
    print(
        "uvs            "
        f"{'yes' if c.mesh.uvs is not None else 'no'}{', texture ' + c.texture.name if c.texture else ''}"
    )
    if c.weights is not None:
        print(
            f"joints         {c.skeleton.num_bones} (weights from the file, up to "
            f"{int((c.weights > 0).sum(1).max())} per vertex)"
        )
    else:
        print(f"bones          {c.skeleton.num_bones}")
    print(f"roots          {c.skeleton.roots.tolist()}")
    if c.morph_targets.shape[0]:
        print(f"morph targets  {c.morph_targets.shape[0]}")
    if isinstance(c.animation, Animation):
        counts = np.bincount(c.handles[c.handles >= 0], minlength=c.skeleton.num_bones)
        print(f"frames         {c.animation.num_frames}")
        print(f"root motion    {'yes' if np.any(c.animation.root_positions) else 'none (all zero)'}")
        print(
            f"handles        {int((c.handles >= 0).sum())} vertices; bones without any: "
            f"{np.flatnonzero(counts == 0).tolist()}"
        )
        print(f"quaternions    up to {100 * c.quaternion_deviation:.3g}% from unit length (normalized on load)")
        print(f"examples       {len(c.examples)}")
    else:
        listed = ", ".join(f"{name} ({clip.duration:.3g} s)" for name, clip in c.animations.items()) or "none"
        print(f"animations     {listed}")


def _info_motion(path):
    from .alignment import describe
    from .motion import load_motion

    m = load_motion(path)
    d = describe(m)
    roots = [m.joint_names[j] for j in np.flatnonzero(m.parents < 0)]
    print(f"motion         {m.name}")
    print(
        f"joints         {len(m.joint_names)}: "
        f"{', '.join(m.joint_names[:8])}{', ...' if len(m.joint_names) > 8 else ''}"
    )
    print(f"roots          {', '.join(roots)}")
    print(f"frames         {m.num_frames} at {m.fps:.6g} fps ({m.duration:.4g} s)")
    print(f"up axis        {d['up']} (facing {d['forward']})")
    unit = (
        f"{d['unit']} (hips {d['hip_height']:.4g} units above the feet)"
        if d["unit"]
        else f"unknown (hips {d['hip_height']:.4g} units high)"
    )
    print(f"unit           {unit}")


def cmd_retarget(args):
    from .character import load_character

    out = check_output(args.out, (".glb", ".gltf", ".bvh"))
    c = load_character(args.character)
    start = time.perf_counter()
    clip, motion = motion_clip(c, args.motion, args.map, args.animation)
    seconds = time.perf_counter() - start
    if out.suffix.lower() == ".bvh":
        from .motion import save_bvh

        save_bvh(out, c, clip, fps=motion.fps)
    else:
        from .gltf_export import save_gltf

        W = weights_for(c, args.weights, progress=not args.no_progress)
        save_gltf(out, c, weights=W, animations={motion.name: clip})
    print(
        f"wrote {out.resolve()} ({motion.name}: {motion.num_frames} frames of {len(motion.joint_names)} joints onto "
        f"{c.skeleton.num_bones} bones of {c.name}, retargeted in {seconds:.2f} s)"
    )


def cmd_export(args):
    from .character import load_character

    out = check_output(args.out, (".glb", ".gltf", ".usd", ".usdc", ".usda"))
    suffix = out.suffix.lower()
    if suffix in (".glb", ".gltf") and args.method:  # baked frames, as morph targets
        from .baked_gltf import save_baked_gltf
        from .progress import bar

        c = load_character(args.source)
        frames, count = _baked_frames(c, args.method, args)
        start = time.perf_counter()
        progress = bar(count, f"baking {out.name}", enabled=not args.no_progress)
        try:
            save_baked_gltf(
                out, c.mesh, frames, fps=args.fps, normals=args.normals, name=c.name, progress=progress.update
            )
        finally:
            progress.close()
        print(
            f"wrote {out.resolve()} ({count} baked frames of {TITLES[args.method]}, {c.mesh.num_vertices} vertices, "
            f"in {time.perf_counter() - start:.1f} s)"
        )
        return
    if suffix in (".glb", ".gltf"):
        from .gltf_export import save_gltf

        c = load_character(args.source)
        W = weights_for(c, args.weights, progress=not args.no_progress)
        start = time.perf_counter()
        save_gltf(out, c, weights=W, max_influences=args.max_influences)
        print(
            f"wrote {out.resolve()} ({c.mesh.num_vertices} vertices, {c.skeleton.num_bones} joints, "
            f"{len(c.animations)} animation{'s' if len(c.animations) != 1 else ''}, in "
            f"{time.perf_counter() - start:.2f} s)"
        )
        return
    from .usd_export import check_usd_path, save_usd

    check_usd_path(out)  # before any work: usd-core present
    method = args.method or "dqs"
    c = load_character(args.source)
    from .memory import check_file_fits
    from .playback import frame_count

    planned = frame_count(c.clip(args.animation), fps=args.fps, duration=args.duration)
    check_file_fits(out, planned * c.mesh.num_vertices * 12.0 * (2 if args.normals else 1), str(out))
    from .progress import bar

    frames, count = _baked_frames(c, method, args)
    start = time.perf_counter()
    progress = bar(count, f"baking {out.name}", enabled=not args.no_progress)
    try:
        save_usd(out, frames, c.mesh, fps=args.fps, normals=args.normals, name=c.name, progress=progress.update)
    finally:
        progress.close()
    print(
        f"wrote {out.resolve()} ({count} frames of {TITLES[method]}, {c.mesh.num_vertices} vertices, in "
        f"{time.perf_counter() - start:.1f} s)"
    )


def cmd_view(args):
    from .character import load_character
    from .viewer import view

    out = check_output(args.out, (".html", ".htm"))
    c = load_character(args.source)
    animation = args.animation
    if args.motion:
        animation, _ = motion_clip(c, args.motion, args.map)
    W = weights_for(c, args.weights, progress=not args.no_progress) if args.weights else None
    start = time.perf_counter()
    view(
        c,
        methods=args.methods,
        animation=animation,
        fps=args.fps,
        duration=args.duration,
        out=out,
        weights=W,
        device=args.device,
    )
    print(
        f"wrote {out.resolve()} ({', '.join(args.methods)}; {out.stat().st_size / 1e6:.1f} MB, in "
        f"{time.perf_counter() - start:.1f} s)"
    )
    if args.open:
        import webbrowser

        webbrowser.open(out.resolve().as_uri())


def _baked_frames(character, method, args, chunk=16):
    """(iterator of (l, n, 3) chunks, frame count) for a bake."""
    from .jobs import method_frames
    from .playback import frame_times

    if method not in ("lbs", "dqs", "face", "context", "context-face"):
        raise CommandError(
            f"--method must be one of lbs, dqs, face, context, context-face for a bake, found {method!r}"
        )
    clip = character.clip(args.animation)
    times = frame_times(clip, fps=args.fps, duration=args.duration)
    W = weights_for(character, args.weights, progress=not args.no_progress)
    own = args.weights is None and character.weights is not None
    return method_frames(character, method, clip, times, W, None if own else 4, args.device, chunk), times.size


BENCHMARKS = (
    "run",
    "gltf",
    "export",
    "batched",
    "faces",
    "anchoring",
    "memory",
    "fitting",
    "blender_check",
    "auto_weights",
    "context",
    "store_probe",
    "layout_probe",
    "sass_loops",
    "bvh",
    "batch",
    "peers",
    "locality",
    "viewer",
    "repeat",
)


def cmd_batch(args):
    from .batches import batch

    if args.workers is not None and args.workers < 1:
        raise CommandError(f"--workers must be at least 1, found {args.workers}")
    engine = "local" if args.ray is None else "ray"
    try:
        report = batch(
            args.jobs,
            engine=engine,
            address=args.ray or None,
            workers=args.workers,
            gpus_per_job=args.gpus_per_job,
            report=args.report,
            progress=not args.no_progress,
        )
    except ImportError as err:  # Ray not installed
        raise CommandError(str(err)) from None
    for result in report.failed:
        print(f"warpskin: failed: {result.output or '(no output)'}: {result.reason}", file=sys.stderr)
    where = f"; report {report.path}" if report.path else ""
    print(f"{report.summary()}{where}")
    return 1 if report.failed else 0


def cmd_fit(args):
    from .character import load_character
    from .fitting import fit_pose
    from .io import read_obj, write_dmat
    from .skinning import Skinner

    out = check_output(args.out, (".dmat",))
    rootpos = Path(args.rootpos) if args.rootpos else out.with_name(f"{out.stem}-rootpos.dmat")
    check_output(rootpos, (".dmat",))
    c = load_character(args.folder)
    n = c.mesh.num_vertices
    targets = []
    for path in args.targets:
        mesh = read_obj(path)
        if mesh.num_vertices != n:
            raise CommandError(
                f"{path}: {mesh.num_vertices} vertices, the character's rest mesh {n} (a target lists the same "
                "vertices in the same order)"
            )
        targets.append(mesh.vertices)
    W = weights_for(c, args.weights, progress=not args.no_progress)
    skinner = Skinner(c.mesh, W, skeleton=c.skeleton, device=args.device)
    start = time.perf_counter()
    fit = fit_pose(
        skinner, np.stack(targets), method=args.method, root_translation=not args.fixed_root, iterations=args.iterations
    )
    seconds = time.perf_counter() - start
    write_dmat(out, fit.rotations.reshape(-1, 4))
    write_dmat(rootpos, fit.root_position)
    size = c.skeleton.size
    for path, rms, steps in zip(args.targets, fit.residual, fit.iterations):
        print(f"{path}: RMS distance {rms:.4g} ({100 * rms / size:.3g}% of the skeleton's size) after {steps} steps")
    print(
        f"wrote {out.resolve()} ({len(targets)} x {c.skeleton.num_bones} rotations, {args.method.upper()}) and "
        f"{rootpos.resolve()} "
        f"(root positions) in {seconds:.2f} s"
    )


def cmd_bench(args):
    import importlib.util
    import runpy

    rest = list(args.rest)
    name = rest.pop(0) if rest and not rest[0].startswith("-") else "run"
    if rest and rest[0] == "--":
        rest.pop(0)
    if name not in BENCHMARKS:
        raise CommandError(f"no benchmark {name!r}; choose one of {', '.join(BENCHMARKS)}")
    spec = importlib.util.find_spec("warpskin.bench")  # installed, or mapped from bench/ in a checkout
    folder = (
        Path(spec.submodule_search_locations[0])
        if spec and spec.submodule_search_locations
        else Path(__file__).resolve().parent.parent / "bench"
    )
    script = folder / f"{name}.py"
    if not script.is_file():
        raise CommandError(f"{script}: the benchmark is missing from this installation")
    argv, path = sys.argv, list(sys.path)
    sys.argv = [str(script)] + rest
    sys.path.insert(0, str(folder))  # as `python bench/NAME.py` has it: the benchmarks import their harness by name
    try:
        runpy.run_path(str(script), run_name="__main__")
    finally:
        sys.argv, sys.path[:] = argv, path
