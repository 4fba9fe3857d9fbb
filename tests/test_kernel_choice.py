"""The kernel table (warpskin.kernel_choice): every entry runs where the table says, and
skins as the dense references of test_skinning do."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from test_skinning import dense_dqs, dense_lbs, mesh_of, random_rig

from warpskin import BonePose, Skinner, kernel_choice
from warpskin.weights import prune_influences


@pytest.mark.parametrize("method", ["lbs", "dqs", "lbs of matrices"])
def test_every_entry_of_the_kernel_table_against_dense(device, rng, method):
    """Each (frames, influences) cell of warpskin.kernel_choice's table on this device,
    through the Skinner, against the dense reference; the table names what ran. "lbs"
    skins poses built from rotations (rigid by construction), "lbs of matrices" the same
    transforms given as matrices (BonePose.from_matrices, the affine cells)."""
    for frames in (1, 5):
        for k in (4, 3, 6):
            V, W, q, t = random_rig(rng, n=250, K=7, L=frames)
            ids, w = prune_influences(W, k)
            Wk = np.zeros_like(W)
            np.put_along_axis(Wk, ids, w, axis=1)
            sk = Skinner(mesh_of(V), None, influences=(ids, w, 7), device=device)
            rigid = method == "lbs"
            choice = kernel_choice.skinning_kernel(method.split()[0], frames, k, device != "cpu", rigid=rigid)
            ran = []
            launch = sk.launcher.launch

            def spy(kernel, *args, **kwargs):
                ran.append(kernel)
                return launch(kernel, *args, **kwargs)

            sk.launcher.launch = spy
            if method == "lbs of matrices":
                R = Rotation.from_quat(q.reshape(-1, 4)).as_matrix().reshape(frames, 7, 3, 3)
                pose = BonePose.from_matrices(np.concatenate([R, t[..., None]], -1), np.zeros((7, 3)), device=device)
                assert not pose.exactly_rigid
                got = sk.host_frames(sk.lbs_device(pose), frames)
            else:
                got = sk.lbs(q, t) if method == "lbs" else sk.dqs(q, t)
            assert choice.kernel in ran, (frames, k, [getattr(r, "key", r) for r in ran])
            expected = dense_dqs(V, Wk, q, t) if method == "dqs" else dense_lbs(V, Wk, q, t)
            np.testing.assert_allclose(got, expected, atol=2e-5 * np.ptp(V))
