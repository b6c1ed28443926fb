"""Where the episodes of a batch run: a process pool on this machine, or Ray tasks (local or a cluster)."""

from __future__ import annotations

import abc
import concurrent.futures as cf
import multiprocessing as mp
import os
from collections.abc import Callable, Iterable
from concurrent.futures.process import BrokenProcessPool

from harvest.batch.grid import Cell
from harvest.batch.worker import run_cell
from sim.errors import ConfigError

OnResult = Callable[[dict], None]


def default_threads(workers: int) -> int:
    """Torch threads per worker so that workers x threads fills this machine's cores."""
    return max(1, (os.cpu_count() or 1) // max(1, workers))


class Backend(abc.ABC):
    """Runs cells and hands each result dict (worker.run_cell's) to `on_result` as it arrives."""

    workers: int
    threads: int

    @abc.abstractmethod
    def run(self, cells: Iterable[Cell], on_result: OnResult) -> None:
        """Run every cell once; a failing episode is a result with status 'error', not an exception."""


class LocalBackend(Backend):
    """A pool of `workers` spawned processes on this machine, one episode at a time each."""

    name = "local"

    def __init__(self, workers: int | None = None, threads: int | None = None) -> None:
        self.workers = workers or os.cpu_count() or 1
        if self.workers < 1:
            raise ConfigError("--workers", workers, "must be an integer >= 1")
        self.threads = threads or default_threads(self.workers)
        if self.threads < 1:
            raise ConfigError("--threads-per-worker", threads, "must be an integer >= 1")

    def run(self, cells: Iterable[Cell], on_result: OnResult) -> None:
        pending = list(cells)
        deaths: dict[str, int] = {}
        while pending:  # a worker that dies (segfault, OOM) breaks the pool: a fresh pool takes the rest
            pending = self._run_pool(pending, on_result, deaths)

    def _run_pool(self, cells: list[Cell], on_result: OnResult, deaths: dict[str, int]) -> list[Cell]:
        """Run cells keeping at most `workers` in flight; after a worker death the in-flight cells (and
        only those) are charged one death and returned with the rest for a fresh pool."""
        ctx = mp.get_context("spawn")  # no GL context or torch thread pool inherited through fork
        queue = list(reversed(cells))
        with cf.ProcessPoolExecutor(max_workers=self.workers, mp_context=ctx) as pool:
            running: dict[cf.Future, Cell] = {}
            try:
                while queue or running:
                    while queue and len(running) < self.workers:
                        cell = queue.pop()
                        running[pool.submit(run_cell, cell.key, cell.config, self.threads)] = cell
                    done, _ = cf.wait(running, return_when=cf.FIRST_COMPLETED)
                    broken = []
                    for fut in done:
                        cell = running.pop(fut)
                        try:
                            result = fut.result()
                        except BrokenProcessPool:
                            broken.append(cell)
                            continue
                        on_result(result)
                    if broken:  # every cell still in flight died with the pool
                        in_flight = broken + list(running.values())
                        return self._after_death(in_flight, queue, on_result, deaths)
            except BaseException:
                pool.shutdown(wait=False, cancel_futures=True)
                raise
        return []

    @staticmethod
    def _after_death(in_flight: list[Cell], queue: list[Cell], on_result: OnResult,
                     deaths: dict[str, int]) -> list[Cell]:
        """Charge each in-flight cell a death; one in flight at two deaths is recorded as failed, the others
        (then the queue, in order) are returned to run again."""
        retry = []
        for cell in in_flight:
            deaths[cell.key] = deaths.get(cell.key, 0) + 1
            if deaths[cell.key] >= 2:
                on_result({"key": cell.key, "status": "error", "wall_s": float("nan"),
                           "error": "the worker process died twice while running this episode"})
            else:
                retry.append(cell)
        return retry + list(reversed(queue))


class RayBackend(Backend):
    """Each episode a Ray task with num_cpus=1, on a local Ray instance or the cluster at `address`."""

    name = "ray"

    def __init__(self, workers: int | None = None, threads: int | None = None, address: str | None = None) -> None:
        try:
            import ray  # noqa: F401
        except ImportError:
            raise ConfigError("--backend", "ray", "needs Ray: pip install -e '.[ray]'") from None
        self.address = address
        self.workers = workers or os.cpu_count() or 1
        if self.workers < 1:
            raise ConfigError("--workers", workers, "must be an integer >= 1")
        self.threads = threads or (1 if address else default_threads(self.workers))

    def run(self, cells: Iterable[Cell], on_result: OnResult) -> None:
        import ray

        started = not ray.is_initialized()
        if started:
            if self.address:
                ray.init(address=self.address, log_to_driver=False)
            else:  # a private local instance with `workers` CPUs
                ray.init(num_cpus=self.workers, include_dashboard=False, log_to_driver=False)
        refs: dict = {}
        try:
            task = ray.remote(num_cpus=1, max_retries=1)(run_cell)
            refs = {task.remote(c.key, c.config, self.threads): c for c in cells}
            waiting = list(refs)
            while waiting:
                done, waiting = ray.wait(waiting, num_returns=1)
                for ref in done:
                    try:
                        on_result(ray.get(ref))
                    except ray.exceptions.RayError as exc:  # the task's process died
                        on_result({"key": refs[ref].key, "status": "error", "wall_s": float("nan"),
                                   "error": f"Ray task failed: {type(exc).__name__}: {exc}"})
        except BaseException:
            for ref in refs:
                ray.cancel(ref, force=True)
            raise
        finally:
            if started:
                ray.shutdown()
