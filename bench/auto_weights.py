"""Automatic weights (warpskin.auto_weights) against the artist weights of the shared
glTF files, the handles of the course characters, and today's harmonic weights' time.

Per glTF file: LBS with automatic weights against LBS with the file's artist weights,
every frame of every animation at 30 fps, vertex distance as a share of the size
(mean, p99, max), for the "inside" rule (default) and the "nearest" rule (today's
select_handles on the same welded surface and Laplacian), and harmonic weights whose
handles come from the artist weights themselves (every vertex the artist gives one
bone almost fully; not a bound on handle rules: which vertices a rule leaves free
matters as much, and auto_weights' joint rules beat these rows). Per course character: mean
per-bone Jaccard of the handles with the reference handles. Time: Soldier, and the
hand upsampled to 306k vertices against today's select_handles + harmonic_weights,
and the intrinsic Delaunay Laplacian (warpskin.intrinsic) against robust-laplacian's
on whole meshes. Peer, where Blender's Python module runs ($WARPSKIN_BPY_PYTHON, else
this interpreter if it has bpy): Blender's automatic weights (bone heat, "With
Automatic Weights") on the same glTF files, measured the same way.

    python bench/auto_weights.py [--upsampled 306000] [--no-blender] [--out NAME]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
import warnings
from pathlib import Path

import harness
import numpy as np

import warpskin as ws
from warpskin.automatic_weights import auto_handles
from warpskin.handles import jaccard_per_bone
from warpskin.mesh import weld
from warpskin.playback import frame_times

#: Blender peer: import the file, drop the artist's weights, parent the skinned meshes to
#: the armature "With Automatic Weights" (bone heat) in the rest pose, and save each vertex's
#: rest position and weights, and the bones' heads, in glTF's axes (Y up).
BONE_HEAT_SCRIPT = r"""
import json, sys
import bpy
import numpy as np
path, out = sys.argv[-2], sys.argv[-1]
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.import_scene.gltf(filepath=path)
arm = next(o for o in bpy.context.scene.objects if o.type == "ARMATURE")
# the skinned meshes (the importer gives each an armature modifier); others are props
meshes = [o for o in bpy.context.scene.objects if o.type == "MESH" and any(m.type == "ARMATURE" for m in o.modifiers)]
def world(points, matrix):
    M = np.array(matrix)
    return np.asarray(points, dtype=np.float64).reshape(-1, 3) @ M[:3, :3].T + M[:3, 3]
# positions before parenting, which may move an object
positions = np.concatenate([world([v.co for v in o.data.vertices], o.matrix_world) for o in meshes])
heads = world([b.head_local for b in arm.data.bones], arm.matrix_world)
arm.data.pose_position = "REST"
for o in meshes:
    o.vertex_groups.clear()
    for m in [m for m in o.modifiers if m.type == "ARMATURE"]:
        o.modifiers.remove(m)
bpy.ops.object.select_all(action="DESELECT")
for o in meshes:
    o.select_set(True)
arm.select_set(True)
bpy.context.view_layer.objects.active = arm
bpy.ops.object.parent_set(type="ARMATURE_AUTO")
rows, cols, values, start = [], [], [], 0
bones = [b.name for b in arm.data.bones]
for o in meshes:
    for v in o.data.vertices:
        for g in v.groups:
            name = o.vertex_groups[g.group].name
            if name in bones:
                rows.append(start + v.index)
                cols.append(bones.index(name))
                values.append(g.weight)
    start += len(o.data.vertices)
y_up = lambda P: P[:, [0, 2, 1]] * [1.0, 1.0, -1.0]  # Blender's Z up back to glTF's Y up
np.savez(out, positions=y_up(positions), heads=y_up(heads), bones=np.array(bones), rows=np.array(rows, dtype=np.int64),
         cols=np.array(cols, dtype=np.int64), values=np.array(values, dtype=np.float64))
print(json.dumps({"version": bpy.app.version_string}))
"""


def blender_bone_heat(c, path: Path):
    """(n, K) Blender's bone-heat weights of character ``c`` loaded from ``path``, rows as
    Blender stores them (a vertex it fails to weight has a zero row), and the Blender
    version; or (None, why Blender did not run)."""
    from scipy.spatial import cKDTree

    with tempfile.TemporaryDirectory() as folder:
        out = os.path.join(folder, "heat.npz")
        info, why = harness.run_blender(BONE_HEAT_SCRIPT, str(path), out)
        if why:
            return None, why
        saved = dict(np.load(out))
    names = [c.rig.node_names[k] for k in c.rig.bone_nodes]
    blender_bones = saved["bones"].tolist()
    common = [name for name in names if name in blender_bones]
    # Blender's importer may place the rig at another scale and frame: map its world onto
    # ours by the joints (an affine fit), then find each of our vertices among Blender's
    theirs = saved["heads"][[blender_bones.index(name) for name in common]]
    ours = c.skeleton.heads[[names.index(name) for name in common]]
    fit = np.linalg.lstsq(np.c_[theirs, np.ones(len(theirs))], ours, rcond=None)[0]
    positions = np.c_[saved["positions"], np.ones(len(saved["positions"]))] @ fit
    gap, match = cKDTree(positions).query(c.mesh.vertices)
    if gap.max() > 1e-5 * c.mesh.size:
        return None, f"Blender's vertices do not match ours (largest gap {gap.max() / c.mesh.size:.2g} of the size)"
    column = {k: names.index(name) for k, name in enumerate(blender_bones) if name in names}
    W = np.zeros((len(positions), c.skeleton.num_bones))
    keep = np.isin(saved["cols"], list(column))
    np.add.at(W, (saved["rows"][keep], [column[k] for k in saved["cols"][keep]]), saved["values"][keep])
    return (W[match], info["version"]), None


def bench_blender_heat(name, c):
    result, why = blender_bone_heat(c, harness.SHARED / "gltf" / name)
    if why:
        print(f"note: Blender bone heat on {name} skipped: {why}", file=sys.stderr)
        return
    W, version = result
    total = W.sum(axis=1)
    unweighted = total <= 0
    # Blender's armature modifier normalizes each row and leaves an unweighted vertex at rest
    W = np.where(unweighted[:, None], 0.0, W / np.where(unweighted, 1.0, total)[:, None])
    W[unweighted, 0] = 1.0  # placeholder rows (LBS needs weights); those vertices are held at rest
    d = distances_to_artist(c, W, at_rest=unweighted)
    frames = sum(len(frame_times(c.clip(a))) for a in c.animations)
    harness.record(
        device="cpu",
        case=f"{name}, all animations",
        method=f"Blender {version} bone heat (peer)",
        vertices=c.mesh.num_vertices,
        bones=c.skeleton.num_bones,
        frames=frames,
        ms_per_frame=None,
        note=f"{distance_note(d)}; {unweighted.sum()} of {len(W)} vertices unweighted (left at rest, as "
        "Blender plays them)",
    )


def distances_to_artist(c, W, *, at_rest=None):
    """(all frames x vertices,) |LBS(W) - LBS(artist)| / size over every animation;
    ``at_rest`` (n,) bool: vertices that stay at their rest position instead (their rows
    of W are not used)."""
    out = []
    for name in c.animations:
        a = ws.animate(c, animation=name, weights=c.weights, dtype=np.float32)
        b = ws.animate(c, animation=name, weights=W, dtype=np.float32)
        if at_rest is not None:
            b[:, at_rest] = c.mesh.vertices[at_rest]
        out.append((np.linalg.norm(a - b, axis=-1) / c.mesh.size).ravel())
    return np.concatenate(out)


def distance_note(d) -> str:
    """The mean, p99 and max of distances_to_artist, for a row's note."""
    return (
        f"vs artist weights: mean {100 * d.mean():.3g}%, p99 {100 * np.percentile(d, 99):.3g}%, max "
        f"{100 * d.max():.3g}% "
        f"of the size"
    )


def bench_gltf(name, c):
    frames = sum(len(frame_times(c.clip(a))) for a in c.animations)
    for rule in ("inside", "nearest"):
        start = time.perf_counter()
        W = ws.auto_weights(c.mesh, c.skeleton, handles=rule)
        seconds = time.perf_counter() - start
        d = distances_to_artist(c, W)
        harness.record(
            device="cpu",
            case=f"{name}, all animations",
            method=f"auto_weights(handles={rule!r})",
            vertices=c.mesh.num_vertices,
            bones=c.skeleton.num_bones,
            frames=frames,
            ms_per_frame=None,
            note=f"{distance_note(d)}; weights in [{W.min():.3g}, {W.max():.12g}]; {seconds:.3g} s",
        )


def bench_artist_handles(name, c, thresholds=(0.99, 0.9)):
    """Harmonic weights with handles taken from the artist weights themselves (each vertex
    whose largest artist weight is >= t, held at that bone), the same welded intrinsic
    solve as auto_weights: the artist's own cores as handles, for comparison."""
    welded, vertex_map, representatives = weld(c.mesh)
    artist = c.weights[representatives]
    for t in thresholds:
        h = np.where(artist.max(axis=1) >= t, artist.argmax(axis=1), -1)
        W = ws.harmonic_weights(
            welded, h, num_bones=c.skeleton.num_bones, skeleton=c.skeleton, unhandled="nearest", laplacian="intrinsic"
        )[vertex_map]
        d = distances_to_artist(c, W)
        harness.record(
            device="cpu",
            case=f"{name}, all animations",
            method=f"harmonic weights, artist handles (w >= {t})",
            vertices=c.mesh.num_vertices,
            bones=c.skeleton.num_bones,
            ms_per_frame=None,
            note=f"{distance_note(d)}; {100 * np.mean(h >= 0):.3g}% of the welded vertices held",
        )


def bench_jaccard(name):
    c = harness.load(name)
    K = c.skeleton.num_bones
    today = np.nanmean(jaccard_per_bone(ws.select_handles(c.mesh, c.skeleton), c.handles, K))
    ours = np.nanmean(jaccard_per_bone(auto_handles(c.mesh, c.skeleton), c.handles, K))
    harness.record(
        device="cpu",
        case=name,
        method="handles vs reference (mean per-bone Jaccard)",
        vertices=c.mesh.num_vertices,
        bones=K,
        ratio=ours / today,
        note=f"auto_weights' handles {ours:.3f}, select_handles {today:.3f}; ratio = auto / today",
    )


def bench_time(label, mesh, skeleton):
    def today():
        return ws.harmonic_weights(mesh, ws.select_handles(mesh, skeleton), skeleton=skeleton, unhandled="nearest")

    def auto():
        return ws.auto_weights(mesh, skeleton)

    ours, ref, ratio = harness.paired(auto, today, device="cpu", repeats=3, warmup=1)
    harness.record(
        device="cpu",
        case=label,
        method="auto_weights time",
        vertices=mesh.num_vertices,
        bones=skeleton.num_bones,
        ms_per_frame=1e3 * ours,
        ratio=ratio,
        note=f"{ours:.3g} s; ratio = select_handles + harmonic_weights (cotan, {ref:.3g} s) / auto_weights, "
        "median of paired runs",
    )


def bench_intrinsic_laplacian(label, mesh):
    """warpskin.intrinsic against robust_laplacian.mesh_laplacian on a whole mesh: time
    and the largest weight difference (robust-laplacian stops flipping at -1e-6)."""
    import robust_laplacian
    import scipy.sparse as sp

    from warpskin.intrinsic import intrinsic_delaunay_weights

    V, F = np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64)
    ours, ref, ratio = harness.paired(
        lambda: intrinsic_delaunay_weights(V, F),
        lambda: robust_laplacian.mesh_laplacian(V, F),
        device="cpu",
        repeats=3,
        warmup=1,
    )
    i, j, w = intrinsic_delaunay_weights(V, F)
    n = len(V)
    A = sp.coo_matrix((w, (i, j)), shape=(n, n)).tocsr()
    L_ours = A + A.T
    L_ref = -robust_laplacian.mesh_laplacian(V, F)[0].tocsr()
    used = np.unique(F)
    off = (L_ref - sp.diags(L_ref.diagonal()))[used][:, used]
    difference = abs(L_ours[used][:, used] - off).max()
    harness.record(
        device="cpu",
        case=label,
        method="intrinsic Delaunay Laplacian",
        vertices=n,
        ms_per_frame=1e3 * ours,
        ratio=ratio,
        note=f"{ours:.3g} s; ratio = robust_laplacian.mesh_laplacian ({ref:.3g} s) / warpskin.intrinsic, "
        "median of paired runs; "
        f"largest weight difference {difference:.2g}",
    )


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument(
        "--upsampled",
        type=int,
        default=300000,
        help="upsample the hand to at least this many vertices for the time row (300000: 305,794; 0: skip)",
    )
    parser.add_argument("--no-blender", action="store_true", help="skip the Blender bone-heat peer")
    parser.add_argument("--out", default=None)
    args = parser.parse_args()
    args.out = args.out or harness.default_out("auto-weights")
    warnings.simplefilter("ignore")  # bones without weight are reported by the rows
    print(harness.TABLE_HEADER)
    for name in ("Fox.glb", "Soldier.glb"):
        c = ws.load_character(harness.SHARED / "gltf" / name)
        bench_gltf(name, c)
        if not args.no_blender:
            bench_blender_heat(name, c)
        bench_artist_handles(name, c)
    for name in ("hand", "context-aware", "cylinder"):
        bench_jaccard(name)
    soldier = ws.load_character(harness.SHARED / "gltf" / "Soldier.glb")
    bench_time("Soldier.glb", soldier.mesh, soldier.skeleton)
    bench_intrinsic_laplacian("Soldier.glb, welded", weld(soldier.mesh)[0])
    if args.upsampled:
        hand = harness.load("hand")
        V, F = ws.mesh.upsample(hand.mesh.vertices, hand.mesh.faces, args.upsampled)
        bench_time("hand upsampled", ws.Mesh(V, F), hand.skeleton)
        bench_intrinsic_laplacian("hand upsampled", ws.Mesh(V, F))
    harness.write(args, ["cpu"])


if __name__ == "__main__":
    main()
