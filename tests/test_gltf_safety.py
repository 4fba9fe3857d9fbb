"""Reading glTF files nobody checked: buffer uris stay inside the file's folder and name
regular files, what a file declares is checked before anything is read or allocated,
values that would overflow float32 are refused at load, and every case gets one line
naming the file and the part at fault (each case here loaded, hung, allocated or gave a
traceback before)."""

import base64
import json
import os
import threading

import numpy as np
import pytest
from test_gltf import expect_error, small_file

import warpskin as ws


def external(tmp_path, uri, name="ext.gltf"):
    """small_file's .gltf with its buffer moved to ``uri``; returns (path, the buffer's bytes)."""
    path = small_file(tmp_path, name)
    doc = json.loads(path.read_text())
    blob = base64.b64decode(doc["buffers"][0]["uri"].split(",", 1)[1])
    doc["buffers"][0]["uri"] = uri
    path.write_text(json.dumps(doc))
    return path, blob


def edited(tmp_path, name, edit):
    """small_file with its JSON edited by edit(doc)."""
    path = small_file(tmp_path, name)
    doc = json.loads(path.read_text())
    edit(doc)
    path.write_text(json.dumps(doc))
    return path


def test_uris_that_leave_the_folder_are_refused(tmp_path):
    folder = tmp_path / "model"
    folder.mkdir()
    path, blob = external(folder, "../outside.bin")
    (tmp_path / "outside.bin").write_bytes(blob)
    expect_error(path, "buffer 0", "leads outside the folder", "allow_outside=True")
    # a file you trust may
    assert ws.load_character(path, allow_outside=True).mesh.num_vertices == 4
    path, _ = external(folder, str(tmp_path / "outside.bin"), "absolute.gltf")
    expect_error(path, "buffer 0", "absolute path")
    path, _ = external(folder, "/proc/self/environ", "environ.gltf")
    expect_error(path, "buffer 0", "absolute path")
    path, _ = external(folder, "file:///etc/passwd", "scheme.gltf")
    expect_error(path, "buffer 0", "scheme")
    path, _ = external(folder, "a%00b.bin", "nul.gltf")
    expect_error(path, "buffer 0", "NUL byte")
    # a link inside the folder that points outside it counts as outside
    os.symlink(tmp_path / "outside.bin", folder / "link.bin")
    path, _ = external(folder, "link.bin", "link.gltf")
    expect_error(path, "buffer 0", "leads outside the folder")
    # inside the folder, under a subfolder and through '..' that comes back, it reads
    (folder / "sub").mkdir()
    path, blob = external(folder, "sub/../sub/data.bin", "inside.gltf")
    (folder / "sub" / "data.bin").write_bytes(blob)
    assert ws.load_character(path).mesh.num_vertices == 4


def test_devices_fifos_and_folders_are_refused_without_reading(tmp_path):
    path, _ = external(tmp_path, "/dev/zero", "zero.gltf")
    expect_error(path, "buffer 0", "absolute path")
    with pytest.raises(ValueError, match="not a regular file"):
        ws.load_character(path, allow_outside=True)  # would read until memory runs out
    os.mkfifo(tmp_path / "pipe.bin")
    path, _ = external(tmp_path, "pipe.bin", "fifo.gltf")
    result = []
    reader = threading.Thread(
        target=lambda: result.append(pytest.raises(ValueError, ws.load_character, path)), daemon=True
    )
    reader.start()
    reader.join(10)
    assert not reader.is_alive(), "reading a FIFO hung"
    assert "not a regular file" in str(result[0].value)
    (tmp_path / "dir.bin").mkdir()
    path, _ = external(tmp_path, "dir.bin", "dir.gltf")
    expect_error(path, "buffer 0", "not a regular file")


def test_declared_sizes_are_checked_before_reading(tmp_path):
    path, blob = external(tmp_path, "data.bin")
    (tmp_path / "data.bin").write_bytes(blob + b"\0" * 1000)  # longer than declared: only byteLength bytes are read
    assert ws.load_character(path).mesh.num_vertices == 4
    (tmp_path / "data.bin").write_bytes(blob[:-8])
    expect_error(path, "buffer 0", f"its byteLength says {len(blob)}")

    def no_view(doc):  # 231 bytes that declared 3 GB of zeros
        doc["accessors"].append({"componentType": 5126, "count": 100_000_000, "type": "VEC4"})
        doc["meshes"][0]["primitives"][0]["attributes"]["POSITION"] = len(doc["accessors"]) - 1

    expect_error(edited(tmp_path, "zeros.gltf", no_view), "accessor", "READ_BUDGET")

    def huge_buffer(doc):
        doc["buffers"][0]["byteLength"] = 2**40

    expect_error(edited(tmp_path, "huge.gltf", huge_buffer), "buffer 0", "byteLength")

    def long_data_uri(doc):
        doc["buffers"][0]["byteLength"] = 4

    expect_error(edited(tmp_path, "long.gltf", long_data_uri), "buffer 0", "data URI holds")


@pytest.mark.parametrize(
    "field, where, value, words",
    [
        ("count", "accessor", -3, ["count", "non-negative integer"]),
        ("byteOffset", "accessor", -12, ["byteOffset", "non-negative integer"]),
        ("byteOffset", "bufferView", -4, ["bufferView 0: byteOffset", "non-negative integer"]),
        ("byteLength", "bufferView", -4, ["bufferView 0: byteLength", "non-negative integer"]),
        ("byteStride", "bufferView", -12, ["bufferView 0: byteStride", "non-negative integer"]),
        ("byteStride", "bufferView", 6, ["byteStride 6"]),
        ("count", "accessor", "4", ["count", "non-negative integer"]),
        ("count", "accessor", 2**70, ["accessor 0", "READ_BUDGET"]),
    ],
)
def test_negative_or_malformed_counts_offsets_and_strides(tmp_path, field, where, value, words):
    def edit(doc):
        (doc["accessors"] if where == "accessor" else doc["bufferViews"])[0][field] = value

    expect_error(edited(tmp_path, "bad.gltf", edit), *words)


def test_nesting_extensions_and_inverse_binds(tmp_path):
    path = small_file(tmp_path, "deep.gltf")
    doc = json.loads(path.read_text())
    path.write_text(json.dumps(doc)[:-1] + ', "extras": ' + "[" * 100_000 + "]" * 100_000 + "}")
    expect_error(path, "nests 100001 levels deep")
    expect_error(
        edited(tmp_path, "unknown.gltf", lambda d: d.update(extensionsRequired=["VENDOR_magic"])),
        "'VENDOR_magic'",
        "does not know",
    )
    expect_error(
        edited(tmp_path, "list.gltf", lambda d: d.update(extensionsRequired="KHR_texture_transform")),
        "extensionsRequired must be a list",
    )
    ok = edited(
        tmp_path, "known.gltf", lambda d: d.update(extensionsRequired=["KHR_texture_transform", "KHR_materials_unlit"])
    )
    assert ws.load_character(ok).mesh.num_vertices == 4

    def with_ibm(matrix):
        def mutate(doc, writer):
            doc["skins"][0]["inverseBindMatrices"] = writer.accessor(
                np.asarray(matrix, float).T.reshape(1, 16), 5126, "MAT4"
            )

        return mutate

    singular = np.diag([1.0, 1.0, 0.0, 1.0])
    expect_error(
        small_file(tmp_path, "singular.glb", mutate=with_ibm(singular)),
        "inverse bind matrix of joint node 0",
        "singular",
    )
    expect_error(
        small_file(tmp_path, "big.glb", mutate=with_ibm(np.eye(4) * 1e30 + np.diag([0, 0, 0, 1 - 1e30]))),
        "inverse bind matrix",
        "beyond",
    )
    projective = np.eye(4)
    projective[3, 0] = 0.5
    expect_error(small_file(tmp_path, "projective.glb", mutate=with_ibm(projective)), "projective last row")


def test_values_that_overflow_float32_are_refused_at_load(tmp_path):
    far = np.array([[0, 0, 0], [1, 0, 0], [0, 3e38, 0], [1, 1, 0]], float)
    expect_error(small_file(tmp_path, "far.glb", positions=far), "POSITION of vertex 2", "beyond")

    def scaled(doc, writer):
        doc["nodes"][0]["scale"] = [1e300, 1.0, 1.0]

    expect_error(
        small_file(tmp_path, "scale.glb", mutate=scaled), "node 0 ('root')", "translation/scale is 1e+300", "beyond"
    )

    def chained(doc, writer):  # each scale fine, their product past float32
        doc["nodes"] = [
            {"name": "a", "scale": [1e8] * 3, "children": [1]},
            {"name": "b", "scale": [1e8] * 3},
            {"mesh": 0, "skin": 0},
        ]
        doc["scenes"] = [{"nodes": [0, 2]}]
        doc["skins"] = [{"joints": [1]}]

    expect_error(small_file(tmp_path, "chain.glb", mutate=chained), "node 1 ('b')", "world transform")

    def morph(doc, writer):
        prim = doc["meshes"][0]["primitives"][0]
        prim["targets"] = [{"POSITION": writer.accessor(np.ones((4, 3)))}]
        doc["meshes"][0]["weights"] = [1e300]

    expect_error(small_file(tmp_path, "morph.glb", mutate=morph), "default morph weights", "beyond")
