"""The viewer page: writing it and opening it in headless Chromium (WebGL on the CPU,
SwiftShader), for Soldier with LBS, DQS and per-face over 300 frames of Idle.

    python bench/viewer.py [--frames 300] [--repeats 3] [--out bench/results/NAME]

Rows: the page's size against the float32 frames it bakes (ratio = page bytes / baked
frames' bytes), the time to write it, and the time from opening the file:// URL to
``window.warpskin.ready`` in a fresh page (median of the repeats; the issue's target is
under 5 s), beside the same browser opening a page of three.js alone (ratio = the
viewer's time / that page's). Needs playwright and a Chromium (Debian's /usr/bin/chromium).
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import tempfile
import time
from pathlib import Path

import harness

import warpskin as ws
from warpskin import device as dev
from warpskin.viewer import page_vertex_sources

ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
THREE_ALONE = """<!doctype html><html><body><canvas id="c"></canvas><script>{three}</script><script>
const {{ THREE }} = window.WarpskinThree; const r = new THREE.WebGLRenderer({{ canvas: document.getElementById("c") }});
r.render(new THREE.Scene(), new THREE.PerspectiveCamera()); window.warpskin = {{ ready: Promise.resolve(true) }};
</script></body></html>"""


def open_seconds(browser, path: Path, repeats: int) -> float:
    seconds = []
    for _ in range(repeats):
        page = browser.new_page(viewport={"width": 1280, "height": 720})
        start = time.perf_counter()
        page.goto(path.resolve().as_uri())
        page.evaluate("window.warpskin.ready")
        seconds.append(time.perf_counter() - start)
        page.close()
    return statistics.median(seconds)


def main():
    from importlib import resources

    from playwright.sync_api import sync_playwright

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--out", default=None)
    args = parser.parse_args()
    dev.init()
    args.out = args.out or harness.default_out("viewer")
    print(harness.TABLE_HEADER)
    c = harness.load("gltf/Soldier.glb")
    idle = c.clip("Idle")
    methods = ["lbs", "dqs", "face"]
    with tempfile.TemporaryDirectory() as tmp:
        page = Path(tmp) / "idle.html"
        fps = (args.frames - 1) / idle.duration
        ws.view(c, methods=methods, animation="Idle", fps=fps, out=page)  # warm: weights, Skinner, factorization
        write = harness.host_time(lambda: ws.view(c, methods=methods, animation="Idle", fps=fps, out=page), repeats=3)
        m = page_vertex_sources(c).size
        baked = (len(methods) - 1) * args.frames * m * 12
        size = page.stat().st_size
        harness.record(
            device="cpu",
            case=c.name,
            method="ws.view: write the page",
            vertices=c.mesh.num_vertices,
            bones=c.skeleton.num_bones,
            frames=args.frames,
            ms_per_frame=1e3 * write / args.frames,
            ratio=size / baked,
            note=f"{', '.join(methods)}; page {size / 1e6:.1f} MB; ratio = page / the {len(methods) - 1} baked "
            "methods' "
            f"float32 frames ({baked / 1e6:.1f} MB; base64 is 4/3); {write:.2f} s, median of 3",
        )
        alone = Path(tmp) / "three.html"
        bundle = (
            resources.files("warpskin").joinpath("viewer_assets", "three.bundle.min.js").read_text(encoding="utf-8")
        )
        alone.write_text(THREE_ALONE.format(three=bundle), encoding="utf-8")
        executable = shutil.which("chromium") or shutil.which("chromium-browser")
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=executable, args=ARGS)
            version = browser.version
            open_seconds(browser, page, 1)  # the browser's own first start
            viewer = open_seconds(browser, page, args.repeats)
            blank = open_seconds(browser, alone, args.repeats)
            browser.close()
        harness.record(
            device="cpu",
            case=c.name,
            method="open in headless Chromium until ready",
            vertices=c.mesh.num_vertices,
            frames=args.frames,
            ms_per_frame=1e3 * viewer / args.frames,
            ratio=viewer / blank,
            note=f"{viewer:.2f} s (target < 5 s), median of {args.repeats} fresh pages; ratio = / three.js alone "
            f"({blank:.3f} s); Chromium {version}, SwiftShader WebGL",
        )
    harness.write(args, ["cpu"])


if __name__ == "__main__":
    main()
