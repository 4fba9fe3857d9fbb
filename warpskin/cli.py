"""The ``warpskin`` command: demo, info, weights, render, bench.

Bad input prints one line ``warpskin: error: ...`` on stderr and exits with 2.
"""
from __future__ import annotations

import argparse
import sys
import time
import warnings
from pathlib import Path

import numpy as np

METHODS = ("skeleton", "lbs", "dqs", "face", "context", "context-face")
MIN_DEFAULT_DURATION = 2.0
TITLES = {"skeleton": "skeleton", "lbs": "LBS", "dqs": "DQS", "face": "per-face",
          "context": "context (per vertex)", "context-face": "context (per face)"}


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


def _one_line_warnings():
    def show(message, category, filename, lineno, file=None, line=None):
        print(f"warpskin: warning: {message}", file=sys.stderr)

    warnings.showwarning = show


def _weights_for(character, weights_file=None, *, progress=True):
    from .weights import harmonic_weights, load_weights

    if weights_file:
        return load_weights(weights_file, num_vertices=character.mesh.num_vertices, num_bones=character.skeleton.num_bones)
    if progress:
        print(f"solving harmonic weights for {character.mesh.num_vertices} vertices, {character.skeleton.num_bones} bones...", file=sys.stderr)
    return harmonic_weights(character.mesh, character.handles, skeleton=character.skeleton, unhandled="nearest")


def _frames_for(character, method, rotations, translations, skinner, anim=None, deformer=None, face_blend="polar"):
    if method == "context":
        return deformer.deform(anim.rotations, anim.root_positions)
    if method == "context-face":
        return deformer.deform(anim.rotations, anim.root_positions, method="face", face_blend=face_blend)
    if method == "skeleton":
        return np.repeat(character.mesh.vertices[None], rotations.shape[0], axis=0)
    if method == "lbs":
        return skinner.lbs(rotations, translations)
    if method == "dqs":
        return skinner.dqs(rotations, translations)
    return skinner.faces(rotations, translations)


def render_character(character, methods, out, *, duration=None, fps=30.0, size=(640, 480), device=None, weights_file=None, progress=True,
                     face_blend="polar"):
    """Animate ``character`` with each method (side by side) into ``out``."""
    from .kinematics import forward_kinematics, posed_bones
    from .render import Panel, render_video
    from .skinning import Skinner

    if duration is None:
        # characters with a few reference frames (2 for hand and cylinder) still play for 2 s
        duration = max(character.animation.duration, MIN_DEFAULT_DURATION)
    anim = character.animation.resample(duration=duration, fps=fps, device=device)
    R, t = forward_kinematics(character.skeleton, anim.rotations, anim.root_positions, device=device)
    heads, tails = posed_bones(character.skeleton, R, t)
    skinner = deformer = None
    if any(m.startswith("context") for m in methods) and not character.examples:
        raise CommandError(f"{character.name}: --method context needs example poses (egN.obj with egN.dmat) in the character folder")
    if any(m != "skeleton" for m in methods):
        W = _weights_for(character, weights_file, progress=progress)
        skinner = Skinner(character.mesh, W, skeleton=character.skeleton, device=device)
        if any(m.startswith("context") for m in methods):
            from .context import ContextDeformer

            deformer = ContextDeformer(character.mesh, W, character.skeleton, character.examples, device=device)
    panels = []
    for m in methods:
        frames = _frames_for(character, m, R, t, skinner, anim, deformer, face_blend)
        tex = character.texture if character.mesh.uvs is not None else None
        panels.append(
            Panel(frames, character.mesh.faces, TITLES[m] if len(methods) > 1 else "", heads, tails,
                  uvs=character.mesh.uvs, face_uvs=character.mesh.face_uvs, texture=tex,
                  mesh_opacity=0.35 if m == "skeleton" else 1.0)
        )
    ground = bool(np.any(np.abs(anim.root_positions - anim.root_positions[0]) > 1e-9))
    start = time.perf_counter()
    path = render_video(panels, out, fps=fps, size=size, ground=ground, progress=progress)
    return path, anim.num_frames, time.perf_counter() - start


def cmd_demo(args):
    from .demo import demo_character

    character = demo_character()
    path, frames, seconds = render_character(character, ["lbs", "dqs", "face"], args.out, duration=args.duration, fps=args.fps,
                                             size=args.size, device=args.device, progress=not args.no_progress)
    print(f"wrote {path.resolve()} ({frames} frames, LBS | DQS | per-face, rendered in {seconds:.1f} s)")


def cmd_info(args):
    from .character import load_character
    from .mesh import connected_pieces

    c = load_character(args.folder)
    pieces = connected_pieces(c.mesh.num_vertices, c.mesh.faces)
    counts = np.bincount(c.handles[c.handles >= 0], minlength=c.skeleton.num_bones)
    print(f"character      {c.name}")
    print(f"vertices       {c.mesh.num_vertices}")
    print(f"faces          {c.mesh.num_faces}")
    print(f"pieces         {pieces.max() + 1}")
    print(f"uvs            {'yes' if c.mesh.uvs is not None else 'no'}{', texture ' + c.texture.name if c.texture else ''}")
    print(f"bones          {c.skeleton.num_bones}")
    print(f"roots          {c.skeleton.roots.tolist()}")
    print(f"frames         {c.animation.num_frames}")
    print(f"root motion    {'yes' if np.any(c.animation.root_positions) else 'none (all zero)'}")
    print(f"handles        {int((c.handles >= 0).sum())} vertices; bones without any: {np.flatnonzero(counts == 0).tolist()}")
    print(f"quaternions    up to {100 * c.quaternion_deviation:.3g}% from unit length (normalized on load)")
    print(f"examples       {len(c.examples)}")


def cmd_weights(args):
    from .character import load_character
    from .handles import select_handles
    from .weights import save_weights

    c = load_character(args.folder)
    handles = select_handles(c.mesh, c.skeleton) if args.select else c.handles
    c.handles = handles
    start = time.perf_counter()
    W = _weights_for(c, progress=not args.no_progress)
    save_weights(args.out, W)
    print(f"wrote {Path(args.out).resolve()} ({W.shape[0]} x {W.shape[1]} weights, solved in {time.perf_counter() - start:.2f} s)")


def cmd_render(args):
    from .character import load_character

    methods = [args.method] + [m for m in (args.compare or []) if m != args.method]
    c = load_character(args.folder)
    path, frames, seconds = render_character(c, methods, args.out, duration=args.duration, fps=args.fps, size=args.size,
                                             device=args.device, weights_file=args.weights, progress=not args.no_progress,
                                             face_blend=args.face_blend)
    print(f"wrote {path.resolve()} ({frames} frames, {' | '.join(TITLES[m] for m in methods)}, {frames / seconds:.1f} frames/s)")


def cmd_bench(args):
    import runpy

    script = Path(__file__).resolve().parent.parent / "bench" / "run.py"
    if not script.is_file():
        raise CommandError("the benchmark lives in bench/run.py of the source tree; run it from a checkout")
    sys.argv = [str(script)] + args.rest
    runpy.run_path(str(script), run_name="__main__")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="warpskin", description="Skeletal animation of triangle meshes with NVIDIA Warp kernels.")
    sub = parser.add_subparsers(dest="command", required=True)

    def video_options(p, out_default=None):
        p.add_argument("--out", required=out_default is None, default=out_default, help="output video, .mp4 or .gif")
        timing = p.add_mutually_exclusive_group()
        timing.add_argument("--duration", type=float, help="play the animation over this many seconds (default: its own length, at least 2 s)")
        p.add_argument("--fps", type=float, default=30.0, help="frames per second of the video (default 30)")
        p.add_argument("--size", type=_size, default=(640, 480), help="size of each panel, WIDTHxHEIGHT (default 640x480)")
        p.add_argument("--device", default=None, help="Warp device, e.g. cpu or cuda:0 (default: Warp's default)")
        p.add_argument("--no-progress", action="store_true", help="no progress bar")

    p = sub.add_parser("demo", help="render the built-in arm: LBS | DQS | per-face")
    video_options(p, out_default="demo.mp4")
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser("info", help="describe a character folder")
    p.add_argument("folder", help="folder with rest.obj, rest.skel, handles.dmat, pose.dmat, rootpos.dmat")
    p.set_defaults(func=cmd_info)

    p = sub.add_parser("weights", help="solve harmonic weights and save them (.npz or .dmat)")
    p.add_argument("folder", help="character folder")
    p.add_argument("--out", required=True, help="output file, .npz or .dmat")
    p.add_argument("--select", action="store_true", help="select handles geometrically instead of reading handles.dmat")
    p.add_argument("--no-progress", action="store_true", help="no progress messages")
    p.set_defaults(func=cmd_weights)

    p = sub.add_parser("render", help="render a character's animation to a video")
    p.add_argument("folder", help="character folder")
    p.add_argument("--method", choices=METHODS, default="lbs",
                   help="deformation to show (default lbs); context and context-face learn from the folder's example poses")
    p.add_argument("--compare", nargs="+", choices=METHODS, help="more methods, side by side with --method")
    p.add_argument("--weights", help="weights file (.npz/.dmat) instead of solving them")
    p.add_argument("--face-blend", choices=("polar", "linear"), default="polar",
                   help="context-face: blend the examples' gradients as polar factors (Eq. 10, default) or linearly (Eq. 9)")
    video_options(p)
    p.set_defaults(func=cmd_render)

    p = sub.add_parser("bench", help="run bench/run.py (options after --, e.g. warpskin bench -- --quick)")
    p.add_argument("rest", nargs=argparse.REMAINDER, help="options passed to bench/run.py")
    p.set_defaults(func=cmd_bench)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    _one_line_warnings()
    try:
        args.func(args)
    except (ValueError, OSError) as err:
        print(f"warpskin: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("warpskin: interrupted", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
