"""A glTF mesh primitive decoded into what warpskin skins: positions, triangles (lists,
strips and fans), normals, UVs, and the JOINTS_n/WEIGHTS_n sets as (n, B) bone ids and
weights, checked (finite, in range) and renormalized where their sums stray."""

from __future__ import annotations

import numpy as np

from .gltf_document import COMPONENT_TYPES, GltfDocument
from .gltf_json import check_magnitude

MODE_NAMES = {
    0: "points",
    1: "lines",
    2: "line loop",
    3: "line strip",
    4: "triangles",
    5: "triangle strip",
    6: "triangle fan",
}


#: How far a vertex's float weights may sum from 1 before the reader warns that it normalized them.
WEIGHT_SUM_TOLERANCE = 1e-3


def triangle_list(indices: np.ndarray, mode: int, fail) -> np.ndarray:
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


def read_primitive(doc: GltfDocument, prim, where: str, joint_table, fail, unnormalized: list) -> dict:
    """One primitive of a mesh: its arrays in a dict (vertices (n, 3), faces (m, 3), ...).

    joint_table : (joints,) the bone of each of its skin's joints (None: not skinned)
    fail : raises the GltfError of one message; unnormalized : gets (rows, the sum
        farthest from 1) when the weights do not sum to 1
    """
    mode = 4 if prim.mode is None else prim.mode
    if mode not in (4, 5, 6):
        fail(
            f"{where}: mode {mode} ({MODE_NAMES.get(mode, 'unknown')}) is not triangles; warpskin deforms "
            "triangle meshes"
        )
    attrs = prim.attributes.as_dict() if prim.attributes is not None else {}
    if attrs.get("POSITION") is None:
        fail(f"{where}: has no POSITION attribute")
    V = doc.accessor(attrs["POSITION"], f"{where} POSITION")
    if V.ndim != 2 or V.shape[1] != 3:
        fail(f"{where}: POSITION must be VEC3, found {V.shape[1:]}")
    check_magnitude(V, lambda msg: fail(f"{where}: {msg}"), "POSITION of vertex")
    nv = V.shape[0]
    if prim.indices is not None:
        idx = doc.accessor(prim.indices, f"{where} indices")
        if idx.dtype.kind != "i" or idx.ndim != 2 or idx.shape[1] != 1:
            fail(f"{where}: indices must be unsigned integer SCALARs")
        idx = idx[:, 0]
        if idx.size and idx.max() >= nv:
            fail(
                f"{where}: index {int(idx.max())} (at position {int(idx.argmax())}) is out of range; the "
                f"primitive has {nv} vertices"
            )
    else:
        idx = np.arange(nv)
    faces = triangle_list(idx, mode, lambda msg: fail(f"{where}: {msg}"))

    ids = w = None
    if joint_table is not None:
        sets = []
        s = 0
        while attrs.get(f"JOINTS_{s}") is not None or attrs.get(f"WEIGHTS_{s}") is not None:
            if attrs.get(f"JOINTS_{s}") is None or attrs.get(f"WEIGHTS_{s}") is None:
                fail(f"{where}: JOINTS_{s} and WEIGHTS_{s} must come together")
            J = doc.accessor(attrs[f"JOINTS_{s}"], f"{where} JOINTS_{s}")
            W = doc.accessor(attrs[f"WEIGHTS_{s}"], f"{where} WEIGHTS_{s}")
            if J.dtype.kind != "i" or J.shape != (nv, 4) or W.shape != (nv, 4):
                fail(
                    f"{where}: JOINTS_{s}/WEIGHTS_{s} must be {nv} unsigned-integer / float VEC4, found "
                    f"{J.shape} and {W.shape}"
                )
            sets.append((J, W, s))
            s += 1
        if not sets:
            fail(f"{where}: a skinned primitive needs JOINTS_0 and WEIGHTS_0")
        J = np.concatenate([j for j, _, _ in sets], axis=1)
        W = np.concatenate([x for _, x, _ in sets], axis=1)
        if not np.all(np.isfinite(W)):
            bad = np.argwhere(~np.isfinite(W))[0]
            fail(f"{where}: WEIGHTS_{bad[1] // 4} of vertex {bad[0]} is NaN or infinite")
        if np.any(W < 0):
            bad = np.argwhere(W < 0)[0]
            fail(f"{where}: WEIGHTS_{bad[1] // 4} of vertex {bad[0]} is negative ({W[bad[0], bad[1]]:g})")
        out_of_range = (J >= joint_table.size) & (W > 0)
        if out_of_range.any():
            bad = np.argwhere(out_of_range)[0]
            fail(
                f"{where}: JOINTS_{bad[1] // 4} of vertex {bad[0]} is {J[bad[0], bad[1]]}, "
                f"the skin has {joint_table.size} joints"
            )
        total = W.sum(axis=1)
        if np.any(total <= 0):
            fail(f"{where}: the weights of vertex {int(np.flatnonzero(total <= 0)[0])} sum to 0")
        # normalized integers round each weight by up to half a step; floats should sum to 1
        steps = [
            np.iinfo(COMPONENT_TYPES[doc.gltf.accessors[attrs[f"WEIGHTS_{k}"]].componentType]).max
            for _, _, k in sets
            if COMPONENT_TYPES.get(doc.gltf.accessors[attrs[f"WEIGHTS_{k}"]].componentType) is not np.float32
        ]
        tolerance = max([WEIGHT_SUM_TOLERANCE] + [2.0 * W.shape[1] / step for step in steps])
        off = np.abs(total - 1.0) > tolerance
        if off.any():
            unnormalized.append((int(off.sum()), float(total[np.argmax(np.abs(total - 1.0))])))
        ids = joint_table[np.minimum(J, joint_table.size - 1)]
        w = W / total[:, None]

    normals = doc.accessor(attrs["NORMAL"], f"{where} NORMAL") if attrs.get("NORMAL") is not None else None
    uvs = doc.accessor(attrs["TEXCOORD_0"], f"{where} TEXCOORD_0") if attrs.get("TEXCOORD_0") is not None else None
    if uvs is not None and uvs.shape != (nv, 2):
        fail(f"{where}: TEXCOORD_0 must be {nv} VEC2, found {uvs.shape}")
    deltas = []
    for t, target in enumerate(prim.targets or []):
        if target.get("POSITION") is None:
            deltas.append(np.zeros((nv, 3)))
            continue
        d = doc.accessor(target["POSITION"], f"{where} morph target {t} POSITION")
        if d.shape != (nv, 3):
            fail(f"{where}: morph target {t} POSITION must be {nv} VEC3, found {d.shape}")
        check_magnitude(d, lambda msg: fail(f"{where}: morph target {t}: {msg}"), "POSITION of vertex")
        deltas.append(d)
    return {"vertices": V, "faces": faces, "ids": ids, "w": w, "normals": normals, "uvs": uvs, "deltas": deltas}


# ------------------------------------------------------------ animations
