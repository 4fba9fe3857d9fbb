"""Offscreen rendering with pyvista: videos (MP4/GIF), stills (PNG), weight views.

pyvista and imageio load only when a function here runs. Normals are
recomputed every frame (VTK >= 9.4 keeps stale normals otherwise); the camera
frames the bounds over all frames and stays fixed; files are written under a
temporary name and renamed at the end, so an interrupted render never leaves
a truncated video under the final name.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .io import partial_path
from .mesh import vertex_normals
from .progress import bar as progress_bar
from .progress import check_interrupt, deferred_interrupt

#: A vertical gradient, dark at the bottom: light and dark meshes both stand out.
BACKGROUND, BACKGROUND_TOP = "#2e3440", "#aab4c3"
MESH_COLOR = "#d9c2a6"
SKELETON_COLOR = "#2060c0"
GROUND_COLOR, GRID_COLOR = "#5b6270", "#7b8392"
#: The character's extent fills this share of the panel (height or width, whichever binds).
FILL = 0.86


@dataclass
class Panel:
    """One subplot: frames (L, n, 3) of a mesh with faces (m, 3), optionally a
    skeleton (heads, tails: (L, K, 3) each), a title, UVs and a texture image, or
    per-vertex scalars (n,) or (L, n) painted with a colour bar over ``scalar_range``
    (e.g. the distance to another method)."""

    frames: np.ndarray
    faces: np.ndarray
    title: str = ""
    heads: np.ndarray | None = None
    tails: np.ndarray | None = None
    uvs: np.ndarray | None = None
    face_uvs: np.ndarray | None = None
    texture: str | None = None
    mesh_opacity: float = 1.0
    scalars: np.ndarray | None = field(default=None)
    scalar_range: tuple | None = None
    scalar_title: str = ""


def _pv():
    # VTK's extension modules crash (SIGSEGV) when a Ctrl-C interrupts their import;
    # pyvista.plotting (which pyvista would import on first use of pv.Plotter) loads most of them
    with deferred_interrupt():
        import pyvista as pv
        import pyvista.plotting  # noqa: F401

        pv.OFF_SCREEN = True
        try:  # offscreen VTK logs "bad X server connection" at WARN level; keep stderr for real errors
            from vtkmodules.vtkCommonCore import vtkLogger

            vtkLogger.SetStderrVerbosity(vtkLogger.VERBOSITY_ERROR)
        except (ImportError, AttributeError):
            pass
    return pv


class _PanelActor:
    """The pyvista objects of one panel, updated in place each frame."""

    def __init__(self, pv, plotter, panel: Panel, height: int):
        self.panel = panel
        F = np.asarray(panel.faces, dtype=np.int64)
        self.corner_vertex = None
        tcoords = None
        if panel.texture is not None and panel.uvs is not None and panel.face_uvs is not None:
            # split vertices at UV seams: one render vertex per distinct (vertex, uv) pair
            pairs = np.stack([F.reshape(-1), np.asarray(panel.face_uvs).reshape(-1)], 1)
            unique, inverse = np.unique(pairs, axis=0, return_inverse=True)
            self.corner_vertex = unique[:, 0]
            tcoords = np.asarray(panel.uvs)[unique[:, 1]]
            F = inverse.reshape(-1, 3)
        self.render_faces = F
        points = self._points(0)
        cells = np.hstack([np.full((F.shape[0], 1), 3), F]).ravel()
        self.poly = pv.PolyData(points, cells)
        self.poly.point_data["Normals"] = vertex_normals(points, F)
        self.poly.point_data.active_normals_name = "Normals"
        kwargs = dict(
            color=MESH_COLOR,
            opacity=panel.mesh_opacity,
            smooth_shading=False,
            show_scalar_bar=False,
            specular=0.25,
            specular_power=20,
            diffuse=0.85,
            ambient=0.12,
        )
        if tcoords is not None:
            self.poly.active_texture_coordinates = tcoords
            kwargs = dict(texture=pv.read_texture(str(panel.texture)), opacity=panel.mesh_opacity)
        if panel.scalars is not None:
            self.poly.point_data["value"] = self._scalars(0)
            clim = panel.scalar_range or (float(np.min(panel.scalars)), float(np.max(panel.scalars)) or 1.0)
            kwargs = dict(
                scalars="value",
                cmap="viridis",
                clim=clim,
                opacity=panel.mesh_opacity,
                show_scalar_bar=True,
                scalar_bar_args=dict(
                    title=panel.scalar_title,
                    color="white",
                    n_labels=3,
                    vertical=True,
                    position_x=0.86,
                    position_y=0.2,
                    height=0.6,
                    width=0.07,
                    fmt="%.2g",
                ),
            )
        plotter.add_mesh(self.poly, **kwargs)
        self.bones = None
        if panel.heads is not None:
            self.radius = 0.012 * _diagonal(panel.frames)
            self.bones = pv.PolyData()
            self.joints = pv.PolyData()
            self._update_skeleton(pv, 0)
            plotter.add_mesh(self.bones, color=SKELETON_COLOR, smooth_shading=True)
            plotter.add_mesh(self.joints, color="#c03030", smooth_shading=True)
        if panel.title:
            # a fixed position (not a corner annotation, which rescales short titles) keeps every title one size,
            # scaled with the panel so it stays readable at the output size
            font = max(8, int(round(height / 26)))
            plotter.add_text(
                panel.title,
                position=(int(0.02 * height) + 4, height - int(2.0 * font) - 6),
                font_size=font,
                color="white",
                shadow=True,
            )

    def _scalars(self, l):
        values = np.asarray(self.panel.scalars, dtype=np.float64)
        values = values[l] if values.ndim == 2 else values
        return values[self.corner_vertex] if self.corner_vertex is not None else values

    def _points(self, l):
        V = np.asarray(self.panel.frames[l], dtype=np.float64)
        return V[self.corner_vertex] if self.corner_vertex is not None else V

    def _update_skeleton(self, pv, l):
        H, T = self.panel.heads[l], self.panel.tails[l]
        K = H.shape[0]
        lines = pv.PolyData(
            np.vstack([H, T]),
            lines=np.hstack([np.full((K, 1), 2), np.arange(K)[:, None], K + np.arange(K)[:, None]]).ravel(),
        )
        self.bones.copy_from(lines.tube(radius=self.radius, n_sides=10))
        self.joints.copy_from(
            pv.PolyData(np.vstack([H, T])).glyph(
                geom=pv.Sphere(radius=1.6 * self.radius, theta_resolution=10, phi_resolution=10),
                scale=False,
                orient=False,
            )
        )

    def update(self, pv, l):
        points = self._points(l)
        self.poly.points = points
        self.poly.point_data["Normals"] = vertex_normals(points, self.render_faces)
        self.poly.point_data.active_normals_name = "Normals"
        if self.panel.scalars is not None:
            self.poly.point_data["value"] = self._scalars(l)
        if self.bones is not None:
            self._update_skeleton(pv, l)


def _diagonal(frames) -> float:
    F = np.asarray(frames)
    return float(np.linalg.norm(F.reshape(-1, 3).max(0) - F.reshape(-1, 3).min(0)))


def _bounds(panels) -> tuple[np.ndarray, np.ndarray]:
    pts = [np.asarray(p.frames).reshape(-1, 3) for p in panels]
    pts += [np.asarray(a).reshape(-1, 3) for p in panels for a in (p.heads, p.tails) if a is not None]
    allp = np.vstack(pts)
    return allp.min(0), allp.max(0)


def _setup(panels, size, ground: bool, view_up=(0, 1, 0)):
    """_plotter_with_panels with Ctrl-C deferred to its end: pv.Plotter imports more of
    VTK's extension modules on first use (the interactor's and renderers'), and a Ctrl-C
    landing in one of those imports crashes the process (SIGSEGV) as in _pv. Measured
    on the render command: no VTK module is imported after the setup."""
    with deferred_interrupt():
        return _plotter_with_panels(panels, size, ground, view_up)


def _plotter_with_panels(panels, size, ground: bool, view_up):
    """The plotter, one subplot per panel: the same camera framing the whole
    animation's extent, a gradient background, VTK's light kit (key, fill, back
    and head lights), and with ``ground`` a grid under the lowest point."""
    pv = _pv()
    plotter = pv.Plotter(
        off_screen=True, shape=(1, len(panels)), window_size=[size[0] * len(panels), size[1]], border=False
    )
    plotter.set_background(BACKGROUND, top=BACKGROUND_TOP)
    lo, hi = _bounds(panels)
    center, diag = 0.5 * (lo + hi), float(np.linalg.norm(hi - lo)) or 1.0
    up = np.asarray(view_up, dtype=float)
    axis = int(np.argmax(np.abs(up)))
    actors = []
    for i, panel in enumerate(panels):
        plotter.subplot(0, i)
        actors.append(_PanelActor(pv, plotter, panel, size[1]))
        if ground:
            plane_center = center.copy()
            plane_center[axis] = lo[axis]
            plane = pv.Plane(
                center=plane_center,
                direction=up,
                i_size=2.0 * diag,
                j_size=2.0 * diag,
                i_resolution=16,
                j_resolution=16,
            )
            plotter.add_mesh(
                plane, color=GROUND_COLOR, show_edges=True, edge_color=GRID_COLOR, line_width=1, ambient=0.3
            )
        plotter.camera_position = frame_camera(lo, hi, up, size[0] / size[1], plotter.camera.view_angle)
    if len(panels) > 1:
        plotter.link_views()
    return pv, plotter, actors


def frame_camera(lo, hi, up, aspect: float = 4 / 3, view_angle: float = 30.0):
    """(eye, center, up) looking at the box [lo, hi] from a fixed oblique direction
    (a little from above), as close as lets the box fill FILL of the panel's height
    or width, whichever binds; ``view_angle`` is the vertical field of view in degrees."""
    lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    center = 0.5 * (lo + hi)
    up = np.asarray(up, dtype=float) / np.linalg.norm(up)
    direction = np.array([0.35, 0.25, 1.0])
    direction = direction - 0.6 * up * (direction @ up)
    direction /= np.linalg.norm(direction)
    right = np.cross(up, direction)
    right /= np.linalg.norm(right)
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]) - center
    half_h, half_w = np.abs(corners @ up).max(), np.abs(corners @ right).max()
    depth = np.abs(corners @ direction).max()
    distance = max(half_h, half_w / aspect) / (FILL * np.tan(np.radians(view_angle) / 2)) + depth
    return tuple(center + direction * max(distance, 1e-9)), tuple(center), tuple(up)


def _snapshot(plotter, out=None) -> np.ndarray:
    """Render, grab the (H, W, 3) image, close the plotter; write a PNG when ``out`` is given."""
    try:
        plotter.render()  # screenshot alone returns the cached image
        image = plotter.screenshot(return_img=True)
    finally:
        plotter.close()
    if out is not None:
        _write_png(image, out)
    return image


def _write_png(image: np.ndarray, out) -> None:
    """Write an (H, W, 3) image as PNG under a temporary name, then rename."""
    import imageio.v2 as imageio

    out = Path(out)
    tmp = partial_path(out)
    try:
        imageio.imwrite(str(tmp), image, format="png")
        os.replace(tmp, out)
    finally:
        tmp.unlink(missing_ok=True)


def render_video(
    panels, out, *, fps: float = 30.0, size=(640, 480), ground: bool = False, view_up=(0, 1, 0), progress: bool = True
) -> Path:
    """Render panels (a Panel or a list; all with the same frame count) to an
    MP4 or GIF at ``out``. Returns the path written."""
    import imageio.v2 as imageio

    panels = [panels] if isinstance(panels, Panel) else list(panels)
    out = Path(out)
    if out.suffix.lower() not in (".mp4", ".gif"):
        raise ValueError(f"{out}: videos are written as .mp4 or .gif, found {out.suffix!r}")
    if out.is_dir():
        raise ValueError(f"{out}: is a folder; name the video file to write")
    L = {len(p.frames) for p in panels}
    if len(L) != 1:
        raise ValueError(f"panels have different frame counts: {sorted(L)}")
    L = L.pop()
    if fps <= 0:
        raise ValueError(f"fps must be positive, found {fps}")
    pv, plotter, actors = _setup(panels, size, ground, view_up)
    tmp = partial_path(out)
    kwargs = (
        dict(fps=fps, macro_block_size=1, quality=7)
        if out.suffix.lower() == ".mp4"
        else dict(duration=1000.0 / fps, loop=0)
    )
    bar = progress_bar(L, f"rendering {out.name}", enabled=progress)
    try:
        with imageio.get_writer(str(tmp), **kwargs) as writer:
            for l in range(L):
                check_interrupt()
                for actor in actors:
                    actor.update(pv, l)
                plotter.render()  # screenshot alone returns the cached image
                writer.append_data(plotter.screenshot(return_img=True))
                bar.update(1)
        os.replace(tmp, out)
    finally:
        bar.close()
        plotter.close()
        if tmp.exists():
            tmp.unlink()
    return out


def render_image(
    panels, out=None, *, frame: int = 0, size=(640, 480), ground: bool = False, view_up=(0, 1, 0)
) -> np.ndarray:
    """Render one frame of panels; write a PNG when ``out`` is given. Returns the
    (H, W, 3) uint8 image."""
    panels = [panels] if isinstance(panels, Panel) else list(panels)
    pv, plotter, actors = _setup(panels, size, ground, view_up)
    for actor in actors:
        actor.update(pv, frame)
    return _snapshot(plotter, out)


def render_weights(
    mesh, weights=None, *, handles=None, bones=None, out=None, size=(320, 320), view_up=(0, 1, 0)
) -> np.ndarray:
    """Color the rest mesh by handle bone id (categorical, when ``handles`` is
    given) or by the weights of ``bones`` (one subplot each, with a scalar bar).
    Returns the image; writes a PNG when ``out`` is given."""
    views = []
    if handles is not None:
        views.append(("handles", np.asarray(handles, dtype=float), "tab20", [-1, max(1, int(np.max(handles)))]))
    for b in bones if bones is not None else []:
        views.append((f"bone {b}", np.asarray(weights)[:, b], "viridis", [0, 1]))
    if not views:
        raise ValueError("render_weights: give handles, or weights with a list of bones")
    with deferred_interrupt():  # VTK's imports on first use, as in _setup
        pv = _pv()
        plotter = pv.Plotter(
            off_screen=True, shape=(1, len(views)), window_size=[size[0] * len(views), size[1]], border=False
        )
        plotter.set_background(BACKGROUND, top=BACKGROUND_TOP)
        V, F = mesh.vertices, mesh.faces
        lo, hi = V.min(0), V.max(0)
        for i, (title, values, cmap, clim) in enumerate(views):
            plotter.subplot(0, i)
            poly = pv.PolyData(V, np.hstack([np.full((len(F), 1), 3), F]).ravel())
            poly.point_data["value"] = values
            categorical = title == "handles"
            # the bar's title stays empty (the panel title names it) so it cannot overlap the tick labels
            plotter.add_mesh(
                poly,
                scalars="value",
                cmap=cmap,
                clim=clim,
                categories=categorical,
                show_scalar_bar=not categorical,
                scalar_bar_args=dict(
                    title="",
                    color="white",
                    n_labels=3,
                    vertical=True,
                    position_x=0.84,
                    position_y=0.15,
                    height=0.7,
                    width=0.08,
                    fmt="%.1f",
                )
                if not categorical
                else None,
            )
            plotter.add_text(title, font_size=max(8, size[1] // 26), color="white", shadow=True)
            plotter.camera_position = frame_camera(lo, hi, view_up, size[0] / size[1], plotter.camera.view_angle)
    return _snapshot(plotter, out)
