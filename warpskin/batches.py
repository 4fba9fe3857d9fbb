"""Batches of (character x motion x method) jobs, idempotent and fault-tolerant.

One unit of work, :func:`warpskin.jobs.run_job`, bakes one job to its output. :func:`batch` runs many,
in this process (``engine="local"``, or ``workers=N`` processes) or on Ray
(``engine="ray"``, one long-lived worker per GPU). Either way:

- a job is a dict (:class:`warpskin.jobs.Job` lists its keys); a bad job fails
  alone, with a one-line reason, and the batch goes on;
- every output is written under a temporary name in its folder and renamed when
  complete, then its key (the job, its input files' digests, the warpskin version) is
  written beside it as ``OUTPUT.job.json``; a job whose output and matching key exist
  is skipped, so a finished batch run again writes nothing;
- a worker that dies mid-job (killed, out of memory) is restarted and its job run
  again; temporary files it left are removed;
- a worker keeps what jobs on one character share (the character, its weights, its
  Skinners and factorizations, retargeted clips, compiled kernels), and jobs are
  handed out grouped by character.

    report = ws.batch(jobs, engine="ray")       # jobs: dicts, or a .jsonl path
    report.done, report.skipped, report.failed  # lists of JobResult
"""

from __future__ import annotations

import concurrent.futures as cf
import json
import os
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

from .io import leftover_partials
from .jobs import (
    Job,
    JobError,
    JobResult,
    Worker,
    is_complete,
    one_line,
    process_worker,
    read_jobs,
)

#: Jobs handed to one worker ahead of its results (one running, one waiting: no idle gap).
DEPTH = 2


@dataclass
class BatchReport:
    """A batch's outcome: JobResults by status, the wall time, and where the report went."""

    done: list = field(default_factory=list)
    skipped: list = field(default_factory=list)
    failed: list = field(default_factory=list)
    seconds: float = 0.0
    engine: str = "local"
    workers: int = 1
    interrupted: bool = False
    path: Path | None = None  # the report's JSON
    written: bool = False  # whether this run wrote it (not when it already said the same)

    def add(self, result: JobResult) -> None:
        getattr(self, result.status).append(result)

    def summary(self) -> str:
        ran = len(self.done)
        rate = f", {ran / self.seconds:.2f} jobs/s" if ran and self.seconds > 0 else ""
        return (
            f"{len(self.done)} done, {len(self.skipped)} skipped as complete, {len(self.failed)} failed "
            f"in {self.seconds:.1f} s ({self.engine}, {self.workers} worker{'s' if self.workers != 1 else ''}{rate})"
            + (", interrupted" if self.interrupted else "")
        )

    def as_dict(self) -> dict:
        return {
            "summary": self.summary(),
            "seconds": self.seconds,
            "engine": self.engine,
            "workers": self.workers,
            "interrupted": self.interrupted,
            **{s: [r.as_dict() for r in getattr(self, s)] for s in ("done", "skipped", "failed")},
        }


def batch(
    jobs,
    *,
    engine: str = "local",
    address=None,
    workers: int | None = None,
    gpus_per_job: float = 1.0,
    report=None,
    progress: bool = True,
    retries: int = 3,
    base=None,
    on_result=None,
) -> BatchReport:
    """Run ``jobs`` (a list of dicts / Jobs, or a .jsonl path) and write the report.

    engine : "local" (this process; ``workers`` > 1: that many processes) or "ray" (the
        Ray runtime already started in this process, else ``address`` ("auto" or a
        cluster's), else a local one started here and stopped at the end)
    workers : Ray workers (default: one per ``gpus_per_job`` GPUs of the cluster, 1
        without GPUs); local processes (default 1: this one)
    report : the report's JSON path (default ``batch-report.json`` in the outputs'
        common folder); left as it is when it already says what this run found
    retries : times a job whose worker died is run again
    base : the folder relative paths are taken from (a jobs file's own by default)
    on_result : called with each JobResult as it arrives
    Invalid jobs fail before anything runs (with their reasons); so do jobs that share an output.
    """
    from .progress import bar

    start = time.perf_counter()
    if isinstance(jobs, (str, Path)):
        base = Path(jobs).parent if base is None else base
        jobs = read_jobs(jobs)
    if engine not in ("local", "ray"):
        raise ValueError(f"engine must be 'local' or 'ray', found {engine!r}")
    out = BatchReport(engine=engine)
    valid = []
    seen = {}
    for i, spec in enumerate(jobs):
        where = f"job {i + 1}"
        try:
            job = spec if isinstance(spec, Job) else Job.from_dict(spec, base=base, where=where)
        except JobError as err:
            out.add(JobResult(str(spec.get("output", "")) if isinstance(spec, dict) else "", "failed", str(err)))
            continue
        if job.output in seen:
            out.add(
                JobResult(job.output, "failed", f"{where}: writes {job.output}, as job {seen[job.output] + 1} does")
            )
            continue
        seen[job.output] = i
        valid.append(job)
    todo = _not_complete(valid, out)
    bar_ = bar(len(todo), "batch", unit="job", enabled=progress and bool(todo))

    def arrived(result: JobResult):
        out.add(result)
        bar_.update(1)
        if on_result is not None:
            on_result(result)

    try:
        if todo:
            pool = _open_pool(engine, workers, gpus_per_job, retries, address)
            out.workers = pool.size
            finished = False
            try:
                _dispatch(pool, todo, arrived, retries)
                finished = True
            finally:
                if not (finished and pool.kept):  # an interrupt: its workers may be mid-job; end them
                    _POOLS.pop(pool.key, None)
                    pool.close()
    except KeyboardInterrupt:
        out.interrupted = True
        raise
    finally:
        bar_.close()
        for job in valid:  # what a killed worker, or an interrupt, left
            for stale in leftover_partials(job.output):
                stale.unlink(missing_ok=True)
        out.seconds = time.perf_counter() - start
        out.path = (
            Path(report) if report is not None else _common_folder([j.output for j in valid]) / "batch-report.json"
        )
        out.written = _write_report(out)
    return out


def _not_complete(jobs: list, out: BatchReport) -> list:
    """The jobs whose output is not complete; the others are reported skipped."""
    worker = Worker()
    todo = []
    for job in jobs:
        try:
            key = job.key({p: worker.digest(p) for p in job.inputs()})
        except JobError as err:
            out.add(JobResult(job.output, "failed", str(err)))
            continue
        if is_complete(job.output, key):
            out.add(JobResult(job.output, "skipped"))
        else:
            todo.append(job)
    return todo


def _common_folder(paths: list) -> Path:
    if not paths:
        return Path(".")
    return Path(os.path.commonpath([str(Path(p).parent) for p in paths]))


def _failures(report: dict) -> set:
    return {(r["output"], r["reason"]) for r in report.get("failed", [])}


def _write_report(report: BatchReport) -> bool:
    """Write the report when this run did a job or met a failure the report there does
    not list (a rerun of a finished batch writes nothing); whether it wrote."""
    from .io import atomic_open

    if not report.done:
        try:
            if _failures(report.as_dict()) <= _failures(json.loads(report.path.read_text())):
                return False
        except (OSError, ValueError, KeyError, TypeError):
            if not report.failed:
                return False
    try:
        with atomic_open(report.path, "w") as fh:
            json.dump(report.as_dict(), fh, indent=1)
    except OSError as err:
        raise OSError(f"{report.path}: cannot write the batch report ({err.strerror or err})") from None
    return True


def _dispatch(pool, jobs: list, arrived, retries: int) -> None:
    """Hand ``jobs`` to the pool's workers, grouped by character: each worker takes a
    character's jobs in turn, the largest groups first; a worker out of groups takes half
    of the largest group another still has waiting. A job whose worker died is run again
    (up to ``retries`` times), then fails with that reason."""
    groups = {}
    for job in jobs:
        groups.setdefault(job.character, []).append(job)
    waiting = deque(deque(g) for g in sorted(groups.values(), key=len, reverse=True))
    mine = [deque() for _ in range(pool.size)]
    running = {}  # future -> (worker index, job, attempt)

    def next_job(i):
        if not mine[i] and waiting:
            mine[i] = waiting.popleft()
        if not mine[i]:
            donor = max(range(pool.size), key=lambda j: len(mine[j]))
            half = len(mine[donor]) // 2
            mine[i] = deque(mine[donor].pop() for _ in range(half))
            mine[i].reverse()
        return mine[i].popleft() if mine[i] else None

    def refill(i, again=()):
        for job, attempt in again:
            running[pool.submit(i, job)] = (i, job, attempt)
        while sum(1 for w, _, _ in running.values() if w == i) < DEPTH:
            job = next_job(i)
            if job is None:
                return
            running[pool.submit(i, job)] = (i, job, 1)

    for i in range(pool.size):
        refill(i)
    while running:
        finished, _ = cf.wait(list(running), return_when=cf.FIRST_COMPLETED)
        for future in finished:
            if future not in running:  # held by a worker that died: handed on already
                continue
            i, job, attempt = running.pop(future)
            try:
                arrived(JobResult(**future.result()))
                refill(i)
            except Exception as err:  # noqa: BLE001 (the worker died under it: killed, out of memory)
                # a new worker in its place takes the jobs it held: this one again, unless it
                # has died with it too often, and the one waiting behind it
                pool.replace(i)
                held = [(f, j, a) for f, (w, j, a) in running.items() if w == i]
                for f, _, _ in held:
                    f.cancel()
                    running.pop(f)
                again = [(j, a) for _, j, a in held]
                if attempt > retries:
                    arrived(JobResult(job.output, "failed", f"its worker died {attempt} times ({one_line(err)})"))
                else:
                    again.insert(0, (job, attempt + 1))
                refill(i, again)


def _run_spec(job: Job) -> dict:
    """A pool process's task: run one job with the process's Worker."""
    return process_worker().run(job, skip_done=False).as_dict()


#: Pools kept warm between batch calls of this process (their workers hold characters,
#: factorizations and compiled kernels), by engine and size.
_POOLS = {}


def close_pools() -> None:
    """End the workers kept warm between batch calls (worker processes, Ray actors)."""
    while _POOLS:
        _POOLS.popitem()[1].close()


def _open_pool(engine, workers, gpus_per_job, retries, address):
    if engine == "local":
        size = max(1, int(workers or 1))
        key = ("local", size)
        if key not in _POOLS:
            _POOLS[key] = _LocalPool(size, key)
        return _POOLS[key]
    try:
        import ray
    except ImportError:
        raise ImportError('engine="ray" needs Ray: pip install "warpskin[ray]"') from None
    started = False
    if not ray.is_initialized():
        if address is None:
            ray.init(include_dashboard=False, log_to_driver=False)
        else:
            ray.init(address=address, log_to_driver=False)
        started = address is None
    gpus = ray.cluster_resources().get("GPU", 0)
    per = float(gpus_per_job) if gpus else 0.0
    size = max(1, int(workers or (gpus // per if per else 1)))
    key = ("ray", ray.get_runtime_context().get_job_id(), size, per, retries)
    if key not in _POOLS:
        _POOLS[key] = _RayPool(size, key, per, retries, started)
    return _POOLS[key]


class _LocalPool:
    """Workers for engine="local": this process (one worker), or one process per worker,
    each its own executor so that a character's jobs stay on one process."""

    kept = True

    def __init__(self, size: int, key):
        self.size, self.key = size, key
        self.executors = [self._executor() for _ in range(size)] if size > 1 else None

    @staticmethod
    def _executor():
        import multiprocessing

        return cf.ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn"))

    def submit(self, i: int, job: Job) -> cf.Future:
        if self.executors is not None:
            return self.executors[i].submit(_run_spec, job)
        future = cf.Future()
        future.set_result(_run_spec(job))  # in this process: a Ctrl-C stops the job itself
        return future

    def replace(self, i: int) -> None:
        if self.executors is not None:
            self.executors[i].shutdown(wait=False, cancel_futures=True)
            self.executors[i] = self._executor()

    def close(self) -> None:
        # waiting jobs are dropped; a running one ends (Ctrl-C reaches the workers too, and
        # their writers remove what they had begun), and is waited for
        for e in self.executors or []:
            e.shutdown(wait=True, cancel_futures=True)


class _RayPool:
    """Workers for engine="ray": one long-lived actor per worker, each holding a Worker;
    Ray restarts an actor whose process died and runs its job again. Kept between batch
    calls unless this batch started the Ray runtime (then ended with it)."""

    def __init__(self, size: int, key, gpus_per_worker: float, retries: int, started: bool):
        import ray

        self.ray, self.size, self.key, self.kept, self.started = ray, size, key, not started, started
        self.actor_class = _ray_worker_class(ray).options(
            num_gpus=gpus_per_worker, num_cpus=0 if gpus_per_worker else 1, max_restarts=-1, max_task_retries=retries
        )
        self.actors = [self.actor_class.remote() for _ in range(size)]

    def submit(self, i: int, job: Job) -> cf.Future:
        return self.actors[i].run.remote(job).future()

    def replace(self, i: int) -> None:
        self.ray.kill(self.actors[i], no_restart=True)
        self.actors[i] = self.actor_class.remote()

    def close(self, *, grace: float = 30.0) -> None:
        """Stop every worker: its running job ends at its next chunk, removing what it had
        begun to write (within ``grace`` seconds), then the actor is killed."""
        stopped = [actor.stop.remote() for actor in self.actors]
        # pid() runs after the job in hand (and any waiting one, which stops at once)
        finished = [actor.pid.remote() for actor in self.actors]
        try:
            self.ray.wait(stopped + finished, num_returns=len(stopped) + len(finished), timeout=grace)
        except Exception:  # noqa: BLE001, S110 (a dead actor has nothing left to stop)
            pass
        for actor in self.actors:
            self.ray.kill(actor, no_restart=True)
        if self.started:
            self.ray.shutdown()


def _ray_worker_class(ray):
    """The Ray actor class around a Worker (one per GPU: Ray sets CUDA_VISIBLE_DEVICES).
    Jobs run one at a time; ``stop`` runs beside them (its own concurrency group) and ends
    the job in hand at its next chunk, as Ctrl-C does in this process."""

    @ray.remote(concurrency_groups={"control": 1})
    class RayWorker:
        def __init__(self):
            self.worker = Worker()

        def run(self, job: Job) -> dict:
            return self.worker.run(job, skip_done=False).as_dict()

        def pid(self) -> int:
            return os.getpid()

        @ray.method(concurrency_group="control")
        def stop(self) -> None:
            from warpskin.progress import (
                interrupted,  # absolute: Ray ships this class by value
            )

            interrupted.set()

    return RayWorker
