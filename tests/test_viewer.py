"""The viewer page in a real browser: three.js (the bundled build) skins the exported rig
and plays the baked files; what it shows must equal warpskin's own frames.

Chromium runs headless with WebGL on the CPU (SwiftShader). The browser is Debian's
chromium (/usr/bin/chromium, which .ci/run installs when it can) or playwright's own;
without either the browser tests skip with one line.
"""

import os
import re
import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest
from conftest import load_shared, random_quaternions, shared_folder

import warpskin as ws
from warpskin.viewer import page_vertex_sources

TOLERANCE = 1e-5  # of the size (the rest mesh's bounding-box diagonal)
BROWSER_ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
GLTF_CHARACTERS = ["gltf/Fox.glb", "gltf/Soldier.glb", "gltf/SimpleSkin.gltf"]
COURSE_CHARACTERS = ["hand", "cylinder", "sphere", "context-aware"]


@pytest.fixture(scope="module")
def browser():
    playwright_api = pytest.importorskip(
        "playwright.sync_api", reason="playwright is not installed (pip install '.[test]')"
    )
    manager = playwright_api.sync_playwright().start()
    executable = shutil.which("chromium") or shutil.which("chromium-browser")
    try:
        launched = manager.chromium.launch(executable_path=executable, args=BROWSER_ARGS)
    except Exception as error:  # no Debian chromium and no playwright browser
        manager.stop()
        pytest.skip(f"no headless Chromium could start ({str(error).splitlines()[0]}); apt-get install chromium")
    yield launched
    launched.close()
    manager.stop()


class Page:
    """A viewer page opened in the browser, with what the tests ask of window.warpskin."""

    def __init__(self, browser, path):
        self.page = browser.new_page(viewport={"width": 960, "height": 540})
        self.errors = []
        self.requests = []
        self.page.on("pageerror", lambda error: self.errors.append(str(error)))
        self.page.on("request", lambda request: self.requests.append(request.url))
        self.page.goto(path.resolve().as_uri())
        self.page.evaluate("window.warpskin.ready")
        assert not self.errors, self.errors

    def positions(self, method, time):
        self.page.evaluate(f"window.warpskin.setTime({float(time)!r})")
        return np.asarray(self.page.evaluate(f"window.warpskin.positions({method!r})"), dtype=np.float64).reshape(-1, 3)

    def close(self):
        self.page.close()


def size_of(character):
    return float(np.linalg.norm(np.ptp(character.mesh.vertices, axis=0)))


def assert_page_shows(browser, tmp_path, character, methods, animation, times, reference, fps=30.0):
    """Open a page of ``methods``; at each of ``times`` the page's positions of every method
    equal ``reference(method, times)`` (L, n, 3) mapped to the page's vertices."""
    path = ws.view(character, methods=methods, animation=animation, fps=fps, out=tmp_path / "page.html")
    page = Page(browser, path)
    try:
        source = page_vertex_sources(character)
        size = size_of(character)
        for method in methods:
            expected = reference(method, np.asarray(times))
            for l, t in enumerate(times):
                shown = page.positions(method, t)
                assert shown.shape == (source.size, 3)
                error = np.abs(shown - expected[l][source]).max() / size
                assert error <= TOLERANCE, f"{character.name} {method} at t={t}: {error:.3g} of the size"
        assert all(re.match(r"(file|data|blob):", url) for url in page.requests), page.requests
    finally:
        page.close()


def lbs_reference(character):
    return lambda method, times: ws.animate(character, method="lbs", animation=None, times=times, max_influences=4)


def five_times(clip_times):
    """Five times over a clip: its ends and three between keys (where both sides interpolate)."""
    t0, t1 = float(clip_times[0]), float(clip_times[-1])
    return np.linspace(t0, t1, 5) + np.array([0.0, 0.013, 0.029, 0.041, 0.0]) * (t1 - t0)


@pytest.mark.parametrize("name", GLTF_CHARACTERS)
def test_threejs_skins_each_animation_of_a_gltf_rig_as_warpskin_lbs(browser, tmp_path, name):
    character = load_shared(name)
    for index, (animation, clip) in enumerate(character.animations.items()):
        times = five_times(ws.frame_times(clip))

        def reference(method, t, animation=animation):
            return ws.animate(character, method="lbs", animation=animation, times=t, max_influences=4)

        assert_page_shows(browser, tmp_path, character, ["lbs"], animation, times, reference)


@pytest.mark.parametrize("name", COURSE_CHARACTERS)
def test_threejs_skins_a_course_character_exported_as_a_rig(browser, tmp_path, name):
    character = load_shared(name)
    times = five_times(ws.frame_times(character.animation))
    assert_page_shows(browser, tmp_path, character, ["lbs"], None, times, lbs_reference(character))


def baked_times(character, animation, fps):
    frames = ws.frame_times(character.clip(animation), fps=fps)
    return frames[np.unique(np.linspace(0, frames.size - 1, 5).round().astype(int))]


@pytest.mark.parametrize("name", GLTF_CHARACTERS + COURSE_CHARACTERS)
def test_baked_dqs_and_face_frames_play_in_threejs_as_warpskin_made_them(browser, tmp_path, name):
    character = load_shared(name)
    clip = character.clip(None)
    fps = min(30.0, 40.0 / max(float(clip.duration), 1e-9))  # at most about 40 frames in the page
    methods = ["dqs", "face"]
    if character.examples:
        methods += ["context", "context-face"]

    def reference(method, times):
        from warpskin.jobs import method_frames
        from warpskin.playback import default_weights

        chunks = method_frames(character, method, clip, times, default_weights(character), 4)
        return np.concatenate(list(chunks))

    assert_page_shows(
        browser, tmp_path, character, methods, None, baked_times(character, None, fps), reference, fps=fps
    )


def test_a_random_animation_of_the_built_in_arm_in_every_method(browser, tmp_path, rng):
    character = ws.demo_character(frames=5)
    K = character.skeleton.num_bones
    character.animation = ws.Animation(
        random_quaternions(rng, (6, K)), rng.normal(scale=0.3, size=(6, 3)), duration=1.0
    )
    character.animations = {"random": character.animation}

    def reference(method, times):
        return ws.animate(character, method=method, times=times, max_influences=4)

    # between the baked frames the page holds the frame before (a STEP channel); the rig interpolates
    frames = ws.frame_times(character.animation, fps=20.0)
    assert_page_shows(
        browser, tmp_path, character, ["lbs", "dqs", "face"], "random", frames[[0, 3, 7, 20]], reference, fps=20.0
    )
    path = ws.view(character, methods=["dqs", "lbs"], fps=20.0, out=tmp_path / "between.html")
    page = Page(browser, path)
    try:
        held = ws.animate(character, method="dqs", times=frames[[4]], max_influences=4)[0]
        shown = page.positions("dqs", 0.5 * (frames[4] + frames[5]))
        assert np.abs(shown - held[page_vertex_sources(character)]).max() / size_of(character) <= TOLERANCE
        between = 0.37 * frames[4] + 0.63 * frames[5]
        rig = ws.animate(character, method="lbs", times=[between], max_influences=4)[0]
        assert (
            np.abs(page.positions("lbs", between) - rig[page_vertex_sources(character)]).max() / size_of(character)
            <= TOLERANCE
        )
    finally:
        page.close()


def test_page_controls_and_difference_colours(browser, tmp_path):
    """The difference legend is the largest distance to the chosen method, as NumPy finds it;
    unknown methods are refused; side by side and the skeleton draw without errors."""
    character = load_shared("gltf/Soldier.glb")
    path = ws.view(character, methods=["lbs", "dqs"], animation="Run", out=tmp_path / "run.html")
    page = Page(browser, path)
    try:
        times = ws.frame_times(character.clip("Run"))
        page.page.evaluate(f"window.warpskin.setTime({float(times[9])!r})")
        page.page.evaluate("window.warpskin.setColour('difference lbs')")
        legend = page.page.locator("#legend").inner_text()
        shown = float(re.search(r"red: ([0-9.e+-]+) of the size", legend).group(1))
        frames = {
            m: ws.animate(character, method=m, animation="Run", times=times[[9]], max_influences=4)[0]
            for m in ("lbs", "dqs")
        }
        largest = np.linalg.norm(frames["dqs"] - frames["lbs"], axis=1).max() / size_of(character)
        assert shown == pytest.approx(largest, rel=1e-2)
        with pytest.raises(Exception, match="no method face"):
            page.page.evaluate("window.warpskin.setMethod('face')")
        page.page.evaluate(
            "window.warpskin.setMethod('dqs'); window.warpskin.setSideBySide(true); "
            "window.warpskin.setSkeleton(true); window.warpskin.setColour('weights')"
        )
        page.page.wait_for_timeout(200)
        image = page.page.screenshot()
        assert len(image) > 10_000 and not page.errors
    finally:
        page.close()


def test_soldier_with_three_methods_of_300_frames_opens_and_draws(browser, tmp_path):
    """The README's screenshot comes from this page (WARPSKIN_VIEWER_SCREENSHOT=docs/viewer.png
    writes it; bench/viewer.py times its opening)."""
    import imageio.v3 as iio

    character = load_shared("gltf/Soldier.glb")
    idle = character.clip("Idle")
    path = ws.view(
        character, methods=["lbs", "dqs", "face"], animation="Idle", fps=299 / idle.duration, out=tmp_path / "idle.html"
    )
    page = Page(browser, path)
    try:
        assert page.page.evaluate("window.warpskin.config.times.length") == 300
        page.page.evaluate(
            "window.warpskin.setSideBySide(true); window.warpskin.setSkeleton(true); "
            "window.warpskin.setColour('difference lbs'); window.warpskin.setTime(1.2)"
        )
        page.page.set_viewport_size({"width": 1280, "height": 640})
        page.page.wait_for_timeout(300)
        png = page.page.screenshot()
        if os.environ.get("WARPSKIN_VIEWER_SCREENSHOT"):  # docs/viewer.png is made so
            Path(os.environ["WARPSKIN_VIEWER_SCREENSHOT"]).write_bytes(png)
        image = iio.imread(png, extension=".png")
        # the three characters are drawn: many pixels differ from the background
        background = np.array([0x20, 0x24, 0x2B])
        drawn = np.abs(image[..., :3].astype(int) - background).sum(axis=-1) > 30
        assert drawn.mean() > 0.05, drawn.mean()
    finally:
        page.close()


def test_view_refuses_bad_requests_in_one_line(tmp_path):
    character = ws.demo_character(frames=3)
    for methods, message in ([["lbs", "lbs"], "distinct"], [["wave"], "distinct"], [[], "distinct"]):
        with pytest.raises(ValueError, match=message):
            ws.view(character, methods=methods, out=tmp_path / "x.html")
    with pytest.raises(ValueError, match="ends in .html"):
        ws.view(character, out=tmp_path / "x.glb")
    with pytest.raises(ValueError, match="does not exist"):
        ws.view(character, out=tmp_path / "missing" / "x.html")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with pytest.raises(Exception, match="example poses"):
            ws.view(character, methods=["context"], out=tmp_path / "x.html")
    assert list(tmp_path.iterdir()) == []


def test_command_line_writes_a_page(tmp_path, browser):
    from warpskin.cli import main

    out = tmp_path / "walk.html"
    assert (
        main(
            [
                "view",
                str(shared_folder("gltf/Soldier.glb")),
                "--animation",
                "Walk",
                "--methods",
                "lbs",
                "dqs",
                "--fps",
                "10",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    page = Page(browser, out)
    try:
        assert page.page.evaluate("window.warpskin.methods") == ["lbs", "dqs"]
        assert page.page.evaluate("window.warpskin.config.animation") == "Walk"
    finally:
        page.close()
