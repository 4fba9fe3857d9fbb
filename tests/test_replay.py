"""FrameReplay (warpskin.replay) and BonePose.update: a recorded per-face frame
replayed for new poses against faces_device on fresh BonePoses, on every device."""

import numpy as np
import pytest
from conftest import load_shared, random_quaternions

from warpskin import BonePose, Skinner, forward_kinematics, harmonic_weights
from warpskin.replay import FrameReplay


def random_pose(rng, skeleton, frames):
    q = random_quaternions(rng, (frames, skeleton.num_bones)) * 0.3 + [0, 0, 0, 1]
    return forward_kinematics(skeleton, q / np.linalg.norm(q, axis=-1, keepdims=True))


def test_bone_pose_update_equals_a_new_pose(device, rng):
    q, t = random_quaternions(rng, (2, 5)) * 3.0, rng.normal(size=(2, 5, 3))  # not unit: update normalizes
    pose = BonePose(random_quaternions(rng, (2, 5)), rng.normal(size=(2, 5, 3)), device=device)
    address = pose.quats.ptr
    pose.update(q, t)
    fresh = BonePose(q, t, device=device)
    assert pose.quats.ptr == address
    for name in ("quats", "translations", "matrices", "dual_real", "dual_dual"):
        np.testing.assert_array_equal(getattr(pose, name).numpy(), getattr(fresh, name).numpy())
    np.testing.assert_allclose(pose.host_linear, fresh.host_linear)
    with pytest.raises(ValueError, match="expected 2 frames x 5 bones"):
        pose.update(q[:1], t[:1])
    q[1, 2] = 0.0
    with pytest.raises(ValueError, match=r"bone rotation \(1, 2\) has zero length"):
        pose.update(q, t)


@pytest.mark.parametrize("engine", ["dense", "superlu"])
def test_replayed_faces_follow_the_updated_pose(device, rng, engine):
    c = load_shared("hand")
    W = harmonic_weights(c.mesh, c.handles, skeleton=c.skeleton)
    sk = Skinner(c.mesh, W, skeleton=c.skeleton, device=device, stitch_engine=engine)
    pose = sk.pose(*random_pose(rng, c.skeleton, 2))
    replay = sk.faces_replay(pose)
    # recorded as a CUDA graph exactly where every kernel is warp's own, on a GPU
    import warp as wp

    on_gpu = wp.get_device(device).is_cuda and wp.is_mempool_enabled(wp.get_device(device))
    assert replay.recorded == (on_gpu and engine == "dense")
    size = c.mesh.size
    first = replay.launch().numpy().copy()
    np.testing.assert_allclose(first, sk.faces_device(pose).numpy(), atol=1e-6 * size)
    for _ in range(2):
        R, t = random_pose(rng, c.skeleton, 2)
        pose.update(R, t)
        got = replay.launch().numpy()
        want = sk.faces_device(sk.pose(R, t)).numpy()
        np.testing.assert_allclose(got, want, atol=1e-6 * size)
        assert np.abs(got - first).max() > 1e-3 * size  # the new pose is felt
    with pytest.raises(ValueError, match="needs a BonePose"):
        sk.faces_replay(np.zeros((1, c.skeleton.num_bones, 4)))


def test_frame_replay_without_recording_recomputes(device, rng):
    import warp as wp

    source = wp.array(rng.normal(size=16).astype(np.float32), dtype=float, device=device)
    replay = FrameReplay(lambda: wp.clone(source), device=device, record=False)
    assert not replay.recorded
    source.assign(np.arange(16, dtype=np.float32))
    np.testing.assert_array_equal(replay.launch().numpy(), np.arange(16, dtype=np.float32))
    with pytest.raises(ValueError, match="compute must return a Warp array"):
        FrameReplay(lambda: source.numpy(), device=device)
