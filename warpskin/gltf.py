"""glTF 2.0 skinned characters (.gltf with embedded or external buffers, .glb).

The file is read by :class:`warpskin.gltf_document.GltfDocument` (the container,
buffers inside the file's folder, accessors decoded as the spec says); from its default
scene this module builds:

- one Mesh of every primitive of every skinned mesh node, merged in file order
  (the skinned node's own transform is ignored, as the spec says), plus every
  mesh node that is not skinned, placed at its rest world transform and moved
  rigidly by its node (a rigid attachment);
- a :class:`warpskin.rig.Rig` over the joints, their ancestors (non-joint
  ancestors fold in as nodes of the hierarchy) and the attachments' nodes;
  one bone per (joint, inverse bind matrix) of every skin, shared where equal;
- (n, B) weights from JOINTS_n/WEIGHTS_n, renormalized (gltf_primitives);
- keyframe clips (warpskin.clips, from gltf_animations) and morph targets;
- the bind frame every skin agrees with (gltf_binding).

Every error is a :class:`GltfError` (a ValueError) naming the file and the
accessor, mesh, node or animation at fault.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .gltf_animations import read_clips
from .gltf_binding import SkinBinding, decompose_trs, invertible
from .gltf_document import GltfDocument
from .gltf_json import GltfError, check_magnitude, object_name
from .gltf_primitives import read_primitive
from .mesh import Mesh
from .rig import Rig, trs_matrices

#: Bytes the reader reads or decodes at most for one file (its buffers, and every accessor
#: decoded to float64 or int64), checked against what the file declares before allocating.
READ_BUDGET = 2**31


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


def read_gltf(path, *, allow_outside: bool = False) -> GltfRig:
    """Read a .gltf/.glb into a :class:`GltfRig` (see the module docstring).

    allow_outside : let buffer uris name files outside the file's folder (absolute
        paths, ``..``): only for files you trust
    """
    try:
        return _Builder(GltfDocument(Path(path), allow_outside=allow_outside, read_budget=READ_BUDGET)).build()
    except (TypeError, KeyError, AttributeError, IndexError, OverflowError) as err:
        # a property of the wrong JSON type (a string where an index belongs, ...)
        raise GltfError(f"{path}: malformed glTF: {type(err).__name__}: {err}") from None
    except RecursionError:
        raise GltfError(f"{path}: malformed glTF: nested too deeply") from None
    except MemoryError:
        raise GltfError(f"{path}: out of memory while reading it") from None


class _Builder:
    """Walks the default scene of a parsed document and builds mesh, rig, weights, clips."""

    def __init__(self, doc: GltfDocument):
        self.doc, self.gltf, self.source = doc, doc.gltf, doc.source
        self.nodes = self.gltf.nodes or []
        self.binding = SkinBinding(doc, self.nodes, self.fail)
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
                    self.fail(f"{object_name(node, 'node', k)} has child {c}, the file has {N} nodes")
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
                self.fail(f"{object_name(node, 'node', k)}: matrix must be 16 finite numbers")
            M = M.reshape(4, 4).T  # column-major in the file
            check_magnitude(M.reshape(1, 16), lambda msg: self.fail(f"{object_name(node, 'node', k)}: {msg}"), "matrix")
            return decompose_trs(M, lambda msg: self.fail(f"{object_name(node, 'node', k)}: {msg}"))
        t = np.asarray(node.translation if node.translation is not None else [0, 0, 0], dtype=np.float64)
        r = np.asarray(node.rotation if node.rotation is not None else [0, 0, 0, 1], dtype=np.float64)
        s = np.asarray(node.scale if node.scale is not None else [1, 1, 1], dtype=np.float64)
        if t.shape != (3,) or r.shape != (4,) or s.shape != (3,) or not all(np.all(np.isfinite(a)) for a in (t, r, s)):
            self.fail(f"{object_name(node, 'node', k)}: translation/rotation/scale must be 3/4/3 finite numbers")
        if np.linalg.norm(r) < 1e-12:
            self.fail(f"{object_name(node, 'node', k)}: rotation has zero length")
        check_magnitude(
            np.concatenate([t, s])[None],
            lambda msg: self.fail(f"{object_name(node, 'node', k)}: {msg}"),
            "translation/scale",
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
                    f"{object_name(self.nodes[k], 'node', k)} names skin {self.nodes[k].skin}, the file has "
                    f"{len(skins)}"
                )

        # the bind pose: one world transform per node, shared by every skin (see _bind_worlds)
        local = {k: self._local_trs(k) for k in scene_order}
        local_matrix = {k: trs_matrices(*local[k]) for k in scene_order}
        default_world = {}
        for k in scene_order:
            default_world[k] = default_world[parent[k]] @ local_matrix[k] if parent[k] >= 0 else local_matrix[k]
        used_skins = sorted({self.nodes[k].skin for k in skinned})
        joint_bind, skin_space, skin_joints = self.binding.bind_worlds(skins, used_skins, default_world)
        for k, M in default_world.items():
            check_magnitude(
                M.reshape(1, 16),
                lambda msg: self.fail(
                    f"{object_name(self.nodes[k], 'node', k)}: its world transform (the scales above it "
                    f"multiply): {msg}"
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
            if not invertible(M):
                self.fail(
                    f"{object_name(self.nodes[node], 'node', node)}: its bind transform is singular (a scale of 0); "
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
        bind_local = [self.binding.bind_local(k, parent[k], bind_world, local, k in joint_bind) for k in kept]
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
                self.fail(f"{object_name(node, 'node', k)} names mesh {node.mesh}, the file has {len(meshes)}")
            mesh = meshes[node.mesh]
            for p, prim in enumerate(mesh.primitives or []):
                where = f"{object_name(mesh, 'mesh', node.mesh)} primitive {p}"
                piece = read_primitive(
                    self.doc,
                    prim,
                    where,
                    skin_bones.get(node.skin) if node.skin is not None else None,
                    self.fail,
                    self.unnormalized,
                )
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
                check_magnitude(V, lambda msg: self.fail(f"{where}: {msg}"), "POSITION in the bind pose")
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
                    check_magnitude(
                        default[None],
                        lambda msg: self.fail(
                            f"{object_name(mesh, 'mesh', pc['mesh_index'])}: default morph weights: {msg}"
                        ),
                        "row",
                    )
                if default.shape != (T,):
                    self.fail(
                        f"{object_name(mesh, 'mesh', pc['mesh_index'])}: {default.shape[0]} default morph "
                        f"weights for {T} targets"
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
        clips = read_clips(self.doc, rig_index, dict(node_targets), self.fail)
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
