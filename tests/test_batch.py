"""Batches (warpskin.batches): every output equal to ws.animate of the same job, bad
jobs failing alone with their reasons, reruns writing nothing, dead workers replaced,
Ctrl-C leaving no partial file; on this process, on worker processes and on a local Ray
cluster with logical GPUs."""

import json
import os
import signal
import subprocess
import sys
import time
import warnings

import numpy as np
import pytest
from conftest import SHARED_DATA, load_shared

import warpskin as ws
from warpskin.batches import close_pools
from warpskin.job_spec import Job, JobError

GLTF = ["gltf/Soldier.glb", "gltf/Fox.glb", "gltf/SimpleSkin.gltf"]
COURSE = ["hand", "cylinder", "sphere"]
BVH = ["bvh/bvh_example.bvh", "bvh/bvh_test2.bvh"]


def need_shared():
    if not (SHARED_DATA / "gltf" / "Soldier.glb").is_file():
        pytest.skip(f"{SHARED_DATA} is absent (the shared characters are not in this checkout)")


def combinations():
    """(character, motion) pairs over the shared files: every animation of each, and the
    BVH clips retargeted onto Soldier."""
    pairs = []
    for name in GLTF + COURSE:
        c = load_shared(name)
        pairs += [(name, a) for a in c.animations]
    pairs += [("gltf/Soldier.glb", b) for b in BVH]
    return pairs


def job_specs(folder, count, formats=(".npz", ".usda")):
    """``count`` short jobs: (character, motion) x lbs / dqs / face x the formats, then
    again at other frame rates."""
    specs = []
    fps_options = [30.0, 12.0, 20.0, 8.0]
    for fps in fps_options:
        for suffix in formats:
            for name, motion in combinations():
                for method in ("lbs", "dqs", "face"):
                    motion_tag = str(motion).replace("/", "_").replace("|", "_")
                    tag = f"{name.replace('/', '_')}-{motion_tag}-{method}-{int(fps)}{suffix}"
                    m = str(SHARED_DATA / motion) if motion in BVH else motion
                    specs.append(
                        {
                            "character": str(SHARED_DATA / name),
                            "motion": m,
                            "method": method,
                            "output": str(folder / tag),
                            "fps": fps,
                            "duration": 0.1,
                        }
                    )
                    if len(specs) == count:
                        return specs
    return specs


def reference(spec):
    """(L, n, 3) frames and times of ws.animate for one job spec, computed here."""
    name = os.path.relpath(spec["character"], SHARED_DATA)
    c = load_shared(name)
    clip = spec["motion"]
    if str(clip).endswith(".bvh"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            clip = ws.retarget(ws.load_motion(clip), c, warn=False)
    t = ws.frame_times(c.clip(clip), fps=spec["fps"], duration=spec.get("duration"))
    return ws.animate(c, method=spec["method"], animation=clip, times=t), t, c


def read_output(path):
    """(L, n, 3) frames of an output, read with numpy or with pxr (USD's own reader)."""
    if path.endswith(".npz"):
        with np.load(path) as data:
            return data["frames"], data["times"], data["faces"]
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.Open(path)
    mesh = next(UsdGeom.Mesh(p) for p in stage.Traverse() if p.IsA(UsdGeom.Mesh))
    codes = mesh.GetPointsAttr().GetTimeSamples()
    frames = np.array([np.asarray(mesh.GetPointsAttr().Get(code)) for code in codes])
    faces = np.asarray(mesh.GetFaceVertexIndicesAttr().Get()).reshape(-1, 3)
    return frames, np.array(codes) / stage.GetTimeCodesPerSecond(), faces


def check_outputs(specs):
    """Each output equals ws.animate of its job to 1e-6 of the size (float32 storage)."""
    for spec in specs:
        frames, times, faces = read_output(spec["output"])
        expected, t, c = reference(spec)
        assert frames.shape == expected.shape, spec["output"]
        size = max(c.mesh.size, 1e-12)
        err = np.abs(frames - expected).max() / size
        assert err <= 1e-6, (spec["output"], err)
        np.testing.assert_array_equal(faces, c.mesh.faces)
        if spec["output"].endswith(".npz"):
            np.testing.assert_array_equal(times, t)


def files_under(folder) -> dict:
    return {p.name: p.stat().st_mtime_ns for p in folder.iterdir()}


def no_partials(folder):
    left = [p.name for p in folder.iterdir() if ".partial-" in p.name]
    assert not left, left


# ---------------------------------------------------------------- jobs


@pytest.mark.parametrize(
    "change, message",
    [
        ({"method": "slerp"}, "method must be one of lbs, dqs, face, context, context-face, found 'slerp'"),
        ({"output": "x.obj"}, "the output must end in .npz"),
        ({"colour": "red"}, "unknown key 'colour'"),
        ({"fps": 0}, "fps must be a positive number, found 0"),
        ({"fps": "fast"}, "fps must be a positive number, found 'fast'"),
        ({"duration": -1}, "duration must be a non-negative number, found -1"),
        ({"times": []}, "times must be a non-empty list of seconds"),
        ({"times": [0.0, float("nan")]}, "times must be finite"),
        ({"weights": "w.txt"}, "weights must be 'file', 'auto' or a .npz / .dmat path"),
        ({"output": "x.mp4", "times": [0.0]}, "an .mp4 output plays the clip at fps over its duration"),
        ({"motion": None}, "no 'motion'"),
        ({"motion": 1.5}, "motion must be an animation name or index, or a motion file, found 1.5"),
        ({"map": [1, 2]}, "map must be a {target joint: source joint} object or a JSON file"),
    ],
)
def test_a_malformed_job_is_one_line_naming_it(change, message):
    spec = {"character": "a.glb", "motion": "Run", "method": "lbs", "output": "out.npz", **change}
    spec = {k: v for k, v in spec.items() if v is not None}
    with pytest.raises(JobError) as err:
        Job.from_dict(spec, where="job 7")
    text = str(err.value)
    assert text.startswith("job 7: ") and message in text and "\n" not in text


def test_paths_are_taken_from_the_base_folder(tmp_path):
    job = Job.from_dict({"character": "c.glb", "motion": "m.bvh", "method": "dqs", "output": "o/x.npz"}, base=tmp_path)
    assert job.character == str(tmp_path / "c.glb") and job.motion == str(tmp_path / "m.bvh")
    assert job.output == str(tmp_path / "o" / "x.npz") and job.retargets
    assert not Job.from_dict({"character": "c.glb", "motion": "Run", "method": "dqs", "output": "x.npz"}).retargets


def test_read_jobs_names_the_bad_line(tmp_path):
    path = tmp_path / "jobs.jsonl"
    path.write_text('# a comment\n{"character": "a.glb", "motion": 0, "method": "lbs", "output": "a.npz"}\n\n{oops\n')
    with pytest.raises(JobError, match=r"jobs.jsonl:4: not a JSON object"):
        ws.job_spec.read_jobs(path)


# ---------------------------------------------------------------- the local engine


def test_local_batch_outputs_reruns_and_failures(tmp_path):
    need_shared()
    out = tmp_path / "out"
    out.mkdir()
    specs = job_specs(out, 14)
    specs += [
        {
            "character": str(SHARED_DATA / "gltf/Soldier.glb"),
            "motion": "Run",
            "method": "lbs",
            "output": str(out / "run.glb"),
            "fps": 30.0,
            "duration": 0.1,
        },
        {
            "character": str(SHARED_DATA / "gltf/Soldier.glb"),
            "motion": "Dance",
            "method": "lbs",
            "output": str(out / "bad1.npz"),
        },
        {"character": str(tmp_path / "missing.glb"), "motion": 0, "method": "lbs", "output": str(out / "bad2.npz")},
        {
            "character": str(SHARED_DATA / "gltf/Soldier.glb"),
            "motion": "Run",
            "method": "dqs",
            "output": str(out / "run.npz"),
            "times": [0.0, 0.25, 0.5],
        },
    ]
    seen = []
    report = ws.batch(specs, progress=False, on_result=seen.append)
    reasons = {os.path.basename(r.output): r.reason for r in report.failed}
    assert reasons == {
        "bad1.npz": "Soldier: no animation 'Dance'; it has ['Idle', 'Run', 'TPose', 'Walk']",
        "bad2.npz": f"{tmp_path / 'missing.glb'}: cannot read (No such file or directory)",
    }
    assert len(report.done) == len(specs) - 2 and not report.skipped
    assert {r.output for r in seen} >= {r.output for r in report.done}
    check_outputs(specs[:14])
    with np.load(out / "run.npz") as data:  # explicit times
        np.testing.assert_array_equal(data["times"], [0.0, 0.25, 0.5])
        c = load_shared("gltf/Soldier.glb")
        expected = ws.animate(c, method="dqs", animation="Run", times=[0.0, 0.25, 0.5])
        assert np.abs(data["frames"] - expected).max() <= 1e-6 * c.mesh.size
    rig = ws.load_character(out / "run.glb")  # the rig with its clip, read back
    c = load_shared("gltf/Soldier.glb")
    t = ws.frame_times(c.clip("Run"), fps=30.0, duration=0.1)
    np.testing.assert_allclose(
        ws.animate(rig, animation="Run", times=t), ws.animate(c, animation="Run", times=t), atol=1e-5 * c.mesh.size
    )
    saved = json.loads((out / "batch-report.json").read_text())
    assert len(saved["done"]) == len(report.done) and len(saved["failed"]) == 2
    no_partials(out)

    before = files_under(out)
    again = ws.batch(specs, progress=False)  # the bad jobs fail again; nothing is written
    assert len(again.skipped) == len(report.done) and not again.done and len(again.failed) == 2
    assert files_under(out) == before
    complete = [s for s in specs if not os.path.basename(s["output"]).startswith("bad")]
    assert not again.written and not ws.batch(complete, progress=False).written and files_under(out) == before

    changed = dict(specs[0], duration=0.2)  # another job for the same output: run again
    redo = ws.batch([changed] + specs[1:3], progress=False)
    assert [r.output for r in redo.done] == [changed["output"]] and len(redo.skipped) == 2
    check_outputs([changed])


def test_a_changed_input_file_runs_its_jobs_again(tmp_path):
    need_shared()
    character = tmp_path / "SimpleSkin.gltf"
    character.write_bytes((SHARED_DATA / "gltf/SimpleSkin.gltf").read_bytes())
    spec = {"character": str(character), "motion": 0, "method": "dqs", "output": str(tmp_path / "a.npz")}
    assert len(ws.batch([spec], progress=False).done) == 1
    assert len(ws.batch([spec], progress=False).skipped) == 1
    character.write_bytes(character.read_bytes() + b" ")  # same content to the loader, another file
    assert len(ws.batch([spec], progress=False).done) == 1
    ws.run_job(dict(spec, output=str(tmp_path / "b.npz")))  # the unit of work alone
    assert (tmp_path / "b.npz").is_file() and (tmp_path / "b.npz.job.json").is_file()
    with pytest.raises(JobError, match="no animation 'Dance'"):
        ws.run_job(dict(spec, motion="Dance", output=str(tmp_path / "c.npz")))
    assert not (tmp_path / "c.npz").exists()


def test_context_methods_on_a_course_folder(tmp_path):
    need_shared()
    folder = SHARED_DATA / "context-aware"
    specs = [
        {
            "character": str(folder),
            "motion": "pose",
            "method": m,
            "output": str(tmp_path / f"{m}.npz"),
            "duration": 0.5,
            "fps": 4.0,
        }
        for m in ("context", "context-face")
    ]
    specs.append(
        {
            "character": str(SHARED_DATA / "hand"),
            "motion": "pose",
            "method": "context",
            "output": str(tmp_path / "x.npz"),
        }
    )
    report = ws.batch(specs, progress=False)
    assert [r.reason for r in report.failed] == [
        "hand: method context needs example poses (egN.obj with egN.dmat) in the character folder"
    ]
    from warpskin.playback import default_weights

    c = load_shared("context-aware")
    W = default_weights(c)  # the folder's harmonic weights, as a job without "weights" uses
    t = ws.frame_times(c.clip("pose"), fps=4.0, duration=0.5)
    rotations, roots = c.animation.sample(t)
    deformer = ws.ContextDeformer(c.mesh, W, c.skeleton, c.examples)
    for method, kind in (("context", "vertex"), ("context-face", "face")):
        with np.load(tmp_path / f"{method}.npz") as data:
            expected = deformer.deform(rotations, roots, method=kind)
            assert np.abs(data["frames"] - expected).max() <= 1e-6 * c.mesh.size


def test_worker_processes_replace_a_killed_one(tmp_path):
    need_shared()
    specs = job_specs(tmp_path, 12, formats=(".npz",))
    killed = []

    def kill_once(result):
        if not killed and result.status == "done":
            pid = int(result.worker.rsplit(":", 1)[1])
            killed.append(pid)
            os.kill(pid, signal.SIGKILL)  # it holds its next job: that one dies with it

    try:
        report = ws.batch(specs, workers=2, progress=False, on_result=kill_once)
    finally:
        close_pools()
    assert len(report.done) == len(specs) and not report.failed, [r.reason for r in report.failed]
    assert killed and killed[0] not in {
        int(r.worker.rsplit(":", 1)[1]) for r in report.done[1:] if r.output != report.done[0].output
    }
    assert len({r.worker for r in report.done}) == 3  # two processes, and the one that took the killed one's place
    check_outputs(specs)
    no_partials(tmp_path)


def test_ctrl_c_between_an_output_and_its_key_waits_for_the_key(tmp_path, monkeypatch):
    """A Ctrl-C landing after a job's output is in place but before its key is written
    (made certain here: SIGINT raised at the start of write_key) takes effect once the key
    is written: the command ends interrupted, the finished output kept with its key."""
    need_shared()
    import warpskin.jobs
    from warpskin import progress
    from warpskin.cli import main
    from warpskin.job_spec import KEY_SUFFIX

    original = warpskin.jobs.write_key

    def interrupted_write_key(output, key):
        assert os.path.isfile(output)  # the output is already in place
        signal.raise_signal(signal.SIGINT)
        original(output, key)

    monkeypatch.setattr(warpskin.jobs, "write_key", interrupted_write_key)
    out = tmp_path / "out"
    out.mkdir()
    specs = job_specs(out, 3, formats=(".npz",))
    jobs = tmp_path / "jobs.jsonl"
    jobs.write_text("\n".join(json.dumps(s) for s in specs))
    try:
        code = main(["batch", str(jobs), "--no-progress"])
    finally:
        progress.interrupted.clear()
    assert code == 130
    finished = sorted(p for p in out.iterdir() if p.suffix == ".npz")
    assert [p.name for p in finished] == [os.path.basename(specs[0]["output"])]
    assert (out / (finished[0].name + KEY_SUFFIX)).is_file()
    no_partials(out)


@pytest.mark.parametrize("engine", ["local", "ray"])
def test_ctrl_c_stops_the_command_cleanly(tmp_path, engine):
    need_shared()
    if engine == "ray":
        pytest.importorskip("ray")
    out = tmp_path / "out"
    out.mkdir()
    specs = job_specs(out, 40, formats=(".usda",))
    jobs = tmp_path / "jobs.jsonl"
    jobs.write_text("\n".join(json.dumps(s) for s in specs))
    proc = subprocess.Popen(
        [sys.executable, "-m", "warpskin.cli", "batch", str(jobs), "--no-progress"]
        + (["--ray"] if engine == "ray" else []),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.time() + 120
    while time.time() < deadline and not any(p.name.endswith(".job.json") for p in out.iterdir()):
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130, (stdout, stderr)
    assert "warpskin: interrupted" in stderr
    no_partials(out)
    finished = [p for p in out.iterdir() if p.suffix == ".usda"]
    assert 1 <= len(finished) < len(specs)
    assert all((out / (p.name + ".job.json")).is_file() for p in finished)  # finished outputs kept, each with its key
    check_outputs([s for s in specs if os.path.exists(s["output"])])


def test_command_line_batch_and_its_errors(tmp_path):
    need_shared()
    jobs = tmp_path / "jobs.jsonl"
    lines = [
        {"character": str(SHARED_DATA / "gltf/SimpleSkin.gltf"), "motion": 0, "method": "dqs", "output": "a.npz"},
        {"character": str(SHARED_DATA / "gltf/SimpleSkin.gltf"), "motion": 0, "method": "dqs", "output": "a.npz"},
    ]
    jobs.write_text("\n".join(json.dumps(s) for s in lines))
    run = subprocess.run(
        [sys.executable, "-m", "warpskin.cli", "batch", str(jobs), "--no-progress"],
        capture_output=True,
        text=True,
        check=False,
    )
    assert run.returncode == 1, run.stderr
    assert f"warpskin: failed: {tmp_path / 'a.npz'}: job 2: writes {tmp_path / 'a.npz'}, as job 1 does" in run.stderr
    assert run.stdout.startswith("1 done, 0 skipped as complete, 1 failed")
    assert (tmp_path / "a.npz").is_file() and (tmp_path / "batch-report.json").is_file()
    bad = subprocess.run(
        [sys.executable, "-m", "warpskin.cli", "batch", str(tmp_path / "none.jsonl")],
        capture_output=True,
        text=True,
        check=False,
    )
    assert (
        bad.returncode == 2
        and bad.stderr.strip().startswith("warpskin: error: ")
        and "none.jsonl: cannot read" in bad.stderr
    )


# ---------------------------------------------------------------- Ray


def test_ray_batch_with_a_killed_worker_and_bad_jobs(tmp_path):
    """The issue's CI test: 100 jobs on a local Ray cluster with two logical GPUs, one
    worker killed mid-job, two bad jobs."""
    ray = pytest.importorskip("ray")
    need_shared()
    out = tmp_path / "out"
    out.mkdir()
    specs = job_specs(out, 98)
    bad = [
        dict(specs[0], motion="Dance", output=str(out / "bad1.npz")),
        dict(specs[0], character=str(tmp_path / "missing.glb"), output=str(out / "bad2.npz")),
    ]
    ray.init(num_cpus=2, num_gpus=2, include_dashboard=False, log_to_driver=False)
    try:
        killed = []

        def kill_once(result):
            if len(killed) == 0 and result.status == "done" and result.worker:
                pid = int(result.worker.rsplit(":", 1)[1])
                killed.append(pid)
                os.kill(pid, signal.SIGKILL)

        start = time.perf_counter()
        report = ws.batch(specs[:50] + bad + specs[50:], engine="ray", progress=False, on_result=kill_once)
        seconds = time.perf_counter() - start
        print(f"100 jobs on Ray, one worker killed: {seconds:.1f} s; {report.summary()}")
        assert report.workers == 2
        assert sorted(os.path.basename(r.output) for r in report.failed) == ["bad1.npz", "bad2.npz"]
        assert "no animation 'Dance'" in next(r.reason for r in report.failed if r.output.endswith("bad1.npz"))
        assert len(report.done) == 98
        workers = {r.worker for r in report.done}
        assert len(workers) == 3, workers  # two, and the one Ray started in place of the killed one
        no_partials(out)
        check_outputs(specs)
        before = files_under(out)
        again = ws.batch(specs + bad, engine="ray", progress=False)
        assert len(again.skipped) == 98 and len(again.failed) == 2 and not again.done
        assert files_under(out) == before  # the rerun wrote nothing
        more = [
            dict(s, output=s["output"].replace(".npz", "-again.npz")) for s in specs[:4] if s["output"].endswith(".npz")
        ]
        warm = ws.batch(more, engine="ray", progress=False)  # the same workers, kept warm
        assert len(warm.done) == len(more) and {r.worker for r in warm.done} <= workers
    finally:
        close_pools()
        ray.shutdown()


def test_weights_maps_devices_and_videos(tmp_path, rng):
    """The optional keys: weights from a file and automatic ones, a joint map for a
    retargeted motion, an explicit device, and a video output."""
    need_shared()
    simple = str(SHARED_DATA / "gltf/SimpleSkin.gltf")
    c = load_shared("gltf/SimpleSkin.gltf")
    W = rng.random((c.mesh.num_vertices, c.skeleton.num_bones))
    W /= W.sum(axis=1, keepdims=True)
    ws.save_weights(tmp_path / "w.npz", W)
    soldier = str(SHARED_DATA / "gltf/Soldier.glb")
    bvh = str(SHARED_DATA / "bvh/bvh_test2.bvh")
    m = ws.load_motion(bvh)
    s = load_shared("gltf/Soldier.glb")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        automatic = ws.retarget(m, s, warn=False)
    # a map that swaps the arms: the clip must differ from the automatic match's
    name = {n.lower(): n for n in m.joint_names}
    swap = {
        "mixamorig:LeftArm": name.get("rightarm") or name.get("rightshoulder"),
        "mixamorig:RightArm": name.get("leftarm") or name.get("leftshoulder"),
    }
    specs = [
        {
            "character": simple,
            "motion": 0,
            "method": "lbs",
            "output": str(tmp_path / "file.npz"),
            "weights": "w.npz",
            "device": "cpu",
        },
        {"character": simple, "motion": 0, "method": "dqs", "output": str(tmp_path / "auto.npz"), "weights": "auto"},
        {
            "character": soldier,
            "motion": "../" + os.path.relpath(bvh, tmp_path.parent),
            "method": "lbs",
            "output": str(tmp_path / "map.npz"),
            "map": swap,
            "fps": 10.0,
            "duration": 0.5,
        },
        {
            "character": simple,
            "motion": 0,
            "method": "dqs",
            "output": str(tmp_path / "video.mp4"),
            "duration": 0.2,
            "fps": 10.0,
        },
        {"character": simple, "motion": 0, "method": "dqs", "output": str(tmp_path / "baked.glb"), "fps": 4.0},
    ]
    report = ws.batch(specs, base=tmp_path, progress=False)
    assert not report.failed, [r.reason for r in report.failed]
    t = ws.frame_times(c.clip(0), fps=30.0)
    with np.load(tmp_path / "file.npz") as data:
        np.testing.assert_allclose(
            data["frames"], ws.animate(c, weights=W, times=t, max_influences=4), atol=1e-6 * c.mesh.size
        )
    with np.load(tmp_path / "auto.npz") as data:
        expected = ws.animate(c, method="dqs", weights=ws.auto_weights(c.mesh, c.skeleton), times=t, max_influences=4)
        np.testing.assert_allclose(data["frames"], expected, atol=1e-6 * c.mesh.size)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        mapped = ws.retarget(m, s, mapping=swap, warn=False)
    ts = ws.frame_times(mapped, fps=10.0, duration=0.5)
    with np.load(tmp_path / "map.npz") as data:
        np.testing.assert_allclose(data["frames"], ws.animate(s, animation=mapped, times=ts), atol=1e-6 * s.mesh.size)
        assert np.abs(data["frames"] - ws.animate(s, animation=automatic, times=ts)).max() > 1e-2 * s.mesh.size
    from gltf_spec import SpecGltf

    baked = SpecGltf(tmp_path / "baked.glb")  # dqs frames as morph targets, frame l at l / 4 s
    t4 = ws.frame_times(c.clip(0), fps=4.0)
    expected = ws.animate(c, method="dqs", times=t4)
    for k in range(len(t4)):
        np.testing.assert_allclose(
            np.asarray(baked.deform(0, k / 4.0)).reshape(-1, 3), expected[k], atol=1e-5 * c.mesh.size
        )
    import imageio.v3 as iio

    video = iio.imread(tmp_path / "video.mp4")
    assert video.ndim == 4 and video.shape[0] >= 2 and video.std() > 0  # frames that show something
    no_partials(tmp_path)
