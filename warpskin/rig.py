"""Rigs: one joint-hierarchy model for course skeletons and glTF skins
(docs/design.md, "One skeleton model").

N nodes form a forest; each has a local transform x -> T + R (S * x) (translation,
rotation, per-axis scale), at rest and per frame. B skinning bones each name the
node that moves them and an inverse bind matrix IBM_b (bind space -> node space).
Forward kinematics gives world_k = world_parent(k) * local_k, and the skinning
matrix of bone b is world_(node b) * IBM_b, a 3x4 affine map of bind-space points.

A course skeleton is the special case: node k = bone k, rest translation
head_k - head_parent(k) (head_k for a root), identity rotation and scale,
IBM_k a translation by -head_k, and a frame's rotation of k its pose rotation.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import warp as wp

from warpskin.kernels import kinematics as kin

from . import device as dev
from .skeleton import Skeleton, topological_order

#: FK launches of at least this many frames split over CPU threads.
FK_CHUNK_MIN_FRAMES = 64


@dataclass(frozen=True)
class LocalPose:
    """Every node's local transform in L frames: x -> T + R (S * x).

    translations : (L, N, 3) float64
    rotations : (L, N, 4) float64 xyzw (normalized in the kernel)
    scales : (L, N, 3) float64
    """

    translations: np.ndarray
    rotations: np.ndarray
    scales: np.ndarray

    @property
    def num_frames(self) -> int:
        return int(self.translations.shape[0])


@dataclass(frozen=True)
class SkinningTransforms:
    """Per-frame 3x4 skinning matrices of B bones on a device.

    linear : (L, B) wp.mat33, offsets : (L, B) wp.vec3   (x -> linear x + offset)
    """

    linear: wp.array
    offsets: wp.array

    @property
    def num_frames(self) -> int:
        return int(self.linear.shape[0])

    def numpy(self) -> np.ndarray:
        """(L, B, 3, 4) float64 [linear | offset]."""
        A = self.linear.numpy().astype(np.float64)
        t = self.offsets.numpy().astype(np.float64)
        return np.concatenate([A, t[..., None]], axis=-1)


class RigArrays(NamedTuple):
    """A rig's fixed arrays on one device (:meth:`Rig.device_arrays`): parents, order
    (N,) and bone_nodes (B,) wp.int32; inverse_bind_linear (B,) wp.mat33 and
    inverse_bind_offset (B,) wp.vec3; bind_positions (B,) wp.vec3."""

    parents: wp.array
    order: wp.array
    bone_nodes: wp.array
    inverse_bind_linear: wp.array
    inverse_bind_offset: wp.array
    bind_positions: wp.array


class Rig:
    """A node forest with rest transforms and B skinning bones.

    parents : (N,) int64 parent node, -1 for a root
    rest_translations, rest_rotations (xyzw), rest_scales : (N, 3), (N, 4), (N, 3) float64
        the bind pose: at these every bone's skinning matrix is the identity
    bone_nodes : (B,) int64 node that moves each bone
    inverse_bind : (B, 3, 4) float64 inverse bind matrices (their last row is 0 0 0 1)
    node_names : N names (for messages)
    default_pose : (translations, rotations, scales) of the same shapes, the values a clip
        keeps for the channels it does not animate (a glTF file's node transforms,
        which exporters often leave away from the bind pose); None: the rest transforms
    """

    def __init__(
        self,
        parents,
        rest_translations,
        rest_rotations,
        rest_scales,
        bone_nodes,
        inverse_bind,
        *,
        node_names=None,
        source: str = "rig",
        default_pose=None,
    ):
        self.parents = np.asarray(parents, dtype=np.int64)
        N = self.parents.shape[0]
        self.rest_translations = np.asarray(rest_translations, dtype=np.float64).reshape(N, 3)
        self.rest_rotations = np.asarray(rest_rotations, dtype=np.float64).reshape(N, 4)
        self.rest_scales = np.asarray(rest_scales, dtype=np.float64).reshape(N, 3)
        self.bone_nodes = np.asarray(bone_nodes, dtype=np.int64)
        self.inverse_bind = np.asarray(inverse_bind, dtype=np.float64).reshape(-1, 3, 4)
        self.source = source
        if self.inverse_bind.shape[0] != self.bone_nodes.shape[0]:
            raise ValueError(
                f"{source}: {self.bone_nodes.shape[0]} bones but {self.inverse_bind.shape[0]} inverse bind matrices"
            )
        if self.bone_nodes.size and (self.bone_nodes.min() < 0 or self.bone_nodes.max() >= N):
            raise ValueError(f"{source}: bone nodes must lie in 0..{N - 1}")
        self.node_names = list(node_names) if node_names is not None else [f"node {k}" for k in range(N)]
        self.order = topological_order(self.parents, source)
        if default_pose is None:
            default_pose = (self.rest_translations, self.rest_rotations, self.rest_scales)
        t, r, s = (np.asarray(a, dtype=np.float64) for a in default_pose)
        self.default_translations, self.default_rotations, self.default_scales = (
            t.reshape(N, 3),
            r.reshape(N, 4),
            s.reshape(N, 3),
        )
        self._on_device = {}  # device -> RigArrays, uploaded on first use

    @property
    def num_nodes(self) -> int:
        return int(self.parents.shape[0])

    @property
    def num_bones(self) -> int:
        return int(self.bone_nodes.shape[0])

    def __getstate__(self):
        """Pickled (a batch's worker, a copy) without the device copies, made again on use."""
        state = dict(self.__dict__)
        state["_on_device"] = {}
        return state

    def device_arrays(self, device) -> RigArrays:
        """The rig's fixed arrays on ``device``, uploaded once a device: every call of
        :meth:`skinning_transforms` and every BonePose built from its matrices reads them."""
        device = dev.get_device(device)
        key = str(device)
        if key not in self._on_device:
            self._on_device[key] = RigArrays(
                parents=dev.to_warp(self.parents, wp.int32, device=device),
                order=dev.to_warp(self.order, wp.int32, device=device),
                bone_nodes=dev.to_warp(self.bone_nodes, wp.int32, device=device),
                inverse_bind_linear=dev.to_warp(self.inverse_bind[:, :, :3], wp.mat33, device=device),
                inverse_bind_offset=dev.to_warp(self.inverse_bind[:, :, 3], wp.vec3, device=device),
                bind_positions=dev.to_warp(self.bind_positions, wp.vec3, device=device, name="pivots"),
            )
        return self._on_device[key]

    @property
    def bind_positions(self) -> np.ndarray:
        """(B, 3) float64 each bone's joint in bind space: IBM_b^-1 applied to the origin."""
        A, t = self.inverse_bind[:, :, :3], self.inverse_bind[:, :, 3]
        return -np.linalg.solve(A, t[..., None])[..., 0]

    @classmethod
    def from_skeleton(cls, skeleton: Skeleton) -> Rig:
        """The rig of a course skeleton (module docstring): nodes are its bones."""
        heads, parents = skeleton.heads, skeleton.parents
        local = heads - np.where(parents[:, None] >= 0, heads[np.maximum(parents, 0)], 0.0)
        K = skeleton.num_bones
        ibm = np.zeros((K, 3, 4))
        ibm[:, :, :3] = np.eye(3)
        ibm[:, :, 3] = -heads
        return cls(
            parents,
            local,
            np.tile([0.0, 0.0, 0.0, 1.0], (K, 1)),
            np.ones((K, 3)),
            np.arange(K),
            ibm,
            source=skeleton.source,
        )

    def rest_pose(self, num_frames: int = 1) -> LocalPose:
        """The rest (bind) transforms repeated over ``num_frames`` frames (copies, safe to edit)."""
        return _repeated(num_frames, self.rest_translations, self.rest_rotations, self.rest_scales)

    def default_pose(self, num_frames: int = 1, dtype=np.float64) -> LocalPose:
        """The default transforms (what a clip's unanimated channels keep) over ``num_frames``
        frames; ``dtype`` float32 for a pose that goes straight to the kernels."""
        return _repeated(num_frames, self.default_translations, self.default_rotations, self.default_scales, dtype)

    def relative_pose(self, rotations, root_offsets=None) -> LocalPose:
        """A course animation as local transforms: rotations (L, N, 4) replace the rest
        rotations; root_offsets (L, 3) move every root (see warpskin.kinematics.root_offsets)."""
        q = np.asarray(rotations, dtype=np.float64)
        if q.ndim != 3 or q.shape[1:] != (self.num_nodes, 4):
            raise ValueError(f"rotations: expected (L, {self.num_nodes}, 4), found {q.shape}")
        pose = self.rest_pose(q.shape[0])
        pose.rotations[:] = q
        if root_offsets is not None:
            pose.translations[:, self.parents < 0] += np.asarray(root_offsets, dtype=np.float64)[:, None]
        return pose

    def world_matrices(self, pose: LocalPose) -> np.ndarray:
        """(L, N, 4, 4) float64 world transform of every node, on the host (NumPy, one
        batched product per node in parents-first order): for joint positions and
        retargeting, where the skinning kernels' float32 matrices are not needed."""
        local = trs_matrices(
            pose.translations, pose.rotations / np.linalg.norm(pose.rotations, axis=-1, keepdims=True), pose.scales
        )
        world = np.empty_like(local)
        for k in self.order:
            p = self.parents[k]
            world[:, k] = local[:, k] if p < 0 else world[:, p] @ local[:, k]
        return world

    def world_rotations(self, pose: LocalPose):
        """Host FK in quaternions, each node's scale taken as uniform (the mean of its
        three): (N, L, 4) world rotations xyzw, (N, L, 3) world positions, (N, L) scales,
        node-major. Exact for rigs whose scales are uniform (a glTF export's unit scale);
        one batched product per depth of the forest, which is what retargeting thousands of
        frames needs."""
        from .rotations import quaternion_multiply, rotate_vectors

        ql = np.ascontiguousarray(pose.rotations.transpose(1, 0, 2))
        ql /= np.linalg.norm(ql, axis=-1, keepdims=True)
        tl = np.ascontiguousarray(pose.translations.transpose(1, 0, 2))
        sl = pose.scales.mean(axis=-1).T
        q, pos, scale = ql.copy(), tl.copy(), sl.copy()
        for level in self.levels[1:]:
            p = self.parents[level]
            q[level] = quaternion_multiply(q[p], ql[level])
            pos[level] = pos[p] + scale[p][..., None] * rotate_vectors(q[p], tl[level])
            scale[level] = scale[p] * sl[level]
        return q, pos, scale

    @property
    def levels(self) -> list:
        """Node ids by depth in the forest (roots first), each (n_d,) int64."""
        depth = np.zeros(self.num_nodes, dtype=np.int64)
        for k in self.order:
            if self.parents[k] >= 0:
                depth[k] = depth[self.parents[k]] + 1
        return [np.flatnonzero(depth == d) for d in range(int(depth.max(initial=0)) + 1)]

    def skinning_transforms(self, pose: LocalPose, *, device=None, threads=None) -> SkinningTransforms:
        """Skinning matrices (L, B) for a LocalPose, one Warp thread per frame (float32);
        ``threads``: CPU threads for the launch (None: every core)."""
        L, N, B = pose.num_frames, self.num_nodes, self.num_bones
        for name, a, c in (
            ("translations", pose.translations, 3),
            ("rotations", pose.rotations, 4),
            ("scales", pose.scales, 3),
        ):
            if np.shape(a) != (L, N, c):
                raise ValueError(f"{self.source}: local {name} must be ({L}, {N}, {c}), found {np.shape(a)}")
        device = dev.get_device(device)
        fixed = self.device_arrays(device)
        world_linear = wp.empty((L, N), dtype=wp.mat33, device=device)
        world_offset = wp.empty((L, N), dtype=wp.vec3, device=device)
        linear = wp.empty((L, B), dtype=wp.mat33, device=device)
        offsets = wp.empty((L, B), dtype=wp.vec3, device=device)
        inputs = [
            dev.to_warp(pose.translations, wp.vec3, device=device, name="local translations").reshape((L, N)),
            dev.to_warp(pose.rotations, wp.quat, device=device, name="local rotations").reshape((L, N)),
            dev.to_warp(pose.scales, wp.vec3, device=device, name="local scales").reshape((L, N)),
            fixed.parents,
            fixed.order,
            fixed.bone_nodes,
            fixed.inverse_bind_linear,
            fixed.inverse_bind_offset,
            world_linear,  # scratch the kernel writes and reads back
            world_offset,
        ]
        # a frame walks every node: heavy enough items to split over CPU threads from 64 frames
        dev.launch(
            kin.compose_skinning_matrices,
            L,
            inputs,
            [linear, offsets],
            device=device,
            threads=threads,
            min_items=FK_CHUNK_MIN_FRAMES,
        )
        return SkinningTransforms(linear, offsets)


def _repeated(num_frames: int, translations, rotations, scales, dtype=np.float64) -> LocalPose:
    def rep(a):
        return np.repeat(a[None].astype(dtype, copy=False), num_frames, axis=0)

    return LocalPose(rep(translations), rep(rotations), rep(scales))


def trs_matrices(translations, rotations, scales) -> np.ndarray:
    """(..., 4, 4) float64 matrices T R S from (..., 3), (..., 4) xyzw, (..., 3)."""
    from .rotations import quaternion_to_matrix

    t = np.asarray(translations, dtype=np.float64)
    R = quaternion_to_matrix(np.asarray(rotations, dtype=np.float64))
    M = np.zeros(t.shape[:-1] + (4, 4))
    M[..., :3, :3] = R * np.asarray(scales, dtype=np.float64)[..., None, :]
    M[..., :3, 3] = t
    M[..., 3, 3] = 1.0
    return M
