"""A clip's pose in fit_pose's terms and back (warpskin.pose_clips), and fit_pose on
joint positions: joints computed by a forward kinematics written here (scipy's
Rotation, the heads following their parents), clips played back through the rig."""

import numpy as np
import pytest
from conftest import load_shared, random_forest
from scipy.spatial.transform import Rotation

import warpskin as ws


def reference_heads(skeleton, local, root_position):
    """(K, 3) posed heads: R_k = R_parent L_k, each head carried by its parent's
    transform, the first root's head at root_position (every root shifted alike)."""
    K = skeleton.num_bones
    R, heads = [None] * K, np.zeros((K, 3))
    shift = root_position - skeleton.heads[skeleton.roots[0]]
    for k in skeleton.order:
        p = skeleton.parents[k]
        rel = Rotation.from_quat(local[k])
        if p < 0:
            R[k], heads[k] = rel, skeleton.heads[k] + shift
        else:
            R[k] = R[p] * rel
            heads[k] = R[p].apply(skeleton.heads[k] - skeleton.heads[p]) + heads[p]
    return heads


def random_local(rng, K, max_angle):
    axis = rng.normal(size=(K, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    return Rotation.from_rotvec(axis * rng.uniform(0, max_angle, size=(K, 1))).as_quat()


def test_joints_of_a_random_rig_recovered(device, rng):
    """Every joint targeted, from the rest pose: the fitted pose's heads, by the
    reference FK, land on the targets (a pose of 12 bones, up to 60 degrees each)."""
    skeleton = random_forest(rng, 12, num_roots=2)
    L = 3
    local = np.stack([random_local(rng, 12, np.pi / 3) for _ in range(L)])
    root = skeleton.heads[skeleton.roots[0]] + 0.3 * rng.normal(size=(L, 3))
    targets = np.stack([reference_heads(skeleton, local[l], root[l]) for l in range(L)])
    fit = ws.fit_pose(skeleton, target_joints=targets, device=device)
    got = np.stack([reference_heads(skeleton, fit.rotations[l], fit.root_position[l]) for l in range(L)])
    np.testing.assert_allclose(got, targets, atol=1e-5 * skeleton.size)
    assert fit.residual.max() <= 1e-5 * skeleton.size


@pytest.mark.parametrize("name", ["gltf/Soldier.glb", "gltf/SimpleSkin.gltf", "hand"])
def test_clip_pose_and_back_play_the_same(name):
    """clip_pose then pose_clip gives a clip of the rig whose vertices and joints are the
    original clip's (these rigs' bones stay joined to their parents)."""
    c = load_shared(name)
    for animation in list(c.animations)[:2]:
        clip = c.clip(animation)
        t = ws.frame_times(clip, fps=10.0)[:25]
        t = t if t.size > 1 else np.array([0.0, 0.05])
        rotations, root = ws.clip_pose(c, clip, t)
        back = ws.pose_clip(c, rotations, root, t, base=clip)
        size = c.mesh.size
        np.testing.assert_allclose(
            ws.animate(c, animation=back, times=t), ws.animate(c, animation=clip, times=t), atol=1e-5 * size
        )
        # the pose's own heads (reference FK) are the clip's joints
        joints = ws.joint_positions(c, animation=clip, times=t)
        for l in range(0, t.size, 6):
            np.testing.assert_allclose(reference_heads(c.skeleton, rotations[l], root[l]), joints[l], atol=1e-5 * size)


def test_feet_pinned_on_a_clip(device):
    """The clean-up fit_pose on joints is for: Soldier's Walk with the hips where the clip
    has them and both feet moved (2% of the size down and forward), every other joint
    free, started from the clip's own pose. The targeted joints land on their targets;
    bones with no targeted joint below them (spine, arms, head) keep the clip's rotations."""
    c = load_shared("gltf/Soldier.glb")
    clip = c.clip("Walk")
    t = ws.frame_times(clip, fps=10.0)[:12]
    joints = ws.joint_positions(c, animation=clip, times=t)
    names = c.joint_names
    hips, feet = names.index("mixamorig:Hips"), [names.index("mixamorig:LeftFoot"), names.index("mixamorig:RightFoot")]
    targets = np.full_like(joints, np.nan)
    targets[:, hips] = joints[:, hips]
    targets[:, feet] = joints[:, feet] + 0.02 * c.skeleton.size * np.array([0.0, -0.7, 0.7])
    start, root = ws.clip_pose(c, clip, t)
    fit = ws.fit_pose(c, target_joints=targets, init=start, init_root_position=root, warm_start=False, device=device)
    pinned = ws.pose_clip(c, fit.rotations, fit.root_position, t, base=clip)
    got = ws.joint_positions(c, animation=pinned, times=t)
    size = c.skeleton.size
    np.testing.assert_allclose(got[:, [hips] + feet], targets[:, [hips] + feet], atol=1e-5 * size)
    legs = {
        names.index(f"mixamorig:{side}{part}")
        for side in ("Left", "Right")
        for part in ("UpLeg", "Leg", "Foot", "ToeBase")
    }
    untouched = [k for k in range(len(names)) if k not in legs and k != hips]
    dots = np.abs(np.sum(fit.rotations[:, untouched] * start[:, untouched], axis=-1))
    assert dots.min() >= 1 - 1e-9
    # the legs did move: the feet's targets are not where the clip put them
    assert np.abs(got[:, feet] - joints[:, feet]).max() > 0.01 * size


def test_bad_joint_targets_are_refused():
    c = load_shared("gltf/SimpleSkin.gltf")
    K = c.skeleton.num_bones
    with pytest.raises(ValueError, match="one of them"):
        ws.fit_pose(c)
    with pytest.raises(ValueError, match=rf"expected \(K, 3\) or \(L, K, 3\) with K = {K}"):
        ws.fit_pose(c, target_joints=np.zeros((K + 1, 3)))
    partial = np.zeros((2, K, 3))
    partial[1, 0, 2] = np.nan
    with pytest.raises(ValueError, match="joint 0 has NaN or infinite values in some frames"):
        ws.fit_pose(c, target_joints=partial)
    with pytest.raises(ValueError, match="every joint is NaN"):
        ws.fit_pose(c, target_joints=np.full((K, 3), np.nan))
    with pytest.raises(ValueError, match=r"rotations: expected \(2, "):
        ws.pose_clip(c, np.zeros((3, K, 4)), np.zeros((3, 3)), [0.0, 1.0])
