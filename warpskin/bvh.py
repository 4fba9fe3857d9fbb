"""BVH motion capture files (Biovision Hierarchy): read and write.

A file is a joint hierarchy (ROOT, JOINT, End Site; each joint's OFFSET and CHANNELS)
and a MOTION table of one line of channel values per frame. Each joint's rotation is
the product of its Euler channels in the order listed, intrinsic, in degrees:
``Zrotation Yrotation Xrotation`` is R = Rz Ry Rx applied to column vectors. Position
channels set the joint's local translation on their axes in place of its OFFSET. With
T_j the local translation, world_j = world_parent(j) (T_j R_j).

The MOTION table is parsed in one call (NumPy's loadtxt); only a malformed file takes
the slow path that finds the line and field at fault. Every error is a
:class:`BvhError` (a ValueError) naming the file, the line and the field.
"""

from __future__ import annotations

import io
import os
import re
import stat
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROTATIONS = ("Xrotation", "Yrotation", "Zrotation")
POSITIONS = ("Xposition", "Yposition", "Zposition")
CHANNEL_NAMES = ROTATIONS + POSITIONS
#: Largest BVH file read (bytes).
MAX_FILE_BYTES = 2**31


class BvhError(ValueError):
    """Malformed BVH input; the message names the file, the line and the field."""


@dataclass(frozen=True)
class BvhData:
    """What :func:`read_bvh` returns (J joints, L frames, C channels in all).

    names : J joint names, in file order (parents before children)
    parents : (J,) int64 parent joint, -1 for a root (several roots are allowed)
    offsets : (J, 3) float64 each joint's OFFSET (its rest translation from its parent)
    channels : J tuples of channel names, in the order listed
    end_sites : (E, 3) float64 End Site offsets and end_parents (E,) int64 their joints
    frame_time : seconds per frame
    values : (L, C) float64 the MOTION table
    """

    names: list
    parents: np.ndarray
    offsets: np.ndarray
    channels: list
    end_sites: np.ndarray
    end_parents: np.ndarray
    frame_time: float
    values: np.ndarray

    @property
    def num_frames(self) -> int:
        return int(self.values.shape[0])

    def columns(self) -> list:
        """(joint, channel name) of every column of ``values``."""
        return [(j, c) for j, chans in enumerate(self.channels) for c in chans]

    def local_transforms(self) -> tuple[np.ndarray, np.ndarray]:
        """(L, J, 4) xyzw local rotations and (L, J, 3) local translations of every frame."""
        L, J = self.num_frames, len(self.names)
        quats = np.zeros((L, J, 4))
        quats[..., 3] = 1.0
        translations = np.repeat(self.offsets[None], L, axis=0)
        column = 0
        for j, chans in enumerate(self.channels):
            axes, cols = [], []
            for k, name in enumerate(chans):
                if name in POSITIONS:
                    translations[:, j, POSITIONS.index(name)] = self.values[:, column + k]
                else:
                    axes.append(name[0])
                    cols.append(column + k)
            if axes:
                quats[:, j] = euler_quaternions(self.values[:, cols], "".join(axes))
            column += len(chans)
        return quats, translations


def euler_quaternions(degrees: np.ndarray, axes: str) -> np.ndarray:
    """(L, 4) xyzw of intrinsic Euler angles (L, k) in degrees about ``axes`` ("ZXY", ...):
    R = R_a1 R_a2 ..., so q = q_a1 q_a2 ... (scipy's from_euler with uppercase axes gives the
    same; this is its vectorized product, many times faster on long clips)."""
    from .rotations import quaternion_multiply

    half = np.radians(np.asarray(degrees, dtype=np.float64)) / 2
    q = None
    for k, axis in enumerate(axes):
        step = np.zeros((half.shape[0], 4))
        step[:, "XYZ".index(axis.upper())] = np.sin(half[:, k])
        step[:, 3] = np.cos(half[:, k])
        q = step if q is None else quaternion_multiply(q, step)
    return q


def read_bvh(path) -> BvhData:
    """Read a .bvh file (see the module docstring); raises BvhError naming line and field."""
    path = Path(path)
    data = _read_bytes(path)
    header = _MOTION_HEADER.search(data)
    cut = header.end() if header else len(data)  # the hierarchy and MOTION's header lines; the table after them
    try:
        text, encoding = data[:cut].decode("utf-8"), "utf-8"
    except UnicodeDecodeError:
        text, encoding = (
            data[:cut].decode("latin-1"),
            "latin-1",
        )  # names in an old code page; the numbers are ASCII either way
    lines = text.splitlines()
    parser = _HierarchyParser(path, lines)
    motion_line = parser.parse()
    return _read_motion(path, lines, motion_line, parser, data[cut:], encoding)


#: MOTION and its Frames / Frame Time lines, up to the end of the Frame Time line.
_MOTION_HEADER = re.compile(
    rb"^[ \t]*MOTION[ \t]*\r?\n(?:[ \t]*\r?\n)*[^\n]*\n(?:[ \t]*\r?\n)*[ \t]*Frame Time[^\n]*(?:\n|$)",
    re.MULTILINE | re.IGNORECASE,
)


def _read_bytes(path: Path) -> bytes:
    """The bytes of a regular file no larger than MAX_FILE_BYTES."""
    try:
        info = os.stat(path)
    except OSError as err:
        raise BvhError(f"{path}: cannot read: {err.strerror or err}") from None
    if not stat.S_ISREG(info.st_mode):
        raise BvhError(f"{path}: not a regular file")
    if info.st_size > MAX_FILE_BYTES:
        raise BvhError(f"{path}: {info.st_size} bytes, more than warpskin reads ({MAX_FILE_BYTES})")
    return path.read_bytes()


class _HierarchyParser:
    """The HIERARCHY section, line by line (joint names may hold spaces: "Bip01 Pelvis")."""

    def __init__(self, path: Path, lines: list):
        self.path, self.lines = path, lines
        self.names, self.parents, self.offsets, self.channels, self.name_lines = [], [], [], [], {}
        self.end_sites, self.end_parents = [], []

    def fail(self, line: int, message: str):
        raise BvhError(f"{self.path}:{line + 1}: {message}")

    def parse(self) -> int:
        """Reads up to MOTION; returns the index of the MOTION line."""
        i = self._skip_blank(0)
        if i >= len(self.lines) or self.lines[i].strip().upper() != "HIERARCHY":
            self.fail(min(i, max(len(self.lines) - 1, 0)), "a BVH file starts with HIERARCHY")
        i += 1
        stack = []  # open blocks: joint index, or -2 for an End Site
        pending = None  # ("joint", index) or ("end", index) awaiting its "{"
        while True:
            i = self._skip_blank(i)
            if i >= len(self.lines):
                self.fail(
                    len(self.lines) - 1,
                    "the file ends before MOTION" + (f" with {len(stack)} unclosed braces" if stack else ""),
                )
            words = self.lines[i].split()
            key = words[0]
            upper = key.upper()
            if upper == "MOTION":
                if stack or pending:
                    self.fail(
                        i, f"MOTION with {len(stack) + bool(pending)} unclosed braces (unbalanced braces in HIERARCHY)"
                    )
                if not self.names:
                    self.fail(i, "the HIERARCHY holds no joint")
                return i
            if upper in ("ROOT", "JOINT"):
                if pending:
                    self.fail(i, f"{key} where a '{{' belongs")
                if upper == "ROOT" and stack:
                    self.fail(i, "ROOT inside another joint's braces (unbalanced braces)")
                if upper == "JOINT" and (not stack or stack[-1] < 0):
                    self.fail(i, "JOINT outside a joint's braces")
                name = self.lines[i].strip()[len(key) :].strip()
                opens = name.endswith("{")
                name = name.rstrip("{").strip()
                if not name:
                    self.fail(i, f"{key} without a name")
                if name in self.name_lines:
                    self.fail(i, f"duplicate joint name {name!r} (first on line {self.name_lines[name] + 1})")
                self.name_lines[name] = i
                self.names.append(name)
                self.parents.append(stack[-1] if stack else -1)
                self.offsets.append(None)
                self.channels.append(())
                pending = ("joint", len(self.names) - 1)
                if opens:
                    stack.append(pending[1])
                    pending = None
            elif upper == "END":
                if not stack or stack[-1] < 0:
                    self.fail(i, "End Site outside a joint's braces")
                self.end_parents.append(stack[-1])
                self.end_sites.append(None)
                pending = ("end", len(self.end_sites) - 1)
                if words[-1] == "{":
                    stack.append(-2)
                    pending = None
            elif key == "{":
                if pending is None:
                    self.fail(i, "'{' without a ROOT, JOINT or End Site before it")
                stack.append(pending[1] if pending[0] == "joint" else -2)
                pending = None
            elif key.startswith("}"):
                for _ in range(key.count("}") + sum(w.count("}") for w in words[1:])):
                    if not stack:
                        self.fail(i, "'}' without an open '{' (unbalanced braces)")
                    top = stack.pop()
                    if top >= 0 and self.offsets[top] is None:
                        self.fail(i, f"joint {self.names[top]!r} has no OFFSET")
            elif upper == "OFFSET":
                if not stack:
                    self.fail(i, "OFFSET outside a joint's braces")
                offset = self._numbers(i, words[1:], 3, "OFFSET")
                if stack[-1] == -2:
                    self.end_sites[-1] = offset
                else:
                    self.offsets[stack[-1]] = offset
            elif upper == "CHANNELS":
                if not stack or stack[-1] < 0:
                    self.fail(i, "CHANNELS outside a joint's braces")
                self.channels[stack[-1]] = self._channels(i, words)
            else:
                self.fail(i, f"unknown keyword {key!r} in HIERARCHY")
            i += 1

    def _skip_blank(self, i: int) -> int:
        while i < len(self.lines) and not self.lines[i].strip():
            i += 1
        return i

    def _numbers(self, i: int, words, count: int, what: str) -> np.ndarray:
        if len(words) != count:
            self.fail(i, f"{what} needs {count} numbers, found {len(words)}")
        try:
            values = np.array([float(w) for w in words])
        except ValueError:
            bad = next(w for w in words if not _is_float(w))
            self.fail(i, f"{what}: {bad!r} is not a number")
        if not np.all(np.isfinite(values)):
            self.fail(i, f"{what}: NaN or infinite value")
        return values

    def _channels(self, i: int, words) -> tuple:
        if len(words) < 2:
            self.fail(i, "CHANNELS needs a count")
        try:
            count = int(words[1])
        except ValueError:
            self.fail(i, f"CHANNELS: the count {words[1]!r} is not an integer")
        names = words[2:]
        if count != len(names):
            self.fail(i, f"CHANNELS says {count} channels, lists {len(names)}")
        for name in names:
            if name not in CHANNEL_NAMES:
                self.fail(i, f"CHANNELS: unknown channel {name!r} (expected {', '.join(CHANNEL_NAMES)})")
        if len(set(names)) != len(names):
            self.fail(i, "CHANNELS: a channel is listed twice")
        return tuple(names)


def _is_float(word: str) -> bool:
    try:
        float(word)
        return True
    except ValueError:
        return False


def _read_motion(
    path: Path, lines: list, motion_line: int, parser: _HierarchyParser, raw: bytes, encoding: str
) -> BvhData:
    """The MOTION section: its header from ``lines`` (from ``motion_line`` on), the values
    from ``raw`` (the bytes after the header), in one loadtxt call when well formed."""

    def fail(line: int, message: str):
        raise BvhError(f"{path}:{line + 1}: {message}")

    i = motion_line + 1
    frames, i = _header_number(path, lines, i, "Frames:", int)
    if frames < 0:
        fail(i - 1, f"Frames: {frames} is negative")
    frame_time, i = _header_number(path, lines, i, "Frame Time:", float)
    if not (np.isfinite(frame_time) and frame_time > 0):
        fail(i - 1, f"Frame Time: {frame_time:g} must be a positive number of seconds")
    columns = [(parser.names[j], c) for j, chans in enumerate(parser.channels) for c in chans]
    C = len(columns)
    first = len(lines)  # the table's first line (0-based)
    values = None
    if C and frames:
        try:
            values = np.loadtxt(io.BytesIO(raw), dtype=np.float64, ndmin=2, comments=None)
        except ValueError:
            values = None
    if values is None or values.shape != (frames, C) or (frames and not C):
        # the slow path: which line is at fault
        table_lines = raw.decode(encoding).splitlines()
        body = [k for k, line in enumerate(table_lines) if line.strip()]
        if len(body) != frames:
            fail(
                first + (body[frames] if len(body) > frames else max(len(table_lines) - 1, 0)),
                f"Frames says {frames}, the file has {len(body)} lines of values",
            )
        if C == 0 or frames == 0:
            values = np.zeros((frames, C))
        else:
            _diagnose(path, table_lines, body, columns, first)
    bad = ~np.isfinite(values)
    if bad.any():
        row, col = (int(x) for x in np.argwhere(bad)[0])
        joint, channel = columns[col]
        line = first + [k for k, text in enumerate(raw.decode(encoding).splitlines()) if text.strip()][row]
        fail(line, f"field {col + 1} ({joint} {channel}) is {float(values[row, col])}: NaN or infinite")
    return BvhData(
        parser.names,
        np.asarray(parser.parents, dtype=np.int64),
        np.asarray(parser.offsets, dtype=np.float64).reshape(-1, 3),
        list(parser.channels),
        np.asarray(parser.end_sites, dtype=np.float64).reshape(-1, 3),
        np.asarray(parser.end_parents, dtype=np.int64),
        float(frame_time),
        values,
    )


def _header_number(path: Path, lines: list, i: int, label: str, kind):
    while i < len(lines) and not lines[i].strip():
        i += 1
    line = lines[i].strip() if i < len(lines) else ""
    if not line.lower().replace(" ", "").startswith(label.lower().replace(" ", "")):
        raise BvhError(f"{path}:{min(i, len(lines)) + 1}: expected '{label} ...' after MOTION, found {line[:40]!r}")
    word = line.split(":", 1)[1].strip()
    try:
        return kind(word), i + 1
    except ValueError:
        raise BvhError(
            f"{path}:{i + 1}: {label} {word!r} is not a{'n integer' if kind is int else ' number'}"
        ) from None


def _diagnose(path: Path, lines: list, body: list, columns: list, first: int):
    """The first value line whose count or numbers are wrong, as a BvhError (``first``:
    the file line of lines[0])."""
    for k in body:
        words = lines[k].split()
        if len(words) != len(columns):
            raise BvhError(
                f"{path}:{first + k + 1}: {len(words)} values, the CHANNELS of the HIERARCHY need {len(columns)}"
            )
        for col, word in enumerate(words):
            if not _is_float(word):
                joint, channel = columns[col]
                raise BvhError(f"{path}:{first + k + 1}: field {col + 1} ({joint} {channel}) is {word!r}, not a number")
    raise BvhError(f"{path}: the MOTION table could not be read")
