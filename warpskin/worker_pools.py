"""The worker pools a batch runs on, kept open between batches of one process: local
processes (one long-lived worker each) or Ray actors (one per GPU where the cluster has
GPUs); both take a job by index and hand back a future of its result, and replace a
worker that died."""

from __future__ import annotations

import concurrent.futures as cf
import os

from .job_spec import Job
from .jobs import Worker, process_worker

#: Pools kept warm between batch calls of this process (their workers hold characters,
#: factorizations and compiled kernels), by engine and size.
_POOLS = {}


def run_spec(job: Job) -> dict:
    """A pool process's task: run one job with the process's Worker."""
    return process_worker().run(job, skip_done=False).as_dict()


def forget_pool(pool) -> None:
    """Drop a pool that failed: the next batch with its settings opens a new one."""
    _POOLS.pop(pool.key, None)


def close_pools() -> None:
    """End the workers kept warm between batch calls (worker processes, Ray actors)."""
    while _POOLS:
        _POOLS.popitem()[1].close()


def open_pool(engine, workers, gpus_per_job, retries, address):
    if engine == "local":
        size = max(1, int(workers or 1))
        key = ("local", size)
        if key not in _POOLS:
            _POOLS[key] = LocalPool(size, key)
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
        _POOLS[key] = RayPool(size, key, per, retries, started)
    return _POOLS[key]


class LocalPool:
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
            return self.executors[i].submit(run_spec, job)
        future = cf.Future()
        future.set_result(run_spec(job))  # in this process: a Ctrl-C stops the job itself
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


class RayPool:
    """Workers for engine="ray": one long-lived actor per worker, each holding a Worker;
    Ray restarts an actor whose process died and runs its job again. Kept between batch
    calls unless this batch started the Ray runtime (then ended with it)."""

    def __init__(self, size: int, key, gpus_per_worker: float, retries: int, started: bool):
        import ray

        self.ray, self.size, self.key, self.kept, self.started = ray, size, key, not started, started
        self.actor_class = ray_worker_class(ray).options(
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


def ray_worker_class(ray):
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
