"""BVH motion files: the reader against a reference written here from the format (Euler
composition in the channel order, OFFSETs down the hierarchy), on the shared files and
on synthetic files of every channel order; files written and read back; and every
malformed input named by file, line and field."""

import numpy as np
import pytest
from conftest import SHARED_DATA
from scipy.spatial.transform import Rotation

import warpskin as ws
from warpskin.bvh_writer import write_bvh

BVH_FILES = ["bvh_example.bvh", "bvh_test2.bvh"]
AXES = {"X": np.array([1.0, 0, 0]), "Y": np.array([0, 1.0, 0]), "Z": np.array([0, 0, 1.0])}


def axis_matrix(axis: str, degrees: float) -> np.ndarray:
    c, s = np.cos(np.radians(degrees)), np.sin(np.radians(degrees))
    i = "XYZ".index(axis)
    j, k = (i + 1) % 3, (i + 2) % 3
    M = np.eye(3)
    M[j, j], M[j, k], M[k, j], M[k, k] = c, -s, s, c
    return M


def reference_positions(path) -> tuple[list, np.ndarray]:
    """(joint names, (L, J, 3) world positions) read token by token, one frame at a time."""
    tokens = open(path).read().split()
    names, parents, offsets, channels, stack = [], [], [], [], []
    i = 1  # after HIERARCHY
    while tokens[i] != "MOTION":
        tok = tokens[i]
        if tok in ("ROOT", "JOINT"):
            end = tokens.index("{", i)
            names.append(" ".join(tokens[i + 1 : end]))  # a name may hold spaces
            parents.append(stack[-1] if stack else -1)
            offsets.append(None)
            channels.append([])
            i = end
        elif tok == "End":
            stack.append(None)  # End Site's block: its OFFSET is not a joint's
            i += 3  # End Site {
            continue
        elif tok == "{":
            stack.append(len(names) - 1)
            i += 1
        elif tok == "}":
            stack.pop()
            i += 1
        elif tok == "OFFSET":
            if stack[-1] is not None:
                offsets[stack[-1]] = np.array([float(x) for x in tokens[i + 1 : i + 4]])
            i += 4
        elif tok == "CHANNELS":
            n = int(tokens[i + 1])
            channels[stack[-1]] = tokens[i + 2 : i + 2 + n]
            i += 2 + n
        else:
            raise AssertionError(tok)
    frames = int(tokens[i + 2])
    values = np.array([float(x) for x in tokens[i + 6 :]]).reshape(frames, -1)
    out = np.zeros((frames, len(names), 3))
    for f in range(frames):
        row = iter(values[f])
        world_R, world_t = [None] * len(names), [None] * len(names)
        for j in range(len(names)):
            t, R = offsets[j].copy(), np.eye(3)
            for c in channels[j]:
                v = next(row)
                if c.endswith("position"):
                    t["XYZ".index(c[0])] = v
                else:
                    R = R @ axis_matrix(c[0], v)
            p = parents[j]
            world_R[j] = R if p < 0 else world_R[p] @ R
            world_t[j] = t if p < 0 else world_R[p] @ t + world_t[p]
            out[f, j] = world_t[j]
    return names, out


def shared_bvh(name):
    path = SHARED_DATA / "bvh" / name
    if not path.is_file():
        pytest.skip(f"{path} is absent (the shared BVH files are not in this checkout)")
    return path


@pytest.mark.parametrize("name", BVH_FILES)
def test_shared_files_against_the_reference(name):
    path = shared_bvh(name)
    m = ws.load_motion(path)
    names, expected = reference_positions(path)
    assert m.joint_names == names and m.num_frames == expected.shape[0]
    got = m.joint_positions()
    size = np.ptp(expected.reshape(-1, 3), axis=0).max()
    assert np.abs(got - expected).max() / size < 1e-6


def random_bvh(tmp_path, rng, *, roots=2, joints=9, frames=7, name="random.bvh"):
    """A BVH file with several roots, every channel order, 3 or 6 channels on any joint
    (positions on non-root joints too, in any place among the rotations), End Sites."""
    orders = ["XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX"]
    lines, columns = ["HIERARCHY"], []
    parents = []

    def joint(k, depth, parent):
        parents.append(parent)
        pad = "  " * depth
        lines.append(f"{pad}{'ROOT' if parent < 0 else 'JOINT'} j{k} part")  # names with spaces
        lines.append(pad + "{")
        lines.append(f"{pad}  OFFSET {' '.join(f'{x:.6f}' for x in rng.normal(size=3) * 5)}")
        chans = [f"{a}rotation" for a in orders[k % 6]]
        if parent < 0 or rng.random() < 0.4:
            for a in "XYZ":
                chans.insert(int(rng.integers(0, len(chans) + 1)), f"{a}position")
        lines.append(f"{pad}  CHANNELS {len(chans)} {' '.join(chans)}")
        columns.extend(chans)
        return pad

    count = [0]

    def subtree(depth, parent, budget):
        k = count[0]
        count[0] += 1
        pad = joint(k, depth, parent)
        kids = int(rng.integers(0, 3)) if budget > 0 else 0
        for _ in range(kids):
            if count[0] < joints:
                subtree(depth + 1, k, budget - 1)
        if count[0] == k + 1:
            lines.extend([pad + "  End Site", pad + "  {", pad + "    OFFSET 0.0 1.0 0.0", pad + "  }"])
        lines.append(pad + "}")

    for _ in range(roots):
        subtree(0, -1, 4)
    values = np.where(
        [c.endswith("rotation") for c in columns],
        rng.uniform(-180, 180, (frames, len(columns))),
        rng.normal(size=(frames, len(columns))) * 10,
    )
    lines += ["MOTION", f"Frames: {frames}", "Frame Time: 0.0333333"]
    lines += [" ".join(f"{v:.6f}" for v in row) for row in values]
    path = tmp_path / name
    path.write_text("\n".join(lines) + "\n")
    return path


def test_synthetic_files_of_every_channel_order(tmp_path, rng):
    for trial in range(4):
        path = random_bvh(tmp_path, rng, roots=1 + trial % 3, name=f"r{trial}.bvh")
        m = ws.load_motion(path)
        names, expected = reference_positions(path)
        assert m.joint_names == names
        size = max(np.ptp(expected.reshape(-1, 3), axis=0).max(), 1.0)
        assert np.abs(m.joint_positions() - expected).max() / size < 1e-6
        # between frames the clip interpolates (SLERP), and joints keep their offsets
        mid = m.joint_positions([0.5 * m.frame_times()[1]])
        assert np.all(np.isfinite(mid))


def test_written_and_read_back(tmp_path, rng):
    """A file read, written (Euler orders of the writer's choosing) and read again: the same motion."""
    for name in BVH_FILES:
        path = SHARED_DATA / "bvh" / name
        if not path.is_file():
            continue
        data = ws.bvh.read_bvh(path)
        q, t = data.local_transforms()
        positioned = np.array([any(c.endswith("position") for c in chans) for chans in data.channels])
        out = write_bvh(
            tmp_path / name, data.names, data.parents, data.offsets, q, t, data.frame_time, positioned=positioned
        )
        a, b = ws.load_motion(path), ws.load_motion(out)
        order = [b.joint_names.index(n) for n in a.joint_names]
        size = np.ptp(a.joint_positions().reshape(-1, 3), axis=0).max()
        assert np.abs(a.joint_positions() - b.joint_positions()[:, order]).max() / size < 1e-6
    # random rotations near gimbal lock of one order still round-trip (the writer picks another)
    names, parents, offsets = ["a", "b"], np.array([-1, 0]), np.array([[0.0, 0, 0], [0, 1.0, 0]])
    q = Rotation.from_euler(
        "ZYX", np.column_stack([rng.uniform(-90, 90, 20), np.full(20, 90.0), rng.uniform(-90, 90, 20)]), degrees=True
    ).as_quat()
    rot = np.stack([q, q[::-1]], axis=1)
    path = write_bvh(tmp_path / "lock.bvh", names, parents, offsets, rot, np.zeros((20, 2, 3)), 0.1)
    back, _ = ws.bvh.read_bvh(path).local_transforms()
    assert np.abs(np.abs(np.einsum("lji,lji->lj", back, rot)) - 1).max() < 1e-9


@pytest.mark.parametrize("name", ["Soldier.glb", "Fox.glb"])
def test_save_bvh_of_a_rig_reads_back_its_joint_positions(tmp_path, name):
    path = SHARED_DATA / "gltf" / name
    if not path.is_file():
        pytest.skip(f"{path} is absent")
    c = ws.load_character(path)
    for animation in c.animations:
        out = ws.save_bvh(tmp_path / "out.bvh", c, animation)
        m = ws.load_motion(out)
        order = [m.joint_names.index(n.replace(" ", "_")) for n in c.joint_names]
        t = m.frame_times()
        expected = ws.joint_positions(c, animation=animation, times=t + c.clip(animation).start)
        assert np.abs(m.joint_positions(t)[:, order] - expected).max() / c.mesh.size < 1e-6, animation


GOOD = """HIERARCHY
ROOT Hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT Spine
  {
    OFFSET 0 1 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    End Site
    {
      OFFSET 0 1 0
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.5
0 0 0 0 0 0 10 20 30
1 2 3 4 5 6 7 8 9
"""


@pytest.mark.parametrize(
    "edit, line, words",
    [
        (lambda s: s.replace("7 8 9", "7 8"), 20, ["8 values", "need 9"]),
        (lambda s: s.replace("Frames: 2", "Frames: 3"), 20, ["Frames says 3", "2 lines"]),
        (lambda s: s.replace("1 2 3", "1 x 3"), 20, ["field 2 (Hips Yposition)", "'x'", "not a number"]),
        (lambda s: s.replace("10 20 30", "10 nan 30"), 19, ["field 8 (Spine Xrotation)", "NaN or infinite"]),
        (lambda s: s.replace("Frame Time: 0.5", "Frame Time: 0"), 18, ["Frame Time: 0", "positive"]),
        (lambda s: s.replace("Frame Time: 0.5", "Frame Time: -1"), 18, ["positive"]),
        (lambda s: s.replace("CHANNELS 3 Zrotation", "CHANNELS 3 Wrotation"), 9, ["unknown channel 'Wrotation'"]),
        (
            lambda s: s.replace("CHANNELS 3 Zrotation Xrotation Yrotation", "CHANNELS 3 Zrotation Xrotation"),
            9,
            ["says 3 channels, lists 2"],
        ),
        (lambda s: s.replace("    }\n  }\n}\nMOTION", "    }\n  }\nMOTION"), 15, ["unclosed braces"]),
        (lambda s: s.replace("    }\n  }\n}\nMOTION", "    }\n  }\n}\n}\nMOTION"), 16, ["'}' without an open '{'"]),
        (lambda s: s.replace("JOINT Spine", "JOINT Hips"), 6, ["duplicate joint name 'Hips' (first on line 2)"]),
        (
            lambda s: s.replace("OFFSET 0 1 0\n    CHANNELS", "OFFSET 0 one 0\n    CHANNELS"),
            8,
            ["OFFSET: 'one' is not a number"],
        ),
        (lambda s: s.replace("Frames: 2", "Frames: two"), 17, ["Frames: 'two' is not an integer"]),
        (lambda s: s.replace("HIERARCHY", "HIERARCHIE"), 1, ["starts with HIERARCHY"]),
    ],
)
def test_malformed_files_are_named_by_line_and_field(tmp_path, edit, line, words):
    good = tmp_path / "good.bvh"
    good.write_text(GOOD)
    assert ws.load_motion(good).num_frames == 2
    path = tmp_path / "bad.bvh"
    path.write_text(edit(GOOD))
    with pytest.raises(ValueError) as info:
        ws.load_motion(path)
    message = str(info.value)
    assert message.startswith(f"{path}:{line}: ") and "\n" not in message, message
    for word in words:
        assert word in message, message
