"""Forward kinematics against an independent scipy walk, on random forests and on
every frame of the shared characters."""

import numpy as np
import pytest
from conftest import CHARACTERS, load_shared, random_forest, random_quaternions
from scipy.spatial.transform import Rotation

from warpskin import Skeleton, forward_kinematics
from warpskin.kinematics import posed_bones, root_offsets


def reference_fk(heads, tails, parents, rel, offset):
    """Recursive scipy FK of one frame: posed heads and tails (K, 3)."""
    K = len(parents)
    R = [None] * K
    t = [None] * K

    def solve(k):
        if R[k] is not None:
            return
        r_rel = Rotation.from_quat(rel[k])
        if parents[k] < 0:
            R[k] = r_rel
            t[k] = heads[k] - r_rel.apply(heads[k]) + offset
        else:
            p = parents[k]
            solve(p)
            R[k] = R[p] * r_rel
            t[k] = R[p].apply(heads[k]) + t[p] - R[k].apply(heads[k])

    for k in range(K):
        solve(k)
    ph = np.array([R[k].apply(heads[k]) + t[k] for k in range(K)])
    pt = np.array([R[k].apply(tails[k]) + t[k] for k in range(K)])
    return ph, pt


@pytest.mark.parametrize("num_roots", [1, 3])
def test_random_forest(device, rng, num_roots):
    sk = random_forest(rng, 23, num_roots)
    L = 6
    rel = random_quaternions(rng, (L, 23))
    rootpos = rng.normal(size=(L, 3))
    R, t = forward_kinematics(sk, rel, rootpos, root_motion="offset", device=device)
    heads, tails = posed_bones(sk, R, t)
    for l in range(L):
        ph, pt = reference_fk(sk.heads, sk.tails, sk.parents, rel[l], rootpos[l])
        np.testing.assert_allclose(heads[l], ph, atol=1e-5 * sk.size)
        np.testing.assert_allclose(tails[l], pt, atol=1e-5 * sk.size)
    # the child's head follows its parent's transform
    for k in np.flatnonzero(sk.parents >= 0):
        p = sk.parents[k]
        moved = np.einsum("lij,j->li", Rotation.from_quat(R[:, p]).as_matrix(), sk.heads[k]) + t[:, p]
        np.testing.assert_allclose(heads[:, k], moved, atol=1e-5 * sk.size)


@pytest.mark.parametrize("name", CHARACTERS)
def test_shared_characters_every_frame(device, name):
    c = load_shared(name)
    sk, anim = c.skeleton, c.animation
    R, t = forward_kinematics(sk, anim.rotations, anim.root_positions, device=device)
    heads, tails = posed_bones(sk, R, t)
    offsets = root_offsets(sk, anim.root_positions, anim.num_frames)
    for l in range(anim.num_frames):
        ph, pt = reference_fk(sk.heads, sk.tails, sk.parents, anim.rotations[l], offsets[l])
        np.testing.assert_allclose(heads[l], ph, atol=1e-5 * sk.size)
        np.testing.assert_allclose(tails[l], pt, atol=1e-5 * sk.size)
    if np.any(anim.root_positions):
        # "auto" is root_head: the first root's head lands on rootpos in every frame
        np.testing.assert_allclose(heads[:, sk.roots[0]], anim.root_positions, atol=1e-5 * sk.size)


def test_root_motion_modes(rng):
    sk = random_forest(rng, 5, 2)
    r = rng.normal(size=(4, 3))
    h0 = sk.heads[sk.roots[0]]
    np.testing.assert_allclose(root_offsets(sk, r, 4, "root_head"), r - h0)
    np.testing.assert_allclose(root_offsets(sk, r, 4, "offset"), r)
    np.testing.assert_allclose(root_offsets(sk, r, 4, "relative"), r - r[0])
    np.testing.assert_allclose(root_offsets(sk, r, 4, "none"), 0)
    np.testing.assert_allclose(root_offsets(sk, r, 4, "auto"), r - h0)
    np.testing.assert_allclose(root_offsets(sk, np.zeros((4, 3)), 4, "auto"), 0)
    with pytest.raises(ValueError, match="root_motion must be one of"):
        root_offsets(sk, r, 4, "sideways")
    with pytest.raises(ValueError, match=r"expected \(3, 3\)"):
        root_offsets(sk, r, 3, "offset")


def test_identity_pose_is_rest(device, rng):
    sk = random_forest(rng, 8, 2)
    R, t = forward_kinematics(sk, np.tile([0, 0, 0, 1.0], (8, 1)), device=device)
    heads, tails = posed_bones(sk, R, t)
    np.testing.assert_allclose(heads[0], sk.heads, atol=1e-6)
    np.testing.assert_allclose(tails[0], sk.tails, atol=1e-6)


def test_bad_rotations(rng):
    sk = random_forest(rng, 3)
    with pytest.raises(ValueError, match=r"expected \(L, 3, 4\)"):
        forward_kinematics(sk, np.zeros((2, 4, 4)))
    q = random_quaternions(rng, (2, 3))
    q[1, 2] = 0
    with pytest.raises(ValueError, match=r"rotations: quaternion at index \(1, 2\) has zero length"):
        forward_kinematics(sk, q)
    with pytest.raises(ValueError, match="parent cycle"):
        Skeleton(np.zeros((2, 3)), np.ones((2, 3)), [1, 0])


def test_rig_fk_kernel_against_a_dense_reference(device, rng):
    """compose_skinning_matrices on a random forest of nodes with translation, rotation
    and non-uniform scale, against matrices composed here with scipy's Rotation."""
    from scipy.spatial.transform import Rotation

    from warpskin import Rig

    N, L = 9, 4
    parents = np.full(N, -1)
    for k in range(2, N):  # two roots, parents before children in no particular order
        parents[k] = rng.integers(0, k)
    order = rng.permutation(N)  # shuffle the node numbering
    inverse = np.argsort(order)
    parents = np.where(parents[order] >= 0, inverse[np.maximum(parents[order], 0)], -1)
    bone_nodes = rng.integers(0, N, 6)
    ibm = rng.normal(size=(6, 3, 4))
    rig = Rig(
        parents, rng.normal(size=(N, 3)), random_quaternions(rng, (N,)), rng.uniform(0.5, 2, (N, 3)), bone_nodes, ibm
    )
    pose = rig.rest_pose(L)
    pose.rotations[:] = random_quaternions(rng, (L, N))
    pose.scales[:] = rng.uniform(0.5, 2, (L, N, 3))
    pose.translations[:] = rng.normal(size=(L, N, 3))
    got = rig.skinning_transforms(pose, device=device).numpy()

    def local(l, k):
        M = np.eye(4)
        M[:3, :3] = Rotation.from_quat(pose.rotations[l, k]).as_matrix() @ np.diag(pose.scales[l, k])
        M[:3, 3] = pose.translations[l, k]
        return M

    for l in range(L):
        for b, node in enumerate(bone_nodes):
            world, k = np.eye(4), node
            while k >= 0:
                world = local(l, k) @ world
                k = parents[k]
            expected = world @ np.vstack([ibm[b], [0, 0, 0, 1]])
            np.testing.assert_allclose(got[l, b], expected[:3], rtol=1e-4, atol=1e-4 * np.abs(expected).max())
