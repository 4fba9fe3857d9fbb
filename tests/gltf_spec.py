"""An independent glTF 2.0 reader and skinning reference, written from the spec
(sections "Binary glTF Layout", "Accessors", "Transformations", "Skins",
"Animations", "Morph Targets", Appendix C) for the tests. Plain Python and NumPy,
scipy's Rotation/Slerp for rotations; it shares no code with warpskin.

Also a small writer of synthetic .gltf/.glb files (GltfWriter) for test cases
the shared files do not cover.
"""

import base64
import json
import struct

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

CTYPE = {5120: "<i1", 5121: "<u1", 5122: "<i2", 5123: "<u2", 5125: "<u4", 5126: "<f4"}
NCOMP = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
NORM_MAX = {5120: 127.0, 5121: 255.0, 5122: 32767.0, 5123: 65535.0}


class SpecGltf:
    def __init__(self, path):
        raw = open(path, "rb").read()
        self.bin = None
        if raw[:4] == b"glTF":
            json_len = struct.unpack("<I", raw[12:16])[0]
            self.doc = json.loads(raw[20 : 20 + json_len])
            rest = 20 + json_len
            if rest < len(raw):
                bin_len = struct.unpack("<I", raw[rest : rest + 4])[0]
                self.bin = raw[rest + 8 : rest + 8 + bin_len]
        else:
            self.doc = json.loads(raw.decode())
        self.buffers = []
        for b in self.doc.get("buffers", []):
            uri = b.get("uri")
            if uri is None:
                self.buffers.append(self.bin)
            else:
                self.buffers.append(base64.b64decode(uri.split(",", 1)[1]))
        self.nodes = self.doc.get("nodes", [])
        self.parent = {c: i for i, n in enumerate(self.nodes) for c in n.get("children", [])}

    def _read(self, view_index, offset, count, ctype, ncomp):
        view = self.doc["bufferViews"][view_index]
        buf = self.buffers[view["buffer"]]
        size = np.dtype(CTYPE[ctype]).itemsize
        stride = view.get("byteStride") or size * ncomp
        base = view.get("byteOffset", 0) + offset
        out = np.empty((count, ncomp))
        for i in range(count):
            start = base + i * stride
            out[i] = np.frombuffer(buf[start : start + size * ncomp], dtype=CTYPE[ctype])
        return out

    def accessor(self, index):
        a = self.doc["accessors"][index]
        ncomp = NCOMP[a["type"]]
        if "bufferView" in a:
            data = self._read(a["bufferView"], a.get("byteOffset", 0), a["count"], a["componentType"], ncomp)
        else:
            data = np.zeros((a["count"], ncomp))
        if "sparse" in a:
            s = a["sparse"]
            ids = self._read(
                s["indices"]["bufferView"],
                s["indices"].get("byteOffset", 0),
                s["count"],
                s["indices"]["componentType"],
                1,
            )[:, 0].astype(int)
            data[ids] = self._read(
                s["values"]["bufferView"], s["values"].get("byteOffset", 0), s["count"], a["componentType"], ncomp
            )
        if a.get("normalized"):
            data = np.maximum(data / NORM_MAX[a["componentType"]], -1.0)
        return data

    def local_matrix(self, k, overrides=None):
        n = self.nodes[k]
        o = (overrides or {}).get(k, {})
        if "matrix" in n and not o:
            return np.array(n["matrix"], dtype=float).reshape(4, 4).T
        t = o.get("translation", n.get("translation", [0, 0, 0]))
        r = o.get("rotation", n.get("rotation", [0, 0, 0, 1]))
        s = o.get("scale", n.get("scale", [1, 1, 1]))
        M = np.eye(4)
        M[:3, :3] = Rotation.from_quat(r).as_matrix() @ np.diag(s)
        M[:3, 3] = t
        return M

    def global_matrix(self, k, overrides=None):
        M = self.local_matrix(k, overrides)
        while k in self.parent:
            k = self.parent[k]
            M = self.local_matrix(k, overrides) @ M
        return M

    def sample(self, animation, t):
        """{node: {path: value}} at time t, and {node: morph weights}."""
        anim = self.doc["animations"][animation]
        out, weights = {}, {}
        for ch in anim["channels"]:
            s = anim["samplers"][ch["sampler"]]
            times = self.accessor(s["input"])[:, 0]
            values = self.accessor(s["output"])
            path, node = ch["target"]["path"], ch["target"]["node"]
            interp = s.get("interpolation", "LINEAR")
            width = (
                values.shape[1]
                if path != "weights"
                else values.size // (times.size * (3 if interp == "CUBICSPLINE" else 1))
            )
            values = values.reshape(-1, width)
            if interp == "CUBICSPLINE":
                values = values.reshape(times.size, 3, width)
            tc = min(max(t, times[0]), times[-1])
            k = max(0, min(int(np.searchsorted(times, tc, side="right")) - 1, times.size - 2)) if times.size > 1 else 0
            if times.size == 1:
                v = values[0, 1] if interp == "CUBICSPLINE" else values[0]
            elif interp == "STEP":
                v = values[int(np.searchsorted(times, tc, side="right")) - 1]
            elif interp == "LINEAR":
                u = (tc - times[k]) / (times[k + 1] - times[k])
                if path == "rotation":
                    v = Slerp([0, 1], Rotation.from_quat(values[k : k + 2]))([u]).as_quat()[0]
                else:
                    v = (1 - u) * values[k] + u * values[k + 1]
            else:
                td = times[k + 1] - times[k]
                u = (tc - times[k]) / td
                p0, m0 = values[k, 1], td * values[k, 2]
                p1, m1 = values[k + 1, 1], td * values[k + 1, 0]
                v = (
                    (2 * u**3 - 3 * u**2 + 1) * p0
                    + (u**3 - 2 * u**2 + u) * m0
                    + (-2 * u**3 + 3 * u**2) * p1
                    + (u**3 - u**2) * m1
                )
                if path == "rotation":
                    v = v / np.linalg.norm(v)
            if path == "weights":
                weights[node] = v
            else:
                out.setdefault(node, {})[path] = v
        return out, weights

    def scene_mesh_nodes(self):
        scenes = self.doc.get("scenes")
        roots = (
            scenes[self.doc.get("scene", 0)]["nodes"]
            if scenes
            else [i for i in range(len(self.nodes)) if i not in self.parent]
        )
        order = []

        def visit(k):
            order.append(k)
            for c in self.nodes[k].get("children", []):
                visit(c)

        for r in roots:
            visit(r)
        return [k for k in order if "mesh" in self.nodes[k]]

    def deform(self, animation=None, t=0.0):
        """(n, 3) skinned positions of every primitive of every mesh node, in scene
        order: sum_i w_i (global(joint_i) IBM_i) v for skinned nodes (the node's own
        transform ignored), global(node) v for the others; morph targets first."""
        overrides, morph = self.sample(animation, t) if animation is not None else ({}, {})
        out = []
        for k in self.scene_mesh_nodes():
            node = self.nodes[k]
            mesh = self.doc["meshes"][node["mesh"]]
            w_morph = morph.get(k, node.get("weights", mesh.get("weights")))
            for prim in mesh["primitives"]:
                V = self.accessor(prim["attributes"]["POSITION"])
                for i, target in enumerate(prim.get("targets", [])):
                    if w_morph is not None and "POSITION" in target:
                        V = V + w_morph[i] * self.accessor(target["POSITION"])
                Vh = np.column_stack([V, np.ones(len(V))])
                if "skin" not in node:
                    out.append((Vh @ self.global_matrix(k, overrides).T)[:, :3])
                    continue
                skin = self.doc["skins"][node["skin"]]
                joints = skin["joints"]
                ibm = (
                    self.accessor(skin["inverseBindMatrices"]).reshape(-1, 4, 4).transpose(0, 2, 1)
                    if "inverseBindMatrices" in skin
                    else np.repeat(np.eye(4)[None], len(joints), 0)
                )
                jm = np.stack([self.global_matrix(j, overrides) @ ibm[i] for i, j in enumerate(joints)])
                acc = np.zeros((len(V), 4))
                total = np.zeros(len(V))
                s = 0
                while f"JOINTS_{s}" in prim["attributes"]:
                    J = self.accessor(prim["attributes"][f"JOINTS_{s}"]).astype(int)
                    W = self.accessor(prim["attributes"][f"WEIGHTS_{s}"])
                    for c in range(4):
                        acc += W[:, c, None] * np.einsum("nij,nj->ni", jm[J[:, c]], Vh)
                        total += W[:, c]
                    s += 1
                out.append(acc[:, :3] / total[:, None])
        return np.concatenate(out)


class GltfWriter:
    """A small writer of synthetic glTF files for tests: views and accessors are
    added explicitly (so interleaving, sparse and odd component types can be made)."""

    def __init__(self):
        self.blob = bytearray()
        self.views, self.accessors = [], []

    def view(self, data: bytes, stride=None) -> int:
        while len(self.blob) % 4:
            self.blob.append(0)
        v = {"buffer": 0, "byteOffset": len(self.blob), "byteLength": len(data)}
        if stride:
            v["byteStride"] = stride
        self.blob += data
        self.views.append(v)
        return len(self.views) - 1

    def accessor(
        self, data=None, ctype=5126, type_="VEC3", *, view=None, offset=0, count=None, normalized=False, sparse=None
    ) -> int:
        """Either ``data`` (its own view) or an existing ``view``/``offset``/``count``."""
        if data is not None:
            arr = np.ascontiguousarray(data, dtype=CTYPE[ctype])
            view = self.view(arr.tobytes())
            count = arr.shape[0]
        acc = {"componentType": ctype, "count": int(count), "type": type_}
        if view is not None:
            acc["bufferView"], acc["byteOffset"] = view, offset
        if normalized:
            acc["normalized"] = True
        if data is not None and type_ in ("VEC3",) and ctype == 5126:
            flat = np.asarray(data, dtype=float).reshape(count, -1)
            acc["min"], acc["max"] = flat.min(0).tolist(), flat.max(0).tolist()
        if sparse is not None:
            ids, values = sparse
            acc["sparse"] = {
                "count": len(ids),
                "indices": {"bufferView": self.view(np.asarray(ids, "<u2").tobytes()), "componentType": 5123},
                "values": {"bufferView": self.view(np.ascontiguousarray(values, CTYPE[ctype]).tobytes())},
            }
        self.accessors.append(acc)
        return len(self.accessors) - 1

    def save(self, path, doc, *, glb=False):
        while len(self.blob) % 4:
            self.blob.append(0)
        doc = dict(doc, bufferViews=self.views, accessors=self.accessors)
        doc.setdefault("asset", {"version": "2.0"})
        if glb:
            doc["buffers"] = [{"byteLength": len(self.blob)}]
            text = json.dumps(doc).encode()
            text += b" " * (-len(text) % 4)
            body = (
                struct.pack("<II", len(text), 0x4E4F534A)
                + text
                + struct.pack("<II", len(self.blob), 0x004E4942)
                + bytes(self.blob)
            )
            open(path, "wb").write(struct.pack("<4sII", b"glTF", 2, 12 + len(body)) + body)
        else:
            doc["buffers"] = [
                {
                    "byteLength": len(self.blob),
                    "uri": "data:application/octet-stream;base64," + base64.b64encode(bytes(self.blob)).decode(),
                }
            ]
            open(path, "w").write(json.dumps(doc))
        return path
