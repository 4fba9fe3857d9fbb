"""Batch throughput (warpskin.batches): the local engine against Ray, 1 and 2 workers, on
the same jobs in the same run.

    python bench/batch.py [--device cpu|cuda:0] [--frames F] [--workers 1,2] [--out bench/results/NAME]

The jobs: every shared glTF character x each of its animations x LBS and DQS, and the
shared BVH clips retargeted onto Soldier, F frames each (evenly over the clip), baked to
.npz in a temporary folder. Each configuration (engine, workers) first runs a warm-up
batch of one short job per character (the workers start, load Warp's kernels and the
characters), then the measured batches on the same warm workers.

The configurations take turns over --rounds measured batches (each into a fresh folder),
with Ray's runtime up for all of them; each row is the median round.

Rows: "batch ENGINE, W workers": frames = all the batch's frames, mvert_per_s = frames x
vertices / wall time, ratio = its jobs per second / the local engine's with 1 worker;
the note gives jobs/s, wall and warm-up times, and where the time went: the median
per-job overhead (the job's time less skinning and writing), skinning and writing
summed over jobs. "setup, a seen character": the local engine's job time less
skinning and writing for Soldier's jobs after its first (the median).
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
import warnings
from pathlib import Path

import harness
import numpy as np

import warpskin as ws
from warpskin import device as dev
from warpskin.batches import close_pools

GLTF = ("Soldier.glb", "Fox.glb", "SimpleSkin.gltf")
BVH = ("bvh_example.bvh", "bvh_test2.bvh")


def job_list(folder: Path, frames: int, device: str) -> list:
    """(character, motion) x lbs, dqs, ``frames`` frames each, outputs in ``folder``."""
    jobs = []
    for name in GLTF:
        path = harness.SHARED / "gltf" / name
        if not path.is_file():
            continue
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            c = ws.load_character(path)
        motions = [(a, c.clip(a)) for a in c.animations]
        if name == "Soldier.glb":
            for b in BVH:
                if (harness.SHARED / "bvh" / b).is_file():
                    m = ws.load_motion(harness.SHARED / "bvh" / b)
                    motions.append((str(harness.SHARED / "bvh" / b), ws.retarget(m, c, warn=False)))
        for motion, clip in motions:
            start, end = ws.frame_times(clip, fps=1.0)[[0, -1]]  # the clip's time range
            times = np.linspace(start, end, frames).tolist()
            for method in ("lbs", "dqs"):
                tag = f"{Path(name).stem}-{Path(str(motion)).stem.replace('|', '_')}-{method}.npz"
                jobs.append(
                    {
                        "character": str(path),
                        "motion": motion,
                        "method": method,
                        "times": times,
                        "output": str(folder / tag),
                        "device": device,
                    }
                )
    return jobs


def warm_up_jobs(jobs: list, folder: Path) -> list:
    """One short job per character, into ``folder``."""
    first = {}
    for job in jobs:
        first.setdefault(
            job["character"], dict(job, times=job["times"][:2], output=str(folder / Path(job["output"]).name))
        )
    return list(first.values())


def warm(engine: str, workers: int, jobs: list, folder: Path) -> float:
    """Seconds of the warm-up batch that starts a configuration's workers (kept warm after)."""
    folder.mkdir()
    start = time.perf_counter()
    ws.batch(warm_up_jobs(jobs, folder), engine=engine, workers=workers, progress=False)
    return time.perf_counter() - start


def measured(engine: str, workers: int, jobs: list):
    report = ws.batch(jobs, engine=engine, workers=workers, progress=False)
    if report.failed:
        raise RuntimeError(f"{engine}, {workers} workers: {report.failed[0].output}: {report.failed[0].reason}")
    return report


def overhead(result) -> float:
    return result.seconds - result.timings.get("skin", 0.0) - result.timings.get("write", 0.0)


def record(device: str, reports: list, warm_seconds: float, baseline_rate: float | None, frames_per_job: int):
    """The row of one configuration from its rounds (the median round's wall time)."""
    report = sorted(reports, key=lambda r: r.seconds)[len(reports) // 2]
    done = report.done
    frames = sum(r.frames for r in done)
    vertex_frames = sum(r.frames * r.vertices for r in done)
    rate = len(done) / report.seconds
    skin = sum(r.timings.get("skin", 0.0) for r in done)
    write = sum(r.timings.get("write", 0.0) for r in done)
    harness.record(
        device=device,
        case=f"{len(done)} jobs (shared glTF x animations + BVH onto Soldier x lbs, dqs), {frames_per_job} frames each",
        method=f"batch {report.engine}, {report.workers} worker{'s' if report.workers != 1 else ''}",
        frames=frames,
        ms_per_frame=1e3 * report.seconds / frames,
        mvert_per_s=vertex_frames / report.seconds / 1e6,
        ratio=rate / baseline_rate if baseline_rate else 1.0,
        note=f"{rate:.3g} jobs/s, wall {report.seconds:.3g} s (median of {len(reports)} rounds, "
        f"{min(r.seconds for r in reports):.3g}-{max(r.seconds for r in reports):.3g}) after a "
        f"{warm_seconds:.3g} s warm-up; "
        f"per-job overhead median {1e3 * statistics.median(overhead(r) for r in done):.3g} ms; skinning {skin:.3g} s, "
        f"writing {write:.3g} s summed over jobs",
    )
    return rate


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--device", default="cpu", help="the jobs' Warp device (default cpu)")
    parser.add_argument("--frames", type=int, default=100, help="frames per job (default 100)")
    parser.add_argument("--workers", default="1,2", help="worker counts to measure (default 1,2)")
    parser.add_argument("--rounds", type=int, default=5, help="measured batches per configuration, in turn (default 5)")
    parser.add_argument("--no-ray", action="store_true", help="the local engine only")
    parser.add_argument("--out", default=None)
    args = parser.parse_args()
    dev.init()
    args.out = args.out or harness.default_out("batch")
    print(harness.TABLE_HEADER)
    counts = [int(w) for w in args.workers.split(",")]
    ray = None
    if not args.no_ray:
        try:
            import ray
        except ImportError:
            print("note: Ray is not installed; the Ray rows are skipped")
    configs = [("local", w) for w in counts]
    if ray is not None:  # started first, so that every configuration runs beside its daemons
        import warp as wp

        gpus = 0 if args.device == "cpu" else wp.get_cuda_device_count()
        ray.init(num_cpus=max(counts) + 1, num_gpus=gpus, include_dashboard=False, log_to_driver=False)
        # one GPU per Ray worker (Ray sets each one's CUDA_VISIBLE_DEVICES, so "cuda:0" is its own)
        configs += [("ray", w) for w in counts if args.device == "cpu" or w <= gpus]
    try:
        with tempfile.TemporaryDirectory() as tmp:
            tmp = Path(tmp)
            warm_seconds = {
                c: warm(*c, job_list(tmp, args.frames, args.device), tmp / f"{c[0]}{c[1]}-warm") for c in configs
            }
            reports = {c: [] for c in configs}
            for k in range(args.rounds):  # the configurations in turn, so that drift reaches each alike
                for c in configs:
                    folder = tmp / f"{c[0]}{c[1]}-{k}"
                    folder.mkdir()
                    reports[c].append(measured(*c, job_list(folder, args.frames, args.device)))
            baseline = None
            for c in configs:
                rate = record(args.device, reports[c], warm_seconds[c], baseline, args.frames)
                baseline = baseline or rate
                if c == ("local", 1):
                    soldier = [r for r in reports[c][0].done if "Soldier" in Path(r.output).name]
                    seen = [overhead(r) for r in soldier[1:]]
                    harness.record(
                        device=args.device,
                        case="Soldier.glb, its jobs after the first",
                        method="setup, a seen character",
                        vertices=soldier[0].vertices,
                        frames=args.frames,
                        note=f"the second job {1e3 * seen[0]:.3g} ms (target <= 20 ms); median "
                        f"{1e3 * statistics.median(seen):.3g} ms, "
                        f"max {1e3 * max(seen):.3g} ms (a BVH clip's first job: its retargeting) of job time "
                        "less skinning and "
                        f"writing over {len(seen)} jobs (local engine, 1 worker, first round)",
                    )
    finally:
        close_pools()
        if ray is not None:
            ray.shutdown()
    harness.write(args, [args.device])


if __name__ == "__main__":
    main()
