"""One job of a batch: its spec (:class:`Job`), what became of it (:class:`JobResult`),
the key its output is known by, and the :class:`Worker` that bakes it.

A job is a dict of the keys :class:`Job` lists. :func:`run_job` bakes one with this
process's Worker; :mod:`warpskin.batches` hands many to Workers here, in other
processes or on Ray. An output is written under a temporary name and renamed when
complete; then its key (the job, its input files' digests, the warpskin version) is
written beside it as ``OUTPUT.job.json``, and a job whose output and key match is done.

    ws.run_job({"character": "Soldier.glb", "motion": "Run", "method": "dqs", "output": "run.npz"})
"""

from __future__ import annotations

import os
import socket
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from .io import leftover_partials, partial_path
from .job_spec import METHODS, Job, JobError, input_digest, is_complete, read_map, write_key
from .memory import check_frames_fit
from .progress import check_interrupt, deferred_interrupt

#: Frames skinned at a time in a job: as many as fill this many bytes of positions (16 at least).
CHUNK_BYTES = 64 << 20


@dataclass
class JobResult:
    """What became of one job: status "done", "skipped" or "failed" (with ``reason``),
    its seconds, the worker (host:pid) that ran it, and where its time went."""

    output: str
    status: str
    reason: str = ""
    seconds: float = 0.0
    worker: str = ""
    frames: int = 0
    vertices: int = 0
    timings: dict = field(default_factory=dict)  # read, motion, skin, write (seconds)

    def as_dict(self) -> dict:
        return asdict(self)


#: (path, sizes and times) -> digest: the inputs hashed once per process while unchanged.
_DIGESTS = {}


class Worker:
    """Runs jobs, keeping what jobs on one character share: the loaded character (and in
    its cache the weights, Skinners and factorizations), retargeted clips, the inputs'
    digests. One per process: :func:`run_job` uses the process's own."""

    def __init__(self, kept: int = 4):
        self.kept = kept
        self.characters = {}  # (path, digest) -> Character, most recent last
        self.clips = {}  # (character key, motion, map, digest) -> clip
        self.digests = _DIGESTS  # shared by the process's Workers (the batch's own checks too)
        self.name = f"{socket.gethostname()}:{os.getpid()}"

    def digest(self, path: str) -> str:
        p = Path(path)
        try:
            st = p.stat()
        except OSError as err:
            raise JobError(f"{path}: cannot read ({err.strerror or err})") from None
        files = sorted(p.iterdir()) if p.is_dir() else [p]  # a folder: every file's size and time
        stamp = (
            path,
            tuple((f.name, f.stat().st_size, f.stat().st_mtime_ns) for f in files if f.is_file()),
            st.st_mtime_ns,
        )
        if stamp not in self.digests:
            self.digests[stamp] = input_digest(path)
        return self.digests[stamp]

    def run(self, job: Job, *, skip_done: bool = True) -> JobResult:
        """Run ``job`` (or skip it when its output and key are there); failures come back
        as a "failed" JobResult with their one-line reason, never as an exception
        (a KeyboardInterrupt excepted)."""
        start = time.perf_counter()
        timings = {}
        try:
            key = job.key({p: self.digest(p) for p in job.inputs()})
            if skip_done and is_complete(job.output, key):
                return JobResult(job.output, "skipped", worker=self.name, seconds=time.perf_counter() - start)
            for stale in leftover_partials(job.output):  # a worker killed on this job before
                stale.unlink(missing_ok=True)
            frames, vertices = self._bake(job, key, timings)
        except (ValueError, OSError, MemoryError, ImportError) as err:
            return JobResult(
                job.output, "failed", one_line(err), time.perf_counter() - start, self.name, timings=timings
            )
        return JobResult(job.output, "done", "", time.perf_counter() - start, self.name, frames, vertices, timings)

    def character(self, job: Job):
        from .character import load_character

        key = (job.character, self.digest(job.character))
        if key not in self.characters:
            self.characters[key] = load_character(job.character)
            while len(self.characters) > self.kept:
                self.characters.pop(next(iter(self.characters)))
        else:
            self.characters[key] = self.characters.pop(key)  # most recent last
        return key, self.characters[key]

    def clip(self, job: Job, character_key, character):
        if not job.retargets:
            return character.clip(job.motion)
        key = (character_key, job.motion, self.digest(job.motion), job.map)
        if key not in self.clips:
            from .motion import load_motion
            from .retargeting import retarget

            mapping = dict(job.map) if isinstance(job.map, tuple) else read_map(job.map) if job.map else None
            self.clips[key] = retarget(load_motion(job.motion), character, mapping=mapping, warn=False)
            while len(self.clips) > 4 * self.kept:
                self.clips.pop(next(iter(self.clips)))
        return self.clips[key]

    def weights(self, job: Job, character):
        """(n, K) weights and the influences per vertex for ``job`` (None: the file's count)."""
        from .playback import default_weights

        if job.weights is None:
            return default_weights(character), None
        if job.weights == "file":
            if character.weights is None:
                raise JobError(f"{character.name}: weights 'file': the character file has no skinning weights")
            return character.weights, None
        if job.weights == "auto":
            if "auto weights" not in character.cache:
                from .automatic_weights import auto_weights

                W = auto_weights(character.mesh, character.skeleton)
                W.flags.writeable = False  # known by identity in the Skinner cache
                character.cache["auto weights"] = W
            return character.cache["auto weights"], 4
        from .weights import load_weights

        key = ("weights file", job.weights, self.digest(job.weights))
        if key not in character.cache:
            W = load_weights(
                job.weights, num_vertices=character.mesh.num_vertices, num_bones=character.skeleton.num_bones
            )
            W.flags.writeable = False
            character.cache[key] = W
        return character.cache[key], 4

    def _bake(self, job: Job, key: dict, timings: dict):
        from .playback import frame_times

        tick = time.perf_counter()
        character_key, c = self.character(job)
        timings["read"] = time.perf_counter() - tick
        tick = time.perf_counter()
        clip = self.clip(job, character_key, c)
        W, influences = self.weights(job, c)
        timings["motion"] = time.perf_counter() - tick
        times = (
            np.asarray(job.times) if job.times is not None else frame_times(clip, fps=job.fps, duration=job.duration)
        )
        out = Path(job.output)
        if not out.parent.is_dir():
            raise JobError(f"{out}: the folder {out.parent} does not exist")
        suffix = out.suffix.lower()
        skin = [0.0]

        chunk = max(16, CHUNK_BYTES // (12 * max(c.mesh.num_vertices, 1)))

        def frames():  # the method's frames in chunks, the time spent making them counted
            source = method_frames(c, job.method, clip, times, W, influences, job.device, chunk, dtype=np.float32)
            while True:
                check_interrupt()  # Ctrl-C, or a Ray worker's stop: the writers remove what they began
                t0 = time.perf_counter()
                block = next(source, None)
                skin[0] += time.perf_counter() - t0
                if block is None:
                    return
                yield block

        # a Ctrl-C lands between the frames (check_interrupt) or after the key: never between
        # the output's rename and its key, which would leave a finished output without one
        with deferred_interrupt():
            tick = time.perf_counter()
            if suffix == ".npz":
                check_frames_fit(times.size, c.mesh.num_vertices, 1, str(out), bytes_per_value=4)
                baked, filled = np.empty((times.size, c.mesh.num_vertices, 3), dtype=np.float32), 0
                for block in frames():
                    baked[filled : filled + len(block)] = block
                    filled += len(block)
                with open_partial(out) as tmp:
                    np.savez(tmp, frames=baked, times=times, faces=c.mesh.faces)
            elif suffix in (".usd", ".usdc", ".usda"):
                from .usd_export import save_usd

                save_usd(out, frames(), c.mesh, fps=job.fps, name=c.name)
            elif suffix in (".glb", ".gltf") and job.method == "lbs":  # the rig with its clip: players skin it
                from .gltf_export import save_gltf

                name = Path(job.motion).stem if job.retargets else str(job.motion)
                save_gltf(out, c, weights=W, animations={name: clip})
            elif suffix in (".glb", ".gltf"):  # other methods baked, frame l at l / fps
                from .baked_gltf import save_baked_gltf

                save_baked_gltf(out, c.mesh, frames(), fps=job.fps, name=c.name)
            else:  # .mp4
                from .cli_render import render_character

                render_character(
                    c,
                    [job.method],
                    out,
                    animation=clip,
                    duration=None if job.duration is None else job.duration,
                    fps=job.fps,
                    device=job.device,
                    weights_file=job.weights if job.weights != "file" else None,
                    progress=False,
                )
            timings["skin"] = skin[0]
            timings["write"] = time.perf_counter() - tick - skin[0]
            write_key(out, key)
        return int(times.size), int(c.mesh.num_vertices)


def method_frames(
    character, method: str, clip, times, weights, max_influences, device=None, chunk: int = 16, dtype=np.float64
):
    """An iterator of (l, n, 3) chunks of ``method``'s frames at ``times`` (L,):
    ws.iter_frames for lbs, dqs and face; the ContextDeformer (kept in the character's
    cache) for "context" and "context-face", which need a course folder's example poses
    and its own animation (checked here, before any frame is made)."""
    from .playback import iter_frames

    if not method.startswith("context"):
        return iter_frames(
            character,
            method=method,
            animation=clip,
            times=times,
            weights=weights,
            max_influences=max_influences,
            device=device,
            chunk=chunk,
            dtype=dtype,
        )
    if method not in METHODS:
        raise JobError(f"method must be one of {', '.join(METHODS)}, found {method!r}")
    if not character.examples:
        raise JobError(
            f"{character.name}: method {method} needs example poses (egN.obj with egN.dmat) in the character folder"
        )
    if clip.animation is None:
        raise JobError(f"{character.name}: method {method} plays the folder's own animation, not a retargeted motion")
    key = ("context deformer", str(device), id(weights))
    if key not in character.cache:
        from .context import ContextDeformer

        deformer = ContextDeformer(character.mesh, weights, character.skeleton, character.examples, device=device)
        character.cache[key] = (deformer, weights)  # weights kept alive, so that their id names them
    deformer = character.cache[key][0]
    rotations, roots = clip.animation.sample(np.asarray(times, dtype=np.float64), device=device)
    kind = "face" if method == "context-face" else "vertex"
    return (
        deformer.deform(rotations[i : i + chunk], roots[i : i + chunk], method=kind)
        for i in range(0, len(times), chunk)
    )


class open_partial:
    """An output's temporary path (:func:`warpskin.io.partial_path`), renamed to the output
    when the block ends without an error and removed otherwise."""

    def __init__(self, path):
        self.path = Path(path)
        self.tmp = partial_path(self.path)

    def __enter__(self) -> Path:
        return self.tmp

    def __exit__(self, exc_type, exc, tb):
        try:
            if exc_type is None:
                os.replace(self.tmp, self.path)
        finally:
            self.tmp.unlink(missing_ok=True)
        return False


def one_line(err: BaseException) -> str:
    """An error as one line: its message, prefixed by its type unless it is a ValueError or OSError."""
    text = " ".join(str(err).split()) or type(err).__name__
    return text if isinstance(err, (ValueError, OSError)) else f"{type(err).__name__}: {text}"


_process_worker = None


def process_worker() -> Worker:
    """This process's Worker (made on first use): what run_job and a batch's worker
    processes run jobs with, so that their caches last as long as the process."""
    global _process_worker
    if _process_worker is None:
        _process_worker = Worker()
    return _process_worker


def run_job(job, *, base=None) -> Path:
    """Bake one job (a Job, or a dict of its keys) with this process's Worker; returns the
    output path. Raises JobError (a ValueError) with the one-line reason if it fails."""
    job = job if isinstance(job, Job) else Job.from_dict(job, base=base)
    result = process_worker().run(job)
    if result.status == "failed":
        raise JobError(f"{job.output}: {result.reason}")
    return Path(result.output)
