"""Fuzzing the glTF reader's trust boundary: structured edits of a valid file's uris,
counts, offsets, strides, nesting and required extensions. Every case loads correctly or
raises one ValueError/OSError naming the file; none reads outside its folder, decodes
more than the budget, or hangs."""

import base64
import json
import os
import signal
import tracemalloc

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_gltf import small_file

import warpskin as ws
from warpskin import gltf

SETTINGS = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
BUDGET = 2**24  # READ_BUDGET for these cases: 16 MiB

URIS = [
    "data.bin",
    "sub/../data.bin",
    "../secret.bin",
    "sub/../../secret.bin",
    "{abs_secret}",
    "/dev/zero",
    "/proc/self/environ",
    "pipe.bin",
    "dir.bin",
    "link.bin",
    "missing.bin",
    "a%00b.bin",
    "file:///etc/hostname",
    "%2e%2e/secret.bin",
    "data:,abc",
    "data:application/octet-stream;base64,AAAA",
    None,
]
NUMBERS = [
    -(2**63),
    -(2**31),
    -12,
    -4,
    -1,
    0,
    1,
    3,
    4,
    6,
    12,
    252,
    256,
    2**20,
    2**31,
    2**62,
    2**70,
    1.5,
    "4",
    None,
    True,
    [4],
]
FIELDS = [
    ("accessors", "count"),
    ("accessors", "byteOffset"),
    ("bufferViews", "byteOffset"),
    ("bufferViews", "byteLength"),
    ("bufferViews", "byteStride"),
    ("bufferViews", "buffer"),
    ("accessors", "bufferView"),
    ("buffers", "byteLength"),
]
EXTENSIONS = [
    None,
    [],
    ["KHR_texture_transform"],
    ["KHR_materials_unlit", "KHR_mesh_quantization"],
    ["VENDOR_unknown"],
    ["KHR_draco_mesh_compression"],
    "KHR_texture_transform",
    [1, 2],
    {"a": 1},
    [None],
]


def edits():
    field_edit = st.tuples(st.sampled_from(FIELDS), st.integers(0, 3), st.sampled_from(NUMBERS))
    return st.fixed_dictionaries(
        {
            "uri": st.sampled_from(URIS),
            "fields": st.lists(field_edit, max_size=3),
            "no_view": st.one_of(st.none(), st.sampled_from([0, 10, 2**21, 2**40])),
            "depth": st.sampled_from([0, 10, 60, 65, 3000, 200_000]),
            "extensions": st.sampled_from(EXTENSIONS),
        }
    )


@pytest.fixture
def folder(tmp_path):
    """A model folder beside a secret file, with a FIFO, a folder and a link out inside it."""
    model = tmp_path / "model"
    (model / "sub").mkdir(parents=True)
    (tmp_path / "secret.bin").write_bytes(b"SECRET" * 100)
    os.mkfifo(model / "pipe.bin")
    (model / "dir.bin").mkdir()
    os.symlink(tmp_path / "secret.bin", model / "link.bin")
    return model


def build(folder, e):
    path = small_file(folder, "base.gltf")
    doc = json.loads(path.read_text())
    blob = base64.b64decode(doc["buffers"][0]["uri"].split(",", 1)[1])
    (folder / "data.bin").write_bytes(blob)
    uri = e["uri"]
    if uri is None:
        del doc["buffers"][0]["uri"]
    else:
        doc["buffers"][0]["uri"] = uri.replace("{abs_secret}", str(folder.parent / "secret.bin"))
    for (kind, field), index, value in e["fields"]:
        items = doc[kind]
        item = items[index % len(items)]
        if value is None:
            item.pop(field, None)
        else:
            item[field] = value
    if e["no_view"] is not None:
        doc["accessors"].append({"componentType": 5126, "count": e["no_view"], "type": "VEC3"})
        doc["meshes"][0]["primitives"][0]["attributes"]["POSITION"] = len(doc["accessors"]) - 1
    if e["extensions"] is not None:
        doc["extensionsRequired"] = e["extensions"]
    text = json.dumps(doc)
    if e["depth"]:
        text = text[:-1] + ', "extras": ' + "[" * e["depth"] + "]" * e["depth"] + "}"
    out = folder / "fuzz.gltf"
    out.write_text(text)
    return out, doc


class Hung(Exception):
    pass


def _alarm(signum, frame):
    raise Hung("the reader did not return within 20 s")


@SETTINGS
@given(e=edits())
def test_fuzz_gltf_trust_boundary(folder, monkeypatch, e):
    monkeypatch.setattr(gltf, "READ_BUDGET", BUDGET)
    path, doc = build(folder, e)
    previous = signal.signal(signal.SIGALRM, _alarm)
    signal.alarm(20)
    tracemalloc.start()
    try:
        c = ws.load_character(path)
    except (ValueError, OSError) as err:
        c, message = None, str(err)
        assert str(path) in message and "\n" not in message, message
    finally:
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)
    assert peak <= 2 * BUDGET + 2**24, f"the reader allocated {peak} bytes"
    if c is None:
        return
    # it loaded: so the buffer was the file inside the folder (or the GLB-less data: uri), never outside or a device
    uri = e["uri"] or ""
    assert uri in ("data.bin", "sub/../data.bin") or uri.startswith("data:"), f"loaded through uri {uri!r}"
    assert c.mesh.num_vertices >= 3 and np.all(np.isfinite(c.mesh.vertices))
    rest = c.rig.skinning_transforms(c.rig.rest_pose(), device="cpu").numpy()
    assert np.all(np.isfinite(rest))
