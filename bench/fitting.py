"""Pose fitting: warpskin's Levenberg-Marquardt steps (gradient through wp.Tape, J^T J
from the closed-form Jacobian kernels) against the same fit written with PyTorch
autograd over dense LBS, the smplx way: (a) the same LM iteration with the Jacobian
from torch.func.jacfwd, (b) Adam on axis-angle parameters, the usual fitting loop.

Target: the LBS shape of a random pose (every bone up to 90 degrees, the root moved by
5% of the size), fitted from the rest pose. Rows: ms per step (whole fit time / steps),
steps to converge, the residual reached (RMS, % of the skeleton's size), and for Adam
the steps it needs to reach the residual that warpskin's fit passes after a few steps.

Last, the 394 frames of context-aware fitted in batches from a perturbed start.

    python bench/fitting.py [--devices cpu,cuda:0] [--adam-steps 2000] [--sequence-frames 394] [--out NAME]
"""

from __future__ import annotations

import argparse
import time

import harness
import numpy as np
import warp as wp
from scipy.spatial.transform import Rotation

import warpskin as ws
from warpskin import device as dev
from warpskin.playback import default_weights
from warpskin.pose_fitter import MAX_REJECTIONS, RMS_FLOOR, PoseFitter


def problem(c, seed=0):
    rng = np.random.default_rng(seed)
    K = c.skeleton.num_bones
    axis = rng.normal(size=(K, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    q = Rotation.from_rotvec(axis * rng.uniform(0, np.pi / 2, size=(K, 1))).as_quat()
    root = c.skeleton.heads[c.skeleton.roots[0]] + 0.05 * c.skeleton.size * rng.normal(size=3)
    return q, root


class TorchFit:
    """Dense LBS with FK over the bone forest in PyTorch (per-bone axis-angle relative
    rotations about each head, the root translation), float32 like warpskin."""

    def __init__(self, torch, c, W, target, device):
        self.torch, self.device = torch, device
        t = lambda a: torch.as_tensor(np.asarray(a, np.float32), device=device)  # noqa: E731
        self.W, self.rest, self.target = t(W), t(c.mesh.vertices), t(target)
        self.heads = t(c.skeleton.heads)
        self.parents = [int(p) for p in c.skeleton.parents]
        self.order = [int(k) for k in c.skeleton.order]
        self.root_head = t(c.skeleton.heads[c.skeleton.roots[0]])
        self.K = c.skeleton.num_bones

    def rodrigues(self, theta):
        torch = self.torch
        angle = torch.sqrt((theta * theta).sum(-1, keepdim=True) + 1e-12)
        axis = theta / angle
        x, y, z = axis.unbind(-1)
        zero = torch.zeros_like(x)
        Kx = torch.stack([zero, -z, y, z, zero, -x, -y, x, zero], -1).reshape(-1, 3, 3)
        s, c = torch.sin(angle)[..., None], torch.cos(angle)[..., None]
        eye = torch.eye(3, device=theta.device).expand_as(Kx)
        return eye + s * Kx + (1 - c) * (Kx @ Kx)

    def residual(self, x):
        """x (3K + 3,): axis-angle per bone, then the root position -> (n, 3)."""
        torch = self.torch
        theta, root = x[: 3 * self.K].reshape(self.K, 3), x[3 * self.K :]
        Rrel = self.rodrigues(theta)
        R, T = [None] * self.K, [None] * self.K
        for k in self.order:
            h = self.heads[k]
            p = self.parents[k]
            if p < 0:
                R[k] = Rrel[k]
                T[k] = h - R[k] @ h + (root - self.root_head)
            else:
                R[k] = R[p] @ Rrel[k]
                T[k] = R[p] @ h + T[p] - R[k] @ h
        A = torch.cat([torch.stack(R), torch.stack(T)[:, :, None]], 2).reshape(self.K, 12)
        blended = (self.W @ A).reshape(-1, 3, 4)  # dense LBS: (n, K) @ (K, 12)
        return torch.einsum("nij,nj->ni", blended[:, :, :3], self.rest) + blended[:, :, 3] - self.target

    def start(self):
        x = self.torch.zeros(3 * self.K + 3, device=self.device)
        x[3 * self.K :] = self.root_head
        return x

    def sync(self):
        if self.device != "cpu":
            self.torch.cuda.synchronize()

    def lm(self, iterations=50, tolerance=1e-7, floor=0.0):
        """The same Levenberg-Marquardt iteration as warpskin's (damping schedule,
        acceptance, stopping), with J from torch.func.jacfwd. Returns (x, RMS history)."""
        torch = self.torch
        x = self.start()
        n = self.rest.shape[0]
        r = self.residual(x)
        value = 0.5 * float((r * r).sum())
        history = [np.sqrt(2 * value / n)]
        damping, rejected = 1e-3, 0
        jac = torch.func.jacfwd(self.residual)
        for _ in range(iterations):
            if value <= floor:
                break
            J = jac(x).reshape(3 * n, -1)
            H = (J.T @ J).double()
            g = (J.T @ r.reshape(-1)).double()
            diag = torch.diagonal(H)
            system = H + torch.diag(damping * diag + 1e-9 * diag.max())
            step = -torch.linalg.solve(system, g).float()
            r_new = self.residual(x + step)
            new_value = 0.5 * float((r_new * r_new).sum())
            if new_value < value:
                converged = value - new_value <= tolerance * value
                x, r, value = x + step, r_new, new_value
                damping, rejected = max(damping / 3, 1e-9), 0
                history.append(np.sqrt(2 * value / n))
                if converged:
                    break
            else:
                damping, rejected = damping * 4, rejected + 1
                history.append(history[-1])
                if rejected >= MAX_REJECTIONS:
                    break
        return x, np.array(history)

    def adam(self, steps, lr):
        """Adam on the same parameters and objective; RMS after every step."""
        torch = self.torch
        x = self.start().clone().requires_grad_(True)
        opt = torch.optim.Adam([x], lr=lr)
        n = self.rest.shape[0]
        history = []
        for _ in range(steps):
            opt.zero_grad()
            r = self.residual(x)
            loss = 0.5 * (r * r).sum()
            loss.backward()
            opt.step()
            history.append(float(loss.detach()))
        return np.sqrt(2 * np.array(history) / n)


def bench_case(device, name, c, adam_steps):
    W = default_weights(c)
    q, root = problem(c)
    sk = ws.Skinner(c.mesh, W, skeleton=c.skeleton, device=device)
    R, t = ws.forward_kinematics(c.skeleton, q, root, root_motion="root_head")
    target = sk.lbs(R, t)[0]
    n, K = c.mesh.num_vertices, c.skeleton.num_bones
    size = c.skeleton.size
    fitter = PoseFitter(sk, "lbs")
    rest = np.zeros((1, K, 4))
    rest[..., 3] = 1

    per_step = {}
    for gradient in ("closed-form", "tape"):

        def fit():
            return fitter.fit(target[None], rest, np.zeros((1, 3)), gradient=gradient)

        fit()  # compile
        times = []
        for _ in range(3):
            start = time.perf_counter()
            _, _, history, steps = fit()
            wp.synchronize_device(device)
            times.append(time.perf_counter() - start)
        per_step[gradient] = min(times) / int(steps[0])
        if gradient == "closed-form":
            from_rest_steps = int(steps[0])
        rms = history[:, 0] / size
        harness.record(
            device=str(device),
            case=name,
            method=f"fit LBS: warpskin LM step ({gradient} gradient)",
            vertices=n,
            bones=K,
            frames=1,
            ms_per_frame=1e3 * per_step[gradient],
            ratio=per_step[gradient] / per_step["closed-form"],
            note=f"ratio = this / closed-form per step; {int(steps[0])} steps to {100 * rms[-1]:.2g}% of the size RMS "
            f"(from {100 * rms[0]:.3g}%), whole fit {1e3 * min(times):.1f} ms",
        )
    ours = per_step["closed-form"]
    # fit_pose's default: LM from the per-bone Procrustes estimate of the target (above: from rest)
    ws.fit_pose(sk, target)  # compile
    times = []
    for _ in range(3):
        start = time.perf_counter()
        estimated = ws.fit_pose(sk, target)
        wp.synchronize_device(device)
        times.append(time.perf_counter() - start)
    harness.record(
        device=str(device),
        case=name,
        method="fit LBS: fit_pose (LM from its Procrustes start)",
        vertices=n,
        bones=K,
        frames=1,
        ms_per_frame=1e3 * min(times) / estimated.iterations,
        ratio=min(times) / (ours * from_rest_steps),
        note=f"{estimated.iterations} steps (from rest: {from_rest_steps}) to "
        f"{100 * estimated.residual / size:.2g}% of the size RMS; "
        f"whole fit with the start {1e3 * min(times):.1f} ms; ratio = this whole fit / the closed-form fit from rest",
    )
    torch = harness.torch_or_none()
    if torch is None:
        return
    tdev = "cpu" if wp.get_device(device).is_cpu else "cuda"
    peer = TorchFit(torch, c, W, target, tdev)
    floor = (RMS_FLOOR * size) ** 2 * n / 2  # the peer stops where fit_pose does
    peer.lm(iterations=2)  # warm up
    peer.sync()
    start = time.perf_counter()
    _, peer_history = peer.lm(floor=floor)
    peer.sync()
    peer_time = time.perf_counter() - start
    peer_steps = len(peer_history) - 1
    harness.record(
        device=str(device),
        case=name,
        method="fit LBS: torch LM step (jacfwd, dense LBS)",
        vertices=n,
        bones=K,
        frames=1,
        ms_per_frame=1e3 * peer_time / peer_steps,
        ratio=(peer_time / peer_steps) / ours,
        note=f"ratio = torch / warpskin (closed-form) per step; {peer_steps} steps to "
        f"{100 * peer_history[-1] / size:.2g}% of the size",
    )
    best = None
    for lr in (0.003, 0.01, 0.03):
        peer.sync()
        start = time.perf_counter()
        adam = peer.adam(adam_steps, lr) / size
        peer.sync()
        seconds = time.perf_counter() - start
        if best is None or adam.min() < best[1].min():
            best = (lr, adam, seconds)
    lr, adam, seconds = best
    per_step = seconds / adam_steps
    # the residual Adam reaches, and how many steps each method needs to get there
    level = adam.min()
    adam_to = int(np.argmax(adam <= level)) + 1
    ours_to = int(np.argmax(rms <= level)) if np.any(rms <= level) else None
    harness.record(
        device=str(device),
        case=name,
        method="fit LBS: torch Adam step (autograd, dense LBS)",
        vertices=n,
        bones=K,
        frames=1,
        ms_per_frame=1e3 * per_step,
        ratio=per_step / ours,
        note=f"ratio = torch / warpskin (closed-form) per step; best of lr 0.003/0.01/0.03 (lr {lr}): "
        f"{100 * level:.2g}% of the size "
        f"after {adam_to} of {adam_steps} steps ({1e3 * adam_to * per_step:.0f} ms); warpskin passes it after "
        f"{ours_to} steps "
        f"({'-' if ours_to is None else f'{1e3 * ours_to * ours:.0f}'} ms)",
    )


def bench_sequence(device, c, frames):
    """All frames of the character's animation in batched LM (every frame in the same
    launches), from the file's pose perturbed by up to 0.3 rad per bone."""
    W = harness.character_weights(c)
    sk = ws.Skinner(c.mesh, W, skeleton=c.skeleton, device=device)
    q, root = c.animation.rotations[:frames], c.animation.root_positions[:frames]
    R, t = ws.forward_kinematics(c.skeleton, q, root, root_motion="root_head")
    targets = sk.lbs(R, t)
    L, K = q.shape[:2]
    rng = np.random.default_rng(0)
    noise = Rotation.from_rotvec(rng.normal(size=(L * K, 3)) * 0.3 / np.sqrt(3))
    start = (noise * Rotation.from_quat(q.reshape(-1, 4))).as_quat().reshape(L, K, 4)
    ws.fit_pose(sk, targets[:2], init=start[:2], init_root_position=root[:2])  # compile
    begin = time.perf_counter()
    fit = ws.fit_pose(sk, targets, init=start, init_root_position=root)
    wp.synchronize_device(device)
    seconds = time.perf_counter() - begin
    size = c.skeleton.size
    harness.record(
        device=str(device),
        case=c.name,
        method="fit LBS: batched frames, perturbed start",
        vertices=c.mesh.num_vertices,
        bones=K,
        frames=L,
        ms_per_frame=1e3 * seconds / L,
        note=f"{L} frames in batches of {PoseFitter(sk).frames_per_batch}: steps per frame median "
        f"{int(np.median(fit.iterations))}, "
        f"max {int(fit.iterations.max())}; RMS after: max {100 * fit.residual.max() / size:.2g}% of the size; "
        f"{seconds:.2f} s in all",
    )


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--devices", default=None)
    parser.add_argument("--adam-steps", type=int, default=2000)
    parser.add_argument("--sequence-frames", type=int, default=394, help="frames of context-aware fitted in batches")
    parser.add_argument("--out", default=None)
    args = parser.parse_args()
    dev.init()
    devices = harness.devices_from(args.devices)
    args.out = args.out or harness.default_out("fitting")
    print("device | case | method | vertices | bones | frames | ms/step | | | | ratio | note")
    for device in devices:
        for name in ("hand", "context-aware"):
            bench_case(device, name, harness.load(name), args.adam_steps)
            harness.write(args, devices)
        bench_sequence(device, harness.load("context-aware"), args.sequence_frames)
        harness.write(args, devices)


if __name__ == "__main__":
    main()
