"""A job of a batch, (character x motion x method) -> output file: :class:`Job` checked
from a JSON object (each bad field one :class:`JobError` line naming the job and the
field), read from a .jsonl file, and the key that makes it idempotent (the job's
settings and the digests of its input files), kept beside its output."""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

#: What a job's method may be, and the outputs it may be written to.
METHODS = ("lbs", "dqs", "face", "context", "context-face")
OUTPUTS = (".npz", ".usd", ".usdc", ".usda", ".glb", ".gltf", ".mp4")
REQUIRED = ("character", "motion", "method", "output")
OPTIONAL = ("fps", "duration", "times", "weights", "device", "map")
#: The key file beside an output: the job's settings and input digests it was made from.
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


def read_map(path) -> dict:
    try:
        mapping = json.loads(Path(path).read_text())
    except (OSError, ValueError) as err:
        raise JobError(f"{path}: cannot read the joint map ({err})") from None
    if not isinstance(mapping, dict) or not all(isinstance(k, str) and isinstance(v, str) for k, v in mapping.items()):
        raise JobError(f"{path}: the joint map must be a JSON object of target joint name -> source joint name")
    return mapping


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
