"""Baked glTF: the frames of any method (LBS, DQS, per-face, context-aware) as a glTF 2.0
file that standard players show as they are, without skinning them again.

The mesh keeps its rest shape; frame l is morph target l (POSITION offsets from the rest,
NORMAL offsets too with ``normals=True``), and one animation drives the morph weights
with a STEP channel that sets target l to 1 and the others to 0 from time l / fps on.
The weights output (L x L values, nearly all zero) is a sparse accessor: L ones over an
implicit zero array, so it costs 8 bytes a frame in the file. Without NORMAL, players
shade from the faces.

A .glb streams: each chunk of frames is written to a temporary file as it comes
(memory: one chunk and the JSON), and the file is assembled when the last chunk is in.
A .gltf embeds its buffer as base64, so it is built in memory. Either way the result
appears under its name only when complete.

    ws.save_gltf("run_dqs.glb", c, frames=ws.iter_frames(c, method="dqs", animation="Run"), fps=30)
"""

from __future__ import annotations

import base64
import json
import shutil
import struct
import tempfile
from pathlib import Path

import numpy as np

from .io import atomic_open, frame_chunks
from .mesh import Mesh, vertex_normals

FLOAT, UNSIGNED_INT = 5126, 5125
ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER = 34962, 34963


class _StreamedBuffer:
    """A glTF buffer written to a file as it grows: 4-byte aligned views, their accessors."""

    def __init__(self, fh):
        self.fh, self.length = fh, 0
        self.views, self.accessors = [], []

    def view(self, data: bytes, target=None) -> int:
        pad = -self.length % 4
        self.fh.write(b"\0" * pad)
        self.length += pad
        view = {"buffer": 0, "byteOffset": self.length, "byteLength": len(data)}
        if target is not None:
            view["target"] = target
        self.fh.write(data)
        self.length += len(data)
        self.views.append(view)
        return len(self.views) - 1

    def accessor(self, array: np.ndarray, component: int, kind: str, *, target=None, min_max: bool = True) -> int:
        a = np.ascontiguousarray(array, dtype="<f4" if component == FLOAT else "<u4")
        acc = {"bufferView": self.view(a.tobytes(), target), "componentType": component, "count": int(a.shape[0]), "type": kind}
        if min_max and a.shape[0]:
            cast = float if component == FLOAT else int
            flat = a.reshape(a.shape[0], -1)
            acc["min"] = [cast(x) for x in flat.min(axis=0)]
            acc["max"] = [cast(x) for x in flat.max(axis=0)]
        self.accessors.append(acc)
        return len(self.accessors) - 1


def save_baked_gltf(path, mesh: Mesh, frames, *, fps: float = 30.0, times=None, normals: bool = False,
                    name: str = "character", progress=None) -> Path:
    """Write ``frames`` of ``mesh`` as a baked glTF (module docstring); returns the path.

    frames : (L, n, 3) array, or an iterable of (n, 3) frames / (l, n, 3) chunks
        (ws.iter_frames), L >= 1
    fps : frame l plays from time l / fps (unless ``times`` (L,) increasing seconds)
    normals : also write each frame's vertex normals (as NORMAL offsets)
    progress : None, or a callable taking the number of frames just written
    """
    from .gltf_export import split_by_uv

    path = Path(path)
    if path.suffix.lower() not in (".glb", ".gltf"):
        raise ValueError(f"{path}: a glTF export ends in .glb or .gltf, found {path.suffix or 'no extension'!r}")
    if not path.parent.is_dir():
        raise ValueError(f"{path}: the folder {path.parent} does not exist")
    if path.is_dir():
        raise ValueError(f"{path}: is a folder; name the glTF file to write")
    if times is None and not (np.isfinite(fps) and fps > 0):
        raise ValueError(f"fps must be positive, found {fps}")
    source, V, F, uvs = split_by_uv(mesh)
    rest_normals = vertex_normals(mesh.vertices, mesh.faces)[source] if normals else None
    with tempfile.TemporaryFile(dir=path.parent) as blob:  # removed when closed, whatever happens
        buf = _StreamedBuffer(blob)
        attributes = {"POSITION": buf.accessor(V, FLOAT, "VEC3", target=ARRAY_BUFFER)}
        if normals:
            attributes["NORMAL"] = buf.accessor(rest_normals, FLOAT, "VEC3", target=ARRAY_BUFFER, min_max=False)
        if uvs is not None:
            uv = np.column_stack([uvs[:, 0], 1.0 - uvs[:, 1]])
            attributes["TEXCOORD_0"] = buf.accessor(uv, FLOAT, "VEC2", target=ARRAY_BUFFER, min_max=False)
        primitive = {"attributes": attributes, "mode": 4,
                     "indices": buf.accessor(F.reshape(-1), UNSIGNED_INT, "SCALAR", target=ELEMENT_ARRAY_BUFFER)}
        targets = []
        for chunk in frame_chunks(frames, mesh.num_vertices):
            for frame in chunk:
                target = {"POSITION": buf.accessor(frame[source] - V.astype(np.float32), FLOAT, "VEC3", target=ARRAY_BUFFER)}
                if normals:
                    offset = vertex_normals(frame.astype(np.float64), mesh.faces)[source] - rest_normals
                    target["NORMAL"] = buf.accessor(offset, FLOAT, "VEC3", target=ARRAY_BUFFER, min_max=False)
                targets.append(target)
            if progress is not None:
                progress(len(chunk))
        L = len(targets)
        if L == 0:
            raise ValueError(f"{path}: no frames to bake")
        t = np.arange(L) / float(fps) if times is None else np.asarray(times, dtype=np.float64).reshape(-1)
        if t.shape != (L,) or not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
            raise ValueError(f"times: expected {L} increasing finite seconds (one per frame), found {np.shape(times)}")
        primitive["targets"] = targets
        # float32 keys no later than the frames' times: a player asked for time t_l itself
        # shows frame l, not the one before (t_l = 0.1 rounds up to 0.100000001 in float32)
        keys32 = t.astype(np.float32)
        late = keys32.astype(np.float64) > t
        keys32[late] = np.nextafter(keys32[late], np.float32(-np.inf))
        keys = buf.accessor(keys32.reshape(-1, 1), FLOAT, "SCALAR")
        if L * L >= 2**32:
            raise ValueError(f"{path}: {L} frames are more than a baked glTF's weights can index (65,535 at most)")
        # weights: L x L, one 1 per frame at l * L + l over an implicit zero array
        ones = np.arange(L, dtype=np.int64) * (L + 1)
        sparse = {
            "count": L,
            "indices": {"bufferView": buf.view(ones.astype("<u4").tobytes()), "componentType": UNSIGNED_INT},
            "values": {"bufferView": buf.view(np.ones(L, dtype="<f4").tobytes())},
        }
        buf.accessors.append({"componentType": FLOAT, "count": L * L, "type": "SCALAR", "sparse": sparse})
        weights = len(buf.accessors) - 1
        doc = {
            "asset": {"version": "2.0", "generator": "warpskin (baked frames)"},
            "scene": 0,
            "scenes": [{"nodes": [0]}],
            "nodes": [{"name": name, "mesh": 0}],
            "meshes": [{"name": name, "primitives": [primitive], "weights": [0.0] * L,
                        "extras": {"targetNames": [f"frame {i}" for i in range(L)]}}],
            "animations": [{"name": "baked", "samplers": [{"input": keys, "output": weights, "interpolation": "STEP"}],
                            "channels": [{"sampler": 0, "target": {"node": 0, "path": "weights"}}]}],
            "bufferViews": buf.views,
            "accessors": buf.accessors,
        }
        blob.write(b"\0" * (-buf.length % 4))
        length = buf.length + (-buf.length % 4)
        blob.seek(0)
        if path.suffix.lower() == ".glb":
            doc["buffers"] = [{"byteLength": length}]
            text = json.dumps(doc, separators=(",", ":")).encode()
            text += b" " * (-len(text) % 4)  # the JSON chunk pads with spaces
            with atomic_open(path, "wb") as fh:
                fh.write(struct.pack("<4sII", b"glTF", 2, 12 + 8 + len(text) + 8 + length))
                fh.write(struct.pack("<II", len(text), 0x4E4F534A) + text + struct.pack("<II", length, 0x004E4942))
                shutil.copyfileobj(blob, fh, 1 << 22)
        else:
            doc["buffers"] = [{"byteLength": length, "uri": "data:application/octet-stream;base64," + base64.b64encode(blob.read()).decode()}]
            with atomic_open(path, "w") as fh:
                fh.write(json.dumps(doc))
    return path
