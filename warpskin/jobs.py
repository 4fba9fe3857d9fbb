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

import hashlib
import json
import os
import socket
import time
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
            raise JobError(
                f"{where}: an .mp4 output plays the clip at fps over its duration; give fps and duration, not times"
            )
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
