"""One bind frame for every rig: rigs built here from Soldier.glb in the shapes real
exports take (default node pose away from the bind pose, a mesh hanging rigidly under
a joint, a joint no vertex uses with an arbitrary inverse bind matrix, two skins
sharing joints) play as the spec reference does, and at the rest pose every bone's
skinning matrix is the identity on the rest mesh, so that any weights deform it:
automatic weights, fitted poses, exported rigs."""

import json
import struct
import warnings

import numpy as np
import pytest
from conftest import SHARED_DATA
from gltf_spec import SpecGltf
from scipy.spatial.transform import Rotation

import warpskin as ws
from warpskin.pose import BonePose
from warpskin.skinning import Skinner

HEAD, VISOR_NODE, BODY_NODE = "mixamorig:Head", "vanguard_visor", "vanguard_Mesh"


def soldier_path():
    path = SHARED_DATA / "gltf" / "Soldier.glb"
    if not path.is_file():
        pytest.skip(f"{path} is absent (the shared glTF files are not in this checkout)")
    return path


class GlbEditor:
    """A .glb's JSON and binary chunk, with accessors appended to the binary chunk."""

    def __init__(self, path):
        raw = path.read_bytes()
        json_length = struct.unpack_from("<I", raw, 12)[0]
        self.doc = json.loads(raw[20 : 20 + json_length])
        start = 20 + json_length
        bin_length = struct.unpack_from("<I", raw, start)[0]
        self.blob = bytearray(raw[start + 8 : start + 8 + bin_length])
        self.spec = SpecGltf(path)  # the reference reader, to read accessors of the original

    def node(self, name) -> int:
        return next(i for i, n in enumerate(self.doc["nodes"]) if n.get("name") == name)

    def accessor(self, values, type_, ctype=5126):
        a = np.ascontiguousarray(values, dtype={5126: "<f4", 5123: "<u2"}[ctype])
        self.blob += b"\0" * (-len(self.blob) % 4)
        self.doc["bufferViews"].append({"buffer": 0, "byteOffset": len(self.blob), "byteLength": a.nbytes})
        self.blob += a.tobytes()
        self.doc["accessors"].append(
            {
                "bufferView": len(self.doc["bufferViews"]) - 1,
                "componentType": ctype,
                "count": int(a.shape[0]),
                "type": type_,
            }
        )
        return len(self.doc["accessors"]) - 1

    def inverse_binds(self, skin=0) -> np.ndarray:
        """(J, 4, 4) row-major inverse bind matrices of a skin."""
        flat = self.spec.accessor(self.doc["skins"][skin]["inverseBindMatrices"])
        return flat.reshape(-1, 4, 4).transpose(0, 2, 1)

    def set_inverse_binds(self, skin, ibm):
        self.doc["skins"][skin]["inverseBindMatrices"] = self.accessor(
            np.asarray(ibm).transpose(0, 2, 1).reshape(-1, 16), "MAT4"
        )

    def detach(self, k):
        for n in self.doc["nodes"]:
            if k in n.get("children", []):
                n["children"].remove(k)
        for scene in self.doc["scenes"]:
            if k in scene["nodes"]:
                scene["nodes"].remove(k)

    def save(self, path):
        self.blob += b"\0" * (-len(self.blob) % 4)
        self.doc["buffers"] = [{"byteLength": len(self.blob)}]
        text = json.dumps(self.doc).encode()
        text += b" " * (-len(text) % 4)
        body = (
            struct.pack("<II", len(text), 0x4E4F534A)
            + text
            + struct.pack("<II", len(self.blob), 0x004E4942)
            + bytes(self.blob)
        )
        path.write_bytes(struct.pack("<4sII", b"glTF", 2, 12 + len(body)) + body)
        return path


def rigid(rotation, translation, scale=1.0):
    M = np.eye(4)
    M[:3, :3] = Rotation.from_quat(rotation).as_matrix() * scale
    M[:3, 3] = translation
    return M


def soldier_variant(
    tmp_path, rng, *, posed=True, rigid_visor=False, extra_joint=False, two_skins=False, inconsistent=False
):
    """Soldier.glb rebuilt in one of the shapes of real exports (module docstring)."""
    e = GlbEditor(soldier_path())
    nodes, skin = e.doc["nodes"], e.doc["skins"][0]
    ibm = e.inverse_binds()
    visor = e.node(VISOR_NODE)
    visor_prim = e.doc["meshes"][nodes[visor]["mesh"]]["primitives"][0]
    visor_bind = e.spec.accessor(visor_prim["attributes"]["POSITION"])
    if posed:  # the default node pose far from the bind pose (every clip keys every joint, so playback keeps)
        for k in skin["joints"]:
            nodes[k]["rotation"] = Rotation.random(random_state=rng.integers(2**31)).as_quat().tolist()
            nodes[k]["translation"] = (
                np.asarray(nodes[k].get("translation", [0, 0, 0])) + rng.normal(size=3) * 5
            ).tolist()
    if rigid_visor:  # the visor hangs under the head, in the head's space at bind (a prop parented to a bone)
        head = e.node(HEAD)
        h = skin["joints"].index(head)
        local = np.column_stack([visor_bind, np.ones(len(visor_bind))]) @ ibm[h].T
        visor_prim["attributes"] = {"POSITION": e.accessor(local[:, :3], "VEC3")}
        del nodes[visor]["skin"]
        e.detach(visor)
        nodes[head].setdefault("children", []).append(visor)
    if extra_joint:  # a joint no vertex uses (an IK target beside the body), its inverse bind matrix arbitrary
        spine = e.node("mixamorig:Spine2")
        nodes.append(
            {
                "name": "ik_target",
                "translation": rng.normal(size=3).tolist(),
                "rotation": Rotation.random(random_state=1).as_quat().tolist(),
            }
        )
        nodes[spine].setdefault("children", []).append(len(nodes) - 1)
        skin["joints"].append(len(nodes) - 1)
        beside = visor_bind.max(0) + np.ptp(visor_bind, axis=0) * 4
        ibm = np.concatenate([ibm, np.linalg.inv(rigid(Rotation.random(random_state=2).as_quat(), beside))[None]])
        e.set_inverse_binds(0, ibm)
    if two_skins:  # the visor in a skin of its own, its vertices stored in a space moved by D
        D = rigid(Rotation.random(random_state=3).as_quat(), rng.normal(size=3) * 0.1, scale=1.7)
        joints = skin["joints"][::2]  # a subset of the body's joints, in another order
        picked = np.array([skin["joints"].index(j) for j in joints])
        ibm2 = ibm[picked] @ D
        if inconsistent:  # half its joints bound in another pose: no common D
            ibm2[: len(joints) // 2] = ibm[picked[: len(joints) // 2]] @ rigid([0, 0, 0.3, 0.95], [0.01, 0, 0]) @ D
        remap = np.full(len(skin["joints"]), 0)
        remap[picked] = np.arange(len(joints))
        J = e.spec.accessor(visor_prim["attributes"]["JOINTS_0"]).astype(int)
        Wv = e.spec.accessor(visor_prim["attributes"]["WEIGHTS_0"])
        Wv[~np.isin(J, picked)] = 0  # weights on joints the visor's skin lacks move to those it has
        keep = Wv.sum(1) > 0
        Wv[~keep, 0] = 1.0
        J[~keep, 0] = picked[0]
        stored = np.column_stack([visor_bind, np.ones(len(visor_bind))]) @ np.linalg.inv(D).T
        visor_prim["attributes"] = {
            "POSITION": e.accessor(stored[:, :3], "VEC3"),
            "JOINTS_0": e.accessor(remap[J], "VEC4", 5123),
            "WEIGHTS_0": e.accessor(Wv / Wv.sum(1, keepdims=True), "VEC4"),
        }
        e.doc["skins"].append({"name": "visor skin", "joints": joints})
        e.set_inverse_binds(1, ibm2)
        nodes[visor]["skin"] = 1
    return e.save(tmp_path / "variant.glb")


VARIANTS = {
    "posed": dict(),
    "rigid visor": dict(rigid_visor=True),
    "extra joint": dict(extra_joint=True),
    "two skins": dict(two_skins=True),
    "all": dict(rigid_visor=True, extra_joint=True),
}


def load_variant(tmp_path, rng, **shape):
    path = soldier_variant(tmp_path, rng, **shape)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return path, ws.load_character(path)


def rest_pose(c, device):
    transforms = c.rig.skinning_transforms(c.rig.rest_pose(), device=device)
    return BonePose.from_matrices(transforms, c.rig.bind_positions, device=device)


@pytest.mark.parametrize("variant", list(VARIANTS))
def test_variants_play_as_the_spec_says_and_rest_at_identity(tmp_path, rng, device, variant):
    path, c = load_variant(tmp_path, rng, **VARIANTS[variant])
    ref = SpecGltf(path)
    size = c.mesh.size
    for a, name in enumerate(c.animations):
        clip = c.clip(name)
        times = np.linspace(clip.start, clip.end, 3)
        frames = ws.animate(c, animation=name, times=times, device=device)
        for frame, t in zip(frames, times):
            assert np.abs(frame - ref.deform(a, t)).max() / size < 1e-5, (name, t)
    # the rest mesh is one shape: the bind pose of every part (the spec's deformation at the bind
    # pose, each joint placed at its inverse bind matrix's inverse)
    pose = rest_pose(c, device)
    W = rng.dirichlet(np.ones(c.skeleton.num_bones) * 0.3, c.mesh.num_vertices)  # any weights
    skinner = Skinner(c.mesh, W, skeleton=c.skeleton, max_influences=c.skeleton.num_bones, device=device)
    for method in (skinner.lbs, skinner.dqs):
        assert np.abs(method(pose)[0] - c.mesh.vertices).max() / size < 1e-6
    if variant in ("rigid visor", "all"):
        visor = next(p for p in c.primitives if p.node == VISOR_NODE)
        original = ws.load_character(soldier_path())
        np.testing.assert_allclose(
            c.mesh.vertices[visor.start : visor.stop],
            original.mesh.vertices[visor.start : visor.stop],
            atol=1e-6 * size,
        )
    if variant == "two skins":
        original = ws.load_character(soldier_path())
        np.testing.assert_allclose(c.mesh.vertices, original.mesh.vertices, atol=1e-6 * size)


@pytest.mark.parametrize("name", ["SimpleSkin.gltf", "Fox.glb", "Soldier.glb"])
def test_shared_files_rest_at_identity(name, device):
    path = SHARED_DATA / "gltf" / name
    if not path.is_file():
        pytest.skip(f"{path} is absent")
    assert_rest_at_identity(ws.load_character(path), device)


def assert_rest_at_identity(c, device):
    """Every bone's skinning matrix at the rig's rest pose leaves the rest mesh where it is."""
    T = c.rig.skinning_transforms(c.rig.rest_pose(), device=device).numpy()[0]
    posed = np.einsum("kij,nj->kni", T[:, :, :3], c.mesh.vertices) + T[:, None, :, 3]
    assert np.abs(posed - c.mesh.vertices[None]).max() / c.mesh.size < 1e-6


def test_two_skins_in_different_poses_are_refused_by_name(tmp_path, rng):
    path = soldier_variant(tmp_path, rng, two_skins=True, inconsistent=True)
    with pytest.raises(ValueError) as info:
        ws.load_character(path)
    message = str(info.value)
    assert str(path) in message and "'visor skin'" in message and "another pose" in message and "\n" not in message


def test_auto_weights_and_fits_on_the_variants(tmp_path, rng):
    """The targets of the issue: automatic weights within 0.4% (mean) and 3% (p99) of the size
    of the file's weights over every animation; a frame of the rig's own animation fitted from
    the rest pose to 1e-4 of the size."""
    for variant in ("all", "two skins"):
        _, c = load_variant(tmp_path, rng, **VARIANTS[variant])
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            W = ws.auto_weights(c.mesh, c.skeleton)
        d = []
        for name in c.animations:
            a = ws.animate(c, animation=name, dtype=np.float32)
            b = ws.animate(c, animation=name, weights=W, dtype=np.float32)
            d.append((np.linalg.norm(a - b, axis=-1) / c.mesh.size).ravel())
        d = np.concatenate(d)
        assert d.mean() <= 0.004 and np.percentile(d, 99) <= 0.03, (variant, d.mean(), np.percentile(d, 99))
        clip = c.clip("Run")
        target = ws.animate(c, animation="Run", times=[clip.start + 0.37 * clip.duration])[0]
        fit = ws.fit_pose(c, target, method="lbs")
        assert fit.residual / c.mesh.size <= 1e-4, (variant, fit.residual)


@pytest.mark.parametrize("name", ["hand", "cylinder", "sphere", "context-aware"])
def test_course_characters_rest_at_identity(name, device):
    from conftest import load_shared

    assert_rest_at_identity(load_shared(name), device)
