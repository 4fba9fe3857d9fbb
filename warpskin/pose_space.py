"""Pose-space weights of context-aware deformation (Weber et al. 2007): how near a pose is
to each example pose (:func:`pose_distance`, over the bones' relative rotations) and the
radial-basis weights of the examples that interpolate them (:class:`PoseSpaceWeights`)."""

from __future__ import annotations

import warnings

import numpy as np

from .rotations import validate_quaternions

POSE_KERNELS = {
    # phi(r) for r = pose distance / scale
    "gaussian": lambda r: np.exp(-(r**2)),
    "inverse_multiquadric": lambda r: 1.0 / np.sqrt(1.0 + r**2),
}


def pose_distance(a, b) -> np.ndarray:
    """Distance between poses, broadcasting over leading axes: a, b (..., K, 4) xyzw.

    sqrt(sum_k theta_k^2) with theta_k the angle (radians) of the rotation that
    takes bone k of one pose to the other. It depends on each quaternion only up
    to sign (q and -q are one rotation): theta = 4 atan2(|a - b'|, |a + b'|)
    with b' = +-b in a's hemisphere, accurate for small and large angles.
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    sign = np.where(np.sum(a * b, axis=-1, keepdims=True) < 0, -1.0, 1.0)
    b = sign * b
    theta = 4.0 * np.arctan2(np.linalg.norm(a - b, axis=-1), np.linalg.norm(a + b, axis=-1))
    return np.sqrt(np.sum(theta**2, axis=-1))


class PoseSpaceWeights:
    """a_j(P) = sum_t c_jt phi(|P - P_t| / scale), with a_j(P_i) = [i = j], normalized.

    example_poses : (J, K, 4) xyzw relative bone rotations
    kernel : "inverse_multiquadric" (1 / sqrt(1 + r^2), default) or "gaussian" (exp(-r^2))
    scale : distance scale of phi, radians (default: half the mean distance from
        each example pose to its nearest other one; 1 for a single example)

    Why these defaults: along the animations of the shared context-aware
    character and of the demo arm, they keep every a_j >= -0.12 (the Gaussian
    at the same scale dips to -0.23, and both overshoot more at larger scales);
    much smaller scales make a_j jump from one example to the next.

    The J x J system is solved once. Frames where sum_j a_j cancels to
    rounding noise (or every phi underflows, far from all examples with the
    Gaussian) cannot be normalized: they get a = 0 (no correction) and a warning.
    """

    def __init__(self, example_poses, *, kernel: str = "inverse_multiquadric", scale: float | None = None, names=None):
        P = validate_quaternions(np.asarray(example_poses, dtype=np.float64), name="example poses")
        if P.ndim != 3 or P.shape[0] == 0:
            raise ValueError(f"example poses: expected (J, K, 4) with J >= 1, found {P.shape}")
        if kernel not in POSE_KERNELS:
            raise ValueError(f"pose-space kernel must be one of {sorted(POSE_KERNELS)}, found {kernel!r}")
        J = P.shape[0]
        names = list(names) if names is not None else [f"example {j}" for j in range(J)]
        D = pose_distance(P[:, None], P[None])
        for i in range(J):
            for j in range(i + 1, J):
                if D[i, j] < 1e-9:
                    raise ValueError(
                        f"{names[i]} and {names[j]} have the same pose: the pose-space weights would be undefined"
                    )
        if scale is None:
            scale = 0.5 * float(np.mean(np.min(D + np.diag(np.full(J, np.inf)), axis=1))) if J > 1 else 1.0
        if not np.isfinite(scale) or scale <= 0:
            raise ValueError(f"pose-space scale must be a positive number of radians, found {scale}")
        self.poses, self.kernel, self.scale, self.names = P, kernel, float(scale), names
        phi = POSE_KERNELS[kernel](D / self.scale)
        cond = np.linalg.cond(phi)
        if not np.isfinite(cond) or cond > 1e12:
            raise ValueError(
                f"pose-space system is singular (condition {cond:.3g}) with kernel {kernel!r} and scale "
                f"{self.scale:.3g}; try another scale"
            )
        self.coefficients = np.linalg.solve(phi, np.eye(J))  # (J, J): a(P) = phi(P) @ C

    @property
    def num_examples(self) -> int:
        return self.poses.shape[0]

    def __call__(self, poses) -> np.ndarray:
        """(L, J) float64 weights for poses (L, K, 4) (or one pose (K, 4) -> (1, J))."""
        P = validate_quaternions(np.asarray(poses, dtype=np.float64), name="poses")
        if P.ndim == 2:
            P = P[None]
        if P.shape[1:] != self.poses.shape[1:]:
            raise ValueError(f"poses: expected (L, {self.poses.shape[1]}, 4) to match the examples, found {P.shape}")
        phi = POSE_KERNELS[self.kernel](pose_distance(P[:, None], self.poses[None]) / self.scale)  # (L, J)
        raw = phi @ self.coefficients
        total = raw.sum(axis=1, keepdims=True)
        # sum_j a_j cancels (or phi underflows): the normalization would be noise
        magnitude = np.abs(phi) @ np.abs(self.coefficients).sum(axis=1)
        degenerate = ~(np.abs(total[:, 0]) > 1e-8 * magnitude)
        if degenerate.any():
            warnings.warn(
                f"{int(degenerate.sum())} frames (first: {int(np.flatnonzero(degenerate)[0])}) are too far "
                "from every example pose "
                f"to normalize the pose-space weights (scale {self.scale:.3g} rad); they get no example correction",
                stacklevel=2,
            )
        return np.where(degenerate[:, None], 0.0, raw / np.where(degenerate[:, None], 1.0, total))
