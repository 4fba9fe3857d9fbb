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

from .cli_arguments import NAMED_OUTPUTS, duration_seconds, one_line_warnings, parse_size, positive_fps, positive_number
from .cli_commands import cmd_batch, cmd_bench, cmd_export, cmd_fit, cmd_info, cmd_retarget, cmd_view
from .cli_render import METHODS, cmd_demo, cmd_render, cmd_weights
from .progress import check_interrupt, interrupt_now, interrupted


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
            type=duration_seconds,
            help="play the animation over this many seconds (default: its own length, at least 2 s)",
        )
        p.add_argument("--fps", type=positive_fps, default=30.0, help="frames per second of the video (default 30)")
        p.add_argument(
            "--size", type=parse_size, default=(640, 480), help="size of each panel, WIDTHxHEIGHT (default 640x480)"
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
        help="cotan (default, as igl.harmonic; --auto: intrinsic) or intrinsic (intrinsic Delaunay: weights "
        "stay in [0, 1] on any mesh)",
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
    p.add_argument("--fps", type=positive_fps, default=30.0, help="a bake: frames per second (default 30)")
    p.add_argument(
        "--duration",
        type=duration_seconds,
        help="a bake: play the animation over this many seconds (default: its own length)",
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
    p.add_argument("--fps", type=positive_fps, default=30.0, help="baked frames per second (default 30)")
    p.add_argument(
        "--duration", type=duration_seconds, help="play the animation over this many seconds (default: its own length)"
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
    p.add_argument("--gpus-per-job", type=positive_number, default=1.0, help="GPUs each Ray worker holds (default 1)")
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


#: Set once the command's work is done: a Ctrl-C from then to the process's end still
#: exits 130 and takes back what the command wrote.
_finishing = False


def _remove_new_outputs() -> None:
    for out in NAMED_OUTPUTS:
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
    one_line_warnings()
    NAMED_OUTPUTS.clear()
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
