"""The bone transforms of L frames on a device: :class:`BonePose`, in every form the
skinning kernels read (quaternions, 3x3 matrices and translations, dual quaternions,
and for bones that scale the scale parts DQS blends linearly), with host copies made
when asked for.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from warpskin.kernels import bone_transforms as kb
from warpskin.kernels import packed as kp

from . import device as dev
from .rig import SkinningTransforms

#: Largest |S - I| (S the scale/shear part of a bone's matrix) still treated as rigid.
RIGID_TOLERANCE = 1e-5


def _checked_rigid_transforms(rotations, translations):
    """(L, K, 4) unit quaternions and (L, K, 3) translations, float64, from (L, K, .) or
    one frame's (K, .); ValueError for other shapes, NaN/inf, or a zero quaternion."""
    q = np.asarray(rotations, dtype=np.float64)
    t = np.asarray(translations, dtype=np.float64)
    if q.ndim == 2:
        q, t = q[None], t[None]
    if q.ndim != 3 or q.shape[2] != 4 or t.shape != q.shape[:2] + (3,):
        raise ValueError(
            f"bone transforms: expected rotations (L, K, 4) and translations (L, K, 3), found {q.shape} and {t.shape}"
        )
    norm = np.linalg.norm(q, axis=-1)
    if not np.all(np.isfinite(q)) or not np.all(np.isfinite(t)):
        raise ValueError("bone transforms contain NaN or infinite values")
    if np.any(norm < 1e-12):
        raise ValueError(f"bone rotation {tuple(int(i) for i in np.argwhere(norm < 1e-12)[0])} has zero length")
    return q / norm[..., None], t


class NonFiniteError(ValueError):
    """A NaN or infinite bone transform: ``frame`` and ``bone`` say where (the first)."""

    def __init__(self, message: str, frame: int, bone: int):
        super().__init__(message)
        self.frame, self.bone = frame, bone


class BonePose:
    """Per-frame bone transforms on a device, in every form the kernels use.

    quats (L, K) wp.quat, matrices (L, K) wp.mat33, translations (L, K) wp.vec3,
    dual_real / dual_dual (L, K) wp.quat, and as LBS reads them, ``lbs_rows`` (L, 3K)
    and (rigid poses) ``rigid_rows`` (L, 2K) wp.vec4 (kernels/packed.py), each packed on
    the device when first asked for; host copies ``host_rotations`` (L, K, 4),
    ``host_linear`` (L, K, 3, 3) and ``host_translations`` (L, K, 3) float64.
    Bones that scale (:meth:`from_matrices`) also carry ``scale_linear`` (L, K)
    wp.mat33 and ``scale_offset`` (L, K) wp.vec3, and ``scaled`` is True; then
    quats and the dual quaternions are the rigid parts.
    """

    def __init__(self, rotations, translations, *, device):
        q, t = _checked_rigid_transforms(rotations, translations)
        self._host_rotations = q
        self._host_translations = t
        self._host_linear = None
        self._linear_from_rotations = (
            True  # the host rotations are exact (float64); the device matrices are their float32 images
        )
        self.num_frames, self.num_bones = q.shape[:2]
        self._split_inputs = None  # only from_matrices defers a split
        self._scaled, self._scale_linear, self._scale_offset = False, None, None
        L, K = q.shape[:2]
        self._quats = dev.to_warp(self._host_rotations, wp.quat, device=device).reshape((L, K))
        self.translations = dev.to_warp(t, wp.vec3, device=device).reshape((L, K))
        self.matrices = wp.empty((L, K), dtype=wp.mat33, device=device)
        self._dual_real = wp.empty((L, K), dtype=wp.quat, device=device)
        self._dual_dual = wp.empty((L, K), dtype=wp.quat, device=device)
        self._lbs_rows = self._rigid_rows = None
        self._convert()

    def _convert(self) -> None:
        """matrices and dual quaternions from quats and translations, on the device."""
        if self.num_frames * self.num_bones:
            wp.launch(
                kb.convert_bone_transforms,
                dim=self.num_frames * self.num_bones,
                inputs=[self.quats.flatten(), self.translations.flatten()],
                outputs=[self.matrices.flatten(), self.dual_real.flatten(), self.dual_dual.flatten()],
                device=self.quats.device,
            )

    def update(self, rotations, translations) -> None:
        """Overwrite this pose in place with new transforms of the same shape, (L, K, 4)
        and (L, K, 3) (the device arrays keep their addresses, so work recorded on them,
        a :class:`warpskin.replay.FrameReplay`, reads the new frame). Rigid poses only."""
        if not self._linear_from_rotations or self.scaled:
            raise ValueError(
                "BonePose.update: this pose was built from matrices; build a new one (BonePose.from_matrices)"
            )
        q, t = _checked_rigid_transforms(rotations, translations)
        if q.shape[:2] != (self.num_frames, self.num_bones):
            raise ValueError(
                f"BonePose.update: expected {self.num_frames} frames x {self.num_bones} bones, found "
                f"{q.shape[0]} x {q.shape[1]}"
            )
        self._host_rotations, self._host_translations, self._host_linear = q, t, None
        self.quats.assign(q.astype(np.float32))
        self.translations.assign(t.astype(np.float32))
        self._convert()
        self._pack_rows()  # rows made before keep their addresses and take the new frame

    @classmethod
    def from_matrices(
        cls,
        transforms,
        pivots,
        *,
        device,
        rigid_tolerance: float = RIGID_TOLERANCE,
        check_finite: bool = True,
        scaled: bool | None = None,
    ) -> BonePose:
        """Bone transforms from 3x4 affine skinning matrices (glTF joints may scale).

        transforms : a :class:`warpskin.rig.SkinningTransforms` (device arrays, used
            as they are) or (L, K, 3, 4) float64 host matrices
        pivots : (K, 3) float64 each bone's joint in bind space (or (K,) wp.vec3 on
            ``device``, as Rig.device_arrays keeps them); a bone's scale and
            shear act about it when DQS splits A = Q S (kernels/skinning.py)
        ``scaled`` is False when every S is the identity within ``rigid_tolerance``;
        then DQS is plain DQS of the rigid parts.
        check_finite : raise :class:`NonFiniteError` now for a NaN or infinite matrix
            (a download of the matrices on a GPU); False leaves it to the caller, who
            checks the results and asks :meth:`non_finite_bone` where they are not finite
        scaled : whether some bone scales, when the caller knows it already (an earlier
            pose of a clip whose scales cannot change, warpskin.playback); None decides
            it from the split's scale parts (a download on a GPU)
        """
        device = dev.get_device(device)
        if isinstance(transforms, SkinningTransforms):
            linear, offsets = transforms.linear, transforms.offsets
        else:
            M = np.asarray(transforms, dtype=np.float64)
            if M.ndim != 4 or M.shape[2:] != (3, 4):
                raise ValueError(f"bone matrices: expected (L, K, 3, 4), found {M.shape}")
            linear = dev.to_warp(M[..., :3], wp.mat33, device=device, name="bone matrices").reshape(M.shape[:2])
            offsets = dev.to_warp(M[..., 3], wp.vec3, device=device, name="bone matrices").reshape(M.shape[:2])
        L, K = linear.shape
        if isinstance(pivots, wp.array):  # already on the device (Rig.device_arrays)
            if pivots.shape != (K,) or pivots.dtype != wp.vec3:
                raise ValueError(f"pivots: expected ({K},) wp.vec3 for {K} bones, found {pivots.shape} {pivots.dtype}")
            pivots_device = pivots
        else:
            h = np.asarray(pivots, dtype=np.float64)
            if h.shape != (K, 3):
                raise ValueError(f"pivots: expected ({K}, 3) for {K} bones, found {h.shape}")
            pivots_device = dev.to_warp(h, wp.vec3, device=device, name="pivots")
        pose = cls.__new__(cls)
        pose.num_frames, pose.num_bones = L, K
        pose.matrices, pose.translations = linear, offsets
        # the host copies are made when asked for (host_linear, ...); the checks read
        # the float32 arrays as they are (views on the CPU)
        pose._host_linear = pose._host_rotations = pose._host_translations = None
        pose._linear_from_rotations = False  # the matrices may scale: only they hold the linear part
        # LBS reads the matrices alone: the rigid and scale parts are split when first asked for
        pose._split_inputs = (pivots_device, float(rigid_tolerance), device)
        pose._quats = pose._dual_real = pose._dual_dual = pose._scale_linear = pose._scale_offset = None
        pose._lbs_rows = pose._rigid_rows = None
        pose._scaled = None if scaled is None else bool(scaled)
        if check_finite:
            bad = pose.non_finite_bone()
            if bad is not None:
                frame, bone = bad
                raise NonFiniteError(f"bone matrices: bone {bone} of frame {frame} is NaN or infinite", frame, bone)
        return pose

    @property
    def exactly_rigid(self) -> bool:
        """True for a pose built from rotations and translations: its bones are rigid by
        construction, so LBS may read them as quaternions (:attr:`rigid_rows`). A pose
        from matrices says False, rigid or not: its matrices are what LBS reads."""
        return self._linear_from_rotations

    @property
    def lbs_rows(self) -> wp.array:
        """(L, 3K) wp.vec4 each bone's [M | t] as 3 rows (kernels/packed.pack_lbs_rows)."""
        if self._lbs_rows is None:
            self._lbs_rows = wp.empty((self.num_frames, 3 * self.num_bones), dtype=wp.vec4, device=self.matrices.device)
            self._pack_rows(rigid=False)
        return self._lbs_rows

    @property
    def rigid_rows(self) -> wp.array:
        """(L, 2K) wp.vec4 each bone's quaternion and (t, 0) (kernels/packed.pack_rigid_rows);
        only for an :attr:`exactly_rigid` pose."""
        if not self.exactly_rigid:
            raise ValueError("BonePose.rigid_rows: this pose was built from matrices; LBS reads its lbs_rows")
        if self._rigid_rows is None:
            self._rigid_rows = wp.empty((self.num_frames, 2 * self.num_bones), dtype=wp.vec4, device=self.quats.device)
            self._pack_rows(affine=False)
        return self._rigid_rows

    def _pack_rows(self, affine: bool = True, rigid: bool = True) -> None:
        """Refill the rows made so far (those asked for) from the matrices / quaternions
        and translations."""
        shape = (self.num_frames, self.num_bones)
        if not self.num_frames * self.num_bones:
            return
        device = self.matrices.device
        if affine and self._lbs_rows is not None:
            wp.launch(kp.pack_lbs_rows, shape, [self.matrices, self.translations], [self._lbs_rows], device=device)
        if rigid and self._rigid_rows is not None:
            wp.launch(kp.pack_rigid_rows, shape, [self.quats, self.translations], [self._rigid_rows], device=device)

    def non_finite_bone(self) -> tuple[int, int] | None:
        """(frame, bone) of the first NaN or infinite bone transform, or None (reads the
        device matrices: a download on a GPU)."""
        bad = ~(
            np.isfinite(self.matrices.numpy()).all(axis=(-2, -1)) & np.isfinite(self.translations.numpy()).all(axis=-1)
        )
        if not bad.any():
            return None
        frame, bone = (int(i) for i in np.argwhere(bad)[0])
        return frame, bone

    @property
    def known_scaled(self) -> bool | None:
        """:attr:`scaled` when it is decided already (given, or split), else None: asks nothing
        of the device."""
        return self._scaled

    def _split(self) -> None:
        """The rigid parts (quats, dual quaternions) and the scale parts of a pose built
        from matrices: one polar decomposition a (frame, bone), chunked over CPU threads."""
        if self._split_inputs is None:
            return
        pivots, rigid_tolerance, device = self._split_inputs
        L, K = self.num_frames, self.num_bones
        self._quats = wp.empty((L, K), dtype=wp.quat, device=device)
        self._dual_real = wp.empty((L, K), dtype=wp.quat, device=device)
        self._dual_dual = wp.empty((L, K), dtype=wp.quat, device=device)
        scale_linear = wp.empty((L, K), dtype=wp.mat33, device=device)
        scale_offset = wp.empty((L, K), dtype=wp.vec3, device=device)
        dev.launch(
            kb.split_bone_transforms,
            L * K,
            [self.matrices.flatten(), self.translations.flatten(), pivots],
            [
                self._quats.flatten(),
                self._dual_real.flatten(),
                self._dual_dual.flatten(),
                scale_linear.flatten(),
                scale_offset.flatten(),
            ],
            device=device,
        )
        if self._scaled is None:  # not given: decided from the scale parts
            S = scale_linear.numpy()
            self._scaled = bool(S.size) and float(np.abs(S - np.eye(3, dtype=np.float32)).max()) > rigid_tolerance
        self._scale_linear, self._scale_offset = (scale_linear, scale_offset) if self._scaled else (None, None)
        self._split_inputs = None

    @property
    def quats(self) -> wp.array:
        """(L, K) wp.quat each bone's rotation (the rigid part, for bones that scale)."""
        self._split()
        return self._quats

    @property
    def dual_real(self) -> wp.array:
        """(L, K) wp.quat the real parts of the bones' unit dual quaternions."""
        self._split()
        return self._dual_real

    @property
    def dual_dual(self) -> wp.array:
        """(L, K) wp.quat the dual parts of the bones' unit dual quaternions."""
        self._split()
        return self._dual_dual

    @property
    def scaled(self) -> bool:
        """Whether some bone's scale/shear part differs from the identity (RIGID_TOLERANCE)."""
        self._split()
        return self._scaled

    @property
    def scale_linear(self) -> wp.array | None:
        """(L, K) wp.mat33 the bones' scale/shear parts S (None for a rigid pose)."""
        self._split()
        return self._scale_linear

    @property
    def scale_offset(self) -> wp.array | None:
        """(L, K) wp.vec3 the translations the scale parts add about the pivots (None for a rigid pose)."""
        self._split()
        return self._scale_offset

    @property
    def host_linear(self) -> np.ndarray:
        """(L, K, 3, 3) float64 linear part of each bone transform: from the host
        rotations of a pose built from quaternions, else the device matrices."""
        if self._host_linear is None:
            from .rotations import quaternion_to_matrix

            if self._linear_from_rotations:
                self._host_linear = quaternion_to_matrix(self.host_rotations)
            else:
                self._host_linear = self.matrices.numpy().astype(np.float64)
        return self._host_linear

    @property
    def host_rotations(self) -> np.ndarray:
        """(L, K, 4) float64 unit xyzw (the rigid parts, for bones that scale)."""
        if self._host_rotations is None:
            self._host_rotations = self.quats.numpy().astype(np.float64)
        return self._host_rotations

    @property
    def host_translations(self) -> np.ndarray:
        """(L, K, 3) float64 translation of each bone transform."""
        if self._host_translations is None:
            self._host_translations = self.translations.numpy().astype(np.float64)
        return self._host_translations
