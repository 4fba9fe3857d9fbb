"""File formats: libigl DMAT (ASCII and binary), SKEL, and Wavefront OBJ.

Every reader raises ValueError naming the file, the line or value, what was
expected and what was found.
"""

from __future__ import annotations

import os
import re
import warnings
from pathlib import Path

import numpy as np

from .mesh import Mesh
from .skeleton import Skeleton

#: Values past this magnitude turn into inf in the float32 kernels: reject them at the reader.
FLOAT32_MAX = float(np.finfo(np.float32).max)
_INTEGER = re.compile(r"^-?[0-9]+$")


def _is_int(token: str) -> bool:
    """An ASCII integer such as '12' or '-1' (not '--1', not a superscript digit)."""
    return bool(_INTEGER.match(token))


def _finite_float32(values, where: str):
    """Raise ValueError naming ``where`` unless every value is finite and within float32."""
    a = np.asarray(values, dtype=np.float64)
    bad = ~np.isfinite(a) | (np.abs(a) > FLOAT32_MAX)
    if bad.any():
        value = a.reshape(-1)[int(np.flatnonzero(bad.reshape(-1))[0])]
        raise ValueError(
            f"{where}: value {float(value)!r} is NaN, infinite or beyond float32 range (|x| <= {FLOAT32_MAX:.4g})"
        )


# ---------------------------------------------------------------- DMAT
def read_dmat(path) -> np.ndarray:
    """Read a libigl DMAT file into a (rows, cols) float64 array.

    ASCII: a header line ``cols rows``, then ``cols * rows`` values column by
    column (column-major). Binary: a header ``0 0``, a line ``cols rows``, then
    raw little-endian float64 values, column-major.
    """
    path = Path(path)
    with open(path, "rb") as fh:
        data = fh.read()
    newline = data.find(b"\n")
    header = data[: newline if newline >= 0 else len(data)].decode("ascii", "replace").split()
    cols, rows = _dmat_header(header, path, line=1)
    if cols == 0 and rows == 0:
        second_end = data.find(b"\n", newline + 1)
        if newline < 0 or second_end < 0:
            raise ValueError(f"{path}: binary DMAT (header '0 0') lacks its 'cols rows' line")
        cols, rows = _dmat_header(data[newline + 1 : second_end].decode("ascii", "replace").split(), path, line=2)
        payload = data[second_end + 1 :]
        expected = cols * rows * 8
        if len(payload) != expected:
            raise ValueError(
                f"{path}: binary DMAT header says {cols} x {rows} doubles ({expected} bytes), "
                f"found {len(payload)} bytes"
            )
        values = np.frombuffer(payload, dtype="<f8")
        _check_dmat_values(values, path, rows)
    else:
        tokens = data[newline + 1 :].split() if newline >= 0 else []
        if len(tokens) != cols * rows:
            raise ValueError(
                f"{path}: header says {cols} columns x {rows} rows = {cols * rows} values, found {len(tokens)} values"
            )
        try:
            values = np.array([float(t) for t in tokens], dtype=np.float64)
        except ValueError:
            bad = next(t for t in tokens if not _is_float(t))
            raise ValueError(f"{path}: value {bad.decode(errors='replace')!r} is not a number") from None
        _check_dmat_values(values, path, rows)
    return values.reshape(cols, rows).T.copy()


def _check_dmat_values(values, path, rows: int):
    """Finite and within float32, else ValueError naming the row and column."""
    bad = ~np.isfinite(values) | (np.abs(values) > FLOAT32_MAX)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise ValueError(
            f"{path}: value {float(values[k])!r} at row {k % max(rows, 1)}, column {k // max(rows, 1)} "
            f"is NaN, infinite or beyond float32 range (|x| <= {FLOAT32_MAX:.4g})"
        )


def _dmat_header(fields, path, line):
    if len(fields) != 2 or not all(_is_int(f) for f in fields):
        raise ValueError(f"{path}: line {line} must be 'cols rows' (two integers), found {' '.join(fields)!r}")
    cols, rows = int(fields[0]), int(fields[1])
    if cols < 0 or rows < 0:
        raise ValueError(f"{path}: line {line} has negative dimensions {cols} {rows}")
    return cols, rows


def _is_float(token) -> bool:
    try:
        float(token)
        return True
    except ValueError:
        return False


def write_dmat(path, array, *, binary: bool = False) -> None:
    """Write a (rows, cols) array (a 1-D array as one column) as libigl DMAT."""
    A = np.asarray(array, dtype=np.float64)
    if A.ndim == 1:
        A = A[:, None]
    if A.ndim != 2:
        raise ValueError(f"write_dmat: expected a 1-D or 2-D array, found shape {A.shape}")
    rows, cols = A.shape
    with atomic_open(path, "wb") as fh:
        if binary:
            fh.write(b"0 0\n")
            fh.write(f"{cols} {rows}\n".encode())
            fh.write(np.asfortranarray(A).astype("<f8").tobytes(order="F"))
        else:
            fh.write(f"{cols} {rows}\n".encode())
            fh.write("\n".join(repr(float(x)) for x in A.T.reshape(-1)).encode())
            fh.write(b"\n")


def partial_path(path) -> Path:
    """Where ``path`` is written before it is complete: ``.STEM.partial-PID.SUFFIX`` in its
    folder (hidden, the writer's process id, the suffix kept for writers that choose a
    format by it)."""
    path = Path(path)
    return path.with_name(f".{path.stem}.partial-{os.getpid()}{path.suffix}")


def leftover_partials(path) -> list:
    """The temporary files of ``path`` (:func:`partial_path`) left by any process."""
    path = Path(path)
    prefix, suffix = f".{path.stem}.partial-", path.suffix
    try:
        names = os.listdir(path.parent if str(path.parent) else ".")
    except OSError:
        return []
    return [
        path.with_name(n)
        for n in names
        if n.startswith(prefix) and n.endswith(suffix) and n[len(prefix) : len(n) - len(suffix)].isdigit()
    ]


def frame_chunks(frames, n: int):
    """(l, n, 3) float chunks of ``frames`` ((L, n, 3), or an iterable of (n, 3) frames or
    (l, n, 3) chunks), checked: shape, and values finite in float32 (ValueError otherwise).
    A float chunk is passed on as it came, not copied: a writer streams in the memory of
    one chunk, so it converts frame by frame, and this generator lets go of each chunk
    before it asks for the next."""
    if isinstance(frames, np.ndarray):
        frames = [frames]
    largest = float(np.finfo(np.float32).max)
    for chunk in frames:
        a = np.asarray(chunk)
        if a.dtype.kind != "f":
            a = a.astype(np.float64)
        if a.ndim == 2:
            a = a[None]
        if a.ndim != 3 or a.shape[1:] != (n, 3):
            raise ValueError(f"frames: expected (n, 3) frames or (l, n, 3) chunks with n = {n}, found {a.shape}")
        if a.size:
            low, high = float(a.min()), float(a.max())  # NaN if any is NaN; no temporary the size of the chunk
            if not (-largest <= low and high <= largest):
                raise ValueError("frames contain NaN or infinite values (or values beyond float32)")
        yield a
        del chunk, a


class atomic_open:
    """Write to a temporary name beside ``path`` (:func:`partial_path`) and rename at the end."""

    def __init__(self, path, mode):
        self.path = Path(path)
        self.tmp = partial_path(self.path)
        self.mode = mode

    def __enter__(self):
        if self.path.is_dir():
            raise IsADirectoryError(f"{self.path}: is a folder; name the file to write")
        self.fh = open(self.tmp, self.mode)
        return self.fh

    def __exit__(self, exc_type, exc, tb):
        self.fh.close()
        try:
            if exc_type is None:
                os.replace(self.tmp, self.path)
        finally:
            self.tmp.unlink(missing_ok=True)  # never left behind, even when the rename fails
        return False


# ---------------------------------------------------------------- SKEL
def read_skel(path) -> Skeleton:
    """Read a SKEL file: ``b hx hy hz tx ty tz`` per bone in order, ``p parent child``
    lines in any order, ``#`` comments and blank lines."""
    path = Path(path)
    heads, tails, links = [], [], []
    with open(path, encoding="utf-8", errors="replace") as fh:
        for number, raw in enumerate(fh, 1):
            line = raw.split("#", 1)[0].strip()
            if not line:
                continue
            fields = line.split()
            tag = fields[0]
            if tag == "b":
                if len(fields) != 7:
                    raise ValueError(
                        f"{path}:{number}: a 'b' line needs 6 numbers (head, tail), found {len(fields) - 1}"
                    )
                try:
                    xyz = [float(v) for v in fields[1:]]
                except ValueError:
                    raise ValueError(f"{path}:{number}: 'b' line has a value that is not a number: {line!r}") from None
                _finite_float32(xyz, f"{path}:{number}: bone coordinates")
                heads.append(xyz[:3])
                tails.append(xyz[3:])
            elif tag == "p":
                if len(fields) != 3 or not all(_is_int(f) for f in fields[1:]):
                    raise ValueError(f"{path}:{number}: a 'p' line needs two bone ids 'p parent child', found {line!r}")
                links.append((int(fields[1]), int(fields[2]), number))
            else:
                raise ValueError(f"{path}:{number}: unknown line type {tag!r} (expected 'b', 'p' or '#')")
    K = len(heads)
    if K == 0:
        raise ValueError(f"{path}: no 'b' (bone) lines")
    parents = np.full(K, -1, dtype=np.int64)
    for parent, child, number in links:
        for role, bone in (("parent", parent), ("child", child)):
            if not 0 <= bone < K:
                raise ValueError(f"{path}:{number}: {role} bone {bone} does not exist (bones are 0..{K - 1})")
        if parent == child:
            raise ValueError(f"{path}:{number}: bone {child} cannot be its own parent")
        if parents[child] >= 0:
            raise ValueError(f"{path}:{number}: bone {child} has two parents ({parents[child]} and {parent})")
        parents[child] = parent
    return Skeleton(np.array(heads), np.array(tails), parents, source=str(path))


def write_skel(path, skeleton: Skeleton) -> None:
    """Write a SKEL file (bones in order, then one ``p`` line per child)."""
    with atomic_open(path, "w") as fh:
        fh.write("# warpskin skeleton: b head tail / p parent child\n")
        for h, t in zip(skeleton.heads, skeleton.tails):
            fh.write("b " + " ".join(repr(float(x)) for x in (*h, *t)) + "\n")
        for child, parent in enumerate(skeleton.parents):
            if parent >= 0:
                fh.write(f"p {parent} {child}\n")


# ---------------------------------------------------------------- OBJ
_OBJ_INDEX = re.compile(r"^(-?[0-9]+)(?:/(-?[0-9]*)(?:/(-?[0-9]*))?)?$")


def read_obj(path, *, polygons: str = "triangulate") -> Mesh:
    """Read a Wavefront OBJ: ``v``, ``vt`` and ``f`` (``v``, ``v/vt``, ``v//vn``,
    ``v/vt/vn``; negative indices count from the end). Other records are ignored.

    polygons : "triangulate" (fan around the first corner) or "error" (faces with
        more than three corners raise ValueError).
    """
    path = Path(path)
    if polygons not in ("triangulate", "error"):
        raise ValueError(f"read_obj: polygons must be 'triangulate' or 'error', found {polygons!r}")
    vertices, uvs, faces, face_uvs = [], [], [], []
    any_uv_missing = False
    with open(path, encoding="utf-8", errors="replace") as fh:
        for number, raw in enumerate(fh, 1):
            line = raw.split("#", 1)[0].strip()
            if not line:
                continue
            fields = line.split()
            tag = fields[0]
            if tag == "v":
                if len(fields) < 4:
                    raise ValueError(f"{path}:{number}: a 'v' line needs 3 coordinates, found {len(fields) - 1}")
                try:
                    xyz = [float(x) for x in fields[1:4]]
                except ValueError:
                    raise ValueError(f"{path}:{number}: vertex coordinate is not a number: {line!r}") from None
                _finite_float32(xyz, f"{path}:{number}: vertex coordinates")
                vertices.append(xyz)
            elif tag == "vt":
                if len(fields) < 3:
                    raise ValueError(f"{path}:{number}: a 'vt' line needs 2 coordinates, found {len(fields) - 1}")
                try:
                    uv = [float(x) for x in fields[1:3]]
                except ValueError:
                    raise ValueError(f"{path}:{number}: texture coordinate is not a number: {line!r}") from None
                _finite_float32(uv, f"{path}:{number}: texture coordinates")
                uvs.append(uv)
            elif tag == "f":
                corners = fields[1:]
                if len(corners) < 3:
                    raise ValueError(f"{path}:{number}: a face needs at least 3 corners, found {len(corners)}")
                if len(corners) > 3 and polygons == "error":
                    raise ValueError(
                        f"{path}:{number}: face with {len(corners)} corners; only triangles are accepted "
                        f"(read_obj(..., polygons='triangulate') splits polygons)"
                    )
                vids, tids = [], []
                for c in corners:
                    match = _OBJ_INDEX.match(c)
                    if not match:
                        raise ValueError(f"{path}:{number}: face corner {c!r} is not 'v', 'v/vt', 'v//vn' or 'v/vt/vn'")
                    vids.append(_obj_index(int(match.group(1)), len(vertices), path, number, "vertex"))
                    vt = match.group(2)
                    if vt:
                        tids.append(_obj_index(int(vt), len(uvs), path, number, "texture coordinate"))
                    else:
                        tids.append(-1)
                for a in range(1, len(vids) - 1):
                    faces.append((vids[0], vids[a], vids[a + 1]))
                    face_uvs.append((tids[0], tids[a], tids[a + 1]))
                any_uv_missing |= -1 in tids
    if not vertices:
        raise ValueError(f"{path}: no 'v' (vertex) lines")
    if not faces:
        raise ValueError(f"{path}: no 'f' (face) lines")
    has_uv = bool(uvs) and not any_uv_missing
    if uvs and any_uv_missing:
        warnings.warn(f"{path}: some faces have no texture coordinates; the mesh is read without UVs", stacklevel=2)
    return Mesh(
        np.array(vertices, dtype=np.float64),
        np.array(faces, dtype=np.int64),
        uvs=np.array(uvs, dtype=np.float64) if has_uv else None,
        face_uvs=np.array(face_uvs, dtype=np.int64) if has_uv else None,
        source=str(path),
    )


def _obj_index(value: int, count: int, path, number, what) -> int:
    index = value - 1 if value > 0 else count + value
    if value == 0 or not 0 <= index < count:
        raise ValueError(f"{path}:{number}: {what} index {value} is out of range (defined so far: {count})")
    return index


def write_obj(path, vertices, faces) -> None:
    """Write vertices (n, 3) and triangles (m, 3) as OBJ (1-based)."""
    V = np.asarray(vertices, dtype=np.float64)
    F = np.asarray(faces, dtype=np.int64)
    with atomic_open(path, "w") as fh:
        fh.writelines(f"v {x!r} {y!r} {z!r}\n" for x, y, z in V.tolist())
        fh.writelines(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in F.tolist())
