"""Playback: reference frames, scipy's Slerp, constant angular speed, shortest arc."""

import numpy as np
import pytest
from conftest import load_shared, random_quaternions
from scipy.spatial.transform import Rotation, Slerp

from warpskin import Animation


def _angle(a, b):
    return 2 * np.arccos(np.clip(np.abs(np.sum(a * b, -1)), 0, 1))


def test_reference_frames_reproduced(device, rng):
    q = random_quaternions(rng, (7, 5))
    r = rng.normal(size=(7, 3))
    anim = Animation(q, r, duration=3.0)
    out_q, out_r = anim.sample(anim.times, device=device)
    np.testing.assert_allclose(_angle(out_q, q), 0, atol=2e-3)  # float32 acos near 1
    np.testing.assert_allclose(np.abs(np.sum(out_q * q, -1)), 1, atol=1e-6)
    np.testing.assert_allclose(out_r, r, atol=1e-5)


def test_agrees_with_scipy_slerp(device, rng):
    L, K = 9, 4
    q = random_quaternions(rng, (L, K))
    q[rng.uniform(size=(L, K)) < 0.5] *= -1  # random signs: still the same rotations
    anim = Animation(q, duration=2.0)
    times = rng.uniform(0, 2.0, size=50)
    out_q, _ = anim.sample(times, device=device)
    for k in range(K):
        ref = Slerp(anim.times, Rotation.from_quat(q[:, k]))(times).as_quat()
        np.testing.assert_allclose(np.abs(np.sum(out_q[:, k] * ref, -1)), 1, atol=1e-5)


def test_constant_angular_speed(device, rng):
    q = random_quaternions(rng, (2, 3))
    anim = Animation(q, duration=1.0)
    s = np.linspace(0, 1, 21)
    out_q, _ = anim.sample(s, device=device)
    total = _angle(q[0], q[1])
    from_start = np.array([_angle(out_q[i], q[0]) for i in range(len(s))])
    np.testing.assert_allclose(from_start, s[:, None] * total[None], atol=1e-3)


def test_shortest_arc_across_sign_flip(device):
    a = Rotation.from_rotvec([0, 0, 0.2]).as_quat()
    b = -Rotation.from_rotvec([0, 0, 0.4]).as_quat()  # same rotation as +, opposite sign
    anim = Animation(np.stack([a, b])[:, None], duration=1.0)
    out_q, _ = anim.sample([0.5], device=device)
    np.testing.assert_allclose(Rotation.from_quat(out_q[0, 0]).as_rotvec(), [0, 0, 0.3], atol=1e-5)


def test_context_aware_sign_flips(device):
    c = load_shared("context-aware")
    q = c.animation.rotations
    flips = np.argwhere(np.sum(q[1:] * q[:-1], -1) < 0)
    assert len(flips), "the shared animation has a sign flip between frames"
    l, k = flips[0]
    anim = c.animation
    t_mid = 0.5 * (anim.times[l] + anim.times[l + 1])
    out_q, _ = anim.sample([t_mid], device=device)
    # midway rotation sits halfway on the short arc between the two frames
    short = _angle(q[l, k], q[l + 1, k])
    np.testing.assert_allclose(_angle(out_q[0, k], q[l, k]), short / 2, atol=1e-4)


def test_resample(device, rng):
    q = random_quaternions(rng, (5, 2))
    anim = Animation(q, rng.normal(size=(5, 3)), duration=4.0)
    slow = anim.resample(duration=8.0, fps=10, device=device)
    assert slow.num_frames == 81 and slow.duration == 8.0
    np.testing.assert_allclose(np.abs(np.sum(slow.rotations[::20] * q, -1)), 1, atol=1e-6)
    np.testing.assert_allclose(slow.root_positions[::20], anim.root_positions, atol=1e-5)
    # clamped beyond the ends
    end, _ = anim.sample([-1.0, 99.0], device=device)
    np.testing.assert_allclose(np.abs(np.sum(end * q[[0, -1]], -1)), 1, atol=1e-6)


def test_single_frame_and_errors(device, rng):
    q = random_quaternions(rng, (1, 3))
    one = Animation(q)
    out, _ = one.sample([0.0, 1.0], device=device)
    np.testing.assert_allclose(np.abs(np.sum(out * q, -1)), 1, atol=1e-6)
    with pytest.raises(ValueError, match="root_positions must be"):
        Animation(random_quaternions(rng, (3, 2)), np.zeros((2, 3)))
    with pytest.raises(ValueError, match="fps must be positive"):
        Animation(q).resample(fps=0)
    with pytest.raises(ValueError, match="times contain NaN"):
        one.sample([np.nan])
