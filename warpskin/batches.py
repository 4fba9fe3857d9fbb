"""Batches of (character x motion x method) jobs, idempotent and fault-tolerant.

One unit of work, :func:`run_job`, bakes one job to its output. :func:`batch` runs many,
in this process (``engine="local"``, or ``workers=N`` processes) or on Ray
(``engine="ray"``, one long-lived worker per GPU). Either way:

- a job is a dict (module docstring of :class:`Job` lists its keys); a bad job fails
  alone, with a one-line reason, and the batch goes on;
- every output is written under a temporary name in its folder and renamed when
  complete, then its key (the job, its input files' digests, the warpskin version) is
  written beside it as ``OUTPUT.job.json``; a job whose output and matching key exist
  is skipped, so a finished batch run again writes nothing;
- a worker that dies mid-job (killed, out of memory) is restarted and its job run
  again; temporary files it left are removed;
- a worker keeps what jobs on one character share (the character, its weights, its
  Skinners and factorizations, retargeted clips, compiled kernels), and jobs are
  handed out grouped by character.

    report = ws.batch(jobs, engine="ray")       # jobs: dicts, or a .jsonl path
    report.done, report.skipped, report.failed  # lists of JobResult
"""

from __future__ import annotations

import concurrent.futures as cf
import hashlib
import json
import os
import socket
import time
from collections import deque
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from .io import leftover_partials, partial_path
from .memory import check_frames_fit
from .progress import check_interrupt

#: What a job's method may be, and the outputs it may be written to.
METHODS = ("lbs", "dqs", "face", "context", "context-face")
OUTPUTS = (".npz", ".usd", ".usdc", ".usda", ".glb", ".gltf", ".mp4")
REQUIRED = ("character", "motion", "method", "output")
OPTIONAL = ("fps", "duration", "times", "weights", "device", "map")
#: Frames skinned at a time in a job: as many as fill this many bytes of positions (16 at least).
CHUNK_BYTES = 64 << 20
#: Jobs handed to one worker ahead of its results (one running, one waiting: no idle gap).
DEPTH = 2
KEY_SUFFIX = ".job.json"


class JobError(ValueError):
    """A job that cannot run as written: its one-line reason."""


@dataclass(frozen=True)
class Job:
    """One job.

    character : path of a character (.glb / .gltf, or a course folder)
    motion : an animation of the character (its name or index), or a motion file
        (.bvh, or .glb / .gltf / a folder: its first animation), retargeted onto it
    method : "lbs", "dqs", "face", "context" or "context-face" (a course folder with
        example poses: Weber et al.'s per-vertex and per-face deformation)
    output : .npz (``frames`` (L, n, 3) float32, ``times`` (L,), ``faces`` (m, 3)),
        .usdc / .usda / .usd (baked frames), .glb / .gltf (for lbs the rig with the clip,
        which players skin; for the other methods baked frames, frame l at l / fps), or .mp4
    fps, duration, times : the frames' times (ws.frame_times; default 30 fps over the clip)
    weights : None (the file's, else harmonic), "file", "auto", or a .npz / .dmat path
    device : a Warp device ("cpu", "cuda:0"); None: the worker's default
    map : {target joint: source joint} for a retargeted motion, or a JSON file of it
    Relative paths are relative to ``base`` (a jobs file's folder).
    """

    character: str
    motion: object
    method: str
    output: str
    fps: float = 30.0
    duration: float | None = None
    times: tuple | None = None
    weights: str | None = None
    device: str | None = None
    map: object = None

    @classmethod
    def from_dict(cls, spec: dict, *, base=None, where: str = "job") -> Job:
        """A Job from a dict (a jobs file's line), checked; JobError names ``where``."""
        if not isinstance(spec, dict):
            raise JobError(f"{where}: a job is a JSON object, found {type(spec).__name__}")
        unknown = sorted(set(spec) - set(REQUIRED) - set(OPTIONAL))
        if unknown:
            raise JobError(f"{where}: unknown key {unknown[0]!r}; a job has {', '.join(REQUIRED + OPTIONAL)}")
        missing = [k for k in REQUIRED if spec.get(k) is None]
        if missing:
            raise JobError(f"{where}: no {missing[0]!r}; a job needs {', '.join(REQUIRED)}")
        base = Path(base) if base is not None else Path(".")

        def path(value, key):
            if not isinstance(value, str) or not value:
                raise JobError(f"{where}: {key} must be a path, found {value!r}")
            return str((base / value).resolve())

        method = spec["method"]
        if method not in METHODS:
            raise JobError(f"{where}: method must be one of {', '.join(METHODS)}, found {method!r}")
        output = path(spec["output"], "output")
        suffix = Path(output).suffix.lower()
        if suffix not in OUTPUTS:
            raise JobError(f"{where}: the output must end in {', '.join(OUTPUTS)}, found {Path(output).name!r}")
        if suffix == ".mp4" and spec.get("times") is not None:
            raise JobError(f"{where}: an .mp4 output plays the clip at fps over its duration; give fps and duration, not times")
        motion = spec["motion"]
        if isinstance(motion, str) and _is_motion_file(base / motion):
            motion = path(motion, "motion")
        elif not isinstance(motion, (str, int)) or isinstance(motion, bool):
            raise JobError(f"{where}: motion must be an animation name or index, or a motion file, found {motion!r}")
        fps = _number(spec.get("fps", 30.0), "fps", where, positive=True)
        duration = spec.get("duration")
        duration = None if duration is None else _number(duration, "duration", where, positive=False)
        times = spec.get("times")
        if times is not None:
            t = np.asarray(times, dtype=object).reshape(-1)
            if t.size == 0 or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in t):
                raise JobError(f"{where}: times must be a non-empty list of seconds")
            if not np.isfinite(t.astype(np.float64)).all():
                raise JobError(f"{where}: times must be finite")
            times = tuple(float(x) for x in t)
        weights = spec.get("weights")
        if weights not in (None, "file", "auto"):
            weights = path(weights, "weights")
            if Path(weights).suffix not in (".npz", ".dmat"):
                raise JobError(
                    f"{where}: weights must be 'file', 'auto' or a .npz / .dmat path, found {spec['weights']!r}"
                )
        mapping = spec.get("map")
        if isinstance(mapping, str):
            mapping = path(mapping, "map")
        elif mapping is not None and not (
            isinstance(mapping, dict) and all(isinstance(k, str) and isinstance(v, str) for k, v in mapping.items())
        ):
            raise JobError(f"{where}: map must be a {{target joint: source joint}} object or a JSON file")
        device = spec.get("device")
        if device is not None and not isinstance(device, str):
            raise JobError(f"{where}: device must be a name such as 'cpu' or 'cuda:0', found {device!r}")
        return cls(
            path(spec["character"], "character"),
            motion,
            method,
            output,
            fps,
            duration,
            times,
            weights,
            device,
            tuple(sorted(mapping.items())) if isinstance(mapping, dict) else mapping,
        )

    @property
    def retargets(self) -> bool:
        return isinstance(self.motion, str) and Path(self.motion).is_absolute()

    def inputs(self) -> list:
        """The files this job reads (for its key)."""
        return [
            p
            for p in (self.character, self.motion if self.retargets else None, self.weights, self.map)
            if isinstance(p, str) and p not in ("file", "auto")
        ]

    def key(self, digests: dict | None = None) -> dict:
        """What the output was made from: the job, each input's digest, the warpskin version."""
        from . import __version__

        digests = digests if digests is not None else {}
        spec = asdict(self)
        return {
            "job": json.loads(json.dumps(spec)),
            "inputs": {p: digests.get(p) or input_digest(p) for p in self.inputs()},
            "warpskin": __version__,
        }


def _number(value, name, where, *, positive: bool) -> float:
    if (
        isinstance(value, bool)
        or not isinstance(value, (int, float))
        or not np.isfinite(value)
        or value < 0
        or (positive and value == 0)
    ):
        raise JobError(
            f"{where}: {name} must be a {'positive' if positive else 'non-negative'} number, found {value!r}"
        )
    return float(value)


def _is_motion_file(path: Path) -> bool:
    return path.suffix.lower() in (".bvh", ".glb", ".gltf") or path.is_dir()


def input_digest(path) -> str:
    """blake2b of a file, of a folder's files (a course character), or of a .gltf and
    the buffer and image files it names."""
    path = Path(path)
    h = hashlib.blake2b(digest_size=20)
    if path.is_dir():
        files = sorted(p for p in path.iterdir() if p.is_file())
    elif path.suffix.lower() == ".gltf" and path.is_file():
        files = [path] + _gltf_uris(path)
    else:
        files = [path]
    for f in files:
        h.update(f.name.encode() + b"\0")
        try:
            with open(f, "rb") as fh:
                for block in iter(lambda: fh.read(1 << 22), b""):
                    h.update(block)
        except OSError as err:
            raise JobError(f"{f}: cannot read ({err.strerror or err})") from None
    return h.hexdigest()


def _gltf_uris(path: Path) -> list:
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError):
        return []  # the loader names what is wrong with it
    uris = [x.get("uri") for key in ("buffers", "images") for x in doc.get(key, []) if isinstance(x, dict)]
    return [
        path.parent / u
        for u in uris
        if isinstance(u, str) and not u.startswith("data:") and (path.parent / u).is_file()
    ]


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
                job.output, "failed", _one_line(err), time.perf_counter() - start, self.name, timings=timings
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

            mapping = dict(job.map) if isinstance(job.map, tuple) else _read_map(job.map) if job.map else None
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
            from .cli import render_character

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
    from .animation import Animation

    if method not in METHODS:
        raise JobError(f"method must be one of {', '.join(METHODS)}, found {method!r}")
    if not character.examples:
        raise JobError(
            f"{character.name}: method {method} needs example poses (egN.obj with egN.dmat) in the character folder"
        )
    if not isinstance(clip, Animation):
        raise JobError(f"{character.name}: method {method} plays the folder's own animation, not a retargeted motion")
    key = ("context deformer", str(device), id(weights))
    if key not in character.cache:
        from .context import ContextDeformer

        deformer = ContextDeformer(character.mesh, weights, character.skeleton, character.examples, device=device)
        character.cache[key] = (deformer, weights)  # weights kept alive, so that their id names them
    deformer = character.cache[key][0]
    rotations, roots = clip.sample(np.asarray(times, dtype=np.float64), device=device)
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


def key_path(output) -> Path:
    output = Path(output)
    return output.with_name(output.name + KEY_SUFFIX)


def write_key(output, key: dict) -> None:
    from .io import atomic_open

    with atomic_open(key_path(output), "w") as fh:
        json.dump(key, fh, indent=1, sort_keys=True)


def is_complete(output, key: dict) -> bool:
    """Whether ``output`` exists with the key it was made from equal to ``key``."""
    try:
        return Path(output).is_file() and json.loads(key_path(output).read_text()) == json.loads(json.dumps(key))
    except (OSError, ValueError):
        return False


def _read_map(path) -> dict:
    try:
        mapping = json.loads(Path(path).read_text())
    except (OSError, ValueError) as err:
        raise JobError(f"{path}: cannot read the joint map ({err})") from None
    if not isinstance(mapping, dict) or not all(isinstance(k, str) and isinstance(v, str) for k, v in mapping.items()):
        raise JobError(f"{path}: the joint map must be a JSON object of target joint name -> source joint name")
    return mapping


def _one_line(err: BaseException) -> str:
    text = " ".join(str(err).split()) or type(err).__name__
    return text if isinstance(err, (ValueError, OSError)) else f"{type(err).__name__}: {text}"


_process_worker = None


def run_job(job, *, base=None) -> Path:
    """Bake one job (a Job, or a dict of its keys) with this process's Worker; returns the
    output path. Raises JobError (a ValueError) with the one-line reason if it fails."""
    global _process_worker
    if _process_worker is None:
        _process_worker = Worker()
    job = job if isinstance(job, Job) else Job.from_dict(job, base=base)
    result = _process_worker.run(job)
    if result.status == "failed":
        raise JobError(f"{job.output}: {result.reason}")
    return Path(result.output)


# ---------------------------------------------------------------- batches
@dataclass
class BatchReport:
    """A batch's outcome: JobResults by status, the wall time, and where the report went."""

    done: list = field(default_factory=list)
    skipped: list = field(default_factory=list)
    failed: list = field(default_factory=list)
    seconds: float = 0.0
    engine: str = "local"
    workers: int = 1
    interrupted: bool = False
    path: Path | None = None  # the report's JSON
    written: bool = False  # whether this run wrote it (not when it already said the same)

    def add(self, result: JobResult) -> None:
        getattr(self, result.status).append(result)

    def summary(self) -> str:
        ran = len(self.done)
        rate = f", {ran / self.seconds:.2f} jobs/s" if ran and self.seconds > 0 else ""
        return (
            f"{len(self.done)} done, {len(self.skipped)} skipped as complete, {len(self.failed)} failed "
            f"in {self.seconds:.1f} s ({self.engine}, {self.workers} worker{'s' if self.workers != 1 else ''}{rate})"
            + (", interrupted" if self.interrupted else "")
        )

    def as_dict(self) -> dict:
        return {
            "summary": self.summary(),
            "seconds": self.seconds,
            "engine": self.engine,
            "workers": self.workers,
            "interrupted": self.interrupted,
            **{s: [r.as_dict() for r in getattr(self, s)] for s in ("done", "skipped", "failed")},
        }


def read_jobs(path) -> list:
    """The jobs of a .jsonl file (one JSON object a line; blank lines and # comments
    skipped) as dicts; JobError names the line of a malformed one."""
    path = Path(path)
    try:
        lines = path.read_text().splitlines()
    except (OSError, UnicodeDecodeError) as err:
        raise JobError(f"{path}: cannot read the jobs file ({err})") from None
    jobs = []
    for number, line in enumerate(lines, 1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        try:
            jobs.append(json.loads(line))
        except ValueError as err:
            raise JobError(f"{path}:{number}: not a JSON object ({err})") from None
    return jobs


def batch(
    jobs,
    *,
    engine: str = "local",
    address=None,
    workers: int | None = None,
    gpus_per_job: float = 1.0,
    report=None,
    progress: bool = True,
    retries: int = 3,
    base=None,
    on_result=None,
) -> BatchReport:
    """Run ``jobs`` (a list of dicts / Jobs, or a .jsonl path) and write the report.

    engine : "local" (this process; ``workers`` > 1: that many processes) or "ray" (the
        Ray runtime already started in this process, else ``address`` ("auto" or a
        cluster's), else a local one started here and stopped at the end)
    workers : Ray workers (default: one per ``gpus_per_job`` GPUs of the cluster, 1
        without GPUs); local processes (default 1: this one)
    report : the report's JSON path (default ``batch-report.json`` in the outputs'
        common folder); left as it is when it already says what this run found
    retries : times a job whose worker died is run again
    base : the folder relative paths are taken from (a jobs file's own by default)
    on_result : called with each JobResult as it arrives
    Invalid jobs fail before anything runs (with their reasons); so do jobs that share an output.
    """
    from .progress import bar

    start = time.perf_counter()
    if isinstance(jobs, (str, Path)):
        base = Path(jobs).parent if base is None else base
        jobs = read_jobs(jobs)
    if engine not in ("local", "ray"):
        raise ValueError(f"engine must be 'local' or 'ray', found {engine!r}")
    out = BatchReport(engine=engine)
    valid = []
    seen = {}
    for i, spec in enumerate(jobs):
        where = f"job {i + 1}"
        try:
            job = spec if isinstance(spec, Job) else Job.from_dict(spec, base=base, where=where)
        except JobError as err:
            out.add(JobResult(str(spec.get("output", "")) if isinstance(spec, dict) else "", "failed", str(err)))
            continue
        if job.output in seen:
            out.add(
                JobResult(job.output, "failed", f"{where}: writes {job.output}, as job {seen[job.output] + 1} does")
            )
            continue
        seen[job.output] = i
        valid.append(job)
    todo = _not_complete(valid, out)
    bar_ = bar(len(todo), "batch", unit="job", enabled=progress and bool(todo))

    def arrived(result: JobResult):
        out.add(result)
        bar_.update(1)
        if on_result is not None:
            on_result(result)

    try:
        if todo:
            pool = _open_pool(engine, workers, gpus_per_job, retries, address)
            out.workers = pool.size
            finished = False
            try:
                _dispatch(pool, todo, arrived, retries)
                finished = True
            finally:
                if not (finished and pool.kept):  # an interrupt: its workers may be mid-job; end them
                    _POOLS.pop(pool.key, None)
                    pool.close()
    except KeyboardInterrupt:
        out.interrupted = True
        raise
    finally:
        bar_.close()
        for job in valid:  # what a killed worker, or an interrupt, left
            for stale in leftover_partials(job.output):
                stale.unlink(missing_ok=True)
        out.seconds = time.perf_counter() - start
        out.path = (
            Path(report) if report is not None else _common_folder([j.output for j in valid]) / "batch-report.json"
        )
        out.written = _write_report(out)
    return out


def _not_complete(jobs: list, out: BatchReport) -> list:
    """The jobs whose output is not complete; the others are reported skipped."""
    worker = Worker()
    todo = []
    for job in jobs:
        try:
            key = job.key({p: worker.digest(p) for p in job.inputs()})
        except JobError as err:
            out.add(JobResult(job.output, "failed", str(err)))
            continue
        if is_complete(job.output, key):
            out.add(JobResult(job.output, "skipped"))
        else:
            todo.append(job)
    return todo


def _common_folder(paths: list) -> Path:
    if not paths:
        return Path(".")
    return Path(os.path.commonpath([str(Path(p).parent) for p in paths]))


def _failures(report: dict) -> set:
    return {(r["output"], r["reason"]) for r in report.get("failed", [])}


def _write_report(report: BatchReport) -> bool:
    """Write the report when this run did a job or met a failure the report there does
    not list (a rerun of a finished batch writes nothing); whether it wrote."""
    from .io import atomic_open

    if not report.done:
        try:
            if _failures(report.as_dict()) <= _failures(json.loads(report.path.read_text())):
                return False
        except (OSError, ValueError, KeyError, TypeError):
            if not report.failed:
                return False
    try:
        with atomic_open(report.path, "w") as fh:
            json.dump(report.as_dict(), fh, indent=1)
    except OSError as err:
        raise OSError(f"{report.path}: cannot write the batch report ({err.strerror or err})") from None
    return True


def _dispatch(pool, jobs: list, arrived, retries: int) -> None:
    """Hand ``jobs`` to the pool's workers, grouped by character: each worker takes a
    character's jobs in turn, the largest groups first; a worker out of groups takes half
    of the largest group another still has waiting. A job whose worker died is run again
    (up to ``retries`` times), then fails with that reason."""
    groups = {}
    for job in jobs:
        groups.setdefault(job.character, []).append(job)
    waiting = deque(deque(g) for g in sorted(groups.values(), key=len, reverse=True))
    mine = [deque() for _ in range(pool.size)]
    running = {}  # future -> (worker index, job, attempt)

    def next_job(i):
        if not mine[i] and waiting:
            mine[i] = waiting.popleft()
        if not mine[i]:
            donor = max(range(pool.size), key=lambda j: len(mine[j]))
            half = len(mine[donor]) // 2
            mine[i] = deque(mine[donor].pop() for _ in range(half))
            mine[i].reverse()
        return mine[i].popleft() if mine[i] else None

    def refill(i, again=()):
        for job, attempt in again:
            running[pool.submit(i, job)] = (i, job, attempt)
        while sum(1 for w, _, _ in running.values() if w == i) < DEPTH:
            job = next_job(i)
            if job is None:
                return
            running[pool.submit(i, job)] = (i, job, 1)

    for i in range(pool.size):
        refill(i)
    while running:
        finished, _ = cf.wait(list(running), return_when=cf.FIRST_COMPLETED)
        for future in finished:
            if future not in running:  # held by a worker that died: handed on already
                continue
            i, job, attempt = running.pop(future)
            try:
                arrived(JobResult(**future.result()))
                refill(i)
            except Exception as err:  # noqa: BLE001 (the worker died under it: killed, out of memory)
                # a new worker in its place takes the jobs it held: this one again, unless it
                # has died with it too often, and the one waiting behind it
                pool.replace(i)
                held = [(f, j, a) for f, (w, j, a) in running.items() if w == i]
                for f, _, _ in held:
                    f.cancel()
                    running.pop(f)
                again = [(j, a) for _, j, a in held]
                if attempt > retries:
                    arrived(JobResult(job.output, "failed", f"its worker died {attempt} times ({_one_line(err)})"))
                else:
                    again.insert(0, (job, attempt + 1))
                refill(i, again)


def _run_spec(job: Job) -> dict:
    """A pool process's task: run one job with the process's Worker."""
    global _process_worker
    if _process_worker is None:
        _process_worker = Worker()
    return _process_worker.run(job, skip_done=False).as_dict()


#: Pools kept warm between batch calls of this process (their workers hold characters,
#: factorizations and compiled kernels), by engine and size.
_POOLS = {}


def close_pools() -> None:
    """End the workers kept warm between batch calls (worker processes, Ray actors)."""
    while _POOLS:
        _POOLS.popitem()[1].close()


def _open_pool(engine, workers, gpus_per_job, retries, address):
    if engine == "local":
        size = max(1, int(workers or 1))
        key = ("local", size)
        if key not in _POOLS:
            _POOLS[key] = _LocalPool(size, key)
        return _POOLS[key]
    try:
        import ray
    except ImportError:
        raise ImportError('engine="ray" needs Ray: pip install "warpskin[ray]"') from None
    started = False
    if not ray.is_initialized():
        if address is None:
            ray.init(include_dashboard=False, log_to_driver=False)
        else:
            ray.init(address=address, log_to_driver=False)
        started = address is None
    gpus = ray.cluster_resources().get("GPU", 0)
    per = float(gpus_per_job) if gpus else 0.0
    size = max(1, int(workers or (gpus // per if per else 1)))
    key = ("ray", ray.get_runtime_context().get_job_id(), size, per, retries)
    if key not in _POOLS:
        _POOLS[key] = _RayPool(size, key, per, retries, started)
    return _POOLS[key]


class _LocalPool:
    """Workers for engine="local": this process (one worker), or one process per worker,
    each its own executor so that a character's jobs stay on one process."""

    kept = True

    def __init__(self, size: int, key):
        self.size, self.key = size, key
        self.executors = [self._executor() for _ in range(size)] if size > 1 else None

    @staticmethod
    def _executor():
        import multiprocessing

        return cf.ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn"))

    def submit(self, i: int, job: Job) -> cf.Future:
        if self.executors is not None:
            return self.executors[i].submit(_run_spec, job)
        future = cf.Future()
        future.set_result(_run_spec(job))  # in this process: a Ctrl-C stops the job itself
        return future

    def replace(self, i: int) -> None:
        if self.executors is not None:
            self.executors[i].shutdown(wait=False, cancel_futures=True)
            self.executors[i] = self._executor()

    def close(self) -> None:
        # waiting jobs are dropped; a running one ends (Ctrl-C reaches the workers too, and
        # their writers remove what they had begun), and is waited for
        for e in self.executors or []:
            e.shutdown(wait=True, cancel_futures=True)


class _RayPool:
    """Workers for engine="ray": one long-lived actor per worker, each holding a Worker;
    Ray restarts an actor whose process died and runs its job again. Kept between batch
    calls unless this batch started the Ray runtime (then ended with it)."""

    def __init__(self, size: int, key, gpus_per_worker: float, retries: int, started: bool):
        import ray

        self.ray, self.size, self.key, self.kept, self.started = ray, size, key, not started, started
        self.actor_class = _ray_worker_class(ray).options(
            num_gpus=gpus_per_worker, num_cpus=0 if gpus_per_worker else 1, max_restarts=-1, max_task_retries=retries
        )
        self.actors = [self.actor_class.remote() for _ in range(size)]

    def submit(self, i: int, job: Job) -> cf.Future:
        return self.actors[i].run.remote(job).future()

    def replace(self, i: int) -> None:
        self.ray.kill(self.actors[i], no_restart=True)
        self.actors[i] = self.actor_class.remote()

    def close(self, *, grace: float = 30.0) -> None:
        """Stop every worker: its running job ends at its next chunk, removing what it had
        begun to write (within ``grace`` seconds), then the actor is killed."""
        stopped = [actor.stop.remote() for actor in self.actors]
        # pid() runs after the job in hand (and any waiting one, which stops at once)
        finished = [actor.pid.remote() for actor in self.actors]
        try:
            self.ray.wait(stopped + finished, num_returns=len(stopped) + len(finished), timeout=grace)
        except Exception:  # noqa: BLE001, S110 (a dead actor has nothing left to stop)
            pass
        for actor in self.actors:
            self.ray.kill(actor, no_restart=True)
        if self.started:
            self.ray.shutdown()


def _ray_worker_class(ray):
    """The Ray actor class around a Worker (one per GPU: Ray sets CUDA_VISIBLE_DEVICES).
    Jobs run one at a time; ``stop`` runs beside them (its own concurrency group) and ends
    the job in hand at its next chunk, as Ctrl-C does in this process."""

    @ray.remote(concurrency_groups={"control": 1})
    class RayWorker:
        def __init__(self):
            self.worker = Worker()

        def run(self, job: Job) -> dict:
            return self.worker.run(job, skip_done=False).as_dict()

        def pid(self) -> int:
            return os.getpid()

        @ray.method(concurrency_group="control")
        def stop(self) -> None:
            from warpskin.progress import (
                interrupted,  # absolute: Ray ships this class by value
            )

            interrupted.set()

    return RayWorker
