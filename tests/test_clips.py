"""Keyframe clips: a course animation as the clip it plays (against scipy's Slerp and a
lerp of the root positions, composed by test_kinematics' scipy FK), and the one answer a clip
with constant scales gives to whether its bones scale."""

import numpy as np
import pytest
from conftest import CHARACTERS, load_shared, random_forest, random_quaternions
from scipy.spatial.transform import Rotation, Slerp
from test_kinematics import reference_fk

import warpskin as ws
from warpskin import playback
from warpskin.clips import KeyframeClip, Track, animation_clip
from warpskin.kinematics import root_offsets
from warpskin.rig import Rig


def reference_heads(skeleton, q, offsets):
    """Posed heads (T, K, 3) by test_kinematics' scipy FK, frame by frame."""
    return np.stack(
        [reference_fk(skeleton.heads, skeleton.tails, skeleton.parents, q[f], offsets[f])[0] for f in range(len(q))]
    )


def played_heads(clip, skeleton, times):
    rig = Rig.from_skeleton(skeleton)
    world = rig.world_matrices(clip.local_pose(rig, times))  # (T, K, 4, 4)
    return world[..., :3, 3]  # a course rig's node sits at its bone's head


@pytest.mark.parametrize("root_motion", [True, False])
def test_a_course_animation_plays_as_its_clip(rng, root_motion):
    sk = random_forest(rng, 11, 2)
    L = 6
    q = random_quaternions(rng, (L, 11))
    q[rng.uniform(size=q.shape[:2]) < 0.5] *= -1  # w < 0 beside w > 0: SLERP takes the short way
    r = rng.normal(size=(L, 3)) if root_motion else None
    anim = ws.Animation(q, r, duration=2.5)
    clip = animation_clip(anim, sk, Rig.from_skeleton(sk))
    assert (clip.start, clip.end) == (0.0, 2.5) and clip.animation is anim
    times = np.concatenate([rng.uniform(0, 2.5, 40), [-1.0, 0.0, 2.5, 9.0]])  # outside the range: clamped
    ref_q = np.stack(
        [Slerp(anim.times, Rotation.from_quat(q[:, k]))(np.clip(times, 0, 2.5)).as_quat() for k in range(11)], 1
    )
    ref_r = np.stack([np.interp(np.clip(times, 0, 2.5), anim.times, anim.root_positions[:, d]) for d in range(3)], 1)
    expected = reference_heads(sk, ref_q, root_offsets(sk, ref_r, times.size))
    np.testing.assert_allclose(played_heads(clip, sk, times), expected, atol=1e-9 * sk.size)


@pytest.mark.parametrize("name", CHARACTERS)
def test_course_characters_play_their_pose_dmat_as_a_clip(name):
    c = load_shared(name)
    clip = c.clip()
    assert isinstance(clip, KeyframeClip) and clip.animation is c.animation and c.clip() is clip  # made once
    anim = c.animation
    times = np.linspace(-0.1, anim.duration + 0.1, 9)
    tc = np.clip(times, 0, anim.duration)
    if anim.num_frames > 1:
        ref_q = np.stack(
            [Slerp(anim.times, Rotation.from_quat(anim.rotations[:, k]))(tc).as_quat() for k in range(anim.num_bones)],
            1,
        )
        ref_r = np.stack([np.interp(tc, anim.times, anim.root_positions[:, d]) for d in range(3)], 1)
    else:
        ref_q, ref_r = np.repeat(anim.rotations, times.size, 0), np.repeat(anim.root_positions, times.size, 0)
    expected = reference_heads(c.skeleton, ref_q, root_offsets(c.skeleton, ref_r, times.size))
    np.testing.assert_allclose(played_heads(clip, c.skeleton, times), expected, atol=1e-9 * c.mesh.size)


def test_new_arrays_of_an_animation_make_a_new_clip(rng):
    c = ws.demo_character()
    first = c.clip()
    c.animation.rotations = random_quaternions(rng, c.animation.rotations.shape)  # assigned: seen
    second = c.clip()
    assert second is not first
    np.testing.assert_allclose(second.tracks[0].values, c.animation.rotations[:, 0])


def scaled_rig():
    """Two nodes in a chain, the child a skinning bone."""
    return Rig([-1, 0], [[0, 0, 0], [0, 1, 0]], [[0, 0, 0, 1]] * 2, [[1, 1, 1]] * 2, [1], [np.eye(3, 4)])


def scale_clip(keys, interpolation="LINEAR"):
    return KeyframeClip(
        "s", [Track("scale", np.arange(len(keys), dtype=float), np.asarray(keys, float), interpolation, node=0)]
    )


def test_scales_constant():
    rig = scaled_rig()
    assert scale_clip([[2, 2, 2], [2, 2, 2]]).scales_constant(rig)
    assert scale_clip([[1, 1, 1], [1.0000001, 1, 1]]).scales_constant(rig)  # float32 keys of a real file
    assert not scale_clip([[1, 1, 1], [2, 2, 2]]).scales_constant(rig)  # the scale changes
    assert not scale_clip([[2, 1, 1], [2, 1, 1]]).scales_constant(rig)  # not uniform
    assert not scale_clip([[[0, 0, 0], [2, 2, 2], [0, 0, 0]]] * 2, "CUBICSPLINE").scales_constant(rig)
    rig.default_scales[1] = [1, 3, 1]
    assert not KeyframeClip("none", []).scales_constant(rig)  # a non-uniform default under a rotation


@pytest.mark.parametrize("keys, remembered", [([[2, 2, 2], [2, 2, 2]], True), ([[1, 1, 1], [2, 2, 2]], False)])
def test_whether_bones_scale_is_asked_once_per_clip_whose_scales_cannot_change(keys, remembered):
    """A clip with constant scales answers once (its later poses know it); one whose
    scales change asks again at every pose, and gets the answer of its own times."""
    V = np.array([[0.0, 1.0, 0.0], [0.0, 2.0, 0.0], [1.0, 1.5, 0.0]])
    mesh = ws.Mesh(V, np.array([[0, 1, 2]]))
    rig = scaled_rig()
    skeleton = ws.Skeleton(np.array([[0.0, 1.0, 0.0]]), np.array([[0.0, 2.0, 0.0]]), np.array([-1]))
    c = ws.Character(mesh, skeleton, np.zeros(3, dtype=np.int64), None, rig=rig, weights=np.ones((3, 1)))
    clip = scale_clip(keys)
    first = playback.bone_pose(c, clip, [0.5], device="cpu")
    assert first.known_scaled is None and first.scaled  # decided from the pose itself
    playback.remember_scaling(c, clip, first)
    later = playback.bone_pose(c, clip, [1.0], device="cpu")
    assert later.known_scaled is (True if remembered else None)
    assert later.scaled  # right either way: scale 2 at t = 1
