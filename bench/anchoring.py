"""Per-face anchoring: the root's handle (the handout's formulation) against every
bone's fully owned vertices, measured against DQS over each character's animation:
mean and max vertex distance as a share of the size, and the p99 of edge-length
distortion |l / l0 - 1| (per-face should be at least as smooth as DQS in the bands).
An LBS row per character gives the same distances between two standard blends.
Screening (Skinner(screening=mu), pulling free vertices toward DQS) is swept with the
"bones" anchoring, and each mu's flipped faces at the cylinder's 170-degree fold are
counted (per-face's advantage there: fewer flips than LBS and DQS).

    python bench/anchoring.py [--frames 24] [--screening 0,0.03,0.1,0.3,1] [--out NAME]
"""

from __future__ import annotations

import argparse

import harness
import numpy as np
from scipy.spatial.transform import Rotation

import warpskin as ws
from warpskin.mesh import face_normals_and_areas
from warpskin.playback import bone_pose, default_weights, influence_count
from warpskin.stitching import DEFAULT_SCREENING


def edge_distortion(frames, mesh):
    E = np.unique(
        np.sort(np.concatenate([mesh.faces[:, [0, 1]], mesh.faces[:, [1, 2]], mesh.faces[:, [2, 0]]]), axis=1), axis=0
    )
    rest = np.linalg.norm(mesh.vertices[E[:, 0]] - mesh.vertices[E[:, 1]], axis=1)
    keep = rest > 1e-9 * mesh.size
    posed = np.linalg.norm(frames[:, E[keep, 0]] - frames[:, E[keep, 1]], axis=2)
    return np.abs(posed / rest[keep] - 1)


def fold_flips(screenings):
    """Flipped faces (normal against the face's blended rotation of its rest normal) at
    frame 1 of the cylinder (a 170-degree fold): per-face for each screening, LBS, DQS."""
    c = harness.load("cylinder")
    W = harness.character_weights(c)
    pose = bone_pose(c, c.clip(), c.clip().times[1:2], device="cpu")
    V0, F = c.mesh.vertices, c.mesh.faces
    blends = ws.Skinner(c.mesh, W, skeleton=c.skeleton, device="cpu")
    # each face's rest normal turned by its blended rotation: what a posed face should face
    expected = Rotation.from_quat(blends.face_rotations(pose)[0]).apply(face_normals_and_areas(V0, F)[0])

    def flips(posed):
        return int(np.sum(np.sum(face_normals_and_areas(posed, F)[0] * expected, axis=1) < 0))

    counts = {
        f"per-face mu={mu:g}": flips(
            ws.Skinner(c.mesh, W, skeleton=c.skeleton, device="cpu", screening=mu).faces(pose)[0]
        )
        for mu in screenings
    }
    counts["LBS"], counts["DQS"] = flips(blends.lbs(pose)[0]), flips(blends.dqs(pose)[0])
    harness.record(
        device="cpu",
        case="cylinder fold (frame 1)",
        method="flipped faces by screening",
        vertices=c.mesh.num_vertices,
        bones=c.skeleton.num_bones,
        frames=1,
        note="; ".join(f"{k}: {v}" for k, v in counts.items()) + f" of {len(F)} faces",
    )


def characters():
    out = [("demo arm", ws.demo_character())]
    for name in ("hand", "cylinder", "context-aware"):
        out.append((name, harness.load(name)))
    for name in ("Fox.glb", "Soldier.glb"):
        out.append((name, ws.load_character(harness.SHARED / "gltf" / name)))
    return out


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=24)
    parser.add_argument("--screening", default="0,0.03,0.1,0.3,1", help="screening values swept with anchoring='bones'")
    parser.add_argument("--out", default=None)
    args = parser.parse_args()
    screenings = [float(x) for x in args.screening.split(",")]
    args.out = args.out or harness.default_out("anchoring")
    print(harness.TABLE_HEADER)
    for label, c in characters():
        clip = c.clip()
        # a folder's reference frames (2 for hand and cylinder), else frames spread over the clip
        times = (
            clip.times[np.unique(np.linspace(0, clip.num_frames - 1, args.frames).round().astype(int))]
            if hasattr(clip, "times")
            else np.linspace(clip.start, clip.end, args.frames)
        )
        W = default_weights(c)
        k = influence_count(W) if c.weights is not None else 4
        pose = bone_pose(c, clip, times, device="cpu")
        blends = ws.Skinner(c.mesh, W, skeleton=c.skeleton, max_influences=k, device="cpu")
        dqs = blends.dqs(pose)
        dqs_edges = np.percentile(edge_distortion(dqs, c.mesh), 99)
        # how far two standard blends lie apart: a scale for the per-face rows' distances to DQS
        lbs = blends.lbs(pose)
        d = np.linalg.norm(lbs - dqs, axis=-1) / c.mesh.size
        harness.record(
            device="cpu",
            case=label,
            method="LBS (the spread between two blends)",
            vertices=c.mesh.num_vertices,
            bones=c.skeleton.num_bones,
            frames=len(times),
            ratio=np.percentile(edge_distortion(lbs, c.mesh), 99) / dqs_edges,
            note=f"vs DQS: mean {100 * d.mean():.3g}%, max {100 * d.max():.3g}% of the size; ratio = edge "
            "distortion p99 / DQS's",
        )
        # the root anchoring of the handout, unscreened; then "bones" with each screening
        for anchoring, mu in [("root", 0.0)] + [("bones", mu) for mu in screenings]:
            sk = ws.Skinner(
                c.mesh, W, skeleton=c.skeleton, max_influences=k, device="cpu", anchoring=anchoring, screening=mu
            )
            face = sk.faces(pose)
            d = np.linalg.norm(face - dqs, axis=-1) / c.mesh.size
            edges = np.percentile(edge_distortion(face, c.mesh), 99)
            default = " (the default)" if anchoring == "bones" and mu == DEFAULT_SCREENING else ""
            harness.record(
                device="cpu",
                case=label,
                method=f"per-face, anchoring={anchoring}, screening={mu:g}{default}",
                vertices=c.mesh.num_vertices,
                bones=c.skeleton.num_bones,
                frames=len(times),
                ratio=edges / dqs_edges,
                note=f"vs DQS: mean {100 * d.mean():.3g}%, max {100 * d.max():.3g}% of the size; "
                f"{sk.face_blender.anchors.size} anchors; "
                f"ratio = edge distortion p99 {edges:.3g} / DQS's {dqs_edges:.3g}",
            )
    fold_flips(screenings)
    harness.write(args, ["cpu"])


if __name__ == "__main__":
    main()
