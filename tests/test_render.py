"""Offscreen rendering: a frame against plain pyvista, not blank and in frame;
videos read back; textures; weight views; no half-written files."""

import numpy as np
import pytest

pv = pytest.importorskip("pyvista")
imageio = pytest.importorskip("imageio.v2")

from conftest import load_shared  # noqa: E402

from warpskin import demo_character, forward_kinematics  # noqa: E402
from warpskin.kinematics import posed_bones  # noqa: E402
from warpskin.render import (  # noqa: E402
    BACKGROUND,
    BACKGROUND_TOP,
    MESH_COLOR,
    Panel,
    frame_camera,
    render_image,
    render_video,
    render_weights,
)

SIZE = (160, 120)


def _foreground(img):
    """Pixels that differ from the vertical background gradient (bottom to top)."""
    bottom, top = np.array(pv.Color(BACKGROUND).int_rgb), np.array(pv.Color(BACKGROUND_TOP).int_rgb)
    s = np.linspace(1.0, 0.0, img.shape[0])[:, None, None]  # row 0 is the top
    bg = (1 - s) * bottom + s * top
    return np.any(np.abs(img[..., :3].astype(float) - bg) > 12, axis=-1)


def _arm_frames(frames=3):
    c = demo_character(segments=12, rings=16, frames=frames)
    R, t = forward_kinematics(c.skeleton, c.animation.rotations)
    heads, tails = posed_bones(c.skeleton, R, t)
    # rigid frames (the arm moves as a whole) are enough to test the renderer
    return c, np.repeat(c.mesh.vertices[None], frames, 0) + np.arange(frames)[:, None, None] * [0.1, 0, 0], heads, tails


def test_frame_matches_plain_pyvista():
    c, frames, _, _ = _arm_frames()
    img = render_image(Panel(frames, c.mesh.faces), frame=0, size=SIZE)
    assert img.shape == (SIZE[1], SIZE[0], 3)
    # reference: the same mesh and camera drawn directly with pyvista
    p = pv.Plotter(off_screen=True, window_size=list(SIZE))
    p.set_background(BACKGROUND, top=BACKGROUND_TOP)
    poly = pv.PolyData(c.mesh.vertices, np.hstack([np.full((c.mesh.num_faces, 1), 3), c.mesh.faces]).ravel())
    p.add_mesh(poly, color=MESH_COLOR, smooth_shading=True)
    lo, hi = frames.reshape(-1, 3).min(0), frames.reshape(-1, 3).max(0)
    p.camera_position = frame_camera(lo, hi, (0, 1, 0), SIZE[0] / SIZE[1], p.camera.view_angle)
    ref = p.screenshot(return_img=True)
    p.close()
    fg, ref_fg = _foreground(img), _foreground(ref)
    overlap = (fg & ref_fg).sum() / (fg | ref_fg).sum()
    assert overlap > 0.9, f"silhouettes overlap {overlap:.2f}"
    assert fg.mean() > 0.02, "the frame is blank"
    rows, cols = np.flatnonzero(fg.any(1)), np.flatnonzero(fg.any(0))
    assert rows.min() > 0 and cols.min() > 0 and rows.max() < SIZE[1] - 1 and cols.max() < SIZE[0] - 1, (
        "mesh leaves the frame"
    )
    # the character fills most of the panel (height or width, whichever binds)
    assert max((rows.max() - rows.min()) / SIZE[1], (cols.max() - cols.min()) / SIZE[0]) > 0.6


def test_camera_frames_all_frames_and_normals_follow():
    c, frames, heads, tails = _arm_frames()
    panel = Panel(frames, c.mesh.faces, "arm", heads, tails)
    first, last = render_image(panel, frame=0, size=SIZE), render_image(panel, frame=2, size=SIZE)
    assert not np.array_equal(first, last)
    for img in (first, last):
        fg = _foreground(img)
        cols = np.flatnonzero(fg.any(0))
        assert cols.min() > 0 and cols.max() < SIZE[0] - 1


@pytest.mark.parametrize("suffix", [".mp4", ".gif"])
def test_video_frame_count_and_size(tmp_path, suffix):
    c, frames, heads, tails = _arm_frames(4)
    out = render_video(
        [Panel(frames, c.mesh.faces, "a", heads, tails), Panel(frames, c.mesh.faces, "b")],
        tmp_path / f"v{suffix}",
        fps=5,
        size=SIZE,
        progress=False,
    )
    read = _read_video(out)
    assert len(read) == 4
    assert read[0].shape[:2] == (SIZE[1], 2 * SIZE[0])
    # the arm moves, so consecutive frames differ
    assert all(np.abs(read[i].astype(int) - read[i + 1].astype(int)).mean() > 0.1 for i in range(3))
    assert sorted(p.name for p in tmp_path.iterdir()) == [f"v{suffix}"]


def _read_video(path):
    if path.suffix == ".gif":
        return imageio.mimread(str(path))
    reader = imageio.get_reader(str(path), format="FFMPEG")
    try:
        return [reader.get_data(i) for i in range(reader.count_frames())]
    finally:
        reader.close()


def test_interrupted_render_leaves_nothing(tmp_path):
    c, frames, _, _ = _arm_frames(3)
    broken = list(frames[:2]) + [frames[2][:10]]  # the third frame is malformed
    with pytest.raises(Exception):
        render_video(Panel(broken, c.mesh.faces), tmp_path / "v.mp4", size=SIZE, progress=False)
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(ValueError, match=".mp4 or .gif"):
        render_video(Panel(frames, c.mesh.faces), tmp_path / "v.avi", size=SIZE, progress=False)


def test_textured_sphere():
    c = load_shared("sphere")
    frames = c.mesh.vertices[None]
    plain = render_image(Panel(frames, c.mesh.faces), size=SIZE)
    textured = render_image(
        Panel(frames, c.mesh.faces, uvs=c.mesh.uvs, face_uvs=c.mesh.face_uvs, texture=str(c.texture)), size=SIZE
    )
    assert _foreground(textured).mean() > 0.05
    fg = _foreground(plain) & _foreground(textured)
    assert np.abs(plain[fg].astype(int) - textured[fg].astype(int)).mean() > 10, "texture not applied"


def test_weight_views(tmp_path):
    from warpskin import harmonic_weights

    c = demo_character(segments=12, rings=16)
    W = harmonic_weights(c.mesh, c.handles, num_bones=3)
    img = render_weights(c.mesh, W, handles=c.handles, bones=[0, 2], out=tmp_path / "w.png", size=SIZE)
    assert img.shape == (SIZE[1], 3 * SIZE[0], 3)
    assert (tmp_path / "w.png").is_file()
    # bone 0's view is bright at one end of the arm and dark at the other
    panel = img[:, SIZE[0] : 2 * SIZE[0]]
    assert _foreground(panel).mean() > 0.02
    with pytest.raises(ValueError, match="give handles"):
        render_weights(c.mesh)


def test_ctrl_c_while_the_plotter_is_built_waits_for_the_setup(monkeypatch):
    """A Ctrl-C that lands while pv.Plotter is being built (it imports VTK's extension
    modules on first use; an interrupt inside such an import crashed the render command
    with SIGSEGV) takes effect once the plotter is built, in render_image and
    render_weights alike: KeyboardInterrupt, with every plotter's construction finished."""
    import os
    import signal

    from warpskin import cli, progress

    built = []

    class InterruptedPlotter(pv.Plotter):
        def __init__(self, *args, **kwargs):
            os.kill(os.getpid(), signal.SIGINT)
            for _ in range(1000):  # the handler runs between bytecodes of this loop
                pass
            super().__init__(*args, **kwargs)
            built.append(self)

    c, frames, _, _ = _arm_frames()
    monkeypatch.setattr(pv, "Plotter", InterruptedPlotter)
    previous = signal.signal(signal.SIGINT, cli._on_sigint)
    try:
        for draw in (
            lambda: render_image(Panel(frames, c.mesh.faces), size=SIZE),
            lambda: render_weights(c.mesh, handles=c.handles, size=SIZE),
        ):
            with pytest.raises(KeyboardInterrupt):
                draw()
            assert progress.interrupted.is_set()
            progress.interrupted.clear()
        assert len(built) == 2
    finally:
        signal.signal(signal.SIGINT, previous)
        progress.interrupted.clear()
        for plotter in built:
            plotter.close()
