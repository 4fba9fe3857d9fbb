"""Skinning: linear blend (LBS), dual quaternion (DQS), and per-face rotation
blending with Poisson stitching (docs/math.md, sections 4-6).

A :class:`Skinner` uploads the mesh and pruned weights to its device once and
skins many frames per launch. Inputs are the global bone transforms from
:func:`warpskin.forward_kinematics`: rotations (L, K, 4) xyzw and translations
(L, K, 3). Outputs are (L, n, 3) float64 positions (kernels run in float32).
"""
from __future__ import annotations

import warnings
from functools import cached_property

import numpy as np
import warp as wp

from warpskin.kernels import faces as kf
from warpskin.kernels import packed as kp
from warpskin.kernels import skinning as ks

from . import device as dev
from .mesh import Mesh, vertex_normals, weld
from .pose import BonePose
from .stitching import ANCHORINGS, DEFAULT_ANCHORING, DEFAULT_SCREENING, Anchors, screening_strengths, select_anchors
from .weights import face_weights, prune_influences

#: Batched LBS/DQS: each thread skins its vertex in this many consecutive frames
#: (kernels skin_*_tiled), reading its ids, weights and rest point once for all of them;
#: on the CPU that beats one thread per (frame, vertex) (bench/batched.py measures it).
FRAMES_PER_THREAD = 8
#: The same for the 16-byte-row kernels (kernels/packed.py) on a GPU: more frames a
#: thread pay at 64 frames and cost nothing at 8, while all frames in one thread leave
#: too few threads to hide memory latency (bench/batched.py, GPU rows).
PACKED_FRAMES_PER_THREAD = 16


class Skinner:
    """Skin one mesh with fixed weights, many frames at a time.

    mesh : Mesh (n vertices, m faces)
    weights : (n, K) float64 skinning weights (rows sum to 1)
    skeleton : Skeleton, needed only for per-face skinning (it orders the bones
        whose fully owned vertices anchor the Poisson solve)
    max_influences : k, top-k influences per vertex and per face (None: all K)
    device : Warp device (None: Warp's default)
    threads : CPU threads for chunked launches (None: every core)
    """

    def __init__(self, mesh: Mesh, weights, *, skeleton=None, max_influences: int | None = 4, device=None, threads=None, influences=None,
                 anchoring: str = DEFAULT_ANCHORING, stitch_engine: str = "auto", screening: float = DEFAULT_SCREENING):
        """influences: instead of dense ``weights`` (pass None), pre-pruned
        (bone ids (n, k) int, weights (n, k), heaviest first, K) for meshes whose
        dense (n, K) matrix would not fit; per-face skinning then needs weights.
        anchoring: which vertices per-face stitching fixes (:func:`select_anchors`).
        stitch_engine: the per-face solve's engine, "auto", "cholespy" or "dense" (on the
        device) or "superlu" (on the host); see :class:`warpskin.stitching.PoissonStitcher`.
        screening: mu >= 0, how strongly per-face stitching pulls each free vertex toward
        its DQS position: weight mu_i K_ii with mu_i from :func:`screening_strengths` (mu
        where one bone owns the vertex, 0 in the middle of a joint band); 0 is the plain
        Poisson stitch of the handout."""
        if anchoring not in ANCHORINGS:
            raise ValueError(f"anchoring must be one of {ANCHORINGS}, found {anchoring!r}")
        if not (np.isfinite(screening) and screening >= 0):
            raise ValueError(f"screening must be a finite number >= 0, found {screening!r}")
        self.screening = float(screening)
        from .stitching import STITCH_ENGINES

        if stitch_engine not in STITCH_ENGINES:
            raise ValueError(f"stitch_engine must be one of {STITCH_ENGINES}, found {stitch_engine!r}")
        self.anchoring, self.stitch_engine = anchoring, stitch_engine
        if influences is not None:
            ids, w, num_bones = influences
            self._setup(mesh, None, skeleton, int(num_bones), device, threads, _bone_ids(ids, int(num_bones)), np.asarray(w, np.float32))
            return
        W = np.asarray(weights, dtype=np.float64)
        if W.ndim != 2 or W.shape[0] != mesh.num_vertices:
            raise ValueError(f"weights: expected ({mesh.num_vertices}, K) for a {mesh.num_vertices}-vertex mesh, found {W.shape}")
        if not np.all(np.isfinite(W)):
            raise ValueError("weights contain NaN or infinite values")
        if skeleton is not None and W.shape[1] != skeleton.num_bones:
            raise ValueError(f"weights have {W.shape[1]} bones, the skeleton {skeleton.num_bones}")
        _warn_unnormalized(W)
        k = W.shape[1] if max_influences is None else max_influences
        ids, w = prune_influences(W, k)
        self._setup(mesh, W, skeleton, W.shape[1], device, threads, ids, w)

    def _setup(self, mesh, W, skeleton, num_bones, device, threads, ids, w):
        if ids.shape != w.shape or ids.shape[0] != mesh.num_vertices or ids.ndim != 2:
            raise ValueError(f"influences: expected ids and weights ({mesh.num_vertices}, k), found {ids.shape} and {w.shape}")
        if ids.size and (ids.min() < 0 or ids.max() >= num_bones):
            raise ValueError(f"influences: bone ids must lie in 0..{num_bones - 1}")
        self.mesh, self.weights, self.skeleton = mesh, W, skeleton
        self.num_bones = num_bones
        self.launcher = dev.Launcher(device, threads)
        self.device, self.threads = self.launcher.device, threads
        d = self.device
        self.num_influences = ids.shape[1]
        self._rest = dev.to_warp(mesh.vertices, wp.vec3, device=d)
        self._ids = dev.to_warp(ids, wp.int32, device=d)
        self._w = dev.to_warp(w, wp.float32, device=d)
        self._normals = None
        self._face = None  # (ids, weights) of the faces, built on first use
        self._rows = None  # batched GPU LBS's packed bone rows, kept for the next call of the same size

    # ------------------------------------------------------------ helpers
    def device_arrays(self):
        """What the per-vertex kernels read, on this Skinner's device: rest points (n,)
        wp.vec3, bone ids (n, k) wp.int32 and weights (n, k) wp.float32, heaviest first."""
        return self._rest, self._ids, self._w

    def pose(self, rotations, translations) -> BonePose:
        """Upload global bone transforms (L, K, 4) and (L, K, 3) to the device once."""
        pose = rotations if isinstance(rotations, BonePose) else BonePose(rotations, translations, device=self.device)
        if pose.num_bones != self.num_bones:
            raise ValueError(f"bone transforms have {pose.num_bones} bones, the weights {self.num_bones}")
        return pose

    def _packed_rows(self, num_frames: int) -> wp.array:
        """The (L, 3K) vec4 buffer batched GPU LBS packs its bone rows into, kept between
        calls of the same frame count: with the device's memory pool releasing what is
        freed, a fresh allocation per call can cost more than the kernel itself.
        Calls on one stream run in order, so a later call's packing waits for the kernel
        that reads the rows before it."""
        shape = (num_frames, 3 * self.num_bones)
        if self._rows is None or self._rows.shape != shape:
            self._rows = wp.empty(shape, dtype=wp.vec4, device=self.device)
        return self._rows

    def _min_items(self, frames_per_item: int = 1) -> int:
        """The smallest CPU launch worth splitting over threads, counted in this kernel's
        items: an item that skins T frames, or more than 4 influences, is that much work."""
        return max(1, dev.CPU_CHUNK_MIN_ITEMS // (frames_per_item * max(1, self.num_influences // 4)))

    def _frames(self, pose: BonePose, n: int):
        return dev.empty_vec3(pose.num_frames * n, device=self.device)

    def _host(self, array: wp.array, L: int, dtype=np.float64) -> np.ndarray:
        """(L, n, 3) host copy; float32 is the kernels' own precision (no conversion pass)."""
        host = array.numpy().reshape(L, self.mesh.num_vertices, 3)
        return host if np.dtype(dtype) == np.float32 else host.astype(_output_dtype(dtype))

    def _rest_points(self, pose: BonePose, rest_frames) -> wp.array:
        """The rest points the kernels read: the mesh's (n,), or rest_frames (L, n, 3)
        (one rest shape per frame, e.g. morph targets applied) as (L*n,)."""
        if rest_frames is None:
            return self._rest
        r = np.asarray(rest_frames, dtype=np.float64)
        expected = (pose.num_frames, self.mesh.num_vertices, 3)
        if r.shape != expected:
            raise ValueError(f"rest_frames: expected {expected} (one rest shape per frame), found {r.shape}")
        return dev.to_warp(r.reshape(-1, 3), wp.vec3, device=self.device, name="rest_frames")

    # ------------------------------------------------------------ LBS
    def lbs_device(self, pose: BonePose, out=None, *, rest=None) -> wp.array:
        """LBS into a (L*n,) vec3 device array (no host copy); ``rest`` (L*n,) vec3
        replaces the mesh's rest points with one rest shape per frame."""
        n = self.mesh.num_vertices
        out = self._frames(pose, n) if out is None else out
        rest = self._rest if rest is None else rest
        if pose.num_frames > 1:
            if self.num_influences == 4 and not self.device.is_cpu:
                # on a GPU, 4 influences (the default) read each bone's [R | t] as three
                # 16-byte rows (kernels/packed.py), fewer and wider loads than skin_lbs_tiled's,
                # and skip the slots without weight (bench/batched.py and store_probe.py compare them)
                T = PACKED_FRAMES_PER_THREAD
                rows = self._packed_rows(pose.num_frames)
                wp.launch(kp.pack_lbs_rows, (pose.num_frames, self.num_bones), [pose.matrices, pose.translations], [rows], device=self.device)
                self.launcher.launch(kp.skin_lbs_packed4, -(-pose.num_frames // T) * n, [rest, self._ids, self._w, rows, T], [out])
                return out
            # with 4 influences the ids and weights stay in registers across the frames
            T = FRAMES_PER_THREAD
            kernel = ks.skin_lbs_tiled4 if self.num_influences == 4 else ks.skin_lbs_tiled
            self.launcher.launch(kernel, -(-pose.num_frames // T) * n, [rest, self._ids, self._w, pose.matrices, pose.translations, T], [out],
                                 min_items=self._min_items(T))
            return out
        self.launcher.launch(
            ks.skin_lbs,
            pose.num_frames * n,
            [rest, self._ids, self._w, pose.matrices, pose.translations],
            [out],
            min_items=self._min_items(),
        )
        return out

    def lbs(self, rotations, translations=None, *, normals: bool = False, rest_frames=None, dtype=np.float64):
        """Linear blend skinning: (L, n, 3) positions; with normals=True also
        (L, n, 3) unit normals (rest normals through the blended linear part).
        rest_frames (L, n, 3): one rest shape per frame instead of the mesh's.
        dtype: of the result, float64 (default) or float32 (the kernels' precision,
        without the conversion pass over every frame)."""
        pose = self.pose(rotations, translations)
        rest = self._rest_points(pose, rest_frames)
        if not normals:
            return self._host(self.lbs_device(pose, rest=rest), pose.num_frames, dtype)
        if self._normals is None:
            self._normals = dev.to_warp(vertex_normals(self.mesh.vertices, self.mesh.faces), wp.vec3, device=self.device)
        n = self.mesh.num_vertices
        pos, nrm = self._frames(pose, n), self._frames(pose, n)
        inputs = [rest, self._normals, self._ids, self._w, pose.matrices, pose.translations]
        if pose.num_frames > 1:
            T = FRAMES_PER_THREAD
            self.launcher.launch(ks.skin_lbs_with_normals_tiled, -(-pose.num_frames // T) * n, [*inputs, T], [pos, nrm],
                                 min_items=self._min_items(T))
        else:
            self.launcher.launch(ks.skin_lbs_with_normals, n, inputs, [pos, nrm])
        return self._host(pos, pose.num_frames, dtype), self._host(nrm, pose.num_frames, dtype)

    # ------------------------------------------------------------ DQS
    def dqs_device(self, pose: BonePose, out=None, *, hemisphere_check: bool = True, rest=None) -> wp.array:
        """DQS into a (L*n,) vec3 device array (no host copy); ``rest`` as for lbs_device.
        Bones that scale (pose.scaled) blend their scale parts linearly first."""
        n = self.mesh.num_vertices
        out = self._frames(pose, n) if out is None else out
        rest = self._rest if rest is None else rest
        if pose.scaled:
            self.launcher.launch(
                ks.skin_dqs_scaled,
                pose.num_frames * n,
                [rest, self._ids, self._w, pose.scale_linear, pose.scale_offset, pose.dual_real, pose.dual_dual, int(bool(hemisphere_check))],
                [out],
            )
            return out
        if pose.num_frames > 1:
            # on a GPU, 4 influences load each dual quaternion in one 16-byte row (kernels/packed.py)
            packed = self.num_influences == 4 and not self.device.is_cpu
            T = PACKED_FRAMES_PER_THREAD if packed else FRAMES_PER_THREAD
            self.launcher.launch(kp.skin_dqs_packed4 if packed else ks.skin_dqs_tiled, -(-pose.num_frames // T) * n,
                                 [rest, self._ids, self._w, pose.dual_real, pose.dual_dual, int(bool(hemisphere_check)), T],
                                 [out], min_items=self._min_items(T))
            return out
        # on a GPU, 4 influences (the default) take the unrolled kernel, faster there;
        # on the CPU the loop is as fast or faster
        unrolled = self.num_influences == 4 and not self.device.is_cpu
        self.launcher.launch(
            ks.skin_dqs4 if unrolled else ks.skin_dqs,
            pose.num_frames * n,
            [rest, self._ids, self._w, pose.dual_real, pose.dual_dual, int(bool(hemisphere_check))],
            [out],
            min_items=self._min_items(),
        )
        return out

    def dqs(self, rotations, translations=None, *, hemisphere_check: bool = True, rest_frames=None, dtype=np.float64) -> np.ndarray:
        """Dual quaternion skinning: (L, n, 3). hemisphere_check=False blends the
        quaternions as given (only to show why the check matters); rest_frames and
        dtype as for lbs."""
        pose = self.pose(rotations, translations)
        rest = self._rest_points(pose, rest_frames)
        return self._host(self.dqs_device(pose, hemisphere_check=hemisphere_check, rest=rest), pose.num_frames, dtype)

    # ------------------------------------------------------------ per face
    def _face_influences(self):
        if self.weights is None:
            raise ValueError("per-face skinning needs the dense weights (this Skinner was built from influences)")
        if self._face is None:
            ids, w = prune_influences(face_weights(self.mesh.faces, self.weights), self.num_influences)
            self._face = (dev.to_warp(ids, wp.int32, device=self.device), dev.to_warp(w, wp.float32, device=self.device))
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
        pose = self.pose(rotations, translations if translations is not None else np.zeros(np.shape(rotations)[:-1] + (3,)))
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
            raise ValueError("per-face skinning needs the skeleton (Skinner(..., skeleton=...)) to anchor the stitching")
        if self.weights is None:
            raise ValueError("per-face skinning needs the dense weights (this Skinner was built from influences)")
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

        return PoissonStitcher(self.stitch_mesh[0], self.anchors, device=self.device, threads=self.threads, engine=self.stitch_engine)

    @cached_property
    def face_stitcher(self):
        """The stitcher per-face skinning solves with: :attr:`stitcher` without
        screening, else one that pulls free vertices toward their DQS positions (its
        own factorization; context-aware deformation keeps :attr:`stitcher`)."""
        if not self.screening:
            return self.stitcher
        from .stitching import PoissonStitcher

        _, _, representatives = self.stitch_mesh
        return PoissonStitcher(self.stitch_mesh[0], self.anchors, device=self.device, threads=self.threads, engine=self.stitch_engine,
                               screening=screening_strengths(self.weights[representatives], self.screening))

    def screening_targets_device(self, pose: BonePose) -> wp.array | None:
        """(L*n',) vec3 DQS positions of :attr:`stitch_mesh`'s n' vertices, where
        screening pulls them; None when :attr:`face_stitcher` does not screen."""
        if not self.face_stitcher.screening:
            return None
        dqs = self.dqs_device(pose)
        welded, _, representatives = self.stitch_mesh
        if welded.num_vertices == self.mesh.num_vertices:
            return dqs
        out = wp.empty(pose.num_frames * welded.num_vertices, dtype=wp.vec3, device=self.device)
        self.launcher.launch(kf.gather_frame_vertices, out.shape[0], [dqs, self._representatives_device, self.mesh.num_vertices], [out])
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
        return (dev.to_warp(self.stitch_mesh[0].vertices[self.anchors], wp.vec3, device=d, name="anchor rest positions"),
                dev.to_warp(self.anchor_set.bones, wp.int32, device=d), dev.to_warp(self.anchors, wp.int32, device=d))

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
            self.launcher.launch(kf.place_corrected_anchors, fixed.shape[0], [*frames, vertex_ids, displacements, pose_weights, K], [fixed])
        return fixed

    def stitch_device(self, pose: BonePose, face_transforms: wp.array, fixed: wp.array, targets=None) -> wp.array:
        """Stitch per-face transforms (L*m,) with the anchors at ``fixed`` (L*c,) vec3,
        both device arrays, into positions (L*n,) vec3 on this Skinner's mesh (the
        welded surface's solution copied to every split vertex). With the SuperLU
        engine the solve runs on the host and the result is uploaded. ``targets``
        (:meth:`screening_targets_device`) selects :attr:`face_stitcher`'s screened
        solve; without them :attr:`stitcher` solves (context-aware deformation)."""
        st, L = (self.stitcher if targets is None else self.face_stitcher), pose.num_frames
        if st.solves_on_device:
            stitched = st.solve_device(st.right_hand_side(face_transforms, L, targets), fixed)
        else:
            c = st.constrained.size
            stitched = dev.to_warp(st.stitch(face_transforms, fixed.numpy().reshape(L, c, 3), targets).reshape(-1, 3), wp.vec3,
                                   device=self.device)
        welded_count = self.stitch_mesh[0].num_vertices
        if welded_count == self.mesh.num_vertices:
            return stitched
        out = wp.empty(L * self.mesh.num_vertices, dtype=wp.vec3, device=self.device)
        self.launcher.launch(kf.gather_frame_vertices, out.shape[0], [stitched, self._vertex_map_device, welded_count], [out])
        return out

    @cached_property
    def _vertex_map_device(self) -> wp.array:
        return dev.to_warp(self.stitch_mesh[1], wp.int32, device=self.device)

    def faces_device(self, rotations, translations=None) -> wp.array:
        """Per-face rotation blending, then Poisson stitching (screened toward DQS, see
        ``screening``), into (L*n,) vec3 on the device: face rotations, anchors, DQS
        targets, right-hand side, solve (engines cholespy and dense) and the copy to split
        vertices all stay there."""
        pose = self.pose(rotations, translations)
        targets = self.screening_targets_device(pose)
        return self.stitch_device(pose, self.face_transforms_device(pose), self.anchor_positions_device(pose), targets)

    def faces_replay(self, pose: BonePose):
        """:meth:`faces_device` for ``pose`` as a :class:`warpskin.replay.FrameReplay`:
        change the frame with ``pose.update(rotations, translations)``, then
        ``replay.launch()`` returns (L*n,) vec3 positions (``replay.output``). On CUDA
        with the dense stitch engine the chain is one CUDA graph; otherwise each
        launch runs faces_device again."""
        from .replay import FrameReplay

        if not isinstance(pose, BonePose):
            raise ValueError("faces_replay needs a BonePose (Skinner.pose(R, t)), whose update() changes the frame in place")
        return FrameReplay(lambda: self.faces_device(pose), device=self.device, record=self.face_stitcher.graph_capturable)

    def faces(self, rotations, translations=None, *, dtype=np.float64) -> np.ndarray:
        """Per-face rotation blending, then Poisson stitching: (L, n, 3); dtype as for lbs."""
        pose = self.pose(rotations, translations)
        if self.face_stitcher.solves_on_device:
            return self._host(self.faces_device(pose), pose.num_frames, dtype)
        targets = self.screening_targets_device(pose)
        stitched = self.face_stitcher.stitch(self.face_transforms_device(pose), self.anchor_positions(pose), targets)
        vertex_map = self.stitch_mesh[1]
        stitched = stitched if stitched.shape[1] == self.mesh.num_vertices else stitched[:, vertex_map]
        return stitched.astype(_output_dtype(dtype), copy=False)


def _output_dtype(dtype) -> np.dtype:
    """float32 or float64, else ValueError."""
    d = np.dtype(dtype)
    if d not in (np.float32, np.float64):
        raise ValueError(f"dtype must be float32 or float64, found {d}")
    return d


#: Weight rows whose sum is further than this from 1 get a warning (they are renormalized).
ROW_SUM_TOLERANCE = 1e-4


def _warn_unnormalized(W: np.ndarray) -> None:
    off = np.abs(W.sum(axis=1) - 1.0)
    if off.size and off.max() > ROW_SUM_TOLERANCE:
        warnings.warn(f"weights: {int((off > ROW_SUM_TOLERANCE).sum())} of {off.size} rows do not sum to 1 (up to {off.max():.3g} off, "
                      f"row {int(off.argmax())}); each vertex's kept influences are renormalized", stacklevel=3)


def _bone_ids(ids, num_bones: int) -> np.ndarray:
    """(n, k) int32 bone ids, checked before the cast: integers in 0..K-1 (no truncation, no wrap-around)."""
    a = np.asarray(ids)
    if a.dtype.kind == "f":
        if not np.all(np.isfinite(a)) or np.any(a != np.round(a)):
            bad = np.argwhere(~np.isfinite(a) | (a != np.round(a)))[0]
            raise ValueError(f"influences: bone id at {tuple(int(i) for i in bad)} is {float(a[tuple(bad)])!r}, expected an integer")
    elif a.dtype.kind not in "iu":
        raise ValueError(f"influences: bone ids must be integers, found dtype {a.dtype}")
    if a.size and (a.min() < 0 or a.max() >= num_bones):
        bad = np.argwhere((a < 0) | (a >= num_bones))[0]
        raise ValueError(f"influences: bone id at {tuple(int(i) for i in bad)} is {a[tuple(bad)]}, expected 0..{num_bones - 1}")
    return a.astype(np.int32)


def skin_lbs(mesh: Mesh, weights, rotations, translations, *, max_influences: int | None = 4, device=None) -> np.ndarray:
    """One-off LBS: (L, n, 3) (see :class:`Skinner`)."""
    return Skinner(mesh, weights, max_influences=max_influences, device=device).lbs(rotations, translations)


def skin_dqs(mesh: Mesh, weights, rotations, translations, *, max_influences: int | None = 4, device=None) -> np.ndarray:
    """One-off DQS with the hemisphere check: (L, n, 3)."""
    return Skinner(mesh, weights, max_influences=max_influences, device=device).dqs(rotations, translations)


def skin_faces(mesh: Mesh, weights, skeleton, rotations, translations, *, max_influences: int | None = 4, device=None) -> np.ndarray:
    """One-off per-face blending with Poisson stitching: (L, n, 3)."""
    return Skinner(mesh, weights, skeleton=skeleton, max_influences=max_influences, device=device).faces(rotations, translations)
