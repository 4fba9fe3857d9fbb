"""The ``warpskin`` command: demo, info, weights, render, export, retarget, batch, fit, bench.

Bad input prints one line ``warpskin: error: ...`` on stderr and exits with 2.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import threading
import time
import warnings
from pathlib import Path

import numpy as np

from .memory import check_frames_fit
from .progress import check_interrupt, interrupt_now, interrupted

METHODS = ("skeleton", "lbs", "dqs", "face", "context", "context-face")
MIN_DEFAULT_DURATION = 2.0
TITLES = {
    "skeleton": "skeleton",
    "lbs": "LBS",
    "dqs": "DQS",
    "face": "per-face",
    "context": "context (per vertex)",
    "context-face": "context (per face)",
}


class CommandError(ValueError):
    pass


def _size(text: str):
    try:
        w, h = (int(v) for v in text.lower().split("x"))
        if w < 16 or h < 16:
            raise ValueError
        return w, h
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT (at least 16x16), found {text!r}") from None


def check_output(path, suffixes) -> Path:
    """The output path, checked before any work: a known extension, an existing and
    writable folder (CommandError naming the final path otherwise)."""
    out = Path(path)
    if out.suffix.lower() not in suffixes:
        raise CommandError(
            f"{out}: the output must end in {' or '.join(suffixes)}, found {out.suffix or 'no extension'!r}"
        )
    folder = out.parent if str(out.parent) else Path(".")
    if out.is_dir():
        raise CommandError(f"{out}: is a folder; name the file to write")
    _outputs.append(out)
    if not folder.is_dir():
        raise CommandError(f"{out}: the folder {folder} does not exist")
    if not os.access(folder, os.W_OK):
        raise CommandError(f"{out}: the folder {folder} is not writable")
    return out


def _finite_number(text: str, fits, expected: str) -> float:
    """An option's number: finite and ``fits(value)``, else argparse's one-line error."""
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not (np.isfinite(value) and fits(value)):
        raise argparse.ArgumentTypeError(f"expected {expected}, found {text!r}")
    return value


def _positive_fps(text: str) -> float:
    return _finite_number(text, lambda v: v > 0, "a positive number of frames per second")


def _positive_number(text: str) -> float:
    return _finite_number(text, lambda v: v > 0, "a positive number")


def _duration(text: str) -> float:
    return _finite_number(text, lambda v: v >= 0, "a duration in seconds, 0 or more")


def _one_line_warnings():
    def show(message, category, filename, lineno, file=None, line=None):
        print(f"warpskin: warning: {message}", file=sys.stderr)

    warnings.showwarning = show


def _weights_for(character, weights_file=None, *, progress=True):
    """(n, K) weights: a file's, automatic ones (``weights_file="auto"``), the glTF
    file's own, or harmonic weights from the handles."""
    from .playback import default_weights
    from .progress import bar
    from .weights import load_weights

    if weights_file == "auto":
        from .automatic_weights import auto_weights

        solving = bar(
            character.skeleton.num_bones,
            f"automatic weights, {character.mesh.num_vertices} vertices",
            unit="bone",
            enabled=progress,
        )
        try:
            return auto_weights(character.mesh, character.skeleton, progress=solving.update)
        finally:
            solving.close()
    if weights_file:
        return load_weights(
            weights_file, num_vertices=character.mesh.num_vertices, num_bones=character.skeleton.num_bones
        )
    if character.weights is not None:
        return character.weights
    solving = bar(
        character.skeleton.num_bones,
        f"harmonic weights, {character.mesh.num_vertices} vertices",
        unit="bone",
        enabled=progress,
    )
    try:
        return default_weights(character, progress=solving.update)
    finally:
        solving.close()


def render_character(
    character,
    methods,
    out,
    *,
    animation=None,
    duration=None,
    fps=30.0,
    size=(640, 480),
    device=None,
    weights_file=None,
    progress=True,
    face_blend="polar",
    skeleton=False,
    color_by_difference=None,
):
    """Animate ``character`` with each method (side by side) into ``out``; the posed
    skeleton is drawn over every panel with ``skeleton`` (always over "skeleton");
    ``color_by_difference`` (a method) paints each other panel with its per-vertex
    distance to that method's frames, as a share of the size."""
    from .playback import bone_pose, frame_times, influence_count, posed_joints
    from .render import Panel, render_video
    from .skinning import Skinner

    clip = character.clip(animation)
    if duration is None:
        # characters with a few reference frames (2 for hand and cylinder) still play for 2 s
        duration = max(clip.duration, MIN_DEFAULT_DURATION)
    # the frames' memory, before any of it is allocated
    check_frames_fit(int(round(duration * fps)) + 1, character.mesh.num_vertices, len(methods) + 1, str(out))
    times = frame_times(clip, fps=fps, duration=duration)
    pose = bone_pose(character, clip, times, device=device)
    heads, tails = posed_joints(character.skeleton, pose)
    context = any(m.startswith("context") for m in methods + [color_by_difference or ""])
    if context and not character.examples:
        raise CommandError(
            f"{character.name}: --method context needs example poses (egN.obj with egN.dmat) in the character folder"
        )
    skinner = deformer = anim = None
    if methods:
        W = _weights_for(character, weights_file, progress=progress)
        own = weights_file is None and character.weights is not None
        skinner = Skinner(
            character.mesh,
            W,
            skeleton=character.skeleton,
            device=device,
            max_influences=influence_count(W) if own else 4,
        )
        if context:
            from .context import ContextDeformer

            anim = clip.resample(duration=duration, fps=fps, device=device)
            deformer = ContextDeformer(character.mesh, W, character.skeleton, character.examples, device=device)
    frames_of = {}
    for m in methods + ([color_by_difference] if color_by_difference and color_by_difference not in methods else []):
        frames_of[m] = _method_frames(m, character, clip, times, pose, skinner, deformer, anim, face_blend)
    reference = frames_of.get(color_by_difference)
    extent = max(character.mesh.size, 1e-12)
    top = (
        max(
            (
                np.percentile(np.linalg.norm(frames_of[m] - reference, axis=-1), 99) / extent * 100
                for m in methods
                if m != color_by_difference
            ),
            default=1.0,
        )
        if reference is not None
        else None
    )
    panels = []
    for m in methods:
        frames = frames_of[m]
        scalars = None
        if reference is not None and m != color_by_difference:
            scalars = np.linalg.norm(frames - reference, axis=-1) / extent * 100
        tex = character.texture if character.mesh.uvs is not None else None
        draw = skeleton or m == "skeleton"
        panels.append(
            Panel(
                frames,
                character.mesh.faces,
                TITLES[m] if len(methods) > 1 else "",
                heads if draw else None,
                tails if draw else None,
                uvs=character.mesh.uvs,
                face_uvs=character.mesh.face_uvs,
                texture=tex if scalars is None else None,
                mesh_opacity=0.35 if m == "skeleton" else 1.0,
                scalars=scalars,
                scalar_range=(0.0, max(top or 1.0, 1e-6)),
                scalar_title=f"% to {TITLES[color_by_difference]}" if scalars is not None else "",
            )
        )
    start = time.perf_counter()
    path = render_video(panels, out, fps=fps, size=size, ground=True, progress=progress)
    return path, times.size, time.perf_counter() - start


def _method_frames(m, character, clip, times, pose, skinner, deformer, anim, face_blend):
    """(L, n, 3) frames of one method for render_character."""
    from .playback import deform

    if m == "context":
        return deformer.deform(anim.rotations, anim.root_positions)
    if m == "context-face":
        return deformer.deform(anim.rotations, anim.root_positions, method="face", face_blend=face_blend)
    if m == "skeleton":  # the posed mesh, translucent under its skeleton
        return deform(skinner, character, clip, times, "lbs", pose)
    return deform(skinner, character, clip, times, m, pose)


def cmd_demo(args):
    from .demo import demo_character

    check_output(args.out, (".mp4", ".gif"))
    character = demo_character()
    path, frames, seconds = render_character(
        character,
        ["lbs", "dqs", "face"],
        args.out,
        duration=args.duration,
        fps=args.fps,
        size=args.size,
        device=args.device,
        progress=not args.no_progress,
    )
    print(f"wrote {path.resolve()} ({frames} frames, LBS | DQS | per-face, rendered in {seconds:.1f} s)")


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
        f"uvs            {'yes' if c.mesh.uvs is not None else 'no'}{', texture ' + c.texture.name if c.texture else ''}"
    )
    if c.weights is not None:
        print(
            f"joints         {c.skeleton.num_bones} (weights from the file, up to {int((c.weights > 0).sum(1).max())} per vertex)"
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
            f"handles        {int((c.handles >= 0).sum())} vertices; bones without any: {np.flatnonzero(counts == 0).tolist()}"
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
        f"joints         {len(m.joint_names)}: {', '.join(m.joint_names[:8])}{', ...' if len(m.joint_names) > 8 else ''}"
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


def _motion_clip(character, motion_path, map_path=None, animation=None):
    """A character's clip from a motion file (retargeted), and the motion."""
    import json

    from .motion import load_motion
    from .retargeting import retarget

    mapping = None
    if map_path:
        try:
            mapping = json.loads(Path(map_path).read_text())
        except (OSError, ValueError) as err:
            raise CommandError(
                f"{map_path}: cannot read the joint map ({err}); it is a JSON object of target joint -> source joint"
            )
        if not isinstance(mapping, dict) or not all(
            isinstance(k, str) and isinstance(v, str) for k, v in mapping.items()
        ):
            raise CommandError(
                f"{map_path}: the joint map must be a JSON object of target joint name -> source joint name"
            )
    motion = load_motion(motion_path, animation=animation)
    return retarget(motion, character, mapping=mapping), motion


def cmd_retarget(args):
    from .character import load_character

    out = check_output(args.out, (".glb", ".gltf", ".bvh"))
    c = load_character(args.character)
    start = time.perf_counter()
    clip, motion = _motion_clip(c, args.motion, args.map, args.animation)
    seconds = time.perf_counter() - start
    if out.suffix.lower() == ".bvh":
        from .motion import save_bvh

        save_bvh(out, c, clip, fps=motion.fps)
    else:
        from .gltf_export import save_gltf

        W = _weights_for(c, args.weights, progress=not args.no_progress)
        save_gltf(out, c, weights=W, animations={motion.name: clip})
    print(
        f"wrote {out.resolve()} ({motion.name}: {motion.num_frames} frames of {len(motion.joint_names)} joints onto "
        f"{c.skeleton.num_bones} bones of {c.name}, retargeted in {seconds:.2f} s)"
    )


def cmd_weights(args):
    from .character import load_character
    from .handles import select_handles
    from .weights import harmonic_weights, save_weights

    check_output(args.out, (".npz", ".dmat"))
    if args.png:
        check_output(args.png, (".png",))
    if args.auto and args.select:
        raise CommandError("--auto selects its own handles; pass --auto or --select, not both")
    c = load_character(args.folder)
    if c.weights is not None and not (args.select or args.auto):
        raise CommandError(
            f"{args.folder}: a glTF rig has no handle file; pass --auto for automatic weights or --select to select "
            "handles geometrically (its own weights need no solve: warpskin render uses them)"
        )
    from .progress import bar

    start = time.perf_counter()
    kind = "automatic" if args.auto else "harmonic"
    solving = bar(
        c.skeleton.num_bones,
        f"{kind} weights, {c.mesh.num_vertices} vertices",
        unit="bone",
        enabled=not args.no_progress,
    )
    try:
        if args.auto:
            from .automatic_weights import auto_handles, auto_weights

            W = auto_weights(c.mesh, c.skeleton, laplacian=args.laplacian or "intrinsic", progress=solving.update)
            handles = auto_handles(c.mesh, c.skeleton) if args.png else None  # only the --png view draws them
        else:
            handles = select_handles(c.mesh, c.skeleton) if args.select else c.handles
            W = harmonic_weights(
                c.mesh,
                handles,
                skeleton=c.skeleton,
                unhandled="nearest",
                progress=solving.update,
                laplacian=args.laplacian or "cotan",
            )
    finally:
        solving.close()
    save_weights(args.out, W)
    if args.auto:
        from .automatic_weights import co_headed_groups

        # their zero columns are by design: say so, lest they look like a failed solve
        for group in co_headed_groups(c.skeleton, c.mesh.vertices):
            others = ", ".join(str(int(b)) for b in group[1:])
            print(
                f"bones {others} share bone {int(group[0])}'s head inside the body: they weigh nothing, bone {int(group[0])} "
                "carries that part of the body"
            )
    if args.png:
        from .render import render_weights

        bones = [int(b) for b in np.argsort(-W.sum(axis=0))[:3]]  # the three bones with the most weight
        render_weights(c.mesh, W, handles=handles, bones=bones, out=args.png, size=(360, 360))
        print(f"wrote {Path(args.png).resolve()} (handles, and the weights of bones {bones})")
    print(
        f"wrote {Path(args.out).resolve()} ({W.shape[0]} x {W.shape[1]} weights, solved in {time.perf_counter() - start:.2f} s)"
    )


def cmd_render(args):
    from .character import load_character

    methods = [args.method] + [m for m in (args.compare or []) if m != args.method]
    check_output(args.out, (".mp4", ".gif"))
    c = load_character(args.folder)
    animation = args.animation
    if args.motion:
        animation, _ = _motion_clip(c, args.motion, args.map)
    elif args.map:
        raise CommandError("--map goes with --motion (the joints of the motion to retarget)")
    path, frames, seconds = render_character(
        c,
        methods,
        args.out,
        animation=animation,
        duration=args.duration,
        fps=args.fps,
        size=args.size,
        device=args.device,
        weights_file=args.weights,
        progress=not args.no_progress,
        face_blend=args.face_blend,
        skeleton=args.skeleton,
        color_by_difference=args.color_by_difference,
    )
    print(
        f"wrote {path.resolve()} ({frames} frames, {' | '.join(TITLES[m] for m in methods)}, {frames / seconds:.1f} frames/s)"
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
        W = _weights_for(c, args.weights, progress=not args.no_progress)
        start = time.perf_counter()
        save_gltf(out, c, weights=W, max_influences=args.max_influences)
        print(
            f"wrote {out.resolve()} ({c.mesh.num_vertices} vertices, {c.skeleton.num_bones} joints, "
            f"{len(c.animations)} animation{'s' if len(c.animations) != 1 else ''}, in {time.perf_counter() - start:.2f} s)"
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
        f"wrote {out.resolve()} ({count} frames of {TITLES[method]}, {c.mesh.num_vertices} vertices, in {time.perf_counter() - start:.1f} s)"
    )


def cmd_view(args):
    from .character import load_character
    from .viewer import view

    out = check_output(args.out, (".html", ".htm"))
    c = load_character(args.source)
    animation = args.animation
    if args.motion:
        animation, _ = _motion_clip(c, args.motion, args.map)
    W = _weights_for(c, args.weights, progress=not args.no_progress) if args.weights else None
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
        f"wrote {out.resolve()} ({', '.join(args.methods)}; {out.stat().st_size / 1e6:.1f} MB, in {time.perf_counter() - start:.1f} s)"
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
    W = _weights_for(character, args.weights, progress=not args.no_progress)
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
                f"{path}: {mesh.num_vertices} vertices, the character's rest mesh {n} (a target lists the same vertices in the same order)"
            )
        targets.append(mesh.vertices)
    W = _weights_for(c, args.weights, progress=not args.no_progress)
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
        f"wrote {out.resolve()} ({len(targets)} x {c.skeleton.num_bones} rotations, {args.method.upper()}) and {rootpos.resolve()} "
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


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="warpskin", description="Skeletal animation of triangle meshes with NVIDIA Warp kernels."
    )
    sub = parser.add_subparsers(dest="command", required=True)

    def video_options(p, out_default=None):
        p.add_argument("--out", required=out_default is None, default=out_default, help="output video, .mp4 or .gif")
        timing = p.add_mutually_exclusive_group()
        timing.add_argument(
            "--duration",
            type=_duration,
            help="play the animation over this many seconds (default: its own length, at least 2 s)",
        )
        p.add_argument("--fps", type=_positive_fps, default=30.0, help="frames per second of the video (default 30)")
        p.add_argument(
            "--size", type=_size, default=(640, 480), help="size of each panel, WIDTHxHEIGHT (default 640x480)"
        )
        p.add_argument("--device", default=None, help="Warp device, e.g. cpu or cuda:0 (default: Warp's default)")
        p.add_argument("--no-progress", action="store_true", help="no progress bar")

    p = sub.add_parser("demo", help="render the built-in arm: LBS | DQS | per-face")
    video_options(p, out_default="demo.mp4")
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser("info", help="describe a character folder, a glTF file or a BVH motion")
    p.add_argument(
        "folder",
        help="folder with rest.obj, rest.skel, handles.dmat, pose.dmat, rootpos.dmat, a .gltf/.glb file or a .bvh file",
    )
    p.set_defaults(func=cmd_info)

    p = sub.add_parser("weights", help="solve harmonic weights and save them (.npz or .dmat)")
    p.add_argument("folder", help="character folder, or a .gltf/.glb file with --select")
    p.add_argument("--out", required=True, help="output file, .npz or .dmat")
    p.add_argument(
        "--auto",
        action="store_true",
        help="automatic weights (warpskin.auto_weights: bones clipped to the inside of the mesh, intrinsic Laplacian)",
    )
    p.add_argument("--select", action="store_true", help="select handles geometrically instead of reading handles.dmat")
    p.add_argument(
        "--laplacian",
        choices=("cotan", "intrinsic"),
        default=None,
        help="cotan (default, as igl.harmonic; --auto: intrinsic) or intrinsic (intrinsic Delaunay: weights stay in [0, 1] on any mesh)",
    )
    p.add_argument("--png", help="also draw the handles and the three heaviest bones' weights to this .png")
    p.add_argument("--no-progress", action="store_true", help="no progress messages")
    p.set_defaults(func=cmd_weights)

    p = sub.add_parser("render", help="render a character's animation to a video")
    p.add_argument("folder", help="character folder or .gltf/.glb file")
    p.add_argument("--animation", help="which animation of a glTF file, by name or index (default: the first)")
    p.add_argument(
        "--method",
        choices=METHODS,
        default="lbs",
        help="deformation to show (default lbs); context and context-face learn from the folder's example poses",
    )
    p.add_argument("--compare", nargs="+", choices=METHODS, help="more methods, side by side with --method")
    p.add_argument(
        "--weights", help="weights file (.npz/.dmat) instead of solving them, or 'auto' for automatic weights"
    )
    p.add_argument(
        "--skeleton",
        action="store_true",
        help="draw the posed skeleton over every panel (--method skeleton always does)",
    )
    p.add_argument(
        "--color-by-difference",
        choices=METHODS,
        metavar="METHOD",
        help="paint each other panel with its per-vertex distance to METHOD's frames (%% of the size)",
    )
    p.add_argument(
        "--motion", help="play a motion from another file instead (.bvh, or a .glb/.gltf's first animation), retargeted"
    )
    p.add_argument(
        "--map",
        help="with --motion: a JSON object of character joint -> motion joint, over the names matched automatically",
    )
    p.add_argument(
        "--face-blend",
        choices=("polar", "linear"),
        default="polar",
        help="context-face: blend the examples' gradients as polar factors (Eq. 10, default) or linearly (Eq. 9)",
    )
    video_options(p)
    p.set_defaults(func=cmd_render)

    p = sub.add_parser(
        "export",
        help="write the rig as glTF (.glb/.gltf), or bake a method's frames to USD (.usd/.usdc/.usda) "
        "or to glTF morph targets (--method with .glb/.gltf)",
    )
    p.add_argument("source", help="character folder or .gltf/.glb file")
    p.add_argument(
        "--out",
        required=True,
        help="x.glb / x.gltf: rig, skin and animations (with --method: baked frames); "
        "x.usd / x.usdc / x.usda: baked frames",
    )
    p.add_argument(
        "--method", choices=METHODS[1:], help="bake this deformation (USD default dqs; glTF: baked only with it)"
    )
    p.add_argument("--weights", help="weights file (.npz/.dmat) instead of the character's own")
    p.add_argument("--max-influences", type=int, default=4, help="glTF: influences kept per vertex, 1..8 (default 4)")
    p.add_argument("--animation", help="a bake: which animation, by name or index (default: the first)")
    p.add_argument("--fps", type=_positive_fps, default=30.0, help="a bake: frames per second (default 30)")
    p.add_argument(
        "--duration", type=_duration, help="a bake: play the animation over this many seconds (default: its own length)"
    )
    p.add_argument("--normals", action="store_true", help="a bake: write per-vertex normals every frame")
    p.add_argument("--device", default=None, help="Warp device, e.g. cpu or cuda:0")
    p.add_argument("--no-progress", action="store_true", help="no progress messages")
    p.set_defaults(func=cmd_export)

    p = sub.add_parser(
        "view",
        help="write one self-contained HTML page that plays the animation with each method in a browser (three.js)",
    )
    p.add_argument("source", help="character folder or .gltf/.glb file")
    p.add_argument(
        "--out", required=True, help="the page, x.html (everything inside it: opens from a file, no network)"
    )
    p.add_argument(
        "--methods",
        nargs="+",
        choices=METHODS[1:],
        default=["lbs", "dqs", "face"],
        help="methods to show, the first at opening (default lbs dqs face); lbs is the rig skinned by three.js, "
        "the others baked",
    )
    p.add_argument("--animation", help="which animation, by name or index (default: the first)")
    p.add_argument(
        "--motion", help="play a motion from another file instead (.bvh, or a .glb/.gltf's first animation), retargeted"
    )
    p.add_argument(
        "--map",
        help="with --motion: a JSON object of character joint -> motion joint, over the names matched automatically",
    )
    p.add_argument(
        "--weights", help="weights file (.npz/.dmat) instead of the character's own, or 'auto' for automatic weights"
    )
    p.add_argument("--fps", type=_positive_fps, default=30.0, help="baked frames per second (default 30)")
    p.add_argument(
        "--duration", type=_duration, help="play the animation over this many seconds (default: its own length)"
    )
    p.add_argument("--device", default=None, help="Warp device, e.g. cpu or cuda:0")
    p.add_argument("--open", action="store_true", help="open the page in the default browser")
    p.add_argument("--no-progress", action="store_true", help="no progress messages")
    p.set_defaults(func=cmd_view)

    p = sub.add_parser(
        "retarget", help="retarget a motion (.bvh, or an animation of a .glb/.gltf or folder) onto a character"
    )
    p.add_argument(
        "motion", help="the motion: a .bvh file, or a .glb/.gltf/folder whose animation to take (--animation)"
    )
    p.add_argument("character", help="the character folder or .gltf/.glb that takes it")
    p.add_argument(
        "--out",
        required=True,
        help="x.glb / x.gltf: the character with the motion as its animation; x.bvh: the motion on its bones",
    )
    p.add_argument(
        "--map", help="a JSON object of character joint -> motion joint, over the names matched automatically"
    )
    p.add_argument(
        "--animation", help="which animation of a glTF or folder motion, by name or index (default: the first)"
    )
    p.add_argument("--weights", help="glTF output: weights file (.npz/.dmat) instead of the character's own")
    p.add_argument("--no-progress", action="store_true", help="no progress messages")
    p.set_defaults(func=cmd_retarget)

    p = sub.add_parser(
        "fit", help="fit the pose whose LBS or DQS shape best matches target meshes (.obj), and save it as .dmat"
    )
    p.add_argument("folder", help="character folder (or .gltf/.glb file) whose rest mesh the targets share")
    p.add_argument(
        "targets",
        nargs="+",
        help="target .obj files, the rest mesh's vertices in the same order; several: a sequence, "
        "each frame starting from the last fit",
    )
    p.add_argument(
        "--out", required=True, help="rotations, one row of xyzw per bone and frame (.dmat, the pose.dmat layout)"
    )
    p.add_argument(
        "--rootpos", help="root positions (.dmat, the rootpos.dmat layout; default OUT-rootpos.dmat beside --out)"
    )
    p.add_argument("--method", choices=("lbs", "dqs"), default="lbs", help="skinning the fit matches (default lbs)")
    p.add_argument("--weights", help="weights file (.npz/.dmat) instead of the character's own")
    p.add_argument("--fixed-root", action="store_true", help="keep the root at its rest position (fit rotations only)")
    p.add_argument("--iterations", type=int, default=50, help="most Levenberg-Marquardt steps per frame (default 50)")
    p.add_argument("--device", default=None, help="Warp device, e.g. cpu or cuda:0")
    p.add_argument("--no-progress", action="store_true", help="no progress messages")
    p.set_defaults(func=cmd_fit)

    p = sub.add_parser(
        "batch",
        help="run a batch of jobs (a .jsonl file, one job a line), here or on Ray; "
        "finished outputs are skipped, so a rerun resumes",
    )
    p.add_argument(
        "jobs",
        help="jobs file: one JSON object a line with character, motion, method, output "
        "(and optionally fps, duration, times, weights, device, map); paths relative to its folder",
    )
    p.add_argument(
        "--ray",
        nargs="?",
        const="",
        default=None,
        metavar="ADDRESS",
        help="run on Ray: a local cluster started here, or ADDRESS ('auto': the cluster `ray start` runs)",
    )
    p.add_argument("--gpus-per-job", type=_positive_number, default=1.0, help="GPUs each Ray worker holds (default 1)")
    p.add_argument(
        "--workers", type=int, default=None, help="workers (default: Ray, one per GPU, else 1; here, 1: this process)"
    )
    p.add_argument("--report", help="the report's JSON path (default batch-report.json in the outputs' folder)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_batch)

    p = sub.add_parser(
        "bench", help="run a benchmark: warpskin bench [NAME] -- OPTIONS (default run, e.g. warpskin bench -- --quick)"
    )
    p.add_argument("rest", nargs=argparse.REMAINDER, help="options passed to bench/run.py")
    p.set_defaults(func=cmd_bench)
    return parser


#: The files this command writes (check_output lists them), removed when it is interrupted.
_outputs = []
#: Set once the command's work is done: a Ctrl-C from then to the process's end still
#: exits 130 and takes back what the command wrote.
_finishing = False


def _remove_new_outputs() -> None:
    for out in _outputs:
        try:
            if out.is_file() and out.stat().st_mtime >= _STARTED:
                out.unlink()
        except OSError:
            pass


def _on_sigint(signum, frame):
    interrupted.set()
    if _finishing:
        _remove_new_outputs()
        print("warpskin: interrupted", file=sys.stderr, flush=True)
        os._exit(130)
    if interrupt_now():
        raise KeyboardInterrupt


def main(argv=None) -> int:
    """Run one command; ``argv`` None reads the command line (the ``warpskin`` command, whose
    Ctrl-C handler stays for the process's end), a list runs in-process (the handler the
    caller had comes back on return)."""
    global _finishing
    parser = build_parser()
    args = parser.parse_args(argv)
    _one_line_warnings()
    _outputs.clear()
    _finishing = False
    previous = None
    if threading.current_thread() is threading.main_thread():
        previous = signal.signal(signal.SIGINT, _on_sigint)
    try:
        return _run(args)
    finally:
        if argv is not None and previous is not None:
            _finishing = False
            signal.signal(signal.SIGINT, previous)


def _run(args) -> int:
    global _finishing
    try:
        code = args.func(args) or 0
        check_interrupt()  # a Ctrl-C that a destructor swallowed still ends the command
        _finishing = True
    except (ValueError, OSError) as err:
        _remove_new_outputs()
        print(f"warpskin: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        _remove_new_outputs()  # no file left behind, partial or final
        print("warpskin: interrupted", file=sys.stderr)
        return 130
    return code


_STARTED = time.time()


if __name__ == "__main__":
    sys.exit(main())
