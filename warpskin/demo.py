"""A procedural character built in code: a capped tube arm of three bones.

The animation bends the middle joint by up to 100 degrees and twists the last
bone by up to 150 degrees about its own axis: the classic case where linear
blend skinning loses volume (elbow) and collapses (candy wrapper).
"""

from __future__ import annotations

import numpy as np

from .animation import Animation
from .character import Character
from .mesh import Mesh
from .rotations import axis_angle_to_quaternion
from .skeleton import Skeleton


def tube_mesh(
    length: float = 3.0, radius: float = 0.3, *, segments: int = 32, rings: int = 60, center=(0.0, 0.0, 0.0)
) -> Mesh:
    """A closed tube along +x from ``center``: (rings * segments + 2) vertices."""
    x = np.linspace(0.0, length, rings)
    angle = np.linspace(0.0, 2 * np.pi, segments, endpoint=False)
    X, A = np.meshgrid(x, angle, indexing="ij")
    body = np.stack([X, radius * np.cos(A), radius * np.sin(A)], axis=-1).reshape(-1, 3)
    V = np.vstack([body, [[0.0, 0.0, 0.0], [length, 0.0, 0.0]]]) + np.asarray(center)
    faces = []

    def ring(r, s):  # vertex id of segment s (wrapping) on ring r
        return r * segments + (s % segments)

    for r in range(rings - 1):
        for s in range(segments):
            a, b, c, d = ring(r, s), ring(r, s + 1), ring(r + 1, s + 1), ring(r + 1, s)
            faces += [(a, b, c), (a, c, d)]
    start, end = rings * segments, rings * segments + 1
    for s in range(segments):
        faces.append((start, ring(0, s + 1), ring(0, s)))
        faces.append((end, ring(rings - 1, s), ring(rings - 1, s + 1)))
    return Mesh(V, np.array(faces), source="tube")


def demo_skeleton(length: float = 3.0) -> Skeleton:
    """Three bones along +x: [0, L/3], [L/3, 2L/3], [2L/3, L]."""
    joints = np.linspace(0.0, length, 4)
    heads = np.stack([joints[:3], np.zeros(3), np.zeros(3)], 1)
    tails = np.stack([joints[1:], np.zeros(3), np.zeros(3)], 1)
    return Skeleton(heads, tails, np.array([-1, 0, 1]), source="demo skeleton")


def demo_animation(frames: int = 61, duration: float = 2.0) -> Animation:
    """Bend bone 1 about z (0 -> 100 -> 0 degrees), twist bone 2 about x (0 -> 150 -> 0)."""
    s = np.sin(np.linspace(0.0, np.pi, frames))
    q = np.zeros((frames, 3, 4))
    q[:, 0] = [0, 0, 0, 1]
    q[:, 1] = axis_angle_to_quaternion(np.tile([0, 0, 1.0], (frames, 1)), np.deg2rad(100) * s)
    q[:, 2] = axis_angle_to_quaternion(np.tile([1.0, 0, 0], (frames, 1)), np.deg2rad(150) * s)
    return Animation(q, np.zeros((frames, 3)), duration=duration, name="demo animation")


def demo_character(*, segments: int = 32, rings: int = 60, frames: int = 61, examples: bool = False) -> Character:
    """The built-in arm: mesh, skeleton, geometric handles, 2-second animation;
    with examples=True also example poses for context-aware deformation."""
    from .handles import select_handles

    mesh = tube_mesh(segments=segments, rings=rings)
    skeleton = demo_skeleton()
    handles = select_handles(mesh, skeleton)
    character = Character(mesh, skeleton, handles, demo_animation(frames), name="demo arm")
    if examples:
        character.examples = demo_examples(character)
    return character


def demo_examples(character: Character) -> list:
    """Three examples: the rest pose (so that corrections fade out there), and the
    arm posed by dual quaternion skinning, which keeps the elbow's volume and
    does not collapse under the twist, halfway and at the animation's peak."""
    from .character import Example
    from .kinematics import forward_kinematics
    from .skinning import Skinner
    from .weights import harmonic_weights

    W = harmonic_weights(character.mesh, character.handles, skeleton=character.skeleton)
    anim = character.animation
    peak = int(np.argmax(np.abs(anim.rotations[:, 1, 2])))  # largest bend
    half = int(np.argmin(np.abs(np.arange(peak) - peak / 2)))
    poses = anim.rotations[[half, peak]]
    R, t = forward_kinematics(character.skeleton, poses)
    shapes = Skinner(character.mesh, W).dqs(R, t)
    rest = Example(character.mesh, np.tile([0.0, 0.0, 0.0, 1.0], (character.skeleton.num_bones, 1)), name="eg0")
    return [rest] + [
        Example(Mesh(V, character.mesh.faces), q, name=f"eg{j + 1}") for j, (V, q) in enumerate(zip(shapes, poses))
    ]
