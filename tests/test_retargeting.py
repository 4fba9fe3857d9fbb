"""Retargeting: a rig's own animation onto itself gives the animation back; motions onto
rigs of other proportions, naming and rest pose point each limb bone where the source's
points; names matched across conventions; the result is an ordinary clip that animate,
export and the command line take."""

import subprocess
import sys
import warnings

import numpy as np
import pytest
from conftest import SHARED_DATA
from scipy.spatial.transform import Rotation

import warpskin as ws
from warpskin.joint_matching import Skeleton3, match_joints, roles, split_name

GLTF_FILES = ["SimpleSkin.gltf", "Fox.glb", "Soldier.glb"]
LIMBS = [
    (side, a, b)
    for side in ("left", "right")
    for a, b in (("upperarm", "forearm"), ("forearm", "hand"), ("thigh", "shin"), ("shin", "foot"))
]


def shared(kind, name):
    path = SHARED_DATA / kind / name
    if not path.is_file():
        pytest.skip(f"{path} is absent (the shared files are not in this checkout)")
    return path


def quiet(fn, *args, **kwargs):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return fn(*args, **kwargs)


@pytest.mark.parametrize(
    "name, expected",
    [
        ("mixamorig:LeftArm", ("left", "arm")),
        ("Armature|RightUpLeg", ("right", "upleg")),
        ("Bip01 L UpperArm", ("left", "upperarm")),
        ("upperarm.L", ("left", "upperarm")),
        ("thigh_r", ("right", "thigh")),
        ("lShldr", ("left", "shldr")),
        ("L_Hand", ("left", "hand")),
        ("Hips", (None, "hips")),
        ("Root", (None, "root")),
        ("LowerBack", (None, "lowerback")),
        ("Spine1", (None, "spine1")),
    ],
)
def test_split_name(name, expected):
    assert split_name(name) == expected


def skeleton(names, parents):
    return Skeleton3(list(names), np.asarray(parents), np.zeros((len(names), 3)))


def test_roles_resolve_shoulder_and_hip_by_structure():
    mixamo = skeleton(
        ["Hips", "Spine", "LeftShoulder", "LeftArm", "LeftForeArm", "LeftHand", "LeftUpLeg", "LeftLeg"],
        [-1, 0, 1, 2, 3, 4, 0, 6],
    )
    r = roles(mixamo)
    assert (
        r[("left", "collar")] == 2
        and r[("left", "upperarm")] == 3
        and r[("left", "thigh")] == 6
        and r[("left", "shin")] == 7
    )
    other = skeleton(
        ["Hips", "Chest", "LeftCollar", "LeftShoulder", "LeftElbow", "LeftWrist", "LeftHip", "LeftKnee"],
        [-1, 0, 1, 2, 3, 4, 0, 6],
    )
    r = roles(other)
    assert (
        r[("left", "collar")] == 2
        and r[("left", "upperarm")] == 3
        and r[("left", "forearm")] == 4
        and r[("left", "hand")] == 5
    )
    assert r["hips"] == 0 and r[("left", "thigh")] == 6 and r[("left", "shin")] == 7
    match = match_joints(other, mixamo)
    assert match == {0: 0, 1: 1, 2: 2, 3: 3, 4: 4, 5: 5, 6: 6, 7: 7}


def test_chains_match_by_order_and_a_mapping_wins():
    src = skeleton(["Hips", "Chest", "Chest2", "Chest3", "Chest4", "Neck", "Head"], [-1, 0, 1, 2, 3, 4, 5])
    tgt = skeleton(["pelvis", "spine_01", "spine_02", "neck_01", "head"], [-1, 0, 1, 2, 3])
    m = match_joints(src, tgt)
    assert m[0] == 0 and m[1] == 1 and m[2] == 4 and m[3] == 5 and m[4] == 6  # the chain's ends to its ends
    m = match_joints(src, tgt, mapping={"spine_02": "Chest3", 3: "Neck"})
    assert m[2] == 3 and m[3] == 5
    with pytest.raises(ValueError, match="'Chest9' is not a joint name"):
        match_joints(src, tgt, mapping={"spine_02": "Chest9"})


@pytest.mark.parametrize("name", GLTF_FILES)
def test_a_rig_onto_itself_gives_its_animation_back(name, device):
    c = ws.load_character(shared("gltf", name))
    for animation in c.animations:
        m = ws.load_motion(shared("gltf", name), animation=animation)
        clip = quiet(ws.retarget, m, c)
        t = m.frame_times()
        a = ws.animate(c, animation=animation, times=t, device=device)
        b = ws.animate(c, animation=clip, times=t, device=device)
        assert np.abs(a - b).max() / c.mesh.size < 1e-5, animation


def bone_angles(source_positions, target_positions, source_roles, target_roles):
    """Angles (degrees) between the target's and the source's limb bones, after one rotation
    fitted over the whole clip (Kabsch over every frame and bone)."""
    d_s, d_t = [], []
    for side, a, b in LIMBS:
        d_s.append(source_positions[:, source_roles[(side, b)]] - source_positions[:, source_roles[(side, a)]])
        d_t.append(target_positions[:, target_roles[(side, b)]] - target_positions[:, target_roles[(side, a)]])
    d_s, d_t = (np.stack(d, 1) for d in (d_s, d_t))
    d_s, d_t = (d / np.linalg.norm(d, axis=-1, keepdims=True) for d in (d_s, d_t))
    U, _, Vt = np.linalg.svd(d_s.reshape(-1, 3).T @ d_t.reshape(-1, 3))
    R = Vt.T @ np.diag([1, 1, np.sign(np.linalg.det(Vt.T @ U.T))]) @ U.T
    return np.degrees(np.arccos(np.clip(np.einsum("lbi,lbi->lb", d_s @ R.T, d_t), -1, 1)))


def check_transfer(motion, character, clip):
    t = motion.frame_times()
    P_s, P_t = motion.joint_positions(t), ws.joint_positions(character, animation=clip, times=t)
    rest_t = character.rig.world_matrices(character.rig.rest_pose())[0][character.rig.bone_nodes, :3, 3]
    src = Skeleton3(motion.joint_names, motion.parents, motion.rest_transforms()[:, :3, 3])
    tgt = Skeleton3(character.joint_names, character.skeleton.parents, rest_t)
    rs, rt = roles(src), roles(tgt)
    angles = bone_angles(P_s, P_t, rs, rt)
    assert np.median(angles) <= 3.0 and np.percentile(angles, 95) <= 8.0, (np.median(angles), np.percentile(angles, 95))
    # the hips' horizontal travel, scaled by the ratio of the hip heights
    from warpskin.alignment import align

    al = align(src, tgt)
    travel_s = (P_s[:, rs["hips"]] - P_s[0, rs["hips"]]) @ al.rotation.T * al.root_scale
    travel_t = P_t[:, rt["hips"]] - P_t[0, rt["hips"]]
    flat = np.eye(3) - np.outer(al.up_target, al.up_target)
    a, b = np.linalg.norm(travel_s @ flat, axis=1).max(), np.linalg.norm(travel_t @ flat, axis=1).max()
    assert abs(b / a - 1) <= 0.1, (a, b)
    # it stands on its floor as the source stands on its own: the lowest joint over the clip
    # at the rest pose's lowest (a BVH file's rest may float its feet below the hips at the
    # origin), and the hips as high above the floor, in hip heights, as the source's
    up_s, up_t = al.up_source, al.up_target
    floor_s, floor_t = (P_s @ up_s).min(), (P_t @ up_t).min()
    hip_s = src.positions[rs["hips"]] @ up_s - (src.positions @ up_s).min()
    hip_t = tgt.positions[rt["hips"]] @ up_t - (tgt.positions @ up_t).min()
    assert abs(floor_t - (tgt.positions @ up_t).min()) <= 0.15 * hip_t, (floor_t, hip_t)
    height_s = (P_s[:, rs["hips"]] @ up_s - floor_s).mean() / hip_s
    height_t = (P_t[:, rt["hips"]] @ up_t - floor_t).mean() / hip_t
    assert abs(height_t / height_s - 1) <= 0.1, (height_s, height_t)


@pytest.mark.parametrize("bvh", ["bvh_example.bvh", "bvh_test2.bvh"])
def test_mocap_onto_soldier(bvh):
    m = ws.load_motion(shared("bvh", bvh))
    c = ws.load_character(shared("gltf", "Soldier.glb"))
    with pytest.warns(UserWarning, match="unmatched on the character"):
        clip = ws.retarget(m, c)
    check_transfer(m, c, clip)
    frames = ws.animate(c, animation=clip, method="dqs", fps=30, device="cpu")
    assert np.all(np.isfinite(frames)) and frames.shape[1] == c.mesh.num_vertices


def a_posed_rig(rng):
    """A character built in code: another naming convention (Blender's .L/.R), other proportions
    (long legs, short arms), an A-pose rest (arms 45 degrees down) and rolled bones, Z up."""
    names = ["pelvis", "spine", "chest", "neck", "head"]
    parents = [-1, 0, 1, 2, 3]
    heads = [[0, 0, 1.1], [0, 0, 1.25], [0, 0, 1.45], [0, 0, 1.65], [0, 0, 1.75]]
    for side, sx in (("L", 1), ("R", -1)):
        down = np.array([sx * np.cos(np.pi / 4), 0, -np.sin(np.pi / 4)])
        base = len(names)
        names += [f"upper_arm.{side}", f"forearm.{side}", f"hand.{side}"]
        parents += [2, base, base + 1]
        shoulder = np.array([sx * 0.18, 0, 1.6])
        heads += [shoulder.tolist(), (shoulder + 0.22 * down).tolist(), (shoulder + 0.42 * down).tolist()]
        base = len(names)
        names += [f"thigh.{side}", f"shin.{side}", f"foot.{side}"]
        parents += [0, base, base + 1]
        heads += [[sx * 0.1, 0, 1.08], [sx * 0.1, 0, 0.58], [sx * 0.1, 0, 0.08]]
    heads = np.asarray(heads, float)
    K = len(names)
    tails = heads.copy()
    for b in range(K):
        kids = [k for k in range(K) if parents[k] == b]
        tails[b] = heads[kids].mean(0) if kids else heads[b] + [0, -0.05, 0]
    skel = ws.Skeleton(heads, tails, np.array(parents))
    # a glTF-like rig: each joint's rest rotation a random roll, its translation in its parent's frame
    rolls = Rotation.random(K, random_state=int(rng.integers(2**31)))
    world_R = rolls.as_matrix()
    local_t, local_q = np.zeros((K, 3)), np.zeros((K, 4))
    for b in range(K):
        p = parents[b]
        if p < 0:
            local_t[b], local_q[b] = heads[b], rolls[b].as_quat()
        else:
            local_t[b] = world_R[p].T @ (heads[b] - heads[p])
            local_q[b] = Rotation.from_matrix(world_R[p].T @ world_R[b]).as_quat()
    ibm = np.zeros((K, 3, 4))
    ibm[:, :, :3] = world_R.transpose(0, 2, 1)
    ibm[:, :, 3] = -np.einsum("kij,kj->ki", world_R.transpose(0, 2, 1), heads)
    rig = ws.Rig(parents, local_t, local_q, np.ones((K, 3)), np.arange(K), ibm, node_names=names)
    mesh = ws.Mesh(heads, np.array([[0, 1, 2]]))
    c = ws.Character(mesh, skel, np.full(K, -1), None, name="a-posed", rig=rig, weights=np.eye(K))
    return c


@pytest.mark.parametrize("bvh", ["bvh_example.bvh", "bvh_test2.bvh"])
def test_mocap_onto_a_rig_of_other_naming_proportions_and_rest_pose(bvh, rng):
    m = ws.load_motion(shared("bvh", bvh))
    c = a_posed_rig(rng)
    clip = quiet(ws.retarget, m, c)
    # the A-pose rest is no obstacle: the rig's rest pose is still the identity on its joints (to float32
    # rounding: FK through five levels of random rolls)
    T = c.rig.skinning_transforms(c.rig.rest_pose(), device="cpu").numpy()[0]
    np.testing.assert_allclose(T[:, :, :3], np.broadcast_to(np.eye(3), (c.skeleton.num_bones, 3, 3)), atol=1e-5)
    check_transfer(m, c, clip)


def test_a_glTF_motion_onto_another_rig(rng):
    """Soldier's Run (Mixamo naming, Y up) onto the rig built in code (Blender naming, Z up)."""
    m = ws.load_motion(shared("gltf", "Soldier.glb"), animation="Run")
    c = a_posed_rig(rng)
    clip = quiet(ws.retarget, m, c)
    check_transfer(m, c, clip)


def test_nothing_matched_is_an_error():
    m = ws.load_motion(shared("bvh", "bvh_test2.bvh"))
    c = ws.demo_character()  # a course skeleton: bones without names
    with pytest.raises(ValueError, match="no joint of the motion 'bvh_test2' matches"):
        ws.retarget(m, c)
    clip = quiet(ws.retarget, m, c, mapping={0: "Hips", 1: "Chest", 2: "Chest2"})  # bone ids -> source joints
    frames = ws.animate(c, animation=clip, method="lbs", device="cpu")
    assert np.all(np.isfinite(frames))


def test_retargeted_clips_export_and_play_back(tmp_path):
    m = ws.load_motion(shared("bvh", "bvh_example.bvh"))
    c = ws.load_character(shared("gltf", "Soldier.glb"))
    clip = quiet(ws.retarget, m, c)
    out = ws.save_gltf(tmp_path / "walk.glb", c, animations={"walk": clip})
    back = ws.load_character(out)
    assert list(back.animations) == ["walk"]
    t = np.linspace(clip.start, clip.end, 5)
    a = ws.animate(c, animation=clip, times=t, device="cpu")
    b = ws.animate(back, animation="walk", times=t, device="cpu")
    assert np.abs(a - b).max() / c.mesh.size < 1e-5


def run(*args):
    return subprocess.run([sys.executable, "-m", "warpskin.cli", *args], capture_output=True, text=True, timeout=300)


def test_command_line(tmp_path):
    bvh, soldier = shared("bvh", "bvh_test2.bvh"), shared("gltf", "Soldier.glb")
    r = run("info", str(bvh))
    assert (
        r.returncode == 0 and "up axis        +Y" in r.stdout and "centimetres" in r.stdout and "61 at 120" in r.stdout
    ), r.stdout
    r = run("retarget", str(bvh), str(soldier), "--out", str(tmp_path / "w.glb"))
    assert r.returncode == 0, r.stderr
    c = ws.load_character(tmp_path / "w.glb")
    assert list(c.animations) == ["bvh_test2"]
    (tmp_path / "map.json").write_text('{"mixamorig:Spine1": "Chest2"}')
    r = run("retarget", str(bvh), str(soldier), "--out", str(tmp_path / "w.bvh"), "--map", str(tmp_path / "map.json"))
    assert r.returncode == 0 and "Chest2" not in r.stderr.split("unmatched in the motion")[-1], r.stderr
    assert ws.load_motion(tmp_path / "w.bvh").num_frames == 61
    (tmp_path / "bad.json").write_text("[1, 2]")
    r = run("retarget", str(bvh), str(soldier), "--out", str(tmp_path / "x.glb"), "--map", str(tmp_path / "bad.json"))
    assert r.returncode == 2 and "must be a JSON object" in r.stderr and not (tmp_path / "x.glb").exists()
    r = run(
        "render",
        str(soldier),
        "--motion",
        str(bvh),
        "--out",
        str(tmp_path / "w.mp4"),
        "--size",
        "64x64",
        "--no-progress",
        "--fps",
        "10",
    )
    assert r.returncode == 0 and (tmp_path / "w.mp4").stat().st_size > 0, r.stderr
