"""Per-face rotation blending with Poisson stitching (docs/math.md, sections 5-6) for
one :class:`warpskin.Skinner`'s mesh and weights.

A :class:`FaceBlender` holds what per-face skinning builds once: the faces' blended
influences, the welded surface the stitch solves on (glTF meshes split vertices at
seams), the anchors it fixes (warpskin.stitching.select_anchors, by the Skinner's
``anchoring``), and the prefactored stitchers, plain and screened toward DQS. Each
frame: the faces' average rotations, the anchors placed by their bones, the DQS
targets of the screening, the solve, the copy to split vertices. ``Skinner.faces``
and :class:`warpskin.ContextDeformer` use it through its public methods.
"""

from __future__ import annotations

from functools import cached_property

import numpy as np
import warp as wp

from warpskin.kernels import faces as kf

from . import device as dev
from .mesh import weld
from .pose import BonePose
from .stitching import Anchors, screening_strengths, select_anchors
from .weights import face_weights, prune_influences


def output_dtype(dtype) -> np.dtype:
    """float32 or float64, else ValueError."""
    d = np.dtype(dtype)
    if d not in (np.float32, np.float64):
        raise ValueError(f"dtype must be float32 or float64, found {d}")
    return d


class FaceBlender:
    """Per-face skinning of one Skinner (its mesh, dense weights, skeleton, device and
    the options ``anchoring``, ``stitch_engine`` and ``screening`` it was built with);
    ``skinner.face_blender`` builds it on first use."""

    def __init__(self, skinner):
        self.skinner = skinner
        self.mesh, self.weights, self.skeleton = skinner.mesh, skinner.weights, skinner.skeleton
        self.device, self.threads, self.launcher = skinner.device, skinner.threads, skinner.launcher
        self.anchoring, self.stitch_engine, self.screening = skinner.anchoring, skinner.stitch_engine, skinner.screening
        self._face = None  # (ids, weights) of the faces, built on first use

    def _face_influences(self):
        if self.weights is None:
            raise ValueError("per-face skinning needs the dense weights (the Skinner was built from influences)")
        if self._face is None:
            ids, w = prune_influences(face_weights(self.mesh.faces, self.weights), self.skinner.num_influences)
            self._face = (
                dev.to_warp(ids, wp.int32, device=self.device),
                dev.to_warp(w, wp.float32, device=self.device),
            )
        return self._face

    def face_rotations_device(self, pose: BonePose, out=None) -> wp.array:
        """Per-face average rotations into a (L*m,) quat device array."""
        m = self.mesh.num_faces
        ids, w = self._face_influences()
        out = wp.empty(pose.num_frames * m, dtype=wp.quat, device=self.device) if out is None else out
        self.launcher.launch(kf.average_face_rotations, pose.num_frames * m, [ids, w, pose.quats], [out])
        return out

    def face_transforms_device(self, pose: BonePose) -> wp.array:
        """What the stitching rotates each face by: (L*m,) quats, or, for bones that
        scale, (L*m,) mat33 R_f (sum_k h_k(f) S_k)."""
        face_q = self.face_rotations_device(pose)
        if not pose.scaled:
            return face_q
        ids, w = self._face_influences()
        maps = wp.empty(face_q.shape[0], dtype=wp.mat33, device=self.device)
        self.launcher.launch(kf.scale_face_rotations, face_q.shape[0], [face_q, ids, w, pose.scale_linear], [maps])
        return maps

    def face_rotations(self, rotations, translations=None) -> np.ndarray:
        """(L, m, 4) unit xyzw: the top eigenvector of sum_k h_k(f) q_k q_k^T per face."""
        pose = self.skinner.pose(
            rotations, translations if translations is not None else np.zeros(np.shape(rotations)[:-1] + (3,))
        )
        q = self.face_rotations_device(pose).numpy().astype(np.float64).reshape(pose.num_frames, -1, 4)
        return q / np.linalg.norm(q, axis=-1, keepdims=True)

    @cached_property
    def stitch_mesh(self):
        """(mesh, vertex_map, representatives) of :func:`warpskin.mesh.weld`: the
        stitching solves on the welded surface (glTF meshes split vertices at seams)."""
        return weld(self.mesh)

    @cached_property
    def anchor_set(self) -> Anchors:
        """The vertices of :attr:`stitch_mesh` the stitching fixes, and the bone that
        places each (:func:`select_anchors`)."""
        if self.skeleton is None:
            raise ValueError(
                "per-face skinning needs the skeleton (Skinner(..., skeleton=...)) to anchor the stitching"
            )
        if self.weights is None:
            raise ValueError("per-face skinning needs the dense weights (the Skinner was built from influences)")
        welded, _, representatives = self.stitch_mesh
        return select_anchors(welded, self.weights[representatives], self.skeleton, self.anchoring)

    @property
    def anchors(self) -> np.ndarray:
        """(c,) ids (into :attr:`stitch_mesh`) of the vertices the stitching fixes."""
        return self.anchor_set.vertices

    @cached_property
    def stitcher(self):
        """The prefactored PoissonStitcher on :attr:`stitch_mesh` (built on first use)."""
        from .stitching import PoissonStitcher

        return PoissonStitcher(
            self.stitch_mesh[0], self.anchors, device=self.device, threads=self.threads, engine=self.stitch_engine
        )

    @cached_property
    def face_stitcher(self):
        """The stitcher per-face skinning solves with: :attr:`stitcher` without
        screening, else one that pulls free vertices toward their DQS positions (its
        own factorization; context-aware deformation keeps :attr:`stitcher`)."""
        if not self.screening:
            return self.stitcher
        from .stitching import PoissonStitcher

        _, _, representatives = self.stitch_mesh
        return PoissonStitcher(
            self.stitch_mesh[0],
            self.anchors,
            device=self.device,
            threads=self.threads,
            engine=self.stitch_engine,
            screening=screening_strengths(self.weights[representatives], self.screening),
        )

    def screening_targets_device(self, pose: BonePose) -> wp.array | None:
        """(L*n',) vec3 DQS positions of :attr:`stitch_mesh`'s n' vertices, where
        screening pulls them; None when :attr:`face_stitcher` does not screen."""
        if not self.face_stitcher.screening:
            return None
        dqs = self.skinner.dqs_device(pose)
        welded, _, representatives = self.stitch_mesh
        if welded.num_vertices == self.mesh.num_vertices:
            return dqs
        out = wp.empty(pose.num_frames * welded.num_vertices, dtype=wp.vec3, device=self.device)
        self.launcher.launch(
            kf.gather_frame_vertices, out.shape[0], [dqs, self._representatives_device, self.mesh.num_vertices], [out]
        )
        return out

    @cached_property
    def _representatives_device(self) -> wp.array:
        return dev.to_warp(self.stitch_mesh[2], wp.int32, device=self.device)

    def anchor_positions(self, pose: BonePose, rest_offsets=None) -> np.ndarray:
        """(L, c, 3) positions of the stitching's fixed vertices, A_b (v0 + o) + t_b
        with b each anchor's bone; rest_offsets o (L, c, 3) default to zero
        (context-aware deformation moves the anchors by their corrections).
        Bone by bone, so no (L, c, 3, 3) gather of matrices is made (c can be most
        of the mesh with anchoring="bones")."""
        v0 = self.stitch_mesh[0].vertices[self.anchors]
        bones = self.anchor_set.bones
        offsets = None if rest_offsets is None else np.asarray(rest_offsets, dtype=np.float64)
        out = np.empty((pose.num_frames, v0.shape[0], 3))
        order = np.argsort(bones, kind="stable")
        for sel in np.split(order, np.flatnonzero(np.diff(bones[order])) + 1):
            b = bones[sel[0]]
            A_T = np.swapaxes(pose.host_linear[:, b], 1, 2)  # (L, 3, 3): points are rows
            points = v0[sel][None] if offsets is None else v0[sel][None] + offsets[:, sel]
            out[:, sel] = np.matmul(points, A_T) + pose.host_translations[:, b, None]
        return out

    @cached_property
    def _anchor_device_arrays(self):
        """The anchors on the device: rest positions (c,) vec3, bones (c,) int32,
        vertex ids (c,) int32 (into :attr:`stitch_mesh`)."""
        d = self.device
        return (
            dev.to_warp(self.stitch_mesh[0].vertices[self.anchors], wp.vec3, device=d, name="anchor rest positions"),
            dev.to_warp(self.anchor_set.bones, wp.int32, device=d),
            dev.to_warp(self.anchors, wp.int32, device=d),
        )

    def anchor_positions_device(self, pose: BonePose, displacements=None, pose_weights=None) -> wp.array:
        """:meth:`anchor_positions` computed on the device: (L*c,) vec3. With
        displacements (J, n) wp.vec3 and pose_weights (L, J) float32 device arrays
        (context-aware deformation), each anchor moves by sum_j a_j d_j first."""
        rest, bones, vertex_ids = self._anchor_device_arrays
        L, K = pose.num_frames, pose.num_bones
        fixed = wp.empty(L * rest.shape[0], dtype=wp.vec3, device=self.device)
        frames = [pose.matrices.flatten(), pose.translations.flatten(), rest, bones]
        if displacements is None:
            self.launcher.launch(kf.place_anchors, fixed.shape[0], [*frames, K], [fixed])
        else:
            self.launcher.launch(
                kf.place_corrected_anchors,
                fixed.shape[0],
                [*frames, vertex_ids, displacements, pose_weights, K],
                [fixed],
            )
        return fixed

    def stitch_device(self, pose: BonePose, face_transforms: wp.array, fixed: wp.array, targets=None) -> wp.array:
        """Stitch per-face transforms (L*m,) with the anchors at ``fixed`` (L*c,) vec3,
        both device arrays, into positions (L*n,) vec3 on the Skinner's mesh (the
        welded surface's solution copied to every split vertex). With the SuperLU
        engine the solve runs on the host and the result is uploaded. ``targets``
        (:meth:`screening_targets_device`) selects :attr:`face_stitcher`'s screened
        solve; without them :attr:`stitcher` solves (context-aware deformation)."""
        return self._stitched(pose, face_transforms, fixed, targets, host_dtype=None)

    def _stitched(self, pose: BonePose, face_transforms: wp.array, fixed: wp.array, targets, *, host_dtype):
        """The stitch of :meth:`stitch_device`: (L*n,) vec3 on the device (host_dtype None),
        or (L, n, 3) on the host in ``host_dtype``. Every stage before the solve runs on
        the device; the SuperLU engine is the host adapter of the solve alone (right-hand
        side and anchors down, positions up unless they are wanted on the host)."""
        st, L = (self.stitcher if targets is None else self.face_stitcher), pose.num_frames
        welded_count = self.stitch_mesh[0].num_vertices
        if st.solves_on_device:
            stitched = st.solve_device(st.right_hand_side(face_transforms, L, targets), fixed)
        else:
            host = st.stitch(face_transforms, fixed.numpy().reshape(L, st.constrained.size, 3), targets)
            if host_dtype is not None:
                host = host if welded_count == self.mesh.num_vertices else host[:, self.stitch_mesh[1]]
                return host.astype(output_dtype(host_dtype), copy=False)
            stitched = dev.to_warp(host.reshape(-1, 3), wp.vec3, device=self.device)
        if welded_count != self.mesh.num_vertices:
            out = wp.empty(L * self.mesh.num_vertices, dtype=wp.vec3, device=self.device)
            self.launcher.launch(
                kf.gather_frame_vertices, out.shape[0], [stitched, self._vertex_map_device, welded_count], [out]
            )
            stitched = out
        return stitched if host_dtype is None else self.skinner.host_frames(stitched, L, host_dtype)

    @cached_property
    def _vertex_map_device(self) -> wp.array:
        return dev.to_warp(self.stitch_mesh[1], wp.int32, device=self.device)

    def faces_device(self, rotations, translations=None) -> wp.array:
        """Per-face rotation blending, then Poisson stitching (screened toward DQS, see
        ``screening``), into (L*n,) vec3 on the device: face rotations, anchors, DQS
        targets, right-hand side, solve (engines cholespy and dense) and the copy to split
        vertices all stay there."""
        pose = self.skinner.pose(rotations, translations)
        targets = self.screening_targets_device(pose)
        fixed = self.anchor_positions_device(pose)
        return self.stitch_device(pose, self.face_transforms_device(pose), fixed, targets)

    def faces_replay(self, pose: BonePose):
        """:meth:`faces_device` for ``pose`` as a :class:`warpskin.replay.FrameReplay`:
        change the frame with ``pose.update(rotations, translations)``, then
        ``replay.launch()`` returns (L*n,) vec3 positions (``replay.output``). On CUDA
        with the dense stitch engine the chain is one CUDA graph; otherwise each
        launch runs faces_device again."""
        from .replay import FrameReplay

        if not isinstance(pose, BonePose):
            raise ValueError(
                "faces_replay needs a BonePose (Skinner.pose(R, t)), whose update() changes the frame in place"
            )
        return FrameReplay(
            lambda: self.faces_device(pose), device=self.device, record=self.face_stitcher.graph_capturable
        )

    def faces(self, rotations, translations=None, *, dtype=np.float64) -> np.ndarray:
        """Per-face rotation blending, then Poisson stitching: (L, n, 3); dtype as for lbs."""
        pose = self.skinner.pose(rotations, translations)
        targets = self.screening_targets_device(pose)
        fixed = self.anchor_positions_device(pose)
        return self._stitched(pose, self.face_transforms_device(pose), fixed, targets, host_dtype=dtype)
