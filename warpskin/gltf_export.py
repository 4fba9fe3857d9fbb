"""Writing a character as a glTF 2.0 rig (.glb, or .gltf with an embedded buffer):
the joints with their rest local transforms, one skin, the mesh with its weights,
and every animation, so that Blender, three.js or Godot play it.

- nodes: one per rig node (TRS), the skinned mesh node at the scene root;
- skin: the bones' nodes as joints, inverse bind matrices from the rig (for a
  course skeleton a translation by -head, which inverts the joints' rest world
  transforms);
- mesh: POSITION (with min/max), NORMAL, TEXCOORD_0 and the texture image as base
  color where the character has them (vertices split where one vertex carries
  several UVs), uint32 indices, JOINTS_0/WEIGHTS_0 (and _1 past 4 influences)
  renormalized after pruning, morph targets;
- animations: a folder's reference frames as LINEAR rotation channels per joint at
  their times in seconds, plus translation channels of the roots for root motion;
  a glTF clip's tracks as they were.

The write is atomic: an interrupted export leaves no file under the final name.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np

from .animation import Animation
from .clips import animation_clip
from .gltf_buffer import (
    ARRAY_BUFFER,
    ELEMENT_ARRAY_BUFFER,
    FLOAT,
    UNSIGNED_BYTE,
    UNSIGNED_INT,
    UNSIGNED_SHORT,
    GltfBuffer,
    write_gltf,
)
from .mesh import vertex_normals
from .weights import prune_influences


def save_gltf(
    path,
    character,
    *,
    weights=None,
    max_influences: int = 4,
    fps: float | None = None,
    animations=None,
    frames=None,
    normals: bool = False,
) -> Path:
    """Write ``character`` as a skinned, animated glTF rig; returns the path. With
    ``frames`` ((L, n, 3), or chunks from ws.iter_frames, of any method), write them baked
    instead: morph targets played by a STEP weights channel at ``fps`` (default 30), with
    each frame's normals when ``normals`` (:mod:`warpskin.baked_gltf`).

    path : .glb (binary) or .gltf (JSON with an embedded base64 buffer)
    weights : (n, K) skinning weights (default: the character's own, as ws.animate
        takes them); pruned to ``max_influences`` per vertex (8 at most, as
        JOINTS_0/JOINTS_1) and renormalized
    fps : sets the time of a folder's reference frame l to l / fps (default: its
        animation's own timing, l * duration / (L - 1))
    animations : {name: clip} to write instead of the character's own (clips over its
        rig, as ws.retarget makes, or its Animations)
    """
    from .playback import default_weights

    if frames is not None:
        from .baked_gltf import save_baked_gltf

        return save_baked_gltf(
            path, character.mesh, frames, fps=30.0 if fps is None else fps, normals=normals, name=character.name
        )
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".glb", ".gltf"):
        raise ValueError(f"{path}: a glTF export ends in .glb or .gltf, found {suffix or 'no extension'!r}")
    if not path.parent.is_dir():
        raise ValueError(f"{path}: the folder {path.parent} does not exist")
    if path.is_dir():
        raise ValueError(f"{path}: is a folder; name the glTF file to write")
    if not 1 <= int(max_influences) <= 8:
        raise ValueError(f"max_influences must be 1..8 (JOINTS_0 and JOINTS_1), found {max_influences}")
    rig, mesh = character.rig, character.mesh
    B, n = rig.num_bones, mesh.num_vertices
    if len(set(rig.bone_nodes.tolist())) != B:
        raise ValueError(
            f"{character.name}: several bones share a node with different bind matrices; "
            "a glTF skin has one bind matrix per joint node"
        )
    W = default_weights(character) if weights is None else np.asarray(weights, dtype=np.float64)
    if W.shape != (n, B):
        raise ValueError(f"weights: expected ({n}, {B}) for {n} vertices and {B} bones, found {W.shape}")
    ids, w = prune_influences(W, int(max_influences))
    w = w.astype(np.float64)
    w /= w.sum(axis=1, keepdims=True)  # in float64, so the float32 sums stay within 1e-6 of 1

    with tempfile.TemporaryFile(dir=path.parent) as blob:  # the buffer as it grows; removed when closed
        buf = GltfBuffer(blob)
        source, V, F, uvs = split_by_uv(mesh)
        normals = vertex_normals(mesh.vertices, mesh.faces)[source]
        k = ids.shape[1]
        attributes = {
            "POSITION": buf.accessor(V, FLOAT, target=ARRAY_BUFFER),
            "NORMAL": buf.accessor(normals, FLOAT, target=ARRAY_BUFFER, min_max=False),
        }
        if uvs is not None:
            attributes["TEXCOORD_0"] = buf.accessor(
                np.column_stack([uvs[:, 0], 1.0 - uvs[:, 1]]), FLOAT, target=ARRAY_BUFFER, min_max=False
            )
        joint_type = UNSIGNED_BYTE if B <= 256 else UNSIGNED_SHORT
        for s in range((k + 3) // 4):
            cols = slice(4 * s, 4 * s + 4)
            J = np.zeros((n, 4), dtype=np.int64)
            Wt = np.zeros((n, 4))
            J[:, : ids[:, cols].shape[1]] = ids[:, cols]
            Wt[:, : w[:, cols].shape[1]] = w[:, cols]
            attributes[f"JOINTS_{s}"] = buf.accessor(J[source], joint_type, target=ARRAY_BUFFER)
            attributes[f"WEIGHTS_{s}"] = buf.accessor(Wt[source], FLOAT, target=ARRAY_BUFFER)
        primitive = {
            "attributes": attributes,
            "indices": buf.accessor(F.reshape(-1, 1), UNSIGNED_INT, target=ELEMENT_ARRAY_BUFFER),
            "mode": 4,
        }
        mesh_json = {"name": character.name, "primitives": [primitive]}
        morphs = character.morph_targets
        if morphs is not None and morphs.shape[0]:
            primitive["targets"] = [{"POSITION": buf.accessor(d[source], FLOAT, target=ARRAY_BUFFER)} for d in morphs]
            mesh_json["weights"] = [float(x) for x in character.morph_default_weights]

        # nodes: the rig's, then the mesh node
        nodes = []
        for k_node in range(rig.num_nodes):
            node = {"name": rig.node_names[k_node]}
            # the default transforms, so that channels a clip leaves out play as in the source file
            t, r, s = rig.default_translations[k_node], rig.default_rotations[k_node], rig.default_scales[k_node]
            if np.any(t != 0):
                node["translation"] = [float(x) for x in t]
            if np.any(r != [0, 0, 0, 1]):
                node["rotation"] = [float(x) for x in r / np.linalg.norm(r)]
            if np.any(s != 1):
                node["scale"] = [float(x) for x in s]
            children = np.flatnonzero(rig.parents == k_node)
            if children.size:
                node["children"] = [int(c) for c in children]
            nodes.append(node)
        mesh_node = len(nodes)
        nodes.append({"name": f"{character.name} mesh", "mesh": 0, "skin": 0})
        ibm = np.concatenate([rig.inverse_bind, np.tile([[[0.0, 0.0, 0.0, 1.0]]], (B, 1, 1))], axis=1)
        skin = {
            "joints": [int(j) for j in rig.bone_nodes],
            "inverseBindMatrices": buf.accessor(ibm.transpose(0, 2, 1).reshape(B, 16), FLOAT, min_max=False),
        }
        clips = character.animations if animations is None else dict(animations)
        animations = [_animation(buf, name, clip, character, mesh_node, fps) for name, clip in clips.items()]
        doc = {
            "asset": {"version": "2.0", "generator": "warpskin"},
            "scene": 0,
            "scenes": [{"nodes": [int(r) for r in np.flatnonzero(rig.parents < 0)] + [mesh_node]}],
            "nodes": nodes,
            "meshes": [mesh_json],
            "skins": [skin],
        }
        animations = [a for a in animations if a["channels"]]
        if animations:
            doc["animations"] = animations
        if uvs is not None and character.texture is not None:
            _embed_texture(buf, doc, Path(character.texture), primitive)
        write_gltf(path, doc, buf)
    return path


def split_by_uv(mesh):
    """Per-vertex attributes for glTF: each (vertex, uv) corner pair becomes one vertex.
    Returns (source vertex of each exported vertex (n',), vertices (n', 3),
    faces (m, 3), uvs (n', 2) or None). Without UVs nothing is split."""
    if mesh.uvs is None or mesh.face_uvs is None:
        return np.arange(mesh.num_vertices), mesh.vertices, mesh.faces, None
    if mesh.uvs.shape[0] == mesh.num_vertices and np.array_equal(mesh.face_uvs, mesh.faces):
        return np.arange(mesh.num_vertices), mesh.vertices, mesh.faces, mesh.uvs  # one uv a vertex (glTF's own form)
    pairs = np.stack([mesh.faces.reshape(-1), mesh.face_uvs.reshape(-1)], axis=1)
    unique, inverse = np.unique(pairs, axis=0, return_inverse=True)
    used = np.zeros(mesh.num_vertices, dtype=bool)
    used[unique[:, 0]] = True
    if not used.all():  # vertices in no face keep a place (and uv 0, 0) so no vertex is dropped
        extra = np.flatnonzero(~used)
        unique = np.concatenate([unique, np.stack([extra, np.full(extra.size, -1)], axis=1)])
    uvs = np.where(unique[:, 1:2] >= 0, mesh.uvs[np.maximum(unique[:, 1], 0)], 0.0)
    return unique[:, 0], mesh.vertices[unique[:, 0]], inverse.reshape(-1, 3), uvs


def _animation(buf: GltfBuffer, name: str, clip, character, mesh_node: int, fps):
    channels, samplers = [], []

    def channel(node, path, times, values, interpolation="LINEAR"):
        samplers.append(
            {
                "input": buf.accessor(np.asarray(times).reshape(-1, 1), FLOAT),
                "output": buf.accessor(
                    np.asarray(values).reshape(-1, values.shape[-1]) if path != "weights" else values.reshape(-1, 1),
                    FLOAT,
                    min_max=False,
                ),
                "interpolation": interpolation,
            }
        )
        channels.append({"sampler": len(samplers) - 1, "target": {"node": int(node), "path": path}})

    if isinstance(clip, Animation):  # a folder's reference frames, at l / fps when fps is given
        key_times = None if fps is None else np.arange(clip.num_frames) / float(fps)
        clip = animation_clip(clip, character.skeleton, character.rig, key_times=key_times)
    weight_tracks = [tr for tr in clip.tracks if tr.path == "weights"]
    if weight_tracks and (len(weight_tracks) > 1 or weight_tracks[0].targets.size != character.morph_targets.shape[0]):
        raise ValueError(
            f"{character.name}: animation {name!r} drives the morph weights of several meshes; "
            "the export merges them into one mesh and cannot keep that animation"
        )
    for tr in clip.tracks:
        node = mesh_node if tr.path == "weights" else tr.node
        values = tr.values.reshape(-1, tr.values.shape[-1])
        channel(node, tr.path, tr.times, values, tr.interpolation)
    return {"name": name, "channels": channels, "samplers": samplers}


def _embed_texture(buf: GltfBuffer, doc: dict, image: Path, primitive: dict):
    mime = {".png": "image/png", ".jpg": "image/jpeg", ".jpeg": "image/jpeg"}.get(image.suffix.lower())
    if mime is None or not image.is_file():
        return
    doc["images"] = [{"bufferView": buf.view(image.read_bytes()), "mimeType": mime, "name": image.stem}]
    doc["textures"] = [{"source": 0}]
    doc["materials"] = [
        {"name": image.stem, "pbrMetallicRoughness": {"baseColorTexture": {"index": 0}, "metallicFactor": 0.0}}
    ]
    primitive["material"] = 0
