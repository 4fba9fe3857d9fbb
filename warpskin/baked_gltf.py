"""Baked glTF: the frames of any method (LBS, DQS, per-face, context-aware) as a glTF 2.0
file that standard players show as they are, without skinning them again.

The mesh keeps its rest shape; frame l is morph target l (POSITION offsets from the rest,
NORMAL offsets too with ``normals=True``), and one animation drives the morph weights
with a STEP channel that sets target l to 1 and the others to 0 from time l / fps on.
The weights output (L x L values, nearly all zero) is a sparse accessor: L ones over an
implicit zero array, so it costs 8 bytes a frame in the file. Without NORMAL, players
shade from the faces.

A .glb streams: each chunk of frames is written to a temporary file as it comes
(memory: the chunk in hand, a row of numbers a frame, and the JSON at the end), and the file is assembled when
the last chunk is in.
A .gltf embeds its buffer as base64, so it is built in memory. Either way the result
appears under its name only when complete.

    ws.save_gltf("run_dqs.glb", c, frames=ws.iter_frames(c, method="dqs", animation="Run"), fps=30)
"""

from __future__ import annotations

import tempfile
from array import array
from pathlib import Path

import numpy as np

from .gltf_buffer import ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER, FLOAT, UNSIGNED_INT, GltfBuffer, write_gltf
from .io import frame_chunks
from .mesh import Mesh, vertex_normals


class _StreamedTargets:
    """The morph targets (one a frame) while the frames stream: each frame's offsets go
    to the buffer at once, and only a row of numbers stays (byte offsets, min, max),
    since a frame's JSON objects would cost more memory than its share of a chunk.
    The JSON is made at the end (:meth:`finish`)."""

    ROW = 8  # position offset, normal offset (-1: none), min x y z, max x y z

    def __init__(self, buf: GltfBuffer, source: np.ndarray, rest: np.ndarray, faces: np.ndarray, rest_normals=None):
        """source (n',) mesh vertex of each written vertex; rest (n', 3); faces (m, 3) of the
        mesh; rest_normals (n', 3), or None for no NORMAL offsets"""
        self.buf, self.faces, self.rest_normals = buf, faces, rest_normals
        # None where the file's vertices are the mesh's, in order: no gather a frame
        self.source = None if np.array_equal(source, np.arange(source.size)) else source
        self.rest32 = rest.astype(np.float32)
        self.offset = np.empty_like(self.rest32)  # reused: one frame's offsets
        self.rows = array("d")

    def __len__(self) -> int:
        return len(self.rows) // self.ROW

    def add(self, frame: np.ndarray):
        """frame : (n, 3) positions of the mesh's (unsplit) vertices"""
        placed = frame if self.source is None else frame[self.source]
        np.subtract(placed, self.rest32, out=self.offset, casting="same_kind")
        row = [self.buf.write(self.offset.tobytes()), -1, *self.offset.min(axis=0), *self.offset.max(axis=0)]
        if self.rest_normals is not None:
            normal = vertex_normals(frame.astype(np.float64), self.faces)
            normal = (normal if self.source is None else normal[self.source]) - self.rest_normals
            row[1] = self.buf.write(normal.astype("<f4").tobytes())
        self.rows.extend(row)

    def finish(self) -> list:
        """The targets' views and accessors, added to the buffer; returns the targets."""
        count, length = self.rest32.shape[0], self.rest32.nbytes
        targets = []
        for row in np.frombuffer(self.rows).reshape(-1, self.ROW):
            view = self.buf.view_at(row[0], length, ARRAY_BUFFER)
            target = {"POSITION": self.buf.accessor_of(view, FLOAT, count, "VEC3", row[2:5], row[5:8])}
            if row[1] >= 0:
                target["NORMAL"] = self.buf.accessor_of(
                    self.buf.view_at(row[1], length, ARRAY_BUFFER), FLOAT, count, "VEC3"
                )
            targets.append(target)
        return targets


def save_baked_gltf(
    path,
    mesh: Mesh,
    frames,
    *,
    fps: float = 30.0,
    times=None,
    normals: bool = False,
    name: str = "character",
    progress=None,
) -> Path:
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
        buf = GltfBuffer(blob)
        attributes = {"POSITION": buf.accessor(V, FLOAT, target=ARRAY_BUFFER)}
        if normals:
            attributes["NORMAL"] = buf.accessor(rest_normals, FLOAT, target=ARRAY_BUFFER, min_max=False)
        if uvs is not None:
            attributes["TEXCOORD_0"] = buf.accessor(
                np.column_stack([uvs[:, 0], 1.0 - uvs[:, 1]]), FLOAT, target=ARRAY_BUFFER, min_max=False
            )
        primitive = {
            "attributes": attributes,
            "mode": 4,
            "indices": buf.accessor(F.reshape(-1, 1), UNSIGNED_INT, target=ELEMENT_ARRAY_BUFFER),
        }
        stream = _StreamedTargets(buf, source, V, mesh.faces, rest_normals)
        del V, F, uvs, rest_normals  # written; the stream keeps what it needs
        for chunk in frame_chunks(frames, mesh.num_vertices):
            for frame in chunk:
                stream.add(frame)
            if progress is not None:
                progress(len(chunk))
            chunk = frame = None  # let go before the next chunk is made
        L = len(stream)
        if L == 0:
            raise ValueError(f"{path}: no frames to bake")
        t = np.arange(L) / float(fps) if times is None else np.asarray(times, dtype=np.float64).reshape(-1)
        if t.shape != (L,) or not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
            raise ValueError(f"times: expected {L} increasing finite seconds (one per frame), found {np.shape(times)}")
        primitive["targets"] = stream.finish()
        # float32 keys no later than the frames' times: a player asked for time t_l itself
        # shows frame l, not the one before (t_l = 0.1 rounds up to 0.100000001 in float32)
        keys32 = t.astype(np.float32)
        late = keys32.astype(np.float64) > t
        keys32[late] = np.nextafter(keys32[late], np.float32(-np.inf))
        keys = buf.accessor(keys32.reshape(-1, 1), FLOAT)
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
            "meshes": [
                {
                    "name": name,
                    "primitives": [primitive],
                    "weights": [0.0] * L,
                    "extras": {"targetNames": [f"frame {i}" for i in range(L)]},
                }
            ],
            "animations": [
                {
                    "name": "baked",
                    "samplers": [{"input": keys, "output": weights, "interpolation": "STEP"}],
                    "channels": [{"sampler": 0, "target": {"node": 0, "path": "weights"}}],
                }
            ],
        }
        write_gltf(path, doc, buf)
    return path
