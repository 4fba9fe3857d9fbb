"""warpskin against the body-model stack on the same device: anny's Warp LBS kernel
(naver/anny) and smplx's ``lbs()`` (PyTorch), on anny's default body and on Soldier.

    python bench/peers.py [--devices cpu,cuda:0] [--frames 1,16,256,4096] [--anny-mesh FILE.npz] [--out NAME]

Peers here, never dependencies: a peer that is not installed (anny, smplx, torch) is
skipped with a note. Each side gets its inputs as its users hold them, already on the
device: warpskin a Skinner and a BonePose (``Skinner.lbs_device`` / ``dqs_device`` into
a device array); anny torch tensors through ``anny.skinning.warp_skinning.
linear_blend_skinning`` (its kernel, one thread per (frame, vertex); the rest shape
expanded to every frame, as anny's forward does); smplx ``smplx.lbs.lbs`` with the
mesh as ``v_template``, dense weights, zero shape and pose blend shapes, rotations as
matrices (``pose2rot=False``) and a joint regressor that picks each joint's nearest
vertex: its whole call (blend shapes, joints, FK, dense skinning), as its users run it.

Two cases: "one rest shape" (every frame skins the mesh) and "a rest shape per frame"
(anny's batches of bodies: each frame its own rest vertices, here the mesh moved a
little). Rows: warpskin's LBS and DQS, then each peer with ratio = the peer's time /
warpskin LBS's in the same run (above 1: warpskin is faster) and its largest difference
from warpskin's vertices, as a share of the mesh's size. ``pct_copy``: the bytes a
kernel must move (rest and influences once, or rest per frame; outputs every frame;
transforms) over its time, against the device's copy bandwidth.

anny's body takes minutes to build on a small CPU: ``--save-anny-mesh FILE.npz`` writes
its vertices, faces, influences and joints once, and ``--anny-mesh FILE.npz`` reads them
(anny's skinning kernel still comes from the installed package).
"""

from __future__ import annotations

import importlib
import statistics
import time
import warnings

import harness
import numpy as np
import warp as wp

import warpskin as ws
from warpskin import device as dev

FRAMES = (1, 16, 256, 4096)


def optional(name):
    try:
        return importlib.import_module(name)
    except Exception as err:  # noqa: BLE001 (a peer that fails to import is skipped)
        print(f"note: {name} is not usable here ({type(err).__name__}: {err}); its rows are skipped")
        return None


# ---------------------------------------------------------------- meshes
def anny_mesh(path: str | None, save: str | None):
    """(name, vertices (n, 3), faces (m, 3), ids (n, k), weights (n, k), parents (K,), heads (K, 3))."""
    if path:
        d = np.load(path)
        return parents_first("anny body", d["vertices"], d["faces"], d["ids"], d["weights"], d["parents"], d["heads"])
    anny = optional("anny")
    if anny is None:
        return None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = anny.create_fullbody_model()

    def host(x):  # a tensor or a list
        return np.asarray(x.detach().cpu().numpy() if hasattr(x, "detach") else x)

    faces = host(model.faces)
    if faces.shape[1] == 4:  # quads: two triangles each
        faces = np.concatenate([faces[:, [0, 1, 2]], faces[:, [0, 2, 3]]])
    mesh = dict(
        vertices=host(model.template_vertices).astype(np.float64),
        faces=faces.astype(np.int64),
        ids=host(model.vertex_bone_indices).astype(np.int64),
        weights=host(model.vertex_bone_weights).astype(np.float64),
        parents=host(model.bone_parents).astype(np.int64),
        heads=host(model.template_bone_heads).astype(np.float64),
    )
    if save:
        np.savez(save, **mesh)
    return parents_first("anny body", *mesh.values())


def soldier_mesh():
    path = harness.SHARED / "gltf" / "Soldier.glb"
    if not path.is_file():
        print(f"note: {path} is absent; the Soldier rows are skipped")
        return None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        c = ws.load_character(path)
    ids, w = ws.weights.prune_influences(c.weights, int(np.count_nonzero(c.weights, axis=1).max()))
    return parents_first(
        "Soldier", c.mesh.vertices, c.mesh.faces, ids, w, np.asarray(c.skeleton.parents), c.skeleton.heads
    )


def parents_first(name, V, F, ids, w, parents, heads):
    """The same rig with its bones numbered parents first (smplx walks them in that order)."""
    order = np.argsort(_depths(parents), kind="stable")
    new = np.empty_like(order)
    new[order] = np.arange(order.size)
    renumbered = np.where(parents[order] >= 0, new[np.maximum(parents[order], 0)], -1)
    return name, V, F, new[ids], w, renumbered, heads[order]


def random_pose(rng, L, K, size):
    """Rotations (L, K, 4) within 45 degrees and translations (L, K, 3) within a tenth of the size."""
    axis = rng.normal(size=(L, K, 3))
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    angle = rng.uniform(0, np.pi / 4, size=(L, K, 1))
    q = np.concatenate([axis * np.sin(angle / 2), np.cos(angle / 2)], axis=-1)
    return q, rng.normal(scale=0.1 * size, size=(L, K, 3))


def matrices(q, t):
    """(L, K, 4, 4) homogeneous transforms of rotations q (xyzw) and translations t."""
    from scipy.spatial.transform import Rotation

    L, K = q.shape[:2]
    M = np.zeros((L, K, 4, 4))
    M[..., :3, :3] = Rotation.from_quat(q.reshape(-1, 4)).as_matrix().reshape(L, K, 3, 3)
    M[..., :3, 3] = t
    M[..., 3, 3] = 1.0
    return M


# ---------------------------------------------------------------- timing
class Clock:
    """Median seconds of a call, with Warp's and torch's work on the device finished
    before reading the clock."""

    def __init__(self, device: str, torch):
        self.device, self.torch = device, torch

    def sync(self):
        wp.synchronize_device(self.device)
        if self.torch is not None and self.device.startswith("cuda"):
            self.torch.cuda.synchronize()

    def __call__(self, fn, repeats: int = 7, warmup: int = 2) -> float:
        for _ in range(warmup):
            fn()
        self.sync()
        samples = []
        for _ in range(repeats):
            start = time.perf_counter()
            fn()
            self.sync()
            samples.append(time.perf_counter() - start)
        return statistics.median(samples)


def lbs_bytes(n, k, L, K, rest_per_frame: bool):
    """Bytes LBS must move: rest (once, or per frame), influences once, outputs, transforms."""
    return n * 8 * k + (L if rest_per_frame else 1) * n * 12 + L * n * 12 + L * K * 48


# ---------------------------------------------------------------- one mesh, one device, one batch
def bench_case(device, clock, name, V, F, ids, w, parents, heads, L, rest_per_frame, rng, peers):
    n, k = ids.shape
    K = len(parents)
    size = float(np.ptp(V, axis=0).max())
    q, t = random_pose(rng, L, K, size)
    rest = V[None] + (rng.normal(scale=1e-3 * size, size=(L, n, 3)) if rest_per_frame else 0.0)  # (L or 1, n, 3)
    case = f"{name}, {n} vertices x {k} influences, {'a rest shape per frame' if rest_per_frame else 'one rest shape'}"
    skinner = ws.Skinner(ws.Mesh(V, F), None, influences=(ids, w, K), device=device)
    pose = skinner.pose(q, t)
    rest_dev = dev.to_warp(rest.reshape(-1, 3), wp.vec3, device=device) if rest_per_frame else None
    out = dev.empty_vec3(L * n, device=device)
    copy = harness.RESULTS.copy_bandwidth.get(str(device))
    nbytes = lbs_bytes(n, k, L, K, rest_per_frame)

    def row(method, seconds, ratio=None, note=""):
        gb = nbytes / seconds / 1e9
        harness.record(
            device=device,
            case=case,
            method=method,
            vertices=n,
            bones=K,
            frames=L,
            ms_per_frame=1e3 * seconds / L,
            mvert_per_s=n * L / seconds / 1e6,
            gb_per_s=gb,
            pct_copy=100 * gb / copy if copy else None,
            ratio=ratio,
            note=note,
        )

    lbs_s = clock(lambda: skinner.lbs_device(pose, out, rest=rest_dev))
    ours = out.numpy().reshape(L, n, 3).astype(np.float64)
    upload = clock(lambda: skinner.pose(q, t), repeats=3)
    row(
        "warpskin lbs",
        lbs_s,
        note=f"{lbs_s * 1e3:.4g} ms; the pose's upload from the host (not counted) {upload * 1e3:.3g} ms",
    )
    dqs_out = dev.empty_vec3(L * n, device=device)
    dqs_s = clock(lambda: skinner.dqs_device(pose, dqs_out, rest=rest_dev))
    row("warpskin dqs", dqs_s, ratio=dqs_s / lbs_s, note="ratio = its time / warpskin lbs's (target <= 1.3 on a GPU)")
    torch = peers.get("torch")
    if torch is None:
        return
    tdev = torch.device("cuda" if device.startswith("cuda") else "cpu")
    M = matrices(q, t)
    if peers.get("anny") is not None:
        lbs_anny = peers["anny"].linear_blend_skinning
        verts = torch.tensor(rest, dtype=torch.float32, device=tdev)
        weights = torch.tensor(w[None], dtype=torch.float32, device=tdev)
        indices = torch.tensor(ids[None], dtype=torch.int32, device=tdev)
        transforms = torch.tensor(M, dtype=torch.float32, device=tdev)
        expanded = verts.expand(L, -1, -1)  # as anny's forward hands its rest vertices over
        result = {}

        def call_anny():
            result["v"] = lbs_anny(expanded, weights, indices, transforms)

        try:
            seconds = clock(call_anny)
            diff = np.abs(result["v"].double().cpu().numpy() - ours).max() / size
            row(
                "anny warp_lbs",
                seconds,
                ratio=seconds / lbs_s,
                note=f"max |anny - warpskin| {diff:.2g} of the size; ratio = anny's time / warpskin lbs's",
            )
        except Exception as err:  # noqa: BLE001
            row("anny warp_lbs", float("nan"), note=harness.failure_note(err))
    if peers.get("smplx") is not None:
        smplx_row(
            clock,
            torch,
            tdev,
            peers["smplx"],
            V,
            rest,
            ids,
            w,
            parents,
            heads,
            q,
            L,
            K,
            size,
            lbs_s,
            row,
            skinner,
            device,
        )


def smplx_row(
    clock, torch, tdev, smplx_lbs, V, rest, ids, w, parents, heads, q, L, K, size, lbs_s, row, skinner, device
):
    """smplx.lbs.lbs on the same mesh and rotations; warpskin is given smplx's own joint
    transforms to compare the vertices."""
    from scipy.spatial.transform import Rotation

    n = V.shape[0]
    order = np.argsort(_depths(parents), kind="stable")  # smplx walks its joints parents first
    if not np.array_equal(order, np.arange(K)):
        row("smplx lbs", float("nan"), note="skipped: this rig's bones are not numbered parents first, as smplx needs")
        return
    dense = np.zeros((n, K), dtype=np.float32)
    np.put_along_axis(dense, ids, w.astype(np.float32), axis=1)
    nearest = np.argmin(((V[None] - heads[:, None]) ** 2).sum(-1), axis=1)  # each joint's nearest vertex
    regressor = np.zeros((K, n), dtype=np.float32)
    regressor[np.arange(K), nearest] = 1.0
    f32 = dict(dtype=torch.float32, device=tdev)
    # smplx's pose is local: the world rotations of random_pose taken as each joint's local one
    R = torch.tensor(Rotation.from_quat(q.reshape(-1, 4)).as_matrix().reshape(L, K, 3, 3), **f32)
    args = dict(
        betas=torch.zeros((L, 0), **f32),
        pose=R.reshape(L, K, 9),
        v_template=torch.tensor(rest if rest.shape[0] == L else np.broadcast_to(rest, (L, n, 3)), **f32),
        shapedirs=torch.zeros((n, 3, 0), **f32),
        posedirs=torch.zeros(((K - 1) * 9, n * 3), **f32),
        J_regressor=torch.tensor(regressor, **f32),
        parents=torch.tensor(parents, dtype=torch.long, device=tdev),
        lbs_weights=torch.tensor(dense, **f32),
        pose2rot=False,
    )
    result = {}

    def call():
        result["v"] = smplx_lbs.lbs(**args)[0]

    try:
        seconds = clock(call, repeats=3 if L >= 256 else 7, warmup=1)
    except Exception as err:  # noqa: BLE001 (out of memory at 4,096 frames, say)
        row("smplx lbs", float("nan"), note=harness.failure_note(err))
        return
    # smplx's world transforms of the joints, then warpskin's LBS with them
    J = args["J_regressor"] @ args["v_template"]  # (L, K, 3)
    _, A = smplx_lbs.batch_rigid_transform(R, J, args["parents"], dtype=torch.float32)
    A = A.double().cpu().numpy()  # (L, K, 4, 4): v' = A [v, 1]
    qa = Rotation.from_matrix(A[..., :3, :3].reshape(-1, 3, 3)).as_quat().reshape(L, K, 4)
    pose = skinner.pose(qa, A[..., :3, 3])
    rest_dev = dev.to_warp(
        np.ascontiguousarray(args["v_template"].double().cpu().numpy()).reshape(-1, 3), wp.vec3, device=device
    )
    ours = skinner.lbs_device(pose, rest=rest_dev).numpy().reshape(L, n, 3)
    diff = np.abs(result["v"].double().cpu().numpy() - ours).max() / size
    row(
        "smplx lbs",
        seconds,
        ratio=seconds / lbs_s,
        note=f"max |smplx - warpskin with smplx's joint transforms| {diff:.2g} of the size; its whole call (zero blend "
        f"shapes, dense weights); ratio = smplx's time / warpskin lbs's",
    )


def _depths(parents):
    depth = np.zeros(len(parents), dtype=np.int64)
    for b in range(len(parents)):
        p, d = parents[b], 0
        while p >= 0:
            p, d = parents[p], d + 1
        depth[b] = d
    return depth


def main():
    def options(parser):
        parser.add_argument("--frames", default=",".join(map(str, FRAMES)), help="batch sizes (default 1,16,256,4096)")
        parser.add_argument("--anny-mesh", default=None, help="anny's body from a file --save-anny-mesh wrote")
        parser.add_argument(
            "--save-anny-mesh", default=None, help="write anny's body (vertices, faces, influences, joints)"
        )
        parser.add_argument("--cpu-frames", default=None, help="batch sizes on the CPU (default: --frames)")
        parser.add_argument("--meshes", default="anny,soldier", help="which meshes (default anny,soldier)")

    args, devices = harness.command_line(__doc__, "peers", options)
    frames = [int(f) for f in args.frames.split(",")]
    cpu_frames = [int(f) for f in args.cpu_frames.split(",")] if args.cpu_frames else frames
    torch = optional("torch")
    peers = {"torch": torch}
    if torch is not None:
        peers["smplx"] = optional("smplx.lbs")
        peers["anny"] = optional("anny.skinning.warp_skinning")
    chosen = args.meshes.split(",")
    meshes = [
        m
        for m in (
            anny_mesh(args.anny_mesh, args.save_anny_mesh) if "anny" in chosen else None,
            soldier_mesh() if "soldier" in chosen else None,
        )
        if m is not None
    ]
    rng = np.random.default_rng(0)
    for device in devices:
        harness.bench_copy(device)
        clock = Clock(str(device), torch)
        for name, V, F, ids, w, parents, heads in meshes:
            for L in cpu_frames if wp.get_device(device).is_cpu else frames:
                for rest_per_frame in (False, True):
                    bench_case(str(device), clock, name, V, F, ids, w, parents, heads, L, rest_per_frame, rng, peers)
    harness.write(args, devices)


if __name__ == "__main__":
    main()
