"""Baked deformation to USD: a UsdGeom.Mesh whose points are time-sampled, one
sample per frame, for the methods no engine implements (per-face, context-aware,
DQS where an engine lacks it). Omniverse, Houdini, Maya and Blender read it.

usd-core is an optional extra (``pip install "warpskin[usd]"``), imported here only.
Frames stream in: an array (L, n, 3) or any iterable of (n, 3) frames or (l, n, 3)
chunks, written as float32 samples as they come, so the source never has to hold
every frame; a .usd/.usdc (crate) layer is saved after each chunk, which moves its
samples to the file, so memory holds one chunk (a .usda text layer holds every frame
until the end). The file appears under its final name only once complete.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .io import frame_chunks, partial_path
from .mesh import Mesh, vertex_normals
from .progress import check_interrupt

SUFFIXES = (".usd", ".usdc", ".usda")


def _pxr():
    try:
        from pxr import Sdf, Usd, UsdGeom, Vt  # noqa: F401
    except ImportError:
        raise ValueError(
            'save_usd needs usd-core, an optional extra: pip install "warpskin[usd]" (or pip install usd-core)'
        ) from None
    from pxr import Sdf, Usd, UsdGeom, Vt

    return Sdf, Usd, UsdGeom, Vt


def check_usd_path(path) -> Path:
    """The output path, checked before any work: a USD extension, an existing folder, usd-core present."""
    path = Path(path)
    if path.suffix.lower() not in SUFFIXES:
        raise ValueError(f"{path}: a USD export ends in {', '.join(SUFFIXES)}, found {path.suffix or 'no extension'!r}")
    if not path.parent.is_dir():
        raise ValueError(f"{path}: the folder {path.parent} does not exist")
    if path.is_dir():
        raise ValueError(f"{path}: is a folder; name the USD file to write")
    _pxr()
    return path


def save_usd(
    path,
    frames,
    mesh: Mesh,
    *,
    fps: float = 30.0,
    normals: bool = False,
    meters_per_unit: float = 1.0,
    up_axis: str = "Y",
    name: str = "character",
    progress=None,
) -> Path:
    """Write ``frames`` of ``mesh`` as a time-sampled UsdGeom.Mesh; returns the path.

    path : .usd / .usdc (binary crate) or .usda (text)
    frames : (L, n, 3) array, or an iterable of (n, 3) frames / (l, n, 3) chunks
    fps : timeCodesPerSecond (frame l sits at time code l)
    normals : also write per-vertex normals for every frame
    meters_per_unit, up_axis : stage metadata ("Y" or "Z")
    progress : None, or a callable taking the number of frames just written
    """
    Sdf, Usd, UsdGeom, Vt = _pxr()
    path = check_usd_path(path)
    if not (np.isfinite(fps) and fps > 0):
        raise ValueError(f"fps must be positive, found {fps}")
    if up_axis not in ("Y", "Z"):
        raise ValueError(f"up_axis must be 'Y' or 'Z', found {up_axis!r}")
    tmp = partial_path(path)
    crate = path.suffix.lower() in (".usd", ".usdc")
    try:
        stage = Usd.Stage.CreateNew(str(tmp))
        UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y if up_axis == "Y" else UsdGeom.Tokens.z)
        UsdGeom.SetStageMetersPerUnit(stage, float(meters_per_unit))
        stage.SetTimeCodesPerSecond(float(fps))
        stage.SetFramesPerSecond(float(fps))
        root = UsdGeom.Xform.Define(stage, "/Root")
        stage.SetDefaultPrim(root.GetPrim())
        prim_name = "".join(ch if ch.isalnum() or ch == "_" else "_" for ch in name) or "character"
        if prim_name[0].isdigit():
            prim_name = "_" + prim_name
        geom = UsdGeom.Mesh.Define(stage, f"/Root/{prim_name}")
        geom.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
        geom.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(mesh.num_faces, 3, dtype=np.int32)))
        geom.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(mesh.faces.reshape(-1).astype(np.int32)))
        points = geom.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(mesh.vertices.astype(np.float32)))
        extent = geom.CreateExtentAttr()
        normal_attr = None
        if normals:
            normal_attr = geom.CreateNormalsAttr()
            geom.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
        count = 0
        for chunk in frame_chunks(frames, mesh.num_vertices):
            check_interrupt()
            for frame in chunk:
                frame = frame.astype(np.float32, copy=False)
                points.Set(Vt.Vec3fArray.FromNumpy(frame), Usd.TimeCode(count))
                extent.Set(Vt.Vec3fArray.FromNumpy(np.stack([frame.min(0), frame.max(0)])), Usd.TimeCode(count))
                if normal_attr is not None:
                    normal_attr.Set(
                        Vt.Vec3fArray.FromNumpy(vertex_normals(frame, mesh.faces).astype(np.float32)),
                        Usd.TimeCode(count),
                    )
                count += 1
            if crate:  # a crate layer saved keeps its samples on disk, not in memory: the window stays one chunk
                stage.GetRootLayer().Save()
            if progress is not None:
                progress(chunk.shape[0])
            chunk = frame = None  # let go before the next chunk is made
        if count == 0:
            raise ValueError("save_usd: no frames to write")
        stage.SetStartTimeCode(0)
        stage.SetEndTimeCode(count - 1)
        stage.GetRootLayer().Save()
        del stage
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path
