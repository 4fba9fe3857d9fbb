"""glTF 2.0 skinned characters (.gltf with embedded or external buffers, .glb).

This module splits the GLB container, resolves buffers, and decodes accessors
with NumPy as the spec's "Accessors" section says (byteOffset, byteStride, every componentType,
normalized integers, column padding of small matrices, sparse substitution).
From the default scene it builds:

- one Mesh of every primitive of every skinned mesh node, merged in file order
  (the skinned node's own transform is ignored, as the spec says), plus every
  mesh node that is not skinned, placed at its rest world transform and moved
  rigidly by its node (a rigid attachment);
- a :class:`warpskin.rig.Rig` over the joints, their ancestors (non-joint
  ancestors fold in as nodes of the hierarchy) and the attachments' nodes;
  one bone per (joint, inverse bind matrix) of every skin, shared where equal;
- (n, B) weights from JOINTS_n/WEIGHTS_n, renormalized;
- keyframe clips (warpskin.clips) and morph targets.

Every error is a :class:`GltfError` (a ValueError) naming the file and the
accessor, mesh, node or animation at fault.

The JSON is read with the standard library and reached through light attribute
views (:class:`JsonObject`): pygltflib's dataclass decoding took nearly all of a
load's time (bench/gltf.py times loads).
"""

from __future__ import annotations

import base64
import json
import os
import re
import stat
import struct
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .clips import KeyframeClip, Track
from .mesh import Mesh
from .rig import Rig, trs_matrices

GLB_MAGIC = b"glTF"
GLB_JSON, GLB_BIN = 0x4E4F534A, 0x004E4942
COMPONENT_TYPES = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16, 5125: np.uint32, 5126: np.float32}
TYPE_SHAPES = {"SCALAR": (1,), "VEC2": (2,), "VEC3": (3,), "VEC4": (4,), "MAT2": (2, 2), "MAT3": (3, 3), "MAT4": (4, 4)}
MODE_NAMES = {
    0: "points",
    1: "lines",
    2: "line loop",
    3: "line strip",
    4: "triangles",
    5: "triangle strip",
    6: "triangle fan",
}
#: Required extensions that change how geometry is stored; we cannot decode them.
UNSUPPORTED_EXTENSIONS = {
    "KHR_draco_mesh_compression": "Draco-compressed geometry",
    "EXT_meshopt_compression": "meshoptimizer-compressed buffers",
    "EXT_mesh_gpu_instancing": "GPU instancing",
}
#: Required extensions warpskin reads: quantized attributes decode like any accessor; the
#: others change how a file looks (textures, lights), not its geometry or motion.
APPEARANCE_EXTENSIONS = {
    "KHR_mesh_quantization",
    "KHR_texture_transform",
    "KHR_texture_basisu",
    "EXT_texture_webp",
    "EXT_texture_avif",
    "KHR_lights_punctual",
}
#: Bytes the reader reads or decodes at most for one file (its buffers, and every accessor
#: decoded to float64 or int64), checked against what the file declares before allocating.
READ_BUDGET = 2**31
#: How far a vertex's float weights may sum from 1 before the reader warns that it normalized them.
WEIGHT_SUM_TOLERANCE = 1e-3
#: JSON nesting read at most (glTF's own objects nest a few levels).
MAX_JSON_DEPTH = 64


class GltfError(ValueError):
    """Malformed or unsupported glTF input; the message names the file and the part at fault."""


@dataclass(frozen=True)
class Primitive:
    """Where one primitive's vertices sit in the merged mesh: vertices [start, stop)."""

    node: str
    mesh: str
    index: int
    start: int
    stop: int
    skinned: bool


@dataclass(frozen=True)
class GltfRig:
    """What :func:`read_gltf` returns; :func:`warpskin.load_character` wraps it.

    mesh : Mesh (n vertices, bind pose)
    rig : Rig (N nodes, B bones)
    weights : (n, B) float64, rows sum to 1
    bone_parents : (B,) int64 nearest ancestor bone, -1 for none
    clips : dict name -> KeyframeClip, in file order
    morph_targets : (T, n, 3) float64 position deltas (T may be 0)
    morph_default_weights : (T,) float64
    primitives : list of Primitive
    """

    mesh: Mesh
    rig: Rig
    weights: np.ndarray
    bone_parents: np.ndarray
    clips: dict
    morph_targets: np.ndarray
    morph_default_weights: np.ndarray
    primitives: list


def _name(obj, kind: str, index: int) -> str:
    label = getattr(obj, "name", None)
    return f"{kind} {index}" + (f" ({label!r})" if label else "")


class JsonObject:
    """Attribute access to a glTF JSON object: ``node.mesh`` is the "mesh" property,
    None when absent; nested objects and lists of objects come wrapped too."""

    __slots__ = ("_fields", "_views")

    def __init__(self, fields: dict):
        self._fields = fields
        self._views = {}  # wrapped once: the accessor list is reached thousands of times

    def __getattr__(self, key):
        if key.startswith("__"):
            raise AttributeError(key)
        if key not in self._views:
            self._views[key] = _wrap(self._fields.get(key))
        return self._views[key]

    def get(self, key, default=None):
        value = getattr(self, key)
        return default if value is None else value

    __getitem__ = get

    def as_dict(self) -> dict:
        return self._fields


def _wrap(value):
    if isinstance(value, dict):
        return JsonObject(value)
    if isinstance(value, list):
        return [_wrap(v) for v in value]
    return value


class _Document:
    """The parsed file: its JSON (as JsonObject views) and the bytes of every buffer.

    What the file declares is checked before it is read or allocated: external buffers
    only as regular files inside the file's folder (unless ``allow_outside``), at most
    their byteLength read; every decoded accessor counted against READ_BUDGET bytes;
    the JSON nested at most MAX_JSON_DEPTH deep."""

    def __init__(self, path: Path, *, allow_outside: bool = False):
        self.path = path
        self.source = str(path)
        self.allow_outside = allow_outside
        self.decoded = 0  # bytes of accessor data decoded so far, against READ_BUDGET
        data = self._read_file(path, None, "the file")
        binary = None
        if data[:4] == GLB_MAGIC or path.suffix.lower() == ".glb":
            text, binary = self._split_glb(data)
        else:
            try:
                text = data.decode("utf-8")
            except UnicodeDecodeError as err:
                raise GltfError(
                    f"{path}: not UTF-8 JSON (byte {err.start}); a .gltf file is JSON, a .glb starts with 'glTF'"
                ) from None
        depth = _json_depth(text)
        if depth > MAX_JSON_DEPTH:
            raise GltfError(
                f"{path}: the JSON nests {depth} levels deep; glTF needs far fewer (at most {MAX_JSON_DEPTH} are read)"
            )
        try:
            raw = json.loads(text)
        except json.JSONDecodeError as err:
            raise GltfError(f"{path}: broken JSON at line {err.lineno} column {err.colno}: {err.msg}") from None
        except RecursionError:
            raise GltfError(f"{path}: the JSON nests too deeply") from None
        if not isinstance(raw, dict):
            raise GltfError(f"{path}: the JSON must be an object, found {type(raw).__name__}")
        version = str((raw.get("asset") or {}).get("version", "")) if isinstance(raw.get("asset") or {}, dict) else ""
        if not version.startswith("2."):
            raise GltfError(f"{path}: asset.version is {version or 'missing'!r}; warpskin reads glTF 2.0")
        required = raw.get("extensionsRequired") or []
        if not isinstance(required, list) or not all(isinstance(ext, str) for ext in required):
            raise GltfError(
                f"{path}: extensionsRequired must be a list of extension names, found {json.dumps(required)[:80]}"
            )
        for ext in required:
            if ext in UNSUPPORTED_EXTENSIONS:
                raise GltfError(
                    f"{path}: requires {ext} ({UNSUPPORTED_EXTENSIONS[ext]}), which warpskin cannot decode; "
                    "export without it (e.g. Blender: uncheck Compression)"
                )
            if not (ext in APPEARANCE_EXTENSIONS or ext.startswith("KHR_materials_")):
                raise GltfError(
                    f"{path}: requires the extension {ext!r}, which warpskin does not know; it reads "
                    f"{', '.join(sorted(APPEARANCE_EXTENSIONS))} and KHR_materials_*"
                )
        self.gltf = JsonObject(raw)
        self.buffers = [self._buffer(i, b, binary) for i, b in enumerate(self.gltf.buffers or [])]

    def _read_file(self, file: Path, length, what: str) -> bytes:
        """The bytes of a regular file (at most ``length`` of them, None: all), refused
        before opening when it is a device, a FIFO or a folder, or too large."""
        try:
            info = os.stat(file)
        except OSError as err:
            raise GltfError(f"{self.path}: cannot read {what} {file}: {err.strerror or err}") from None
        except ValueError as err:  # a NUL byte in the path
            raise GltfError(f"{self.path}: cannot read {what} {file!r}: {err}") from None
        if not stat.S_ISREG(info.st_mode):
            raise GltfError(f"{self.path}: {what} {file} is not a regular file (a device, a FIFO or a folder)")
        size = info.st_size if length is None else min(info.st_size, length)
        if size > READ_BUDGET:
            raise GltfError(
                f"{self.path}: {what} {file} holds {size} bytes, more than warpskin reads ({READ_BUDGET} bytes: "
                "warpskin.gltf.READ_BUDGET)"
            )
        try:
            with open(file, "rb") as fh:
                return fh.read(size)
        except OSError as err:
            raise GltfError(f"{self.path}: cannot read {what} {file}: {err.strerror or err}") from None

    def _split_glb(self, data: bytes):
        path = self.path
        if len(data) < 12:
            raise GltfError(f"{path}: truncated GLB: {len(data)} bytes, shorter than its 12-byte header")
        magic, version, length = struct.unpack_from("<4sII", data, 0)
        if magic != GLB_MAGIC:
            raise GltfError(f"{path}: not a GLB file: starts with {magic!r}, expected b'glTF'")
        if version != 2:
            raise GltfError(f"{path}: GLB container version {version}; warpskin reads version 2")
        if length > len(data):
            raise GltfError(f"{path}: truncated GLB: the header announces {length} bytes, the file has {len(data)}")
        chunks, offset = [], 12
        while offset < length:
            if offset + 8 > length:
                raise GltfError(f"{path}: truncated GLB: chunk header at byte {offset} is cut off")
            size, kind = struct.unpack_from("<II", data, offset)
            if offset + 8 + size > length:
                raise GltfError(
                    f"{path}: truncated GLB: chunk at byte {offset} announces {size} bytes, {length - offset - 8} remain"
                )
            chunks.append((kind, data[offset + 8 : offset + 8 + size]))
            offset += 8 + size
        if not chunks or chunks[0][0] != GLB_JSON:
            raise GltfError(f"{path}: a GLB's first chunk must be JSON")
        binary = next((body for kind, body in chunks[1:] if kind == GLB_BIN), None)
        try:
            text = chunks[0][1].decode("utf-8")
        except UnicodeDecodeError as err:
            raise GltfError(f"{path}: the GLB's JSON chunk is not UTF-8 (byte {err.start})") from None
        return text, binary

    def _buffer(self, index: int, buffer, binary) -> bytes:
        where = f"{self.path}: buffer {index}"
        if not isinstance(buffer, JsonObject):
            raise GltfError(f"{where} must be an object")
        declared = _count(buffer.byteLength, f"{where}: byteLength", self.path, required=True)
        if declared > READ_BUDGET:
            raise GltfError(
                f"{where}: byteLength {declared} is more than warpskin reads ({READ_BUDGET} bytes: warpskin.gltf.READ_BUDGET)"
            )
        uri = buffer.uri
        if uri is None:
            if binary is None:
                raise GltfError(f"{where} has no uri and the file has no GLB binary chunk")
            data = binary
        elif not isinstance(uri, str):
            raise GltfError(f"{where}: uri must be a string")
        elif uri.startswith("data:"):
            head, _, payload = uri.partition(",")
            if not head.endswith(";base64"):
                raise GltfError(f"{where}: only base64 data URIs are supported, found {head[:40]!r}")
            if len(payload) > 4 * (declared // 3 + 1) + 4:  # base64 of byteLength bytes, and no more
                raise GltfError(
                    f"{where}: its data URI holds {len(payload)} base64 characters, more than its byteLength {declared} needs"
                )
            try:
                data = base64.b64decode(payload, validate=True)
            except ValueError:
                raise GltfError(f"{where}: its data URI is not valid base64") from None
        else:
            data = self._read_file(self._resolve(uri, where), declared, f"buffer {index}'s file")
        if len(data) < declared:
            raise GltfError(f"{where}: holds {len(data)} bytes, its byteLength says {declared}")
        return data[:declared] if len(data) > declared else data

    def _resolve(self, uri: str, where: str) -> Path:
        """The file a relative uri names inside the glTF's folder (glTF 2.0, "URIs");
        refused when it is absolute, has a scheme, holds a NUL byte or leaves the folder."""
        from urllib.parse import unquote

        name = unquote(uri)
        if "\0" in name:
            raise GltfError(f"{where}: its uri {uri[:80]!r} holds a NUL byte")
        if re.match(r"^[A-Za-z][A-Za-z0-9+.-]*:", name) and not re.match(r"^[A-Za-z]:[\\/]", name):
            raise GltfError(
                f"{where}: its uri {uri[:80]!r} names a scheme; warpskin reads files beside the glTF and data: uris"
            )
        folder = self.path.parent.resolve()
        file = (folder / name).resolve()
        if not self.allow_outside:
            if Path(name).is_absolute() or name.startswith(("/", "\\")):
                raise GltfError(
                    f"{where}: its uri {uri[:80]!r} is an absolute path; a glTF names its files relative to its "
                    "folder (load_character(..., allow_outside=True) for a file you trust)"
                )
            if not file.is_relative_to(folder):
                raise GltfError(
                    f"{where}: its uri {uri[:80]!r} leads outside the folder {folder} "
                    "(load_character(..., allow_outside=True) for a file you trust)"
                )
        return file

    # ------------------------------------------------------------ accessors
    def _view_bytes(self, view_index: int, where: str):
        views = self.gltf.bufferViews or []
        if not 0 <= view_index < len(views):
            raise GltfError(f"{self.source}: {where} names bufferView {view_index}, the file has {len(views)}")
        view = views[view_index]
        label = f"bufferView {view_index}"
        buffer_index = _count(view.buffer, f"{label}: buffer", self.source, required=True)
        if buffer_index >= len(self.buffers):
            raise GltfError(f"{self.source}: {label} names buffer {view.buffer}, the file has {len(self.buffers)}")
        start = _count(view.byteOffset, f"{label}: byteOffset", self.source)
        length = _count(view.byteLength, f"{label}: byteLength", self.source, required=True)
        stride = _count(view.byteStride, f"{label}: byteStride", self.source) if view.byteStride is not None else None
        if stride is not None and not (4 <= stride <= 252 and stride % 4 == 0):
            raise GltfError(
                f"{self.source}: {label}: byteStride {stride} is not a multiple of 4 in 4..252 (glTF 2.0, bufferView)"
            )
        buffer = self.buffers[buffer_index]
        if start + length > len(buffer):
            raise GltfError(
                f"{self.source}: {label} reaches byte {start + length} of buffer {buffer_index}, "
                f"which has {len(buffer)}"
            )
        return buffer, start, length, stride

    def _strided(self, view_index, byte_offset, count, dtype, shape, where, stride_allowed=True):
        """(count, *shape) array read from a bufferView (columns of small matrices padded to 4 bytes)."""
        buffer, start, length, stride = self._view_bytes(view_index, where)
        itemsize = np.dtype(dtype).itemsize
        if len(shape) == 2:  # matrix: column-major, each column starts on a 4-byte boundary
            cols, rows = shape
            column_stride = -(-rows * itemsize // 4) * 4
            element = cols * column_stride
            inner_shape, inner_strides = (cols, rows), (column_stride, itemsize)
        else:
            element = shape[0] * itemsize
            inner_shape, inner_strides = shape, (itemsize,)
        if stride and stride_allowed and stride < element:
            raise GltfError(
                f"{self.source}: {where}: its bufferView's byteStride {stride} is shorter than one element ({element} bytes)"
            )
        step = stride if (stride and stride_allowed) else element
        offset = _count(byte_offset, f"{where}: byteOffset", self.source)
        count = _count(count, f"{where}: count", self.source)
        needed = offset + step * (count - 1) + element if count else 0
        if needed > length:
            raise GltfError(
                f"{self.source}: {where} reaches past its bufferView {view_index} "
                f"(needs {needed} bytes, the view has {length})"
            )
        if count == 0:
            return np.zeros((0,) + tuple(shape), dtype=dtype)
        array = np.ndarray(
            (count,) + inner_shape,
            dtype=np.dtype(dtype).newbyteorder("<"),
            buffer=buffer,
            offset=start + offset,
            strides=(step,) + inner_strides,
        )
        out = np.array(array, dtype=dtype)
        if len(shape) == 2:
            out = out.transpose(0, 2, 1)  # (count, rows, cols): row-major for NumPy
        return out

    def _claim(self, nbytes: int, label: str) -> None:
        """Count ``nbytes`` of decoded data against READ_BUDGET before allocating them."""
        self.decoded += nbytes
        if self.decoded > READ_BUDGET:
            raise GltfError(
                f"{self.source}: {label} would take the decoded data to {self.decoded} bytes, more than warpskin "
                f"reads for one file ({READ_BUDGET} bytes: warpskin.gltf.READ_BUDGET)"
            )

    def accessor(self, index, where: str) -> np.ndarray:
        """Accessor ``index`` as (count, components) float64 (normalized ints mapped to
        [-1, 1] / [0, 1]) or int64, matrices as (count, rows, cols)."""
        accessors = self.gltf.accessors or []
        if index is None or not 0 <= index < len(accessors):
            raise GltfError(f"{self.source}: {where} names accessor {index}, the file has {len(accessors)}")
        acc = accessors[index]
        label = f"accessor {index} ({where})"
        dtype = COMPONENT_TYPES.get(acc.componentType)
        shape = TYPE_SHAPES.get(acc.type)
        if dtype is None or shape is None:
            raise GltfError(
                f"{self.source}: {label} has componentType {acc.componentType} / type {acc.type!r}, not a glTF 2.0 one"
            )
        count = _count(acc.count, f"{label}: count", self.source, required=True)
        self._claim(count * int(np.prod(shape)) * 8, label)
        if acc.bufferView is not None:
            data = self._strided(acc.bufferView, acc.byteOffset, count, dtype, shape, label)
        else:
            data = np.zeros((count,) + shape, dtype=dtype)
        if acc.sparse is not None and acc.sparse.count:
            sparse = acc.sparse
            if _count(sparse.count, f"{label}: sparse count", self.source) > count:
                raise GltfError(
                    f"{self.source}: {label}: sparse count {sparse.count} is more than the accessor's count {count}"
                )
            idx_dtype = COMPONENT_TYPES.get(sparse.indices.componentType)
            if idx_dtype not in (np.uint8, np.uint16, np.uint32):
                raise GltfError(f"{self.source}: {label}: sparse indices need an unsigned integer type")
            ids = self._strided(
                sparse.indices.bufferView,
                sparse.indices.byteOffset,
                sparse.count,
                idx_dtype,
                (1,),
                f"{label} sparse indices",
                stride_allowed=False,
            )[:, 0].astype(np.int64)
            values = self._strided(
                sparse.values.bufferView,
                sparse.values.byteOffset,
                sparse.count,
                dtype,
                shape,
                f"{label} sparse values",
                stride_allowed=False,
            )
            if ids.size and (ids.min() < 0 or ids.max() >= count):
                raise GltfError(f"{self.source}: {label}: sparse index {int(ids.max())} is out of range 0..{count - 1}")
            data = data.copy()
            data[ids] = values
        if np.issubdtype(dtype, np.floating):
            out = data.astype(np.float64)
        elif acc.normalized:
            info = np.iinfo(dtype)
            out = np.maximum(data.astype(np.float64) / info.max, -1.0)
        else:
            out = data.astype(np.int64)
        return out.reshape((count,) + ((shape[0],) if len(shape) == 1 else shape))


def read_gltf(path, *, allow_outside: bool = False) -> GltfRig:
    """Read a .gltf/.glb into a :class:`GltfRig` (see the module docstring).

    allow_outside : let buffer uris name files outside the file's folder (absolute
        paths, ``..``): only for files you trust
    """
    try:
        return _Builder(_Document(Path(path), allow_outside=allow_outside)).build()
    except (TypeError, KeyError, AttributeError, IndexError, OverflowError) as err:
        # a property of the wrong JSON type (a string where an index belongs, ...)
        raise GltfError(f"{path}: malformed glTF: {type(err).__name__}: {err}") from None
    except RecursionError:
        raise GltfError(f"{path}: malformed glTF: nested too deeply") from None
    except MemoryError:
        raise GltfError(f"{path}: out of memory while reading it") from None


def _count(value, what: str, source: str, *, required: bool = False) -> int:
    """A non-negative JSON integer (0 when absent and not ``required``), else GltfError naming ``what``."""
    if value is None:
        if required:
            raise GltfError(f"{source}: {what} is missing")
        return 0
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise GltfError(f"{source}: {what} must be a non-negative integer, found {json.dumps(value)[:40]}")
    return value


def _json_depth(text: str) -> int:
    """How deeply the JSON's arrays and objects nest (strings skipped), without parsing it."""
    bare = re.sub(r'"(?:[^"\\]|\\.)*"', '""', text).encode()
    if not bare:
        return 0
    b = np.frombuffer(bare, dtype=np.uint8)
    steps = np.isin(b, (ord("["), ord("{"))).astype(np.int64) - np.isin(b, (ord("]"), ord("}")))
    return int(np.cumsum(steps).max(initial=0))


class _Builder:
    """Walks the default scene of a parsed document and builds mesh, rig, weights, clips."""

    def __init__(self, doc: _Document):
        self.doc, self.gltf, self.source = doc, doc.gltf, doc.source
        self.nodes = self.gltf.nodes or []
        self.unnormalized = []  # (rows, the sum farthest from 1) per primitive whose weights do not sum to 1

    def fail(self, message: str):
        raise GltfError(f"{self.source}: {message}")

    # ------------------------------------------------------------ hierarchy
    def _scene_nodes(self):
        """Parent of every node (checked: in range, one parent, no cycle) and the scene's nodes in DFS order."""
        N = len(self.nodes)
        parent = np.full(N, -1, dtype=np.int64)
        for k, node in enumerate(self.nodes):
            for c in node.children or []:
                if not 0 <= c < N:
                    self.fail(f"{_name(node, 'node', k)} has child {c}, the file has {N} nodes")
                if parent[c] >= 0 or c == k:
                    self.fail(f"node {c} has two parents ({parent[c]} and {k}); glTF nodes form a forest")
                parent[c] = k
        scenes = self.gltf.scenes or []
        if scenes:
            scene = self.gltf.scene if self.gltf.scene is not None else 0
            if not 0 <= scene < len(scenes):
                self.fail(f"scene {scene} does not exist (the file has {len(scenes)})")
            roots = list(scenes[scene].nodes or [])
        else:
            roots = [int(k) for k in np.flatnonzero(parent < 0)]
        order, stack = [], [r for r in reversed(roots)]
        seen = np.zeros(N, dtype=bool)
        while stack:
            k = stack.pop()
            if not 0 <= k < N:
                self.fail(f"the scene names node {k}, the file has {N} nodes")
            if seen[k]:
                self.fail(f"node {k} is reached twice from the scene (a cycle or a shared child)")
            seen[k] = True
            order.append(k)
            stack.extend(reversed(self.nodes[k].children or []))
        return parent, order

    def _local_trs(self, k: int):
        node = self.nodes[k]
        if node.matrix is not None:
            M = np.asarray(node.matrix, dtype=np.float64)
            if M.shape != (16,) or not np.all(np.isfinite(M)):
                self.fail(f"{_name(node, 'node', k)}: matrix must be 16 finite numbers")
            M = M.reshape(4, 4).T  # column-major in the file
            _check_magnitude(M.reshape(1, 16), lambda msg: self.fail(f"{_name(node, 'node', k)}: {msg}"), "matrix")
            return _decompose_trs(M, lambda msg: self.fail(f"{_name(node, 'node', k)}: {msg}"))
        t = np.asarray(node.translation if node.translation is not None else [0, 0, 0], dtype=np.float64)
        r = np.asarray(node.rotation if node.rotation is not None else [0, 0, 0, 1], dtype=np.float64)
        s = np.asarray(node.scale if node.scale is not None else [1, 1, 1], dtype=np.float64)
        if t.shape != (3,) or r.shape != (4,) or s.shape != (3,) or not all(np.all(np.isfinite(a)) for a in (t, r, s)):
            self.fail(f"{_name(node, 'node', k)}: translation/rotation/scale must be 3/4/3 finite numbers")
        if np.linalg.norm(r) < 1e-12:
            self.fail(f"{_name(node, 'node', k)}: rotation has zero length")
        _check_magnitude(
            np.concatenate([t, s])[None], lambda msg: self.fail(f"{_name(node, 'node', k)}: {msg}"), "translation/scale"
        )
        return t, r / np.linalg.norm(r), s

    # ------------------------------------------------------------ build
    def build(self) -> GltfRig:
        parent, scene_order = self._scene_nodes()
        skinned = [k for k in scene_order if self.nodes[k].mesh is not None and self.nodes[k].skin is not None]
        rigid = [k for k in scene_order if self.nodes[k].mesh is not None and self.nodes[k].skin is None]
        if not skinned and not rigid:
            self.fail("the default scene holds no mesh")
        skins = self.gltf.skins or []
        for k in skinned:
            if not 0 <= self.nodes[k].skin < len(skins):
                self.fail(
                    f"{_name(self.nodes[k], 'node', k)} names skin {self.nodes[k].skin}, the file has {len(skins)}"
                )

        # the bind pose: one world transform per node, shared by every skin (see _bind_worlds)
        local = {k: self._local_trs(k) for k in scene_order}
        local_matrix = {k: trs_matrices(*local[k]) for k in scene_order}
        default_world = {}
        for k in scene_order:
            default_world[k] = default_world[parent[k]] @ local_matrix[k] if parent[k] >= 0 else local_matrix[k]
        used_skins = sorted({self.nodes[k].skin for k in skinned})
        joint_bind, skin_space, skin_joints = self._bind_worlds(skins, used_skins, default_world)
        for k, M in default_world.items():
            _check_magnitude(
                M.reshape(1, 16),
                lambda msg: self.fail(
                    f"{_name(self.nodes[k], 'node', k)}: its world transform (the scales above it multiply): {msg}"
                ),
                "entry",
            )
        bind_world = {}
        for k in scene_order:  # parents first
            if k in joint_bind:
                bind_world[k] = joint_bind[k]
            elif parent[k] >= 0:  # placed from its nearest bound ancestor by its default transforms
                bind_world[k] = bind_world[parent[k]] @ local_matrix[k]
            else:
                bind_world[k] = default_world[k]

        # bones: one per joint node of the skins used, then one per rigid attachment not a joint already
        bone_nodes = []
        for s in used_skins:
            bone_nodes.extend(j for j in skin_joints[s] if j not in bone_nodes)
        bone_of = {node: b for b, node in enumerate(bone_nodes)}
        skin_bones = {s: np.array([bone_of[j] for j in skin_joints[s]], dtype=np.int64) for s in used_skins}
        for k in rigid:
            if k not in bone_of:
                bone_of[k] = len(bone_nodes)
                bone_nodes.append(k)
        bone_ibm = []
        for node in bone_nodes:
            M = bind_world[node]
            if not _invertible(M):
                self.fail(
                    f"{_name(self.nodes[node], 'node', node)}: its bind transform is singular (a scale of 0); "
                    "it cannot move a mesh"
                )
            bone_ibm.append(np.linalg.inv(M)[:3])

        # the rig: the bones' nodes and all their ancestors, in scene order (parents first)
        keep = np.zeros(len(self.nodes), dtype=bool)
        for node in bone_nodes:
            while node >= 0 and not keep[node]:
                keep[node] = True
                node = parent[node]
        kept = [k for k in scene_order if keep[k]]
        rig_index = {k: i for i, k in enumerate(kept)}
        bind_local = [self._bind_local(k, parent[k], bind_world, local, k in joint_bind) for k in kept]
        rig = Rig(
            [rig_index[parent[k]] if parent[k] >= 0 else -1 for k in kept],
            [b[0] for b in bind_local],
            [b[1] for b in bind_local],
            [b[2] for b in bind_local],
            [rig_index[k] for k in bone_nodes],
            bone_ibm,
            node_names=[self.nodes[k].name or f"node {k}" for k in kept],
            source=self.source,
            default_pose=([local[k][0] for k in kept], [local[k][1] for k in kept], [local[k][2] for k in kept]),
        )
        B = len(bone_nodes)

        # geometry
        pieces = []  # (vertices, faces, weights rows (ids, w), normals, uvs, morph deltas, primitive)
        start = 0
        for k in (k for k in scene_order if self.nodes[k].mesh is not None):  # the scene's order
            node = self.nodes[k]
            meshes = self.gltf.meshes or []
            if not 0 <= node.mesh < len(meshes):
                self.fail(f"{_name(node, 'node', k)} names mesh {node.mesh}, the file has {len(meshes)}")
            mesh = meshes[node.mesh]
            for p, prim in enumerate(mesh.primitives or []):
                where = f"{_name(mesh, 'mesh', node.mesh)} primitive {p}"
                piece = self._primitive(prim, where, skin_bones.get(node.skin) if node.skin is not None else None)
                V = piece["vertices"]
                # into the bind space: a rigid attachment by its node's bind transform (one bone),
                # a skinned primitive by its skin's map to the shared bind space (most often none)
                M = bind_world[k] if node.skin is None else skin_space[node.skin]
                if M is not None:
                    V = V @ M[:3, :3].T + M[:3, 3]
                    piece["normals"] = None if piece["normals"] is None else piece["normals"] @ np.linalg.inv(M[:3, :3])
                    piece["deltas"] = [d @ M[:3, :3].T for d in piece["deltas"]]
                if node.skin is None:
                    piece["ids"] = np.full((V.shape[0], 1), bone_of[k], dtype=np.int64)
                    piece["w"] = np.ones((V.shape[0], 1))
                _check_magnitude(V, lambda msg: self.fail(f"{where}: {msg}"), "POSITION in the bind pose")
                piece["vertices"] = V
                piece["primitive"] = Primitive(
                    node.name or f"node {k}",
                    mesh.name or f"mesh {node.mesh}",
                    p,
                    start,
                    start + V.shape[0],
                    node.skin is not None,
                )
                piece["node"], piece["mesh_index"] = k, node.mesh
                start += V.shape[0]
                pieces.append(piece)
        if start == 0:
            self.fail("the default scene's meshes hold no vertices")

        n = start
        vertices = np.concatenate([pc["vertices"] for pc in pieces])
        faces = np.concatenate([pc["faces"] + pc["primitive"].start for pc in pieces])
        weights = np.zeros((n, B))
        for pc in pieces:
            rows = np.arange(pc["primitive"].start, pc["primitive"].stop)[:, None]
            np.add.at(weights, (np.broadcast_to(rows, pc["ids"].shape), pc["ids"]), pc["w"])
        uvs = None
        if all(pc["uvs"] is not None for pc in pieces):
            uvs = np.concatenate([pc["uvs"] for pc in pieces])
            uvs = np.column_stack([uvs[:, 0], 1.0 - uvs[:, 1]])  # glTF's v runs down the image, OBJ's up
        merged = Mesh(vertices, faces, uvs=uvs, face_uvs=faces if uvs is not None else None, source=self.source)

        # morph targets: one global target per (mesh node, target); deltas zero elsewhere
        deltas, node_targets, defaults = [], [], []
        for pc in pieces:
            if not pc["deltas"]:
                continue
            k = pc["node"]
            existing = next((ids for node, ids in node_targets if node == k), None)
            if existing is None:
                mesh = self.gltf.meshes[pc["mesh_index"]]
                default = self.nodes[k].weights if self.nodes[k].weights is not None else mesh.weights
                T = len(pc["deltas"])
                default = np.zeros(T) if default is None else np.asarray(default, dtype=np.float64)
                if default.shape == (T,):
                    _check_magnitude(
                        default[None],
                        lambda msg: self.fail(f"{_name(mesh, 'mesh', pc['mesh_index'])}: default morph weights: {msg}"),
                        "row",
                    )
                if default.shape != (T,):
                    self.fail(
                        f"{_name(mesh, 'mesh', pc['mesh_index'])}: {default.shape[0]} default morph weights for {T} targets"
                    )
                existing = np.arange(len(deltas), len(deltas) + T)
                node_targets.append((k, existing))
                defaults.append(default)
                deltas.extend(np.zeros((n, 3)) for _ in range(T))
            if len(pc["deltas"]) != existing.size:
                self.fail(f"{pc['primitive'].mesh}: primitives have different numbers of morph targets")
            for t, d in zip(existing, pc["deltas"]):
                deltas[t][pc["primitive"].start : pc["primitive"].stop] = d
        morph_targets = np.stack(deltas) if deltas else np.zeros((0, n, 3))

        # skeleton parents among bones: each bone's nearest ancestor node that is a bone
        first_bone = {}
        for b, node in enumerate(bone_nodes):
            first_bone.setdefault(node, b)
        bone_parents = np.full(B, -1, dtype=np.int64)
        for b, node in enumerate(bone_nodes):
            a = parent[node]
            while a >= 0 and a not in first_bone:
                a = parent[a]
            bone_parents[b] = first_bone[a] if a >= 0 else -1
            if bone_parents[b] == b:
                bone_parents[b] = -1
        if self.unnormalized:
            rows = sum(r for r, _ in self.unnormalized)
            largest = max((x for _, x in self.unnormalized), key=lambda x: abs(x - 1.0))
            warnings.warn(
                f"{self.source}: the weights of {rows} vertices do not sum to 1 (the farthest sums to {largest:.4g}); "
                "normalized",
                stacklevel=4,
            )
        clips = self._clips(rig_index, dict(node_targets))
        return GltfRig(
            merged,
            rig,
            weights,
            bone_parents,
            clips,
            morph_targets,
            np.concatenate(defaults) if defaults else np.zeros(0),
            [pc["primitive"] for pc in pieces],
        )

    def _bind_worlds(self, skins, used, default_world):
        """Where every joint of the skins used sits at bind time, IBM^-1 (4, 4) per joint
        node; per skin the 4x4 map of its vertices into that one bind space (None where
        it is the identity); and each skin's joint nodes.

        The first skin to name a joint places it. A later skin whose inverse bind
        matrices differ from those by one common transform D (its mesh exported in
        another space) has its vertices carried over by D; one that binds shared joints
        in different poses cannot share the bind space, and is refused by name."""
        bind, owner, space, joints_of = {}, {}, {}, {}
        for s in used:
            skin = skins[s]
            label = _name(skin, "skin", s)
            joints = list(skin.joints or [])
            if not joints:
                self.fail(f"{label} has no joints")
            for j in joints:
                if not isinstance(j, int) or not 0 <= j < len(self.nodes):
                    self.fail(f"{label} names joint node {j!r}, the file has {len(self.nodes)} nodes")
                if j not in default_world:
                    self.fail(f"joint {_name(self.nodes[j], 'node', j)} of {label} is not in the default scene")
            ibm = self._inverse_binds(skin, label, joints)
            world = np.linalg.inv(ibm)
            size = max(float(np.abs(world[:, :3, 3]).max()), 1e-30)
            D, first = None, None
            for i, j in enumerate(joints):  # the joints earlier skins placed fix D
                if j in bind:
                    E = bind[j] @ ibm[i]
                    if D is None:
                        D, first = E, j
                    elif not _same_affine(E, D, size):
                        self.fail(
                            f"{label} binds joint {_name(self.nodes[j], 'node', j)} in another pose than "
                            f"{_name(skins[owner[j]], 'skin', owner[j])} does, relative to joint "
                            f"{_name(self.nodes[first], 'node', first)} (their inverse bind matrices differ by more "
                            "than one common transform); warpskin needs one bind pose for all skins: export them "
                            "bound in the same pose"
                        )
            if D is not None and _same_affine(D, np.eye(4), size):
                D = None
            for i, j in enumerate(joints):
                placed = world[i] if D is None else D @ world[i]
                if j not in bind:
                    bind[j], owner[j] = placed, s
                elif owner[j] == s and not _same_affine(bind[j], placed, size):
                    self.fail(
                        f"{label} lists joint {_name(self.nodes[j], 'node', j)} twice with different inverse bind matrices"
                    )
            space[s], joints_of[s] = D, joints
        return bind, space, joints_of

    def _inverse_binds(self, skin, label: str, joints) -> np.ndarray:
        """(J, 4, 4) float64 inverse bind matrices of a skin (the identity where absent), checked."""
        J = len(joints)
        if skin.inverseBindMatrices is None:
            return np.repeat(np.eye(4)[None], J, axis=0)
        ibm = self.doc.accessor(skin.inverseBindMatrices, f"{label} inverseBindMatrices")
        if ibm.shape[1:] != (4, 4) or ibm.shape[0] < J:
            self.fail(f"{label}: inverseBindMatrices must be {J} MAT4, found {ibm.shape}")
        ibm = ibm[:J]
        for i, j in enumerate(joints):
            what = f"{label}: the inverse bind matrix of joint {_name(self.nodes[j], 'node', j)}"
            if not np.all(np.isfinite(ibm[i])):
                self.fail(f"{what} contains NaN or infinite values")
            if np.abs(ibm[i]).max() > MAX_MAGNITUDE:
                self.fail(
                    f"{what} holds {np.abs(ibm[i]).max():g}, beyond {MAX_MAGNITUDE:g} (float32 arithmetic on it overflows)"
                )
            if np.abs(ibm[i][3] - [0.0, 0.0, 0.0, 1.0]).max() > 1e-6:
                self.fail(f"{what} has a projective last row {ibm[i][3].tolist()}; inverse bind matrices are affine")
            if not _invertible(ibm[i]):
                self.fail(f"{what} is singular (it maps space onto a plane, a line or a point)")
        ibm[:, 3] = [0.0, 0.0, 0.0, 1.0]
        return ibm

    def _bind_local(self, k: int, p: int, bind_world: dict, local: dict, is_joint: bool):
        """Node k's local (translation, rotation, scale) in the bind pose."""
        if not is_joint:
            return local[k]  # placed by its default transform (see build)
        node = _name(self.nodes[k], "node", k)
        if p >= 0 and not _invertible(bind_world[p]):
            self.fail(
                f"{_name(self.nodes[p], 'node', p)}: its bind transform is singular (a scale of 0); "
                f"it cannot carry joint {node}"
            )
        M = np.linalg.solve(bind_world[p], bind_world[k]) if p >= 0 else bind_world[k]
        return _decompose_trs(
            M,
            lambda msg: self.fail(
                f"joint {node}: its bind transform relative to its parent "
                f"(from the inverse bind matrices) {msg.replace('matrix has', 'has')}"
            ),
        )

    def _primitive(self, prim, where: str, joint_table):
        mode = 4 if prim.mode is None else prim.mode
        if mode not in (4, 5, 6):
            self.fail(
                f"{where}: mode {mode} ({MODE_NAMES.get(mode, 'unknown')}) is not triangles; warpskin deforms triangle meshes"
            )
        attrs = prim.attributes.as_dict() if prim.attributes is not None else {}
        if attrs.get("POSITION") is None:
            self.fail(f"{where}: has no POSITION attribute")
        V = self.doc.accessor(attrs["POSITION"], f"{where} POSITION")
        if V.ndim != 2 or V.shape[1] != 3:
            self.fail(f"{where}: POSITION must be VEC3, found {V.shape[1:]}")
        _check_magnitude(V, lambda msg: self.fail(f"{where}: {msg}"), "POSITION of vertex")
        nv = V.shape[0]
        if prim.indices is not None:
            idx = self.doc.accessor(prim.indices, f"{where} indices")
            if idx.dtype.kind != "i" or idx.ndim != 2 or idx.shape[1] != 1:
                self.fail(f"{where}: indices must be unsigned integer SCALARs")
            idx = idx[:, 0]
            if idx.size and idx.max() >= nv:
                self.fail(
                    f"{where}: index {int(idx.max())} (at position {int(idx.argmax())}) is out of range; the primitive has {nv} vertices"
                )
        else:
            idx = np.arange(nv)
        faces = _triangles(idx, mode, lambda msg: self.fail(f"{where}: {msg}"))

        ids = w = None
        if joint_table is not None:
            sets = []
            s = 0
            while attrs.get(f"JOINTS_{s}") is not None or attrs.get(f"WEIGHTS_{s}") is not None:
                if attrs.get(f"JOINTS_{s}") is None or attrs.get(f"WEIGHTS_{s}") is None:
                    self.fail(f"{where}: JOINTS_{s} and WEIGHTS_{s} must come together")
                J = self.doc.accessor(attrs[f"JOINTS_{s}"], f"{where} JOINTS_{s}")
                W = self.doc.accessor(attrs[f"WEIGHTS_{s}"], f"{where} WEIGHTS_{s}")
                if J.dtype.kind != "i" or J.shape != (nv, 4) or W.shape != (nv, 4):
                    self.fail(
                        f"{where}: JOINTS_{s}/WEIGHTS_{s} must be {nv} unsigned-integer / float VEC4, found {J.shape} and {W.shape}"
                    )
                sets.append((J, W, s))
                s += 1
            if not sets:
                self.fail(f"{where}: a skinned primitive needs JOINTS_0 and WEIGHTS_0")
            J = np.concatenate([j for j, _, _ in sets], axis=1)
            W = np.concatenate([x for _, x, _ in sets], axis=1)
            if not np.all(np.isfinite(W)):
                bad = np.argwhere(~np.isfinite(W))[0]
                self.fail(f"{where}: WEIGHTS_{bad[1] // 4} of vertex {bad[0]} is NaN or infinite")
            if np.any(W < 0):
                bad = np.argwhere(W < 0)[0]
                self.fail(f"{where}: WEIGHTS_{bad[1] // 4} of vertex {bad[0]} is negative ({W[bad[0], bad[1]]:g})")
            out_of_range = (J >= joint_table.size) & (W > 0)
            if out_of_range.any():
                bad = np.argwhere(out_of_range)[0]
                self.fail(
                    f"{where}: JOINTS_{bad[1] // 4} of vertex {bad[0]} is {J[bad[0], bad[1]]}, "
                    f"the skin has {joint_table.size} joints"
                )
            total = W.sum(axis=1)
            if np.any(total <= 0):
                self.fail(f"{where}: the weights of vertex {int(np.flatnonzero(total <= 0)[0])} sum to 0")
            # normalized integers round each weight by up to half a step; floats should sum to 1
            steps = [
                np.iinfo(COMPONENT_TYPES[self.gltf.accessors[attrs[f"WEIGHTS_{k}"]].componentType]).max
                for _, _, k in sets
                if COMPONENT_TYPES.get(self.gltf.accessors[attrs[f"WEIGHTS_{k}"]].componentType) is not np.float32
            ]
            tolerance = max([WEIGHT_SUM_TOLERANCE] + [2.0 * W.shape[1] / step for step in steps])
            off = np.abs(total - 1.0) > tolerance
            if off.any():
                self.unnormalized.append((int(off.sum()), float(total[np.argmax(np.abs(total - 1.0))])))
            ids = joint_table[np.minimum(J, joint_table.size - 1)]
            w = W / total[:, None]

        normals = self.doc.accessor(attrs["NORMAL"], f"{where} NORMAL") if attrs.get("NORMAL") is not None else None
        uvs = (
            self.doc.accessor(attrs["TEXCOORD_0"], f"{where} TEXCOORD_0")
            if attrs.get("TEXCOORD_0") is not None
            else None
        )
        if uvs is not None and uvs.shape != (nv, 2):
            self.fail(f"{where}: TEXCOORD_0 must be {nv} VEC2, found {uvs.shape}")
        deltas = []
        for t, target in enumerate(prim.targets or []):
            if target.get("POSITION") is None:
                deltas.append(np.zeros((nv, 3)))
                continue
            d = self.doc.accessor(target["POSITION"], f"{where} morph target {t} POSITION")
            if d.shape != (nv, 3):
                self.fail(f"{where}: morph target {t} POSITION must be {nv} VEC3, found {d.shape}")
            _check_magnitude(d, lambda msg: self.fail(f"{where}: morph target {t}: {msg}"), "POSITION of vertex")
            deltas.append(d)
        return {"vertices": V, "faces": faces, "ids": ids, "w": w, "normals": normals, "uvs": uvs, "deltas": deltas}

    # ------------------------------------------------------------ animations
    def _clips(self, rig_index: dict, morph_targets: dict) -> dict:
        """Clips by name; morph_targets maps a mesh node to its global morph target ids."""
        clips = {}
        for a, anim in enumerate(self.gltf.animations or []):
            label = _name(anim, "animation", a)
            samplers = anim.samplers or []
            tracks = []
            for c, channel in enumerate(anim.channels or []):
                where = f"{label} channel {c}"
                target = channel.target
                if target is None or target.node is None:
                    continue  # no node: a channel for an extension (KHR_animation_pointer); nothing to skin
                if not 0 <= channel.sampler < len(samplers):
                    self.fail(f"{where} names sampler {channel.sampler}, the animation has {len(samplers)}")
                sampler = samplers[channel.sampler]
                interpolation = sampler.interpolation or "LINEAR"
                if interpolation not in ("LINEAR", "STEP", "CUBICSPLINE"):
                    self.fail(f"{where}: interpolation {interpolation!r} is not LINEAR, STEP or CUBICSPLINE")
                path = target.path
                if path not in ("translation", "rotation", "scale", "weights"):
                    self.fail(f"{where}: target path {path!r} is not translation, rotation, scale or weights")
                node = target.node
                if path == "weights":
                    if node not in morph_targets:
                        continue  # morph weights of a mesh we do not deform
                    width = morph_targets[node].size
                elif node in rig_index:
                    width = 4 if path == "rotation" else 3
                else:
                    continue  # a node that moves no bone (a camera, a light): nothing to skin
                times = self.doc.accessor(sampler.input, f"{where} input")
                values = self.doc.accessor(sampler.output, f"{where} output")
                if times.ndim != 2 or times.shape[1] != 1 or times.shape[0] == 0:
                    self.fail(f"{where}: input must be a non-empty float SCALAR accessor")
                times = times[:, 0]
                if not np.all(np.isfinite(times)) or np.any(np.diff(times) <= 0):
                    self.fail(f"{where}: keyframe times must be finite and strictly increasing")
                per_key = 3 if interpolation == "CUBICSPLINE" else 1
                if values.size == 0:
                    self.fail(f"{where}: the output accessor is empty; {times.size} keyframes need values")
                values = values.reshape(values.shape[0], -1)
                if path != "weights" and values.shape[1] != width:
                    self.fail(f"{where}: {path} output must be VEC{width}, found {values.shape[1]} components")
                flat = values.reshape(-1).astype(np.float64)
                if flat.size != times.size * per_key * width:
                    self.fail(
                        f"{where}: {flat.size // width} output values for {times.size} keyframes; "
                        f"{interpolation} needs {times.size * per_key}"
                    )
                values = flat.reshape((times.size, per_key, width) if per_key == 3 else (times.size, width))
                _check_magnitude(
                    values.reshape(times.size, -1), lambda msg: self.fail(f"{where}: output: {msg}"), "keyframe"
                )
                if path == "rotation":
                    key_values = values[:, 1] if per_key == 3 else values
                    if np.any(np.linalg.norm(key_values, axis=-1) < 1e-12):
                        self.fail(f"{where}: a keyframe rotation has zero length")
                tracks.append(
                    Track(
                        path,
                        times,
                        values,
                        interpolation,
                        node=rig_index.get(node, -1),
                        targets=morph_targets.get(node) if path == "weights" else None,
                    )
                )
            name = anim.name or f"animation {a}"
            if name in clips:
                name = f"{name} ({a})"
            clips[name] = KeyframeClip(name, tracks)
        return clips


def _triangles(indices: np.ndarray, mode: int, fail) -> np.ndarray:
    """(m, 3) int64 triangles from the index list of a triangles/strip/fan primitive."""
    i = np.asarray(indices, dtype=np.int64)
    if mode == 4:
        if i.size % 3:
            fail(f"{i.size} indices is not a multiple of 3 (triangles)")
        return i.reshape(-1, 3)
    if i.size < 3:
        return np.zeros((0, 3), dtype=np.int64)
    j = np.arange(i.size - 2)
    if mode == 5:  # strip: every other triangle flips to keep the winding
        tris = np.stack([i[j], i[j + 1 + j % 2], i[j + 2 - j % 2]], axis=1)
    else:  # fan
        tris = np.stack([i[j + 1], i[j + 2], np.full(j.size, i[0])], axis=1)
    # strips restart with repeated indices: those triangles have no area, drop them
    keep = (tris[:, 0] != tris[:, 1]) & (tris[:, 1] != tris[:, 2]) & (tris[:, 0] != tris[:, 2])
    return tris[keep]


def _decompose_trs(M: np.ndarray, fail):
    """(translation, rotation xyzw, scale) of a 4x4 node matrix, which glTF requires
    to be a TRS product (no shear, no projection)."""
    from .rotations import matrix_to_quaternion

    if not np.allclose(M[3], [0, 0, 0, 1], atol=1e-9):
        fail("matrix has a projective last row; glTF node matrices are affine")
    A = M[:3, :3]
    scale = np.linalg.norm(A, axis=0)
    if np.any(scale < 1e-300):
        return M[:3, 3].copy(), np.array([0.0, 0.0, 0.0, 1.0]), np.where(scale < 1e-300, 0.0, scale)
    R = A / scale
    if np.linalg.det(R) < 0:
        scale[0], R[:, 0] = -scale[0], -R[:, 0]
    if np.abs(R.T @ R - np.eye(3)).max() > 1e-5:
        fail("matrix has shear; glTF node matrices must decompose into translation, rotation and scale")
    return M[:3, 3].copy(), matrix_to_quaternion(R), scale


#: Largest magnitude of any geometric value read (positions, translations, matrix entries,
#: scales, morph deltas and weights): products of three such values stay inside float32.
MAX_MAGNITUDE = 1e12


def _check_magnitude(values: np.ndarray, fail, what: str) -> None:
    """fail(message) when a value is NaN, infinite or beyond MAX_MAGNITUDE; names the first row."""
    a = np.asarray(values, dtype=np.float64)
    if a.size == 0:
        return
    a = a.reshape(len(a), -1) if a.ndim else a.reshape(1, 1)
    bad = ~np.isfinite(a) | (np.abs(np.nan_to_num(a, nan=0.0)) > MAX_MAGNITUDE)
    if bad.any():
        row, col = np.argwhere(bad)[0]
        label = what if a.shape[0] == 1 else f"{what} {row}"
        if not np.isfinite(a[row, col]):
            fail(f"{label} is NaN or infinite ({a[row, col]:g})")
        fail(f"{label} is {a[row, col]:g}, beyond {MAX_MAGNITUDE:g} (float32 arithmetic on it overflows)")


def _invertible(M: np.ndarray) -> bool:
    """Whether the linear part of an affine matrix is well away from singular."""
    sv = np.linalg.svd(np.asarray(M, dtype=np.float64)[:3, :3], compute_uv=False)
    return bool(np.all(np.isfinite(sv)) and sv[0] > 0 and sv[-1] > 1e-12 * sv[0])


def _same_affine(A: np.ndarray, B: np.ndarray, size: float, tolerance: float = 1e-5) -> bool:
    """Whether two 4x4 affine maps agree within ``tolerance``: linear parts relative to
    their magnitude, translations relative to ``size`` (the joints' extent)."""
    scale = max(float(np.abs(A[:3, :3]).max()), float(np.abs(B[:3, :3]).max()), 1e-300)
    return bool(
        np.abs(A[:3, :3] - B[:3, :3]).max() <= tolerance * scale
        and np.abs(A[:3, 3] - B[:3, 3]).max() <= tolerance * size
    )
