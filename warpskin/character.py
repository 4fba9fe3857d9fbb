"""A character: rest mesh, skeleton, handles, animation and example poses."""

from __future__ import annotations

import re
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .animation import DEFAULT_FPS, Animation
from .io import read_dmat, read_obj, read_skel
from .mesh import Mesh
from .rotations import validate_quaternions
from .skeleton import Skeleton


@dataclass
class Example:
    """An example shape S_j with its pose P_j.

    mesh : Mesh with the rest mesh's triangulation
    rotations : (K, 4) float64 unit xyzw relative bone rotations of the pose
    """

    mesh: Mesh
    rotations: np.ndarray
    name: str = "example"


@dataclass
class Character:
    """Everything the library needs to animate one mesh.

    mesh : Mesh, n vertices, m faces
    skeleton : Skeleton, K bones
    handles : (n,) int64 bone id per vertex, -1 for a free vertex
    animation : Animation, L frames (a folder), or the first KeyframeClip (glTF; None without any)
    examples : list of Example (possibly empty)
    quaternion_deviation : largest |(|q| - 1)| seen in the files' quaternions
    texture : path of a texture image beside the mesh, or None
    rig : Rig, the joint hierarchy FK runs on (built from the skeleton for a folder)
    animations : dict name -> Animation (a folder: {"pose": animation}) or
        KeyframeClip (glTF); ``animation`` is the first
    weights : (n, K) float64 the file's skinning weights (glTF), or None
    primitives : list of warpskin.gltf.Primitive (glTF), where each vertex came from
    morph_targets : (M, n, 3) float64 position deltas, M >= 0
    morph_default_weights : (M,) float64
    cache : what is computed once per character and reused (its default weights, the
        Skinners and factorizations ws.animate builds for it)
    """

    mesh: Mesh
    skeleton: Skeleton
    handles: np.ndarray
    animation: Animation
    examples: list = field(default_factory=list)
    name: str = "character"
    quaternion_deviation: float = 0.0
    texture: Path | None = None
    rig: object = None
    animations: dict = field(default_factory=dict)
    weights: np.ndarray | None = None
    primitives: list = field(default_factory=list)
    morph_targets: np.ndarray | None = None
    morph_default_weights: np.ndarray | None = None
    cache: dict = field(default_factory=dict, repr=False, compare=False)

    def __post_init__(self):
        from .rig import Rig

        self.handles = validate_handles(
            self.handles, self.mesh.num_vertices, self.skeleton.num_bones, source=f"{self.name} handles"
        )
        if isinstance(self.animation, Animation) and self.animation.num_bones != self.skeleton.num_bones:
            raise ValueError(
                f"{self.name}: the animation has {self.animation.num_bones} bones, the skeleton "
                f"{self.skeleton.num_bones}"
            )
        if self.rig is None:
            self.rig = Rig.from_skeleton(self.skeleton)
        if not self.animations and self.animation is not None:
            self.animations = {"pose": self.animation}
        if self.animation is None and self.animations:
            self.animation = next(iter(self.animations.values()))
        if self.morph_targets is None:
            self.morph_targets = np.zeros((0, self.mesh.num_vertices, 3))
            self.morph_default_weights = np.zeros(0)

    @property
    def joint_names(self) -> list:
        """K names, one per bone: the glTF joints' node names (a folder's bones: "bone k")."""
        if self.rig is None or all(name == f"node {k}" for k, name in enumerate(self.rig.node_names)):
            return [f"bone {k}" for k in range(self.skeleton.num_bones)]
        return [self.rig.node_names[n] for n in self.rig.bone_nodes]

    def clip(self, animation=None):
        """The KeyframeClip of the animation named ``animation`` (a key of ``animations``),
        at that index (an int, or digits no animation is named, as a command line gives
        them), the first (None), or of ``animation`` itself (a KeyframeClip over this
        character's rig, as ws.retarget makes, or an Animation). A folder's Animation
        plays as its keyframe clip (warpskin.clips.animation_clip), made once."""
        return self._as_clip(self._find_animation(animation))

    def _find_animation(self, animation):
        from .clips import KeyframeClip

        if isinstance(animation, (KeyframeClip, Animation)):
            return animation
        if not self.animations:
            raise ValueError(f"{self.name}: has no animation")
        names = list(self.animations)
        if isinstance(animation, str) and animation not in self.animations and re.fullmatch(r"-?[0-9]+", animation):
            animation = int(animation)
        if animation is None:
            return self.animations[names[0]]
        if isinstance(animation, (int, np.integer)) and not isinstance(animation, bool):
            if not -len(names) <= animation < len(names):
                raise ValueError(
                    f"{self.name}: animation index {animation} is out of range; it has {len(names)}: {names}"
                )
            return self.animations[names[animation]]
        if animation not in self.animations:
            raise ValueError(f"{self.name}: no animation {animation!r}; it has {names}")
        return self.animations[animation]

    def _as_clip(self, found):
        """A course Animation as its keyframe clip on this rig, named after the character
        (made once per Animation and its arrays)."""
        if not isinstance(found, Animation):
            return found
        from .clips import animation_clip

        kept = self.cache.setdefault("clips", {})
        arrays = (id(found.rotations), id(found.root_positions), found.duration)  # assigning new arrays is seen
        held = kept.get(id(found))
        if held is None or held[0] is not found or held[1] != arrays:
            clip = animation_clip(found, self.skeleton, self.rig, name=self.name)
            held = kept[id(found)] = (found, arrays, clip)  # found kept alive, so that its id names it
        return held[2]


def validate_handles(handles, num_vertices: int, num_bones: int, *, source: str = "handles") -> np.ndarray:
    """(n,) int64 bone ids in -1..K-1; raises ValueError naming the first bad entry."""
    h = np.asarray(handles)
    if h.ndim == 2 and h.shape[1] == 1:
        h = h[:, 0]
    if h.ndim != 1 or h.shape[0] != num_vertices:
        raise ValueError(
            f"{source}: expected one bone id per vertex ({num_vertices},), found shape {np.shape(handles)}"
        )
    if h.dtype.kind == "f":
        if not np.all(np.isfinite(h)):
            raise ValueError(f"{source}: entry {int(np.flatnonzero(~np.isfinite(h))[0])} is NaN or infinite")
        frac = np.flatnonzero(h != np.round(h))
        if frac.size:
            raise ValueError(f"{source}: entry {frac[0]} is {h[frac[0]]}, expected an integer bone id")
    h = h.astype(np.int64)
    bad = np.flatnonzero((h < -1) | (h >= num_bones))
    if bad.size:
        raise ValueError(f"{source}: vertex {bad[0]} has bone id {h[bad[0]]}, expected -1 (free) or 0..{num_bones - 1}")
    return h


def read_pose(path, num_bones: int) -> np.ndarray:
    """Read a pose DMAT (4 columns, K*L rows, frame-major) into (L, K, 4) raw xyzw."""
    P = read_dmat(path)
    if P.shape[1] != 4:
        raise ValueError(f"{path}: a pose needs 4 columns (x y z w), found {P.shape[1]}")
    if P.shape[0] == 0 or P.shape[0] % num_bones:
        raise ValueError(
            f"{path}: {P.shape[0]} pose rows is not a positive multiple of the skeleton's {num_bones} bones"
        )
    return P.reshape(-1, num_bones, 4)


def _unit(q, name):
    """Validated unit quaternions and their largest deviation from unit length."""
    norm = np.linalg.norm(np.asarray(q, dtype=np.float64), axis=-1)
    finite = norm[np.isfinite(norm)]
    deviation = float(np.abs(finite - 1).max()) if finite.size else 0.0
    return validate_quaternions(q, name=name), deviation


def load_character(
    folder, *, duration: float | None = None, fps: float = DEFAULT_FPS, allow_outside: bool = False
) -> Character:
    """Read a character folder (rest.obj, rest.skel, handles.dmat, pose.dmat,
    rootpos.dmat, and any egN.obj + egN.dmat example pairs) or a glTF 2.0 file
    (.gltf / .glb: mesh, rig, the file's weights and every animation).

    handles.dmat and rootpos.dmat may be absent (no handles; no root motion).
    duration/fps: how long a folder's reference frames play (default:
    (L - 1) / fps seconds). allow_outside: a glTF file may name buffer files outside
    its folder (only for files you trust). Raises ValueError naming the file for bad input.
    """
    folder = Path(folder)
    if folder.suffix.lower() in (".gltf", ".glb") and not folder.is_dir():
        return load_gltf_character(folder, allow_outside=allow_outside)
    if not folder.is_dir():
        raise ValueError(f"{folder}: not a character folder (no such directory)")
    for required in ("rest.obj", "rest.skel", "pose.dmat"):
        if not (folder / required).is_file():
            raise ValueError(f"{folder}: missing {required}")
    mesh = read_obj(folder / "rest.obj")
    skeleton = read_skel(folder / "rest.skel")
    K = skeleton.num_bones
    if (folder / "handles.dmat").is_file():
        raw = read_dmat(folder / "handles.dmat")
        if raw.shape[1] != 1:
            raise ValueError(
                f"{folder / 'handles.dmat'}: expected 1 column (a bone id per vertex), found {raw.shape[1]}"
            )
        handles = validate_handles(raw[:, 0], mesh.num_vertices, K, source=str(folder / "handles.dmat"))
    else:
        handles = np.full(mesh.num_vertices, -1, dtype=np.int64)
    pose = read_pose(folder / "pose.dmat", K)
    L = pose.shape[0]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        rotations, deviation = _unit(pose, str(folder / "pose.dmat"))
    for w in caught:
        warnings.warn(str(w.message), stacklevel=2)
    root_positions = None
    if (folder / "rootpos.dmat").is_file():
        root_positions = read_dmat(folder / "rootpos.dmat")
        if root_positions.shape != (L, 3):
            raise ValueError(
                f"{folder / 'rootpos.dmat'}: expected {L} frames x 3 (pose.dmat has {L} frames), "
                f"found {root_positions.shape[0]} x {root_positions.shape[1]}"
            )
        if not np.all(np.isfinite(root_positions)):
            raise ValueError(f"{folder / 'rootpos.dmat'}: contains NaN or infinite values")
    animation = Animation(rotations, root_positions, duration=duration, fps=fps, name=str(folder / "pose.dmat"))
    examples = []
    for obj in sorted(folder.glob("eg*.obj"), key=lambda p: _example_number(p)):
        dmat = obj.with_suffix(".dmat")
        if not dmat.is_file():
            raise ValueError(f"{obj}: example mesh without its pose {dmat.name}")
        ex_mesh = read_obj(obj)
        if ex_mesh.num_vertices != mesh.num_vertices or not np.array_equal(ex_mesh.faces, mesh.faces):
            raise ValueError(
                f"{obj}: an example must share the rest mesh's triangulation "
                f"({mesh.num_vertices} vertices, {mesh.num_faces} faces), found {ex_mesh.num_vertices} vertices, "
                f"{ex_mesh.num_faces} faces"
                + (" with other face indices" if ex_mesh.num_faces == mesh.num_faces else "")
            )
        ex_pose = read_pose(dmat, K)
        if ex_pose.shape[0] != 1:
            raise ValueError(f"{dmat}: an example pose is one frame of {K} rotations, found {ex_pose.shape[0]} frames")
        ex_q, ex_dev = _unit(ex_pose[0], str(dmat))
        deviation = max(deviation, ex_dev)
        examples.append(Example(ex_mesh, ex_q, name=obj.stem))
    texture = next((folder / t for t in ("texture.png", "texture.jpg") if (folder / t).is_file()), None)
    _read_only(mesh.vertices)
    _read_only(mesh.faces)
    return Character(
        mesh, skeleton, handles, animation, examples, name=folder.name, quaternion_deviation=deviation, texture=texture
    )


def load_gltf_character(path, *, allow_outside: bool = False) -> Character:
    """A Character from a .gltf/.glb (see warpskin.gltf): handles are all free (-1),
    ``weights`` are the file's, ``skeleton`` has a bone per skinning joint (heads at
    the joints' bind positions, tails at the mean of their children's heads or, for
    a leaf, half its parent's length along the joint's own y axis, Blender's bone axis)."""
    from .gltf import read_gltf

    path = Path(path)
    g = read_gltf(path, allow_outside=allow_outside)
    _read_only(g.mesh.vertices)
    _read_only(g.mesh.faces)
    heads = g.rig.bind_positions
    B = heads.shape[0]
    tails = heads.copy()
    bind_axes = np.linalg.inv(g.rig.inverse_bind[:, :, :3])[:, :, 1]  # each joint's y axis at bind time
    size = g.mesh.size or 1.0
    for b in range(B):
        children = np.flatnonzero(g.bone_parents == b)
        if children.size and np.linalg.norm(heads[children].mean(0) - heads[b]) > 1e-6 * size:
            tails[b] = heads[children].mean(0)
            continue
        p = g.bone_parents[b]
        length = 0.5 * np.linalg.norm(heads[b] - heads[p]) if p >= 0 else 0.0
        length = length if length > 1e-6 * size else 0.05 * size
        axis = bind_axes[b] / (np.linalg.norm(bind_axes[b]) or 1.0)
        tails[b] = heads[b] + length * axis
    skeleton = Skeleton(heads, tails, g.bone_parents, source=str(path))
    return Character(
        g.mesh,
        skeleton,
        np.full(g.mesh.num_vertices, -1, dtype=np.int64),
        None,
        name=path.stem,
        rig=g.rig,
        animations=dict(g.clips),
        weights=_read_only(g.weights),
        primitives=g.primitives,
        morph_targets=g.morph_targets,
        morph_default_weights=g.morph_default_weights,
    )


def _read_only(array: np.ndarray) -> np.ndarray:
    """The array, no longer writable: what a Character owns is replaced, not edited in place
    (the Skinners kept for it know it by identity)."""
    array.setflags(write=False)
    return array


def _example_number(path: Path) -> int:
    match = re.match(r"eg(\d+)$", path.stem)
    return int(match.group(1)) if match else 10**9


def save_character(character: Character, folder) -> Path:
    """Write a character folder that :func:`load_character` reads back."""
    from .io import write_dmat, write_obj, write_skel

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    write_obj(folder / "rest.obj", character.mesh.vertices, character.mesh.faces)
    write_skel(folder / "rest.skel", character.skeleton)
    write_dmat(folder / "handles.dmat", character.handles.astype(np.float64))
    write_dmat(folder / "pose.dmat", character.animation.rotations.reshape(-1, 4))
    write_dmat(folder / "rootpos.dmat", character.animation.root_positions)
    for j, example in enumerate(character.examples):
        write_obj(folder / f"eg{j}.obj", example.mesh.vertices, example.mesh.faces)
        write_dmat(folder / f"eg{j}.dmat", example.rotations)
    return folder
