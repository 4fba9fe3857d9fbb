"""The binary side of the glTF files warpskin writes (rigs: warpskin.gltf_export; baked
frames: warpskin.baked_gltf): one buffer of 4-byte aligned views and the accessors that
read them, kept in a temporary file as it grows, and the finished file, written under
its name only when complete: a .glb (the JSON chunk encoded piece by piece, then the
buffer copied in) or a .gltf (the buffer embedded as base64, built in memory).

    with tempfile.TemporaryFile(dir=path.parent) as blob:
        buf = GltfBuffer(blob)
        doc = {..., "meshes": [{"primitives": [{"attributes": {"POSITION": buf.accessor(V, FLOAT)}}]}]}
        write_gltf(path, doc, buf)
"""

from __future__ import annotations

import base64
import json
import shutil
import struct
from pathlib import Path

import numpy as np

from .io import atomic_open

ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER = 34962, 34963
FLOAT, UNSIGNED_BYTE, UNSIGNED_SHORT, UNSIGNED_INT = 5126, 5121, 5123, 5125
TYPES = {1: "SCALAR", 2: "VEC2", 3: "VEC3", 4: "VEC4", 16: "MAT4"}
_DTYPES = {FLOAT: "<f4", UNSIGNED_BYTE: "<u1", UNSIGNED_SHORT: "<u2", UNSIGNED_INT: "<u4"}


class GltfBuffer:
    """One glTF buffer written to ``fh`` (a binary file) as it grows: its views and
    accessors, which :func:`write_gltf` puts in the document."""

    def __init__(self, fh):
        self.fh, self.length = fh, 0
        self.views, self.accessors = [], []

    def write(self, data: bytes) -> int:
        """Append ``data`` 4-byte aligned, with no view yet; returns its byte offset."""
        pad = -self.length % 4
        self.fh.write(b"\0" * pad)
        offset = self.length + pad
        self.fh.write(data)
        self.length = offset + len(data)
        return offset

    def view_at(self, offset: int, length: int, target=None) -> int:
        """A view of ``length`` bytes already written at ``offset``; returns its index."""
        view = {"buffer": 0, "byteOffset": int(offset), "byteLength": int(length)}
        if target is not None:
            view["target"] = target
        self.views.append(view)
        return len(self.views) - 1

    def view(self, data: bytes, target=None) -> int:
        return self.view_at(self.write(data), len(data), target)

    def accessor_of(self, view: int, component: int, count: int, kind: str, low=None, high=None) -> int:
        """An accessor of ``count`` ``kind`` elements in ``view``, with min/max when given."""
        acc = {"bufferView": view, "componentType": component, "count": int(count), "type": kind}
        if low is not None:
            cast = float if component == FLOAT else int
            acc["min"], acc["max"] = [cast(x) for x in low], [cast(x) for x in high]
        self.accessors.append(acc)
        return len(self.accessors) - 1

    def accessor(self, array, component: int, *, target=None, min_max: bool = True) -> int:
        """An accessor of (count, c) ``array`` as ``component`` (c in 1, 2, 3, 4, 16),
        with min/max (which the spec requires for POSITION and animation inputs)."""
        a = np.ascontiguousarray(np.asarray(array).reshape(len(array), -1), dtype=_DTYPES[component])
        low, high = (a.min(axis=0), a.max(axis=0)) if min_max and a.shape[0] else (None, None)
        return self.accessor_of(self.view(a.tobytes(), target), component, a.shape[0], TYPES[a.shape[1]], low, high)


def write_gltf(path: Path, doc: dict, buf: GltfBuffer) -> Path:
    """``doc`` with ``buf``'s views and accessors as ``path``: a .glb, or a .gltf
    embedding the buffer; atomic (atomic_open). Returns the path."""
    buf.fh.write(b"\0" * (-buf.length % 4))
    length = buf.length + (-buf.length % 4)
    doc["bufferViews"], doc["accessors"] = buf.views, buf.accessors
    buf.fh.seek(0)
    if Path(path).suffix.lower() == ".glb":
        doc["buffers"] = [{"byteLength": length}]
        with atomic_open(path, "wb") as fh:
            _write_glb(fh, doc, buf.fh, length)
    else:
        doc["buffers"] = [
            {
                "byteLength": length,
                "uri": "data:application/octet-stream;base64," + base64.b64encode(buf.fh.read()).decode(),
            }
        ]
        with atomic_open(path, "w") as fh:
            fh.write(json.dumps(doc))
    return Path(path)


def _write_glb(fh, doc: dict, blob, length: int):
    """A .glb of ``doc`` and the buffer in ``blob`` (``length`` bytes, 4-aligned), the
    JSON encoded piece by piece and the lengths filled in after: never all in memory."""
    start = fh.tell()
    fh.write(b"\0" * 20)  # the header and the JSON chunk's header, filled in below
    text = 0
    for piece in json.JSONEncoder(separators=(",", ":")).iterencode(doc):
        data = piece.encode()
        fh.write(data)
        text += len(data)
    fh.write(b" " * (-text % 4))  # the JSON chunk pads with spaces
    text += -text % 4
    fh.write(struct.pack("<II", length, 0x004E4942))
    shutil.copyfileobj(blob, fh, 1 << 18)
    fh.seek(start)
    fh.write(struct.pack("<4sII", b"glTF", 2, 12 + 8 + text + 8 + length) + struct.pack("<II", text, 0x4E4F534A))
