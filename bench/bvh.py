"""Motion files and retargeting on the CPU: reading BVH against the Python BVH libraries
installed in the same run (pybvh, bvhio: peers here, never dependencies; a peer that is
not installed is skipped), their joint positions compared, and retargeting 10,000 frames
of a 65-joint skeleton onto Soldier.glb.

    python bench/bvh.py [--out bench/results/NAME]

The 65-joint file is written at the start of the run (warpskin.bvh_writer.write_bvh): a Mixamo-
style skeleton with four joints per finger, smooth random rotations, a walking root.
ratio = the peer's time / warpskin's, paired in the same run.
"""

from __future__ import annotations

import argparse
import importlib
import tempfile
import warnings
from pathlib import Path

import harness
import numpy as np

import warpskin as ws
from warpskin import device as dev
from warpskin.bvh_writer import write_bvh

FRAMES = 10_000


def skeleton65():
    """(names, parents, offsets) of a 65-joint humanoid in centimetres, Y up."""
    names, parents, offsets = [], [], []

    def add(name, parent, offset):
        names.append(name)
        parents.append(parent)
        offsets.append(offset)
        return len(names) - 1

    hips = add("Hips", -1, [0, 100, 0])
    chest = hips
    for name in ("Spine", "Spine1", "Spine2", "Spine3"):
        chest = add(name, chest, [0, 10, 0])
    head = add("Head", add("Neck1", add("Neck", chest, [0, 12, 0]), [0, 5, 0]), [0, 6, 0])
    add("HeadTop", head, [0, 15, 0])
    for side, sx in (("Left", 1), ("Right", -1)):
        hand = add(
            f"{side}Hand",
            add(
                f"{side}ForeArm",
                add(f"{side}Arm", add(f"{side}Shoulder", chest, [sx * 5, 8, 0]), [sx * 12, 0, 0]),
                [sx * 25, 0, 0],
            ),
            [sx * 22, 0, 0],
        )
        for k, finger in enumerate(("Thumb", "Index", "Middle", "Ring", "Pinky")):
            joint = hand
            for segment in range(1, 5):
                joint = add(f"{side}Hand{finger}{segment}", joint, [sx * 3, 0, (k - 2) * 1.5])
    for side, sx in (("Left", 1), ("Right", -1)):
        foot = add(
            f"{side}Foot", add(f"{side}Leg", add(f"{side}UpLeg", hips, [sx * 9, -5, 0]), [0, -42, 0]), [0, -42, 0]
        )
        add(f"{side}ToeBase", foot, [0, -5, 12])
    return names, np.array(parents), np.array(offsets, dtype=float)


def write_long_file(path: Path, frames: int = FRAMES) -> Path:
    from scipy.spatial.transform import Rotation

    names, parents, offsets = skeleton65()
    J = len(names)
    rng = np.random.default_rng(0)
    phase = np.linspace(0, 20 * np.pi, frames)[:, None]
    angles = 30 * np.sin(phase + rng.uniform(0, 6, (1, 3 * J))).reshape(frames, J, 3)
    q = Rotation.from_euler("ZYX", angles.reshape(-1, 3), degrees=True).as_quat().reshape(frames, J, 4)
    translations = np.repeat(offsets[None], frames, axis=0)
    translations[:, 0] = np.column_stack(
        [np.linspace(0, 500, frames), 100 + 3 * np.sin(4 * phase[:, 0]), np.zeros(frames)]
    )
    return write_bvh(path, names, parents, offsets, q, translations, 1 / 120)


def peers():
    found = {}
    for name in ("pybvh", "bvhio"):
        try:
            found[name] = importlib.import_module(name)
        except ImportError:
            print(f"note: {name} is not installed; its rows are skipped")
    return found


def peer_read(name, module, path):
    if name == "pybvh":
        return lambda: module.read_bvh_file(str(path))
    return lambda: module.readAsBvh(str(path))


def bench_read(path: Path, found: dict):
    data = ws.bvh.read_bvh(path)
    J, L = len(data.names), data.num_frames
    ours = harness.host_time(lambda: ws.bvh.read_bvh(path), repeats=7)
    harness.record(
        device="cpu",
        case=path.name,
        method="read_bvh (warpskin)",
        bones=J,
        frames=L,
        ms_per_frame=1e3 * ours / L,
        note=f"whole file {1e3 * ours:.4g} ms ({path.stat().st_size / 2**20:.3g} MiB), median of 7",
    )
    for name, module in found.items():
        read = peer_read(name, module, path)
        repeats = 3 if name == "bvhio" and L > 1000 else 7
        a, b, ratio = harness.paired(lambda: ws.bvh.read_bvh(path), read, device="cpu", repeats=repeats, warmup=1)
        note = (
            f"{name} {getattr(module, '__version__', '')}: {1e3 * b:.4g} ms against warpskin's {1e3 * a:.4g} ms, paired"
        )
        if name == "pybvh":  # the peer's joint positions against ws.load_motion's
            peer = module.read_bvh_file(str(path))
            ref = np.asarray(peer.joint_positions(), dtype=float)
            m = ws.load_motion(path)
            mine = m.joint_positions()
            names = list(peer.joint_names)
            mine = mine[:, [m.joint_names.index(n) for n in names]]
            size = np.ptp(ref.reshape(-1, 3), axis=0).max()
            note += f"; joint positions max diff {np.abs(mine - ref).max() / size:.2g} of the skeleton's size"
        harness.record(
            device="cpu",
            case=path.name,
            method=f"read ({name})",
            bones=J,
            frames=L,
            ms_per_frame=1e3 * b / L,
            ratio=ratio,
            note=note,
        )


def bench_retarget(path: Path, soldier: Path):
    c = ws.load_character(soldier)
    m = ws.load_motion(path)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ws.retarget(m, c)  # compile
        seconds = harness.host_time(lambda: ws.retarget(m, c, warn=False), repeats=7)
    harness.record(
        device="cpu",
        case=f"{path.name} onto Soldier.glb",
        method="retarget",
        bones=len(m.joint_names),
        frames=m.num_frames,
        ms_per_frame=1e3 * seconds / m.num_frames,
        note=f"whole call {1e3 * seconds:.4g} ms (sampling, matching, alignment, the kernel over "
        f"{dev.cpu_threads()} threads, "
        f"the clip's tracks), median of 7; target <= 100 ms for 10,000 frames of 65 joints",
    )


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", default=None)
    args = parser.parse_args()
    dev.init()
    args.out = args.out or harness.default_out("bvh")
    print(harness.TABLE_HEADER)
    found = peers()
    with tempfile.TemporaryDirectory() as tmp:
        long_file = write_long_file(Path(tmp) / "mocap65.bvh")
        files = [harness.SHARED / "bvh" / n for n in ("bvh_example.bvh", "bvh_test2.bvh")]
        for path in [f for f in files if f.is_file()] + [long_file]:
            bench_read(path, found)
        soldier = harness.SHARED / "gltf" / "Soldier.glb"
        if soldier.is_file():
            for path in [f for f in files if f.is_file()] + [long_file]:
                bench_retarget(path, soldier)
        else:
            print(f"note: {soldier} is absent; the retarget rows are skipped")
    harness.write(args, ["cpu"])


if __name__ == "__main__":
    main()
