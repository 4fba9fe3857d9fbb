"""A glTF 2.0 file's JSON and binary data, read safely: the GLB container split, buffers
resolved inside the file's folder (no escapes, links out, devices or FIFOs) and read up
to their byteLength, accessors decoded with NumPy as the spec's "Accessors" section says
(byteOffset, byteStride, every componentType, normalized integers, the column padding of
small matrices, sparse substitution), every decoded byte counted against a budget.

The JSON is read with the standard library and reached through light attribute views
(warpskin.gltf_json), not through pygltflib, whose dataclass decoding took most of a
load's time (bench/gltf.py times loads); warpskin.gltf builds the character from a
:class:`GltfDocument`."""

from __future__ import annotations

import base64
import json
import os
import re
import stat
import struct
from pathlib import Path

import numpy as np

from .gltf_json import GltfError, JsonObject, checked_count, json_depth

GLB_MAGIC = b"glTF"
GLB_JSON, GLB_BIN = 0x4E4F534A, 0x004E4942  # the chunk types


COMPONENT_TYPES = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16, 5125: np.uint32, 5126: np.float32}


TYPE_SHAPES = {"SCALAR": (1,), "VEC2": (2,), "VEC3": (3,), "VEC4": (4,), "MAT2": (2, 2), "MAT3": (3, 3), "MAT4": (4, 4)}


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


#: JSON nesting read at most (glTF's own objects nest a few levels).
MAX_JSON_DEPTH = 64


class GltfDocument:
    """The parsed file: its JSON (as JsonObject views) and the bytes of every buffer.

    What the file declares is checked before it is read or allocated: external buffers
    only as regular files inside the file's folder (unless ``allow_outside``), at most
    their byteLength read; every decoded accessor counted against read_budget bytes;
    the JSON nested at most MAX_JSON_DEPTH deep."""

    def __init__(self, path: Path, *, allow_outside: bool = False, read_budget: int = 2**31):
        self.path = path
        self.source = str(path)
        self.allow_outside = allow_outside
        self.read_budget = read_budget  # bytes: warpskin.gltf.READ_BUDGET, which read_gltf passes
        self.decoded = 0  # bytes of accessor data decoded so far, against read_budget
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
        depth = json_depth(text)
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
        if size > self.read_budget:
            raise GltfError(
                f"{self.path}: {what} {file} holds {size} bytes, more than warpskin reads ({self.read_budget} bytes: "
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
                    f"{path}: truncated GLB: chunk at byte {offset} announces {size} bytes, "
                    f"{length - offset - 8} remain"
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
        declared = checked_count(buffer.byteLength, f"{where}: byteLength", self.path, required=True)
        if declared > self.read_budget:
            raise GltfError(
                f"{where}: byteLength {declared} is more than warpskin reads ({self.read_budget} bytes: "
                "warpskin.gltf.READ_BUDGET)"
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
                    f"{where}: its data URI holds {len(payload)} base64 characters, more than its byteLength "
                    f"{declared} needs"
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
        buffer_index = checked_count(view.buffer, f"{label}: buffer", self.source, required=True)
        if buffer_index >= len(self.buffers):
            raise GltfError(f"{self.source}: {label} names buffer {view.buffer}, the file has {len(self.buffers)}")
        start = checked_count(view.byteOffset, f"{label}: byteOffset", self.source)
        length = checked_count(view.byteLength, f"{label}: byteLength", self.source, required=True)
        stride = (
            checked_count(view.byteStride, f"{label}: byteStride", self.source) if view.byteStride is not None else None
        )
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
                f"{self.source}: {where}: its bufferView's byteStride {stride} is shorter than one element "
                f"({element} bytes)"
            )
        step = stride if (stride and stride_allowed) else element
        offset = checked_count(byte_offset, f"{where}: byteOffset", self.source)
        count = checked_count(count, f"{where}: count", self.source)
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
        """Count ``nbytes`` of decoded data against read_budget before allocating them."""
        self.decoded += nbytes
        if self.decoded > self.read_budget:
            raise GltfError(
                f"{self.source}: {label} would take the decoded data to {self.decoded} bytes, more than warpskin "
                f"reads for one file ({self.read_budget} bytes: warpskin.gltf.READ_BUDGET)"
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
        count = checked_count(acc.count, f"{label}: count", self.source, required=True)
        self._claim(count * int(np.prod(shape)) * 8, label)
        if acc.bufferView is not None:
            data = self._strided(acc.bufferView, acc.byteOffset, count, dtype, shape, label)
        else:
            data = np.zeros((count,) + shape, dtype=dtype)
        if acc.sparse is not None and acc.sparse.count:
            sparse = acc.sparse
            if checked_count(sparse.count, f"{label}: sparse count", self.source) > count:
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
