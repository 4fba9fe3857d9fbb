"""Batches of (character x motion x method) jobs, idempotent and fault-tolerant.

One unit of work, :func:`warpskin.jobs.run_job`, bakes one job to its output. :func:`batch` runs many,
in this process (``engine="local"``, or ``workers=N`` processes) or on Ray
(``engine="ray"``, one long-lived worker per GPU). Either way:

- a job is a dict (:class:`warpskin.job_spec.Job` lists its keys); a bad job fails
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
from .job_spec import Job, JobError, is_complete, read_jobs
from .jobs import JobResult, Worker, one_line
from .worker_pools import close_pools, forget_pool, open_pool

__all__ = ["BatchReport", "batch", "close_pools"]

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
            pool = open_pool(engine, workers, gpus_per_job, retries, address)
            out.workers = pool.size
            finished = False
            try:
                _dispatch(pool, todo, arrived, retries)
                finished = True
            finally:
                if not (finished and pool.kept):  # an interrupt: its workers may be mid-job; end them
                    forget_pool(pool)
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
