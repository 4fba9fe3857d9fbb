"""The warpskin command as a subprocess, on good and on bad input."""

import subprocess
import sys

import numpy as np
import pytest
from conftest import shared_folder


def run(*args, timeout=300):
    return subprocess.run(
        [sys.executable, "-m", "warpskin.cli", *args], capture_output=True, text=True, timeout=timeout
    )


@pytest.fixture(scope="module")
def demo_folder(tmp_path_factory):
    from warpskin import demo_character, save_character

    c = demo_character(segments=12, rings=16, frames=5)
    return save_character(c, tmp_path_factory.mktemp("arm") / "arm")


@pytest.fixture(scope="module")
def context_folder(tmp_path_factory):
    """The arm with three example poses (rest, and DQS shapes halfway and at the peak)."""
    from warpskin import demo_character, save_character

    c = demo_character(segments=12, rings=16, frames=9, examples=True)
    return save_character(c, tmp_path_factory.mktemp("ctx") / "arm")


@pytest.fixture(scope="module")
def multi_piece_folder(tmp_path_factory):
    """The arm plus a detached sphere without any handle vertex."""
    from test_weights import multi_piece_character

    from warpskin import Character, save_character
    from warpskin.demo import demo_animation

    mesh, skeleton, handles, _ = multi_piece_character()
    c = Character(mesh, skeleton, handles, demo_animation(4))
    return save_character(c, tmp_path_factory.mktemp("pieces") / "pieces")


def test_info(demo_folder):
    r = run("info", str(demo_folder))
    assert r.returncode == 0, r.stderr
    assert "vertices       194" in r.stdout and "bones          3" in r.stdout and "frames         5" in r.stdout


def test_weights_command(demo_folder, tmp_path):
    from warpskin import harmonic_weights, load_character, load_weights

    r = run("weights", str(demo_folder), "--out", str(tmp_path / "w.npz"))
    assert r.returncode == 0, r.stderr
    c = load_character(demo_folder)
    np.testing.assert_allclose(
        load_weights(tmp_path / "w.npz"), harmonic_weights(c.mesh, c.handles, num_bones=3), atol=1e-12
    )
    r = run("weights", str(demo_folder), "--laplacian", "intrinsic", "--out", str(tmp_path / "wi.npz"))
    assert r.returncode == 0, r.stderr
    np.testing.assert_allclose(
        load_weights(tmp_path / "wi.npz"),
        harmonic_weights(c.mesh, c.handles, num_bones=3, laplacian="intrinsic"),
        atol=1e-12,
    )


def test_weights_command_auto(demo_folder, tmp_path):
    """--auto writes warpskin.auto_weights' weights; with --select it is refused in one line."""
    from warpskin import auto_weights, load_character, load_weights

    r = run("weights", str(demo_folder), "--auto", "--out", str(tmp_path / "wa.npz"))
    assert r.returncode == 0, r.stderr
    c = load_character(demo_folder)
    W = load_weights(tmp_path / "wa.npz")
    np.testing.assert_allclose(W, auto_weights(c.mesh, c.skeleton), atol=1e-12)
    assert W.min() >= -1e-9 and W.max() <= 1 + 1e-9
    r = run("weights", str(demo_folder), "--auto", "--select", "--out", str(tmp_path / "wb.npz"))
    assert r.returncode != 0 and "not both" in r.stderr and not (tmp_path / "wb.npz").exists()


def test_weights_command_auto_names_merged_bones(tmp_path):
    """On context-aware, --auto says which co-headed bones weigh nothing, and they do."""
    from warpskin import load_weights

    r = run("weights", str(shared_folder("context-aware")), "--auto", "--no-progress", "--out", str(tmp_path / "w.npz"))
    assert r.returncode == 0, r.stderr
    assert "bones 1, 2 share bone 0's head" in r.stdout and "bones 12, 13 share bone 11's head" in r.stdout
    W = load_weights(tmp_path / "w.npz")
    assert np.all(W[:, [1, 2, 12, 13]] == 0) and W[:, 0].max() > 0.99


def test_render_compare(demo_folder, tmp_path):
    from test_render import _read_video

    out = tmp_path / "arm.mp4"
    r = run(
        "render",
        str(demo_folder),
        "--method",
        "dqs",
        "--compare",
        "lbs",
        "face",
        "--duration",
        "1",
        "--fps",
        "6",
        "--size",
        "96x64",
        "--no-progress",
        "--out",
        str(out),
    )
    assert r.returncode == 0, r.stderr
    frames = _read_video(out)
    assert len(frames) == 7 and frames[0].shape[:2] == (64, 3 * 96)


def test_render_context_against_lbs(context_folder, tmp_path):
    from test_render import _read_video

    out = tmp_path / "ctx.mp4"
    r = run(
        "render",
        str(context_folder),
        "--method",
        "context",
        "--compare",
        "lbs",
        "context-face",
        "--duration",
        "1",
        "--fps",
        "4",
        "--size",
        "96x64",
        "--no-progress",
        "--out",
        str(out),
    )
    assert r.returncode == 0, r.stderr
    assert "context (per vertex) | LBS | context (per face)" in r.stdout
    frames = _read_video(out)
    assert len(frames) == 5 and frames[0].shape[:2] == (64, 3 * 96)
    r = run("info", str(context_folder))
    assert "examples       3" in r.stdout


def test_multi_piece_render(multi_piece_folder, tmp_path):
    out = tmp_path / "pieces.gif"
    r = run(
        "render",
        str(multi_piece_folder),
        "--method",
        "face",
        "--fps",
        "2",
        "--duration",
        "1",
        "--size",
        "64x64",
        "--no-progress",
        "--out",
        str(out),
    )
    assert r.returncode == 0, r.stderr
    warn_lines = [l for l in r.stderr.splitlines() if "no handle vertex" in l]
    assert len(warn_lines) == 1 and warn_lines[0].startswith("warpskin: warning:") and "-> bone 2" in warn_lines[0]
    assert out.is_file()
    r = run("weights", str(multi_piece_folder), "--out", str(tmp_path / "w.dmat"))
    assert r.returncode == 0 and "attached rigidly" in r.stderr


@pytest.mark.parametrize(
    "args, message",
    [
        (["info", "/no/such/folder"], "no such directory"),
        (["render", "/no/such/folder", "--out", "x.mp4"], "no such directory"),
        (["render", "{demo}", "--out", "x.avi", "--no-progress"], ".mp4 or .gif"),
        (["render", "{demo}", "--weights", "{demo}/rest.obj", "--out", "x.mp4"], "suffix"),
        (["render", "{demo}", "--method", "context", "--out", "x.mp4", "--no-progress"], "needs example poses"),
    ],
)
def test_bad_input_is_one_line(demo_folder, tmp_path, args, message):
    args = [a.replace("{demo}", str(demo_folder)) for a in args]
    r = subprocess.run(
        [sys.executable, "-m", "warpskin.cli", *args], capture_output=True, text=True, cwd=tmp_path, timeout=300
    )
    assert r.returncode == 2
    errors = [l for l in r.stderr.splitlines() if l.startswith("warpskin: error:")]
    assert len(errors) == 1 and message in errors[0]
    assert "Traceback" not in r.stderr


def test_malformed_file_named(demo_folder, tmp_path):
    import shutil

    bad = tmp_path / "bad"
    shutil.copytree(demo_folder, bad)
    (bad / "rest.skel").write_text("b 0 0 0 1 0 0\np 0 4\n")
    r = run("info", str(bad))
    assert r.returncode == 2 and "rest.skel:2: child bone 4 does not exist" in r.stderr


def test_hand_render_fps():
    folder = shared_folder("hand")
    r = run(
        "render",
        str(folder),
        "--method",
        "lbs",
        "--fps",
        "10",
        "--size",
        "160x120",
        "--no-progress",
        "--out",
        "/tmp/warpskin-test-hand.gif",
    )
    assert r.returncode == 0, r.stderr
    assert "21 frames" in r.stdout


def test_help_lists_every_command():
    r = run("--help")
    for command in ("demo", "info", "weights", "render", "export", "fit", "bench"):
        assert command in r.stdout
    r = run("render", "--help")
    for option in ("--method", "--compare", "--duration", "--fps", "--out", "--device", "--size"):
        assert option in r.stdout


def gltf_file(name):
    from conftest import SHARED_DATA

    path = SHARED_DATA / "gltf" / name
    if not path.is_file():
        pytest.skip(f"{path} is absent")
    return path


def test_info_and_render_gltf(tmp_path):
    soldier = gltf_file("Soldier.glb")
    r = run("info", str(soldier))
    assert r.returncode == 0, r.stderr
    assert "vertices       7434" in r.stdout and "joints         49" in r.stdout
    assert "Idle (1.96 s), Run (0.667 s), TPose (0 s), Walk (1 s)" in r.stdout
    assert "vanguard_visor (1 primitive, 109 vertices)" in r.stdout
    out = tmp_path / "run.gif"
    r = run(
        "render",
        str(gltf_file("SimpleSkin.gltf")),
        "--animation",
        "0",
        "--method",
        "dqs",
        "--compare",
        "lbs",
        "face",
        "--out",
        str(out),
        "--duration",
        "0.5",
        "--fps",
        "8",
        "--size",
        "64x48",
        "--no-progress",
    )
    assert r.returncode == 0, r.stderr
    assert out.is_file() and "5 frames, DQS | LBS | per-face" in r.stdout
    r = run("render", str(soldier), "--animation", "Dance", "--out", str(tmp_path / "x.gif"))
    assert r.returncode == 2 and "no animation 'Dance'" in r.stderr and r.stderr.count("\n") == 1
    r = run("weights", str(soldier), "--out", str(tmp_path / "w.npz"))
    assert r.returncode == 2 and "--select" in r.stderr


def test_export_command(demo_folder, context_folder, tmp_path):
    from warpskin import load_character

    r = run("export", str(demo_folder), "--out", str(tmp_path / "arm.glb"))
    assert r.returncode == 0, r.stderr
    back = load_character(tmp_path / "arm.glb")
    assert back.skeleton.num_bones == 3 and "pose" in back.animations
    r = run("export", str(demo_folder), "--out", str(tmp_path / "arm.fbx"))
    assert r.returncode == 2 and "must end in" in r.stderr and r.stderr.count("\n") == 1
    r = run("export", str(demo_folder), "--out", str(tmp_path / "no" / "arm.glb"))
    assert r.returncode == 2 and "does not exist" in r.stderr
    pytest.importorskip("pxr")
    for method in ("dqs", "context-face"):
        r = run(
            "export", str(context_folder), "--method", method, "--out", str(tmp_path / f"{method}.usdc"), "--fps", "10"
        )
        assert r.returncode == 0, r.stderr
        assert (tmp_path / f"{method}.usdc").is_file() and "frames of" in r.stdout
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_quiet_without_a_gpu_and_one_line_for_a_missing_one(demo_folder, tmp_path):
    import warp as wp

    if wp.is_cuda_available():
        pytest.skip("this machine has a GPU")
    r = run("info", str(demo_folder))
    assert r.returncode == 0 and r.stderr == "", r.stderr
    r = run("render", str(demo_folder), "--out", str(tmp_path / "x.gif"), "--device", "cuda:0")
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "no usable CUDA driver" in r.stderr, r.stderr
    import warpskin as ws

    with pytest.raises(ValueError, match="no usable CUDA driver"):
        ws.animate(ws.demo_character(), device="cuda")


def test_outputs_checked_before_any_work(demo_folder, tmp_path):
    for args, words in (
        (["--out", str(tmp_path / "missing" / "x.mp4")], "does not exist"),
        (["--out", str(tmp_path / "x.avi")], "must end in .mp4 or .gif"),
        (["--out", str(tmp_path / "x.mp4"), "--duration", "1e9"], "would need"),
    ):
        r = run("render", str(demo_folder), *args, timeout=60)
        assert r.returncode == 2 and words in r.stderr and r.stderr.count("\n") == 1, r.stderr
    r = run("weights", str(demo_folder), "--out", str(tmp_path / "w.txt"))
    assert r.returncode == 2 and "must end in .npz or .dmat" in r.stderr
    assert list(tmp_path.iterdir()) == []


def test_weights_png(demo_folder, tmp_path):
    r = run("weights", str(demo_folder), "--out", str(tmp_path / "w.npz"), "--png", str(tmp_path / "w.png"))
    assert r.returncode == 0, r.stderr
    import imageio.v2 as imageio

    img = imageio.imread(tmp_path / "w.png")
    assert img.shape[0] == 360 and img.shape[1] == 4 * 360


@pytest.mark.parametrize("delay", [2.0, 4.0, 6.0])
def test_ctrl_c_exits_130_and_leaves_no_file(demo_folder, tmp_path, delay):
    """Interrupted while loading, solving, skinning or rendering: exit 130, one line, no file."""
    import signal
    import time

    p = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "warpskin.cli",
            "render",
            str(demo_folder),
            "--method",
            "face",
            "--compare",
            "dqs",
            "--out",
            str(tmp_path / "x.mp4"),
            "--duration",
            "30",
            "--no-progress",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    time.sleep(delay)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=120)
    assert p.returncode == 130, (p.returncode, err)
    assert err.strip().splitlines()[-1] == "warpskin: interrupted"
    assert list(tmp_path.iterdir()) == []


def test_fit_command_recovers_a_pose(demo_folder, tmp_path):
    """Targets made by LBS of the folder's own frames: `warpskin fit` writes rotations and
    root positions whose LBS shapes match the targets, in the pose.dmat / rootpos.dmat
    layouts that the folder reader takes back."""
    import warpskin as ws
    from warpskin.playback import default_weights

    c = ws.load_character(demo_folder)
    sk = ws.Skinner(c.mesh, default_weights(c), skeleton=c.skeleton, device="cpu")
    frames = [2, 4]
    R, t = ws.forward_kinematics(c.skeleton, c.animation.rotations[frames], c.animation.root_positions[frames])
    targets = sk.lbs(R, t)
    paths = []
    for j, shape in enumerate(targets):
        paths.append(tmp_path / f"target{j}.obj")
        ws.io.write_obj(paths[-1], shape, c.mesh.faces)
    out = tmp_path / "fitted.dmat"
    r = run("fit", str(demo_folder), *map(str, paths), "--out", str(out), "--no-progress")
    assert r.returncode == 0, r.stderr
    assert "after" in r.stdout and "fitted-rootpos.dmat" in r.stdout
    q = ws.io.read_dmat(out).reshape(2, c.skeleton.num_bones, 4)
    root = ws.io.read_dmat(tmp_path / "fitted-rootpos.dmat")
    fitted = sk.lbs(*ws.forward_kinematics(c.skeleton, q, root, root_motion="root_head"))
    assert np.abs(fitted - targets).max() <= 1e-4 * c.skeleton.size

    r = run("fit", str(demo_folder), str(paths[0]), "--out", str(tmp_path / "x.txt"))
    assert r.returncode == 2 and "must end in .dmat" in r.stderr
    ws.io.write_obj(tmp_path / "small.obj", c.mesh.vertices[:10], np.array([[0, 1, 2]]))
    r = run("fit", str(demo_folder), str(tmp_path / "small.obj"), "--out", str(out))
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "10 vertices" in r.stderr


def test_ctrl_c_inside_deferred_interrupt_waits_for_the_block_end():
    """The command line's SIGINT handler: inside deferred_interrupt (VTK's imports) a
    Ctrl-C only sets the flag, and the block raises KeyboardInterrupt when it ends."""
    import os
    import signal

    from warpskin import cli, progress

    previous = signal.signal(signal.SIGINT, cli._on_sigint)
    reached_end = False
    try:
        with pytest.raises(KeyboardInterrupt):
            with progress.deferred_interrupt():
                os.kill(os.getpid(), signal.SIGINT)
                for _ in range(1000):  # the handler runs between bytecodes of this loop
                    pass
                assert progress.interrupted.is_set()
                reached_end = True
        assert reached_end
        assert progress.interrupt_now()
    finally:
        signal.signal(signal.SIGINT, previous)
        progress.interrupted.clear()


def test_every_benchmark_starts_from_the_command(capsys):
    """`warpskin bench NAME` finds each benchmark and its harness (installed or in a checkout)."""
    from warpskin import cli, cli_commands

    for name in cli_commands.BENCHMARKS:
        with pytest.raises(SystemExit) as done:
            cli.main(["bench", name, "--", "--help"])
        assert done.value.code == 0, name
        assert "usage:" in capsys.readouterr().out, name
