"""BonePose (warpskin/pose.py): the rows LBS reads, against scipy's rotation matrices of
the same transforms, and what each pose may be asked for."""

import numpy as np
import pytest
from conftest import random_quaternions
from scipy.spatial.transform import Rotation

from warpskin import BonePose


def affine_rows(R, t):
    """(L, 3K, 4): row r of bone b = (R_b[r, :], t_b[r]), the layout of BonePose.lbs_rows."""
    L, K = t.shape[:2]
    return np.concatenate([R, t[..., None]], axis=-1).reshape(L, 3 * K, 4)


def test_rows_of_a_pose_from_rotations(device, rng):
    L, K = 5, 9
    q = random_quaternions(rng, (L, K)) * rng.uniform(0.5, 2.0, size=(L, K, 1))  # not unit: the pose normalizes
    t = rng.normal(size=(L, K, 3))
    pose = BonePose(q, t, device=device)
    assert pose.exactly_rigid
    R = Rotation.from_quat(q.reshape(-1, 4)).as_matrix().reshape(L, K, 3, 3)
    np.testing.assert_allclose(pose.lbs_rows.numpy(), affine_rows(R, t), atol=2e-6 * (1 + np.abs(t).max()))
    unit = q / np.linalg.norm(q, axis=-1, keepdims=True)
    rigid = pose.rigid_rows.numpy().reshape(L, K, 2, 4)
    np.testing.assert_allclose(rigid[:, :, 0], unit, atol=1e-6)
    np.testing.assert_allclose(rigid[:, :, 1, :3], t, atol=1e-6 * (1 + np.abs(t).max()))
    np.testing.assert_array_equal(rigid[:, :, 1, 3], 0.0)


def test_update_refills_the_rows_in_place(device, rng):
    """Rows asked for before BonePose.update keep their arrays (work recorded on them,
    a FrameReplay, reads the new frame) and hold the new transforms after it."""
    L, K = 2, 6
    pose = BonePose(random_quaternions(rng, (L, K)), rng.normal(size=(L, K, 3)), device=device)
    rows, rigid = pose.lbs_rows, pose.rigid_rows
    q, t = random_quaternions(rng, (L, K)), rng.normal(size=(L, K, 3))
    pose.update(q, t)
    assert pose.lbs_rows is rows and pose.rigid_rows is rigid
    R = Rotation.from_quat(q.reshape(-1, 4)).as_matrix().reshape(L, K, 3, 3)
    np.testing.assert_allclose(rows.numpy(), affine_rows(R, t), atol=2e-6 * (1 + np.abs(t).max()))
    np.testing.assert_allclose(rigid.numpy().reshape(L, K, 2, 4)[:, :, 1, :3], t, atol=1e-6 * (1 + np.abs(t).max()))


def test_a_pose_from_matrices_gives_its_matrices_as_rows(device, rng):
    """Affine matrices (scale and shear too) come back as they are; such a pose is not
    exactly rigid and has no rigid rows (LBS reads its matrices)."""
    L, K = 3, 5
    M = rng.normal(size=(L, K, 3, 4))
    pose = BonePose.from_matrices(M, rng.normal(size=(K, 3)), device=device)
    assert not pose.exactly_rigid
    np.testing.assert_allclose(
        pose.lbs_rows.numpy(), affine_rows(M[..., :3], M[..., 3]), atol=1e-6 * (1 + np.abs(M).max())
    )
    with pytest.raises(ValueError, match="built from matrices"):
        pose.rigid_rows
