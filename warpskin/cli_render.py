"""The ``warpskin demo``, ``render`` and ``weights`` commands: a character's animation
rendered side by side by method (skeleton, LBS, DQS, per-face, context-aware) into a
video, and its weights computed or read."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from .cli_arguments import CommandError, check_output, motion_clip, weights_for
from .memory import check_frames_fit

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
        W = weights_for(character, weights_file, progress=progress)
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

            if clip.animation is None:
                raise CommandError(
                    f"{character.name}: --method context plays the folder's own animation, not {clip.name!r}"
                )
            anim = clip.animation.resample(duration=duration, fps=fps, device=device)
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
                f"bones {others} share bone {int(group[0])}'s head inside the body: they weigh nothing, bone "
                f"{int(group[0])} "
                "carries that part of the body"
            )
    if args.png:
        from .render import render_weights

        bones = [int(b) for b in np.argsort(-W.sum(axis=0))[:3]]  # the three bones with the most weight
        render_weights(c.mesh, W, handles=handles, bones=bones, out=args.png, size=(360, 360))
        print(f"wrote {Path(args.png).resolve()} (handles, and the weights of bones {bones})")
    print(
        f"wrote {Path(args.out).resolve()} ({W.shape[0]} x {W.shape[1]} weights, solved in "
        f"{time.perf_counter() - start:.2f} s)"
    )


def cmd_render(args):
    from .character import load_character

    methods = [args.method] + [m for m in (args.compare or []) if m != args.method]
    check_output(args.out, (".mp4", ".gif"))
    c = load_character(args.folder)
    animation = args.animation
    if args.motion:
        animation, _ = motion_clip(c, args.motion, args.map)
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
        f"wrote {path.resolve()} ({frames} frames, {' | '.join(TITLES[m] for m in methods)}, "
        f"{frames / seconds:.1f} frames/s)"
    )
