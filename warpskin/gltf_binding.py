"""The bind frame of a glTF file's skins (the spec's "Skins" section): inverse bind
matrices read and checked, the one world transform per joint that every skin agrees with
(a joint bound differently by two skins is an error naming both), the rest of the
hierarchy placed from its default transforms, and 4x4 affine helpers."""

from __future__ import annotations

import numpy as np

from .gltf_document import GltfDocument
from .gltf_json import MAX_MAGNITUDE, object_name


class SkinBinding:
    """The bind frame of a file's skins: one world transform per node that every skin's
    inverse bind matrices agree with, and each bone's local bind transform.

    doc : the GltfDocument; nodes : its nodes; fail : raises a GltfError of one message
    """

    def __init__(self, doc: GltfDocument, nodes: list, fail):
        self.doc, self.nodes, self.fail = doc, nodes, fail

    def bind_worlds(self, skins, used, default_world):
        """Where every joint of the skins used sits at bind time, IBM^-1 (4, 4) per joint
        node; per skin the 4x4 map of its vertices into that one bind space (None where
        it is the identity); and each skin's joint nodes.

        The first skin to name a joint places it. A later skin whose inverse bind
        matrices differ from those by one common transform D (its mesh exported in
        another space) has its vertices carried over by D; one that binds shared joints
        in different poses cannot share the bind space, and is refused by name."""
        bind, owner, space, joints_of = {}, {}, {}, {}
        for s in used:
            skin = skins[s]
            label = object_name(skin, "skin", s)
            joints = list(skin.joints or [])
            if not joints:
                self.fail(f"{label} has no joints")
            for j in joints:
                if not isinstance(j, int) or not 0 <= j < len(self.nodes):
                    self.fail(f"{label} names joint node {j!r}, the file has {len(self.nodes)} nodes")
                if j not in default_world:
                    self.fail(f"joint {object_name(self.nodes[j], 'node', j)} of {label} is not in the default scene")
            ibm = self.inverse_binds(skin, label, joints)
            world = np.linalg.inv(ibm)
            size = max(float(np.abs(world[:, :3, 3]).max()), 1e-30)
            D, first = None, None
            for i, j in enumerate(joints):  # the joints earlier skins placed fix D
                if j in bind:
                    E = bind[j] @ ibm[i]
                    if D is None:
                        D, first = E, j
                    elif not same_affine(E, D, size):
                        self.fail(
                            f"{label} binds joint {object_name(self.nodes[j], 'node', j)} in another pose than "
                            f"{object_name(skins[owner[j]], 'skin', owner[j])} does, relative to joint "
                            f"{object_name(self.nodes[first], 'node', first)} (their inverse bind matrices "
                            "differ by more "
                            "than one common transform); warpskin needs one bind pose for all skins: export them "
                            "bound in the same pose"
                        )
            if D is not None and same_affine(D, np.eye(4), size):
                D = None
            for i, j in enumerate(joints):
                placed = world[i] if D is None else D @ world[i]
                if j not in bind:
                    bind[j], owner[j] = placed, s
                elif owner[j] == s and not same_affine(bind[j], placed, size):
                    self.fail(
                        f"{label} lists joint {object_name(self.nodes[j], 'node', j)} twice with different "
                        "inverse bind matrices"
                    )
            space[s], joints_of[s] = D, joints
        return bind, space, joints_of

    def inverse_binds(self, skin, label: str, joints) -> np.ndarray:
        """(J, 4, 4) float64 inverse bind matrices of a skin (the identity where absent), checked."""
        J = len(joints)
        if skin.inverseBindMatrices is None:
            return np.repeat(np.eye(4)[None], J, axis=0)
        ibm = self.doc.accessor(skin.inverseBindMatrices, f"{label} inverseBindMatrices")
        if ibm.shape[1:] != (4, 4) or ibm.shape[0] < J:
            self.fail(f"{label}: inverseBindMatrices must be {J} MAT4, found {ibm.shape}")
        ibm = ibm[:J]
        for i, j in enumerate(joints):
            what = f"{label}: the inverse bind matrix of joint {object_name(self.nodes[j], 'node', j)}"
            if not np.all(np.isfinite(ibm[i])):
                self.fail(f"{what} contains NaN or infinite values")
            if np.abs(ibm[i]).max() > MAX_MAGNITUDE:
                self.fail(
                    f"{what} holds {np.abs(ibm[i]).max():g}, beyond {MAX_MAGNITUDE:g} (float32 arithmetic on "
                    "it overflows)"
                )
            if np.abs(ibm[i][3] - [0.0, 0.0, 0.0, 1.0]).max() > 1e-6:
                self.fail(f"{what} has a projective last row {ibm[i][3].tolist()}; inverse bind matrices are affine")
            if not invertible(ibm[i]):
                self.fail(f"{what} is singular (it maps space onto a plane, a line or a point)")
        ibm[:, 3] = [0.0, 0.0, 0.0, 1.0]
        return ibm

    def bind_local(self, k: int, p: int, bind_world: dict, local: dict, is_joint: bool):
        """Node k's local (translation, rotation, scale) in the bind pose."""
        if not is_joint:
            return local[k]  # placed by its default transform (see build)
        node = object_name(self.nodes[k], "node", k)
        if p >= 0 and not invertible(bind_world[p]):
            self.fail(
                f"{object_name(self.nodes[p], 'node', p)}: its bind transform is singular (a scale of 0); "
                f"it cannot carry joint {node}"
            )
        M = np.linalg.solve(bind_world[p], bind_world[k]) if p >= 0 else bind_world[k]
        return decompose_trs(
            M,
            lambda msg: self.fail(
                f"joint {node}: its bind transform relative to its parent "
                f"(from the inverse bind matrices) {msg.replace('matrix has', 'has')}"
            ),
        )


def decompose_trs(M: np.ndarray, fail):
    """(translation, rotation xyzw, scale) of a 4x4 node matrix, which glTF requires
    to be a TRS product (no shear, no projection)."""
    from .rotations import matrix_to_quaternion

    if not np.allclose(M[3], [0, 0, 0, 1], atol=1e-9):
        fail("matrix has a projective last row; glTF node matrices are affine")
    A = M[:3, :3]
    scale = np.linalg.norm(A, axis=0)
    if np.any(scale < 1e-300):
        return M[:3, 3].copy(), np.array([0.0, 0.0, 0.0, 1.0]), np.where(scale < 1e-300, 0.0, scale)
    R = A / scale
    if np.linalg.det(R) < 0:
        scale[0], R[:, 0] = -scale[0], -R[:, 0]
    if np.abs(R.T @ R - np.eye(3)).max() > 1e-5:
        fail("matrix has shear; glTF node matrices must decompose into translation, rotation and scale")
    return M[:3, 3].copy(), matrix_to_quaternion(R), scale


def invertible(M: np.ndarray) -> bool:
    """Whether the linear part of an affine matrix is well away from singular."""
    sv = np.linalg.svd(np.asarray(M, dtype=np.float64)[:3, :3], compute_uv=False)
    return bool(np.all(np.isfinite(sv)) and sv[0] > 0 and sv[-1] > 1e-12 * sv[0])


def same_affine(A: np.ndarray, B: np.ndarray, size: float, tolerance: float = 1e-5) -> bool:
    """Whether two 4x4 affine maps agree within ``tolerance``: linear parts relative to
    their magnitude, translations relative to ``size`` (the joints' extent)."""
    scale = max(float(np.abs(A[:3, :3]).max()), float(np.abs(B[:3, :3]).max()), 1e-300)
    return bool(
        np.abs(A[:3, :3] - B[:3, :3]).max() <= tolerance * scale
        and np.abs(A[:3, 3] - B[:3, 3]).max() <= tolerance * size
    )
