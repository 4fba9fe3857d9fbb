"""File formats and character loading: round trips, real files, and every malformed input."""

import numpy as np
import pytest
from conftest import CHARACTERS, load_shared, shared_folder

from warpskin import Skeleton, load_character
from warpskin.io import read_dmat, read_obj, read_skel, write_dmat, write_obj, write_skel


@pytest.mark.parametrize("binary", [False, True])
def test_dmat_round_trip(tmp_path, rng, binary):
    A = rng.normal(size=(7, 3))
    write_dmat(tmp_path / "a.dmat", A, binary=binary)
    np.testing.assert_array_equal(read_dmat(tmp_path / "a.dmat"), A)


def test_dmat_is_column_major(tmp_path):
    (tmp_path / "a.dmat").write_text("2 3\n1 2 3\n4 5 6\n")
    np.testing.assert_array_equal(read_dmat(tmp_path / "a.dmat"), [[1, 4], [2, 5], [3, 6]])


def test_binary_dmat_matches_libigl_layout(tmp_path):
    # written by hand: "0 0" header, then "cols rows", then column-major doubles
    A = np.arange(6, dtype=np.float64).reshape(3, 2)
    (tmp_path / "b.dmat").write_bytes(b"0 0\n2 3\n" + A.T.astype("<f8").tobytes())
    np.testing.assert_array_equal(read_dmat(tmp_path / "b.dmat"), A)


def test_dmat_agrees_with_libigl(tmp_path, rng):
    igl = pytest.importorskip("igl")
    A = rng.normal(size=(5, 4))
    write_dmat(tmp_path / "a.dmat", A)
    np.testing.assert_allclose(igl.readDMAT(str(tmp_path / "a.dmat")), A)


@pytest.mark.parametrize(
    "text, message",
    [
        ("2 3\n1 2 3 4 5\n", "6 values, found 5"),
        ("2\n1 2\n", "two integers"),
        ("1 2\n1 x\n", "not a number"),
    ],
)
def test_dmat_errors(tmp_path, text, message):
    (tmp_path / "bad.dmat").write_text(text)
    with pytest.raises(ValueError, match=message) as err:
        read_dmat(tmp_path / "bad.dmat")
    assert "bad.dmat" in str(err.value)


def test_binary_dmat_truncated(tmp_path):
    (tmp_path / "b.dmat").write_bytes(b"0 0\n2 3\n" + b"\0" * 40)
    with pytest.raises(ValueError, match="48 bytes"):
        read_dmat(tmp_path / "b.dmat")


def test_skel_round_trip_and_random_order(tmp_path, rng):
    from conftest import random_forest

    sk = random_forest(rng, 9, num_roots=2)
    write_skel(tmp_path / "s.skel", sk)
    lines = (tmp_path / "s.skel").read_text().splitlines()
    b_lines = [l for l in lines if l.startswith("b")]
    p_lines = [l for l in lines if l.startswith("p")]
    rng.shuffle(p_lines)
    (tmp_path / "s.skel").write_text("\n".join(["# comment", ""] + b_lines + ["", "# links"] + p_lines) + "\n")
    back = read_skel(tmp_path / "s.skel")
    np.testing.assert_array_equal(back.parents, sk.parents)
    np.testing.assert_allclose(back.heads, sk.heads)
    np.testing.assert_allclose(back.tails, sk.tails)


@pytest.mark.parametrize(
    "body, message",
    [
        ("b 0 0 0 1 1 1\np 0 3\n", "child bone 3 does not exist"),
        ("b 0 0 0 1 1 1\nb 1 1 1 2 2 2\nb 0 0 0 1 0 0\np 0 1\np 2 1\n", "bone 1 has two parents"),
        ("b 0 0 0 1 1 1\nb 1 1 1 2 2 2\np 0 1\np 1 0\n", "parent cycle"),
        ("b 0 0 0 1 1\n", "6 numbers"),
        ("b 0 0 0 1 1 nan\n", "finite"),
        ("x 1 2\n", "unknown line type"),
        ("# empty\n", "no 'b'"),
    ],
)
def test_skel_errors(tmp_path, body, message):
    (tmp_path / "bad.skel").write_text(body)
    with pytest.raises(ValueError, match=message) as err:
        read_skel(tmp_path / "bad.skel")
    assert "bad.skel" in str(err.value)


def test_skel_error_names_line(tmp_path):
    (tmp_path / "bad.skel").write_text("b 0 0 0 1 1 1\n\np 0 5\n")
    with pytest.raises(ValueError, match=r"bad.skel:3:"):
        read_skel(tmp_path / "bad.skel")


def test_obj_formats_and_polygons(tmp_path):
    text = """# quad with uvs and normals
v 0 0 0
v 1 0 0
v 1 1 0
v 0 1 0
vt 0 0
vt 1 0
vt 1 1
vt 0 1
vn 0 0 1
f 1/1/1 2/2/1 3/3/1 4/4/1
f -4//1 -2//1 -1//1
"""
    (tmp_path / "q.obj").write_text(text)
    with pytest.warns(UserWarning, match="some faces have no texture coordinates"):
        mesh = read_obj(tmp_path / "q.obj")
    np.testing.assert_array_equal(mesh.faces, [[0, 1, 2], [0, 2, 3], [0, 2, 3]])
    assert mesh.uvs is None
    with pytest.raises(ValueError, match=r"q.obj:11: face with 4 corners"):
        read_obj(tmp_path / "q.obj", polygons="error")
    (tmp_path / "u.obj").write_text(text.rsplit("f -4", 1)[0])
    uv = read_obj(tmp_path / "u.obj")
    np.testing.assert_array_equal(uv.face_uvs, [[0, 1, 2], [0, 2, 3]])
    np.testing.assert_allclose(uv.uvs[2], [1, 1])


@pytest.mark.parametrize(
    "body, message",
    [
        ("v 0 0 0\nv 1 0 0\nf 1 2 3\n", r":3: vertex index 3 is out of range"),
        ("v 0 0\n", r":1: a 'v' line needs 3"),
        ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2\n", r"at least 3 corners"),
        ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 a 3\n", r"is not 'v'"),
        ("v 0 0 0\n", r"no 'f'"),
    ],
)
def test_obj_errors(tmp_path, body, message):
    (tmp_path / "bad.obj").write_text(body)
    with pytest.raises(ValueError, match=message):
        read_obj(tmp_path / "bad.obj")


def test_obj_round_trip(tmp_path, rng):
    V = rng.normal(size=(10, 3))
    F = rng.integers(0, 10, size=(6, 3))
    write_obj(tmp_path / "m.obj", V, F)
    back = read_obj(tmp_path / "m.obj")
    np.testing.assert_allclose(back.vertices, V)
    np.testing.assert_array_equal(back.faces, F)


@pytest.mark.parametrize("name", CHARACTERS)
def test_shared_characters_load(name):
    igl = pytest.importorskip("igl")
    c = load_shared(name)
    folder = shared_folder(name)
    V, F = igl.read_triangle_mesh(str(folder / "rest.obj"))
    np.testing.assert_allclose(c.mesh.vertices, V)
    np.testing.assert_array_equal(c.mesh.faces, F)
    L, K = c.animation.num_frames, c.skeleton.num_bones
    assert c.animation.rotations.shape == (L, K, 4)
    np.testing.assert_allclose(np.linalg.norm(c.animation.rotations, axis=-1), 1, atol=1e-12)
    raw = igl.readDMAT(str(folder / "pose.dmat")).reshape(L, K, 4)
    np.testing.assert_allclose(c.animation.rotations, raw / np.linalg.norm(raw, axis=-1, keepdims=True))
    assert c.handles.shape == (c.mesh.num_vertices,)


def test_shared_facts():
    """The quirks of the shared characters (sizes, roots, bad quaternions) are what the loader sees."""
    assert load_shared("hand").skeleton.roots.tolist() == [10]
    assert len(load_shared("cylinder").skeleton.roots) == 2
    ca = load_shared("context-aware")
    assert len(ca.skeleton.roots) == 3 and len(ca.examples) == 4
    assert set(range(ca.skeleton.num_bones)) - set(ca.handles.tolist()) == {1, 2, 12, 13}
    sphere = load_shared("sphere")
    assert 0.14 < sphere.quaternion_deviation < 0.16
    assert sphere.mesh.uvs is not None and sphere.texture is not None


def test_sphere_warns_about_non_unit_quaternions():
    folder = shared_folder("sphere")
    with pytest.warns(UserWarning, match="not unit length"):
        load_character(folder)


def _write_character(folder, K=2, L=3, n=4):
    folder.mkdir(exist_ok=True)
    write_obj(folder / "rest.obj", np.eye(4, 3) + 0.1, [[0, 1, 2], [0, 2, 3]])
    sk = Skeleton(np.zeros((K, 3)), np.ones((K, 3)), [-1] + [0] * (K - 1))
    write_skel(folder / "rest.skel", sk)
    write_dmat(folder / "handles.dmat", np.array([0, 1, -1, -1][:n], float))
    q = np.tile([0.0, 0, 0, 1], (L * K, 1))
    write_dmat(folder / "pose.dmat", q)
    write_dmat(folder / "rootpos.dmat", np.zeros((L, 3)))
    return folder


def test_character_good(tmp_path):
    c = load_character(_write_character(tmp_path / "c"))
    assert c.animation.num_frames == 3 and c.skeleton.num_bones == 2


@pytest.mark.parametrize(
    "file, content, message",
    [
        ("pose.dmat", np.tile([0.0, 0, 0, 1], (5, 1)), "not a positive multiple of the skeleton's 2 bones"),
        ("pose.dmat", np.tile([0.0, 0, 0, 1, 0], (6, 1)), "4 columns"),
        ("rootpos.dmat", np.zeros((4, 3)), "expected 3 frames x 3"),
        ("handles.dmat", np.array([0, 2, -1, -1.0]), "vertex 1 has bone id 2"),
        ("handles.dmat", np.array([0, 1, -1.0]), r"expected one bone id per vertex \(4,\)"),
        ("pose.dmat", np.vstack([np.tile([0.0, 0, 0, 1], (5, 1)), [[0, 0, 0, 0]]]), r"index \(2, 1\) has zero length"),
        ("pose.dmat", np.vstack([[[np.nan, 0, 0, 1]], np.tile([0.0, 0, 0, 1], (5, 1))]), "NaN"),
        ("rootpos.dmat", np.full((3, 3), np.nan), "NaN"),
    ],
)
def test_character_errors(tmp_path, file, content, message):
    folder = _write_character(tmp_path / "c")
    write_dmat(folder / file, content)
    with pytest.raises(ValueError, match=message) as err:
        load_character(folder)
    assert file in str(err.value)


def test_missing_files(tmp_path):
    with pytest.raises(ValueError, match="no such directory"):
        load_character(tmp_path / "nothing")
    folder = _write_character(tmp_path / "c")
    (folder / "rest.skel").unlink()
    with pytest.raises(ValueError, match="missing rest.skel"):
        load_character(folder)


def test_example_must_match_triangulation(tmp_path):
    folder = _write_character(tmp_path / "c")
    write_obj(folder / "eg0.obj", np.eye(4, 3), [[0, 1, 2], [0, 3, 2]])
    write_dmat(folder / "eg0.dmat", np.tile([0.0, 0, 0, 1], (2, 1)))
    with pytest.raises(ValueError, match="eg0.obj: an example must share"):
        load_character(folder)


def test_interrupted_write_leaves_nothing(tmp_path):
    class Boom(float):
        def __float__(self):
            raise RuntimeError("interrupted")

    with pytest.raises(Exception):
        write_dmat(tmp_path / "x.dmat", np.array([1.0, Boom(2.0)], dtype=object))
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    "name, content, words",
    [
        ("a.dmat", b"--1 2\n1\n2\n", ["line 1", "two integers"]),
        ("b.dmat", b"1 \xc2\xb2\n1\n2\n", ["line 1"]),
        ("c.dmat", b"1 2\n1e39\n2\n", ["row 0, column 0", "float32"]),
        ("d.skel", b"b 0 0 0 0 1 0\nb 0 1 0 0 2 0\np --1 1\n", ["d.skel:3", "two bone ids"]),
        ("e.skel", b"b 0 0 0 0 1e39 0\n", ["e.skel:1", "float32"]),
        ("f.obj", b"v 0 0 0\nv 1e39 0 0\nv 0 1 0\nf 1 2 3\n", ["f.obj:2", "float32"]),
        ("g.obj", b"v 0 0 0\nv nan 0 0\nv 0 1 0\nf 1 2 3\n", ["g.obj:2", "NaN"]),
    ],
)
def test_reader_errors_name_the_file_and_place(tmp_path, name, content, words):
    from warpskin.io import read_dmat, read_obj, read_skel

    path = tmp_path / name
    path.write_bytes(content)
    reader = {".dmat": read_dmat, ".skel": read_skel, ".obj": read_obj}[path.suffix]
    with pytest.raises(ValueError) as info:
        reader(path)
    assert str(path) in str(info.value)
    for word in words:
        assert word in str(info.value), str(info.value)


def test_zero_frames_bad_ids_and_unnormalized_weights():
    import warpskin as ws

    c = ws.demo_character()
    W = ws.harmonic_weights(c.mesh, c.handles, num_bones=3)
    sk = ws.Skinner(c.mesh, W, skeleton=c.skeleton, device="cpu")
    for method in (sk.lbs, sk.dqs, sk.faces):
        assert method(np.zeros((0, 3, 4)), np.zeros((0, 3, 3))).shape == (0, c.mesh.num_vertices, 3)
    assert ws.animate(c, times=[], device="cpu").shape == (0, c.mesh.num_vertices, 3)
    n = c.mesh.num_vertices
    for ids, word in ((np.full((n, 1), 2**32), "expected 0..2"), (np.full((n, 1), 1.5), "expected an integer")):
        with pytest.raises(ValueError, match=word):
            ws.Skinner(c.mesh, None, influences=(ids, np.ones((n, 1)), 3))
    with pytest.warns(UserWarning, match="rows do not sum to 1"):
        ws.Skinner(c.mesh, W * 1.5, device="cpu")
