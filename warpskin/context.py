"""Context-aware deformation from example poses (Weber, Sorkine, Lipman,
Gotsman 2007; docs/math.md, section 7), per vertex and per face.

Examples S_j (meshes with the rest triangulation) come with their poses P_j
(relative bone rotations, like one frame of an animation). They sit where the
rest mesh sits: their poses are posed without root motion.

- :func:`warpskin.pose_space.pose_distance` and :class:`~warpskin.pose_space.PoseSpaceWeights` give a_j(P): radial basis
  functions of the distance between poses, interpolating a_j(P_i) = [i = j],
  then normalized to sum to 1.
- :class:`ContextDeformer` unposes the examples once (per vertex: through the
  inverse LBS transform; per face: through the inverse per-face rotation and a
  Poisson stitch, then deformation gradients and their polar factors) and
  deforms batches of frames with Warp kernels.
"""

from __future__ import annotations

from functools import cached_property
from typing import NamedTuple

import numpy as np
import warp as wp
from scipy.spatial.transform import Rotation

from warpskin.kernels import context as kc

from . import device as dev
from .character import Example
from .kernel_choice import FRAMES_PER_THREAD
from .kinematics import forward_kinematics
from .mesh import Mesh
from .operators import double_areas
from .pose_space import PoseSpaceWeights
from .rotations import quaternion_to_matrix, validate_quaternions
from .skinning import Skinner

# |det| of a blended LBS matrix below this makes the unposing ill-posed
SINGULAR_DETERMINANT = 1e-6


def deformation_gradients(rest_vertices, vertices, faces) -> np.ndarray:
    """Per-face 3x3 linear maps taking the rest triangles to the given ones.

    rest_vertices (n, 3), vertices (..., n, 3), faces (m, 3) -> (..., m, 3, 3).
    Each maps the rest edges e1, e2 and unit normal to the deformed edges and
    unit normal (so it has no stretch across the surface). Degenerate rest
    triangles (zero area, as warpskin.operators judges it) get the identity.
    """
    F = np.asarray(faces)

    def frames(V):
        e1 = V[..., F[:, 1], :] - V[..., F[:, 0], :]
        e2 = V[..., F[:, 2], :] - V[..., F[:, 0], :]
        normal = np.cross(e1, e2)
        length = np.linalg.norm(normal, axis=-1, keepdims=True)
        return np.stack([e1, e2, normal / np.where(length > 0, length, 1.0)], axis=-1), length[..., 0]

    V0 = np.asarray(rest_vertices, dtype=np.float64)
    rest, _ = frames(V0)
    _, good = double_areas(V0, F)  # degenerate exactly where the stitching's operators say so
    inverse = np.tile(np.eye(3), (F.shape[0], 1, 1))
    inverse[good] = np.linalg.inv(rest[good])
    deformed, _ = frames(np.asarray(vertices, dtype=np.float64))
    out = deformed @ inverse
    out[..., ~good, :, :] = np.eye(3)
    return out


def polar_decomposition(matrices):
    """T = Q S with Q a rotation (det +1) and S symmetric, for (..., 3, 3) T.

    From the SVD T = U Sigma V^T: Q = U D V^T and S = V D Sigma V^T with
    D = diag(1, 1, det(U V^T)), so a reflection (a flipped triangle) stays in S.
    """
    T = np.asarray(matrices, dtype=np.float64)
    U, sigma, Vt = np.linalg.svd(T)
    d = np.sign(np.linalg.det(U @ Vt))
    d = np.where(d == 0, 1.0, d)
    D = np.ones(T.shape[:-2] + (3,))
    D[..., 2] = d
    Q = (U * D[..., None, :]) @ Vt
    S = np.swapaxes(Vt, -1, -2) @ ((D * sigma)[..., :, None] * Vt)
    return Q, S


class ExampleFaces(NamedTuple):
    """Per-face data of J examples over m faces: ``unposed`` (J, n, 3) stitched unposed
    examples; ``gradients`` T_jf, ``rotations`` Q_jf and ``stretches`` S_jf (J, m, 3, 3)
    with T = Q S; and on the device ``gradients_device``, ``rotvec_device`` (log of Q)
    and ``stretches_device``."""

    unposed: np.ndarray
    gradients: np.ndarray
    rotations: np.ndarray
    stretches: np.ndarray
    gradients_device: wp.array
    rotvec_device: wp.array
    stretches_device: wp.array


class ContextDeformer:
    """Context-aware deformation of one mesh from example poses.

    mesh : Mesh (n vertices, m faces)
    weights : (n, K) skinning weights
    skeleton : Skeleton (K bones)
    examples : list of :class:`warpskin.Example` (J of them; may be empty)
    max_influences : top-k influences for the blended transforms (None: all K)
    kernel, scale : of the pose-space weights (see :class:`PoseSpaceWeights`)
    include_rest : also use the rest pose as an example with no correction, so
        that corrections fade out towards the rest pose
    device, threads, stitch_engine : as for :class:`warpskin.Skinner`

    Attributes: ``displacements`` (J, n, 3) float64, the unposed per-vertex
    corrections d_j (``displacements_device``: the same, (J, n) wp.vec3, as the
    kernels read them); ``unposed_examples`` (J, n, 3), the per-face unposed
    examples Sbar_j (built on first per-face use).
    """

    def __init__(
        self,
        mesh: Mesh,
        weights,
        skeleton,
        examples,
        *,
        max_influences: int | None = 4,
        kernel: str = "inverse_multiquadric",
        scale: float | None = None,
        include_rest: bool = False,
        device=None,
        threads=None,
        stitch_engine: str = "auto",
    ):
        self.skinner = Skinner(
            mesh,
            weights,
            skeleton=skeleton,
            max_influences=max_influences,
            device=device,
            threads=threads,
            stitch_engine=stitch_engine,
        )
        self.mesh, self.skeleton, self.device = mesh, skeleton, self.skinner.device
        K = skeleton.num_bones
        examples = [self._checked(e, j) for j, e in enumerate(examples)]
        if include_rest and examples:
            identity = np.tile([0.0, 0.0, 0.0, 1.0], (K, 1))
            examples = [Example(mesh, identity, name="rest")] + examples
        self.examples = examples
        J = len(examples)
        self.pose_weights = (
            PoseSpaceWeights(
                [e.rotations for e in examples], kernel=kernel, scale=scale, names=[e.name for e in examples]
            )
            if J
            else None
        )
        if not J:
            self.displacements = np.zeros((0, mesh.num_vertices, 3))
            return
        R, t = forward_kinematics(skeleton, np.stack([e.rotations for e in examples]), device=self.device)
        self._example_pose = self.skinner.pose(R, t)
        self.displacements = self._unpose_vertices()
        self.displacements_device = dev.to_warp(self.displacements, wp.vec3, device=self.device, name="displacements")

    def _checked(self, example, j):
        name = getattr(example, "name", f"example {j}")
        n, K = self.mesh.num_vertices, self.skeleton.num_bones
        V = np.asarray(example.mesh.vertices, dtype=np.float64)
        if V.shape != (n, 3) or not np.array_equal(example.mesh.faces, self.mesh.faces):
            raise ValueError(
                f"{name}: an example must share the rest mesh's {n} vertices and {self.mesh.num_faces} faces, "
                f"found {V.shape[0]} vertices and {example.mesh.num_faces} faces"
            )
        if not np.all(np.isfinite(V)):
            raise ValueError(f"{name}: vertices contain NaN or infinite values")
        q = np.asarray(example.rotations, dtype=np.float64)
        if q.shape != (K, 4):
            raise ValueError(f"{name}: expected a pose of ({K}, 4) rotations, found {q.shape}")
        return Example(example.mesh, validate_quaternions(q, name=f"{name} pose"), name=name)

    @property
    def num_examples(self) -> int:
        return len(self.examples)

    # ------------------------------------------------------------ per vertex
    def _unpose_vertices(self) -> np.ndarray:
        """d_ji = T(P_j, w(i))^-1 v_ji - v0_i in a kernel; (J, n, 3) float64."""
        sk, pose = self.skinner, self._example_pose
        J, n = self.num_examples, self.mesh.num_vertices
        points = dev.to_warp(
            np.stack([e.mesh.vertices for e in self.examples]), wp.vec3, device=self.device, name="example vertices"
        )
        disp = wp.empty((J, n), dtype=wp.vec3, device=self.device)
        det = wp.empty((J, n), dtype=wp.float32, device=self.device)
        rest, ids, w = sk.device_arrays()
        sk.launcher.launch(
            kc.unpose_vertices, J * n, [rest, points, ids, w, pose.matrices, pose.translations], [disp, det]
        )
        det = det.numpy()
        bad = np.argwhere(np.abs(det) < SINGULAR_DETERMINANT)
        if bad.size:
            j, i = bad[0]
            raise ValueError(
                f"{self.examples[j].name}: the blended LBS transform is singular at "
                f"{int((np.abs(det[j]) < SINGULAR_DETERMINANT).sum())} "
                f"vertices (first: vertex {i}, det {det[j, i]:.3g}); the example cannot be unposed there"
            )
        return disp.numpy().astype(np.float64)

    def weights_for(self, rotations) -> np.ndarray:
        """Pose-space weights (L, J) of poses (L, K, 4) relative rotations."""
        if self.pose_weights is None:
            return np.zeros((np.shape(rotations)[0] if np.ndim(rotations) == 3 else 1, 0))
        return self.pose_weights(rotations)

    def deform(
        self,
        rotations,
        root_positions=None,
        *,
        method: str = "vertex",
        face_blend: str = "polar",
        root_motion: str = "auto",
    ) -> np.ndarray:
        """Deform frames: (L, n, 3) float64.

        rotations : (L, K, 4) or (K, 4) relative bone rotations (an animation's
            frames); root_positions, root_motion : as for forward_kinematics.
        method : "vertex" (Eq. 7) or "face" (per-face rotations, blended example
            gradients, Poisson stitching).
        face_blend : "polar" (Eq. 10, rotations blended in log space) or
            "linear" (Eq. 9); only for method="face".
        """
        if method not in ("vertex", "face"):
            raise ValueError(f"method must be 'vertex' or 'face', found {method!r}")
        if face_blend not in ("polar", "linear"):
            raise ValueError(f"face_blend must be 'polar' or 'linear', found {face_blend!r}")
        q = np.asarray(rotations, dtype=np.float64)
        q = q[None] if q.ndim == 2 else q
        R, t = forward_kinematics(self.skeleton, q, root_positions, root_motion=root_motion, device=self.device)
        pose = self.skinner.pose(R, t)
        a = self.weights_for(q)
        if method == "vertex":
            return self._deform_vertices(pose, a)
        return self._deform_faces(pose, a, face_blend)

    def _deform_vertices(self, pose, a) -> np.ndarray:
        if not self.num_examples:
            return self.skinner.lbs(pose)
        out = self.vertices_device(pose, dev.to_warp(a, wp.float32, device=self.device, name="pose weights"))
        return out.numpy().astype(np.float64).reshape(pose.num_frames, -1, 3)

    def vertices_device(self, pose, pose_weights: wp.array, out=None) -> wp.array:
        """Eq. 7 into a (L*n,) vec3 device array: pose a BonePose of global
        transforms (L frames), pose_weights (L, J) float32 on the device."""
        sk, n = self.skinner, self.mesh.num_vertices
        out = wp.empty(pose.num_frames * n, dtype=wp.vec3, device=self.device) if out is None else out
        inputs = [*sk.device_arrays(), pose.matrices, pose.translations, self.displacements_device, pose_weights]
        if pose.num_frames > 1:
            T = FRAMES_PER_THREAD  # tiles of frames, as Skinner's batched LBS and DQS
            sk.launcher.launch(kc.deform_vertices_tiled, -(-pose.num_frames // T) * n, [*inputs, T], [out])
        else:
            sk.launcher.launch(kc.deform_vertices, n, inputs, [out])
        return out

    # ------------------------------------------------------------ per face
    @property
    def unposed_examples(self) -> np.ndarray:
        """(J, n, 3) the examples unposed per face and stitched (Sbar_j)."""
        return self.example_faces.unposed

    @cached_property
    def example_faces(self) -> ExampleFaces:
        """The examples' per-face data, built on first use (:meth:`unpose_examples_per_face`)."""
        return self.unpose_examples_per_face()

    def unpose_examples_per_face(self) -> ExampleFaces:
        """Unpose the examples per face, stitch them, and take their deformation
        gradients with polar factors, on the host and the device (not cached)."""
        blender, pose, J = self.skinner.face_blender, self._example_pose, self.num_examples
        m = self.mesh.num_faces
        V0, F = self.mesh.vertices, self.mesh.faces
        if blender.stitch_mesh[0] is not self.mesh:
            raise ValueError(
                f"{self.mesh.source}: context-aware per-face deformation needs a mesh without duplicated vertices "
                "(the examples' corrections are per vertex); weld it first (warpskin.mesh.weld)"
            )
        stitcher = blender.stitcher
        face_q = blender.face_rotations_device(pose).numpy().astype(np.float64).reshape(J, m, 4)
        R_f = quaternion_to_matrix(face_q / np.linalg.norm(face_q, axis=-1, keepdims=True))
        to_example = deformation_gradients(V0, np.stack([e.mesh.vertices for e in self.examples]), F)
        unposing = np.swapaxes(R_f, -1, -2) @ to_example  # R_f^-1 D_jf
        anchors = blender.anchors
        unposed = stitcher.stitch(unposing, V0[anchors][None] + self.displacements[:, anchors])
        T = deformation_gradients(V0, unposed, F)
        Q, S = polar_decomposition(T)
        rotvec = Rotation.from_matrix(Q.reshape(-1, 3, 3)).as_rotvec().reshape(J, m, 3)
        d = self.device
        return ExampleFaces(
            unposed=unposed,
            gradients=T,
            rotations=Q,
            stretches=S,
            gradients_device=dev.to_warp(T, wp.mat33, device=d, name="face gradients"),
            rotvec_device=dev.to_warp(rotvec, wp.vec3, device=d, name="face rotation vectors"),
            stretches_device=dev.to_warp(S, wp.mat33, device=d, name="face stretches"),
        )

    def face_matrices_device(
        self, face_rotations, pose_weights, *, face_blend: str = "polar", gradients=None
    ) -> wp.array:
        """Per-face maps R'_f (L*m,) mat33 from face rotations (L*m,) quats on the
        device and pose weights (L, J), host or float32 on the device. gradients: (J, m, 3, 3) instead of the
        examples' own (for tests of Eq. 9 against Eq. 10)."""
        m = self.mesh.num_faces
        d = self.device
        if isinstance(pose_weights, wp.array):
            a_dev = pose_weights
        else:
            a_dev = dev.to_warp(np.asarray(pose_weights, dtype=np.float64), wp.float32, device=d, name="pose weights")
        L = a_dev.shape[0]
        if gradients is None:
            data = self.example_faces
            T_dev, rv_dev, S_dev = data.gradients_device, data.rotvec_device, data.stretches_device
        else:
            T = np.asarray(gradients, dtype=np.float64)
            Q, S = polar_decomposition(T)
            rv = Rotation.from_matrix(Q.reshape(-1, 3, 3)).as_rotvec().reshape(T.shape[:2] + (3,))
            T_dev, rv_dev, S_dev = (
                dev.to_warp(T, wp.mat33, device=d),
                dev.to_warp(rv, wp.vec3, device=d),
                dev.to_warp(S, wp.mat33, device=d),
            )
        out = wp.empty(L * m, dtype=wp.mat33, device=d)
        if face_blend == "linear":
            self.skinner.launcher.launch(kc.blend_face_gradients, L * m, [face_rotations, a_dev, T_dev], [out])
        else:
            self.skinner.launcher.launch(kc.blend_face_polar, L * m, [face_rotations, a_dev, rv_dev, S_dev], [out])
        return out

    def faces_device(self, pose, pose_weights: wp.array, *, face_blend: str = "polar") -> wp.array:
        """Per-face context-aware frames into a (L*n,) vec3 device array: pose a BonePose
        of global transforms (L frames), pose_weights (L, J) float32 on the device. Face
        rotations, blended example maps, anchors, right-hand side and solve all stay
        on the device (the stitcher's engine must be cholespy or dense)."""
        blender = self.skinner.face_blender
        if not blender.stitcher.solves_on_device:
            raise ValueError(
                "faces_device needs a device stitch engine (cholespy or dense); this stitcher solves with "
                "SuperLU on the host"
            )
        matrices = self.face_matrices_device(blender.face_rotations_device(pose), pose_weights, face_blend=face_blend)
        # the anchors move with their own per-vertex correction, so examples stay reproduced there
        return blender.stitch_device(
            pose, matrices, blender.anchor_positions_device(pose, self.displacements_device, pose_weights)
        )

    def _deform_faces(self, pose, a, face_blend) -> np.ndarray:
        blender = self.skinner.face_blender
        if not self.num_examples:
            return blender.faces(pose)
        a_dev = dev.to_warp(a, wp.float32, device=self.device, name="pose weights")
        if blender.stitcher.solves_on_device:
            return (
                self.faces_device(pose, a_dev, face_blend=face_blend)
                .numpy()
                .astype(np.float64)
                .reshape(pose.num_frames, -1, 3)
            )
        matrices = self.face_matrices_device(blender.face_rotations_device(pose), a_dev, face_blend=face_blend)
        corrections = np.einsum("lj,jcd->lcd", a, self.displacements[:, blender.anchors])
        return blender.stitcher.stitch(matrices, blender.anchor_positions(pose, corrections))


def context_deform(
    character, weights, rotations=None, root_positions=None, *, method: str = "vertex", device=None, **options
) -> np.ndarray:
    """One-off context-aware deformation of a character's animation (or the given
    frames): (L, n, 3). options go to :class:`ContextDeformer`."""
    deformer = ContextDeformer(
        character.mesh, weights, character.skeleton, character.examples, device=device, **options
    )
    if rotations is None:
        rotations, root_positions = character.animation.rotations, character.animation.root_positions
    return deformer.deform(rotations, root_positions, method=method)
