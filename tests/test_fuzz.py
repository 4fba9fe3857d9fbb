"""Fuzzing the readers: mutated files must fail with one ValueError or OSError whose
message names the file, never a NumPy traceback, and values that load are finite
float32 values."""

import numpy as np
import pytest
from gltf_spec import GltfWriter
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import warpskin as ws

SETTINGS = settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])

DMAT = b"3 2\n0.5\n1\n-2\n3e2\n4\n5\n"
SKEL = b"# bones\nb 0 0 0 0 1 0\nb 0 1 0 0 2 0\np 0 1\n"
OBJ = b"v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\nf 1/1 2/2 3/3\n"
TOKENS = [
    b"--1",
    b"\xc2\xb2",
    b"1e39",
    b"-1e39",
    b"nan",
    b"inf",
    b"-0",
    b"0",
    b"x",
    b"",
    b" ",
    b"\n",
    b"#",
    b"4294967296",
    b"1.5",
    b"/",
]


def mutations():
    """(position fraction, replacement) edits applied to a valid file."""
    edit = st.tuples(st.floats(0, 1), st.one_of(st.sampled_from(TOKENS), st.binary(max_size=4)))
    return st.lists(edit, min_size=1, max_size=4)


def mutate(data: bytes, edits) -> bytes:
    for where, token in edits:
        i = int(where * len(data))
        data = data[:i] + token + data[i + 1 :]
    return data


def check(read, path):
    try:
        value = read(path)
    except (ValueError, OSError) as err:
        assert str(path) in str(err), f"the error does not name the file: {err}"
        assert "\n" not in str(err)
        return None
    return value


TEXT_FILES = [("m.dmat", DMAT, "read_dmat"), ("s.skel", SKEL, "read_skel"), ("m.obj", OBJ, "read_obj")]


def loaded_values(value) -> np.ndarray:
    """The numbers a reader produced (a matrix, a skeleton's joints, a mesh's vertices)."""
    if isinstance(value, np.ndarray):
        return value
    return value.heads if hasattr(value, "heads") else value.vertices


@pytest.mark.parametrize("name, data, reader", TEXT_FILES, ids=[r for _, _, r in TEXT_FILES])
@SETTINGS
@given(edits=mutations())
def test_fuzz_text_readers(tmp_path, name, data, reader, edits):
    path = tmp_path / name
    path.write_bytes(mutate(data, edits))
    value = check(getattr(ws.io, reader), path)
    if value is not None:
        values = loaded_values(value)
        assert np.all(np.isfinite(values)) and np.all(np.abs(values) <= np.finfo(np.float32).max)


def small_glb(tmp_path):
    w = GltfWriter()
    prim = {
        "attributes": {
            "POSITION": w.accessor(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float)),
            "JOINTS_0": w.accessor(np.zeros((3, 4)), 5121, "VEC4"),
            "WEIGHTS_0": w.accessor(np.tile([1.0, 0, 0, 0], (3, 1)), 5126, "VEC4"),
        },
        "indices": w.accessor(np.array([[0], [1], [2]]), 5123, "SCALAR"),
    }
    doc = {
        "scene": 0,
        "scenes": [{"nodes": [0, 1]}],
        "nodes": [{"name": "j"}, {"mesh": 0, "skin": 0}],
        "meshes": [{"primitives": [prim]}],
        "skins": [{"joints": [0]}],
        "animations": [
            {
                "samplers": [
                    {
                        "input": w.accessor(np.array([[0.0], [1.0]]), 5126, "SCALAR"),
                        "output": w.accessor(np.array([[0, 0, 0, 1.0], [0, 0, 1, 0.0]]), 5126, "VEC4"),
                    }
                ],
                "channels": [{"sampler": 0, "target": {"node": 0, "path": "rotation"}}],
            }
        ],
    }
    return w.save(tmp_path / "good.glb", doc, glb=True).read_bytes()


@SETTINGS
@given(edits=mutations())
def test_fuzz_gltf(tmp_path, edits):
    data = small_glb(tmp_path)
    path = tmp_path / "m.glb"
    path.write_bytes(mutate(data, edits))
    c = check(ws.load_character, path)
    if c is not None and not c.animations:  # a mutated key can drop the animation: one clear line
        with pytest.raises(ValueError, match="has no animation"):
            ws.animate(c, times=[0.0, 0.5], device="cpu")
    elif c is not None:
        frames = ws.animate(c, times=[0.0, 0.5], device="cpu")
        assert frames.shape == (2, c.mesh.num_vertices, 3)
