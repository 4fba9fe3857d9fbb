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

from warpskin.kernels import skinning as ks

from . import device as dev
from .face_blending import FaceBlender, output_dtype
from .kernel_choice import FRAMES_PER_THREAD, KernelChoice, skinning_kernel
from .mesh import Mesh, vertex_normals
from .pose import BonePose
from .stitching import ANCHORINGS, DEFAULT_ANCHORING, DEFAULT_SCREENING
from .weights import prune_influences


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

    def __init__(
        self,
        mesh: Mesh,
        weights,
        *,
        skeleton=None,
        max_influences: int | None = 4,
        device=None,
        threads=None,
        influences=None,
        anchoring: str = DEFAULT_ANCHORING,
        stitch_engine: str = "auto",
        screening: float = DEFAULT_SCREENING,
    ):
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
            self._setup(
                mesh,
                None,
                skeleton,
                int(num_bones),
                device,
                threads,
                _bone_ids(ids, int(num_bones)),
                np.asarray(w, np.float32),
            )
            return
        W = np.asarray(weights, dtype=np.float64)
        if W.ndim != 2 or W.shape[0] != mesh.num_vertices:
            raise ValueError(
                f"weights: expected ({mesh.num_vertices}, K) for a {mesh.num_vertices}-vertex mesh, found {W.shape}"
            )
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
            raise ValueError(
                f"influences: expected ids and weights ({mesh.num_vertices}, k), found {ids.shape} and {w.shape}"
            )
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

    def _min_items(self, frames_per_item: int = 1) -> int:
        """The smallest CPU launch worth splitting over threads, counted in this kernel's
        items: an item that skins T frames, or more than 4 influences, is that much work."""
        return max(1, dev.CPU_CHUNK_MIN_ITEMS // (frames_per_item * max(1, self.num_influences // 4)))

    def _frames(self, pose: BonePose, n: int):
        return dev.empty_vec3(pose.num_frames * n, device=self.device)

    def host_frames(self, array: wp.array, L: int, dtype=np.float64) -> np.ndarray:
        """(L, n, 3) host copy of (L*n,) vec3 frames; float32 is the kernels' own precision
        (no conversion pass), float64 the default."""
        host = array.numpy().reshape(L, self.mesh.num_vertices, 3)
        return host if np.dtype(dtype) == np.float32 else host.astype(output_dtype(dtype))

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
        replaces the mesh's rest points with one rest shape per frame. The kernel is
        the table's (warpskin.kernel_choice)."""
        return self._skin(self.kernel_for("lbs", pose), pose, out, rest)

    def kernel_for(self, method: str, pose: BonePose) -> KernelChoice:
        """The kernel table's entry (warpskin.kernel_choice) that skins ``pose`` with
        ``method`` ("lbs" or "dqs") on this Skinner's mesh and device."""
        return skinning_kernel(
            method,
            pose.num_frames,
            self.num_influences,
            not self.device.is_cpu,
            method == "dqs" and pose.scaled,  # only DQS asks: a pose from matrices splits them to say
            rigid=pose.exactly_rigid,
        )

    def _skin(self, choice: KernelChoice, pose: BonePose, out, rest, hemisphere_check: bool = True) -> wp.array:
        """Launch ``choice`` on ``pose`` into ``out`` (a new (L*n,) vec3 array if None)."""
        n, L = self.mesh.num_vertices, pose.num_frames
        out = self._frames(pose, n) if out is None else out
        rest = self._rest if rest is None else rest
        check = int(bool(hemisphere_check))
        if choice.bones == "rows":
            bones = [pose.lbs_rows]
        elif choice.bones == "rigid rows":
            bones = [pose.rigid_rows]
        elif choice.bones == "duals":
            bones = [pose.dual_real, pose.dual_dual, check]
        else:
            bones = [pose.scale_linear, pose.scale_offset, pose.dual_real, pose.dual_dual, check]
        T = max(choice.frames_per_thread, 1)  # every variant takes it; one thread per (frame, vertex) reads 1
        self.launcher.launch(
            choice.kernel, -(-L // T) * n, [rest, self._ids, self._w, *bones, T], [out], min_items=self._min_items(T)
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
            return self.host_frames(self.lbs_device(pose, rest=rest), pose.num_frames, dtype)
        if self._normals is None:
            self._normals = dev.to_warp(
                vertex_normals(self.mesh.vertices, self.mesh.faces), wp.vec3, device=self.device
            )
        n = self.mesh.num_vertices
        pos, nrm = self._frames(pose, n), self._frames(pose, n)
        T = FRAMES_PER_THREAD if pose.num_frames > 1 else 1
        self.launcher.launch(
            ks.LBS_NORMALS_KERNELS[pose.num_frames > 1],
            -(-pose.num_frames // T) * n,
            [rest, self._normals, self._ids, self._w, pose.lbs_rows, T],
            [pos, nrm],
            min_items=self._min_items(T),
        )
        return self.host_frames(pos, pose.num_frames, dtype), self.host_frames(nrm, pose.num_frames, dtype)

    # ------------------------------------------------------------ DQS
    def dqs_device(self, pose: BonePose, out=None, *, hemisphere_check: bool = True, rest=None) -> wp.array:
        """DQS into a (L*n,) vec3 device array (no host copy); ``rest`` as for lbs_device.
        Bones that scale (pose.scaled) blend their scale parts linearly first. The kernel
        is the table's (warpskin.kernel_choice)."""
        return self._skin(self.kernel_for("dqs", pose), pose, out, rest, hemisphere_check)

    def dqs(
        self, rotations, translations=None, *, hemisphere_check: bool = True, rest_frames=None, dtype=np.float64
    ) -> np.ndarray:
        """Dual quaternion skinning: (L, n, 3). hemisphere_check=False blends the
        quaternions as given (only to show why the check matters); rest_frames and
        dtype as for lbs."""
        pose = self.pose(rotations, translations)
        rest = self._rest_points(pose, rest_frames)
        return self.host_frames(
            self.dqs_device(pose, hemisphere_check=hemisphere_check, rest=rest), pose.num_frames, dtype
        )

    # ------------------------------------------------------------ per face
    @cached_property
    def face_blender(self):
        """This Skinner's :class:`warpskin.face_blending.FaceBlender` (welded surface,
        anchors, stitchers; built on first use)."""
        return FaceBlender(self)

    def face_rotations(self, rotations, translations=None) -> np.ndarray:
        """(L, m, 4) unit xyzw: the top eigenvector of sum_k h_k(f) q_k q_k^T per face."""
        return self.face_blender.face_rotations(rotations, translations)

    def faces_device(self, rotations, translations=None) -> wp.array:
        """Per-face rotation blending, then Poisson stitching, into (L*n,) vec3 on the
        device (:meth:`warpskin.face_blending.FaceBlender.faces_device`)."""
        return self.face_blender.faces_device(rotations, translations)

    def faces_replay(self, pose: BonePose):
        """:meth:`faces_device` for ``pose`` as a :class:`warpskin.replay.FrameReplay`
        (:meth:`warpskin.face_blending.FaceBlender.faces_replay`)."""
        return self.face_blender.faces_replay(pose)

    def faces(self, rotations, translations=None, *, dtype=np.float64) -> np.ndarray:
        """Per-face rotation blending, then Poisson stitching: (L, n, 3); dtype as for lbs."""
        return self.face_blender.faces(rotations, translations, dtype=dtype)


#: Weight rows whose sum is further than this from 1 get a warning (they are renormalized).
ROW_SUM_TOLERANCE = 1e-4


def _warn_unnormalized(W: np.ndarray) -> None:
    off = np.abs(W.sum(axis=1) - 1.0)
    if off.size and off.max() > ROW_SUM_TOLERANCE:
        warnings.warn(
            f"weights: {int((off > ROW_SUM_TOLERANCE).sum())} of {off.size} rows do not sum to 1 (up to "
            f"{off.max():.3g} off, "
            f"row {int(off.argmax())}); each vertex's kept influences are renormalized",
            stacklevel=3,
        )


def _bone_ids(ids, num_bones: int) -> np.ndarray:
    """(n, k) int32 bone ids, checked before the cast: integers in 0..K-1 (no truncation, no wrap-around)."""
    a = np.asarray(ids)
    if a.dtype.kind == "f":
        if not np.all(np.isfinite(a)) or np.any(a != np.round(a)):
            bad = np.argwhere(~np.isfinite(a) | (a != np.round(a)))[0]
            raise ValueError(
                f"influences: bone id at {tuple(int(i) for i in bad)} is {float(a[tuple(bad)])!r}, expected an integer"
            )
    elif a.dtype.kind not in "iu":
        raise ValueError(f"influences: bone ids must be integers, found dtype {a.dtype}")
    if a.size and (a.min() < 0 or a.max() >= num_bones):
        bad = np.argwhere((a < 0) | (a >= num_bones))[0]
        raise ValueError(
            f"influences: bone id at {tuple(int(i) for i in bad)} is {a[tuple(bad)]}, expected 0..{num_bones - 1}"
        )
    return a.astype(np.int32)


def skin_lbs(
    mesh: Mesh, weights, rotations, translations, *, max_influences: int | None = 4, device=None
) -> np.ndarray:
    """One-off LBS: (L, n, 3) (see :class:`Skinner`)."""
    return Skinner(mesh, weights, max_influences=max_influences, device=device).lbs(rotations, translations)


def skin_dqs(
    mesh: Mesh, weights, rotations, translations, *, max_influences: int | None = 4, device=None
) -> np.ndarray:
    """One-off DQS with the hemisphere check: (L, n, 3)."""
    return Skinner(mesh, weights, max_influences=max_influences, device=device).dqs(rotations, translations)


def skin_faces(
    mesh: Mesh, weights, skeleton, rotations, translations, *, max_influences: int | None = 4, device=None
) -> np.ndarray:
    """One-off per-face blending with Poisson stitching: (L, n, 3)."""
    return Skinner(mesh, weights, skeleton=skeleton, max_influences=max_influences, device=device).faces(
        rotations, translations
    )
