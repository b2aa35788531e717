"""The one executor of a benchmark's jobs: local worker processes by default, Ray on request.

A benchmark cuts its work into jobs (e.g. LIBERO: one task's episodes, so a worker builds
each task's simulator once) and runs them through :class:`Executor`::

    with Executor(workers=2) as ex:                       # or Executor(ray="auto")
        results = ex.map(job_fn, [(config, 0, todo0), (config, 1, todo1)],
                         progress=Progress("episodes", total=40, count=jsonl_counter(folder)))

``map(fn, jobs)`` returns ``[fn(*job) for job in jobs]`` in the jobs' order, whichever
backend ran them:

* ``workers=1`` (and no ``ray``): in this process, one job after the other;
* ``workers=N``: ``N`` local processes (``spawn``: each imports ``fn``'s module afresh);
* ``ray="auto"``: a running Ray cluster (``ray start --head`` on this machine, or
  ``RAY_ADDRESS``), else a local Ray instance; ``ray=ADDRESS``: the cluster at that
  address (``ray.init(address=ADDRESS)``). Each job is one Ray task with ``num_cpus``
  CPUs. A Ray instance already initialized in this process (``ray.init(...)``) is used
  as it is. Needs the ``ray`` extra (``pip install -e ".[ray]"``).

``fn`` and the jobs' arguments must pickle (a module-level function and plain data). Jobs
that write their results as they go (one JSON line per finished episode) keep a run
resumable whichever backend ran them; on a Ray cluster the output folder must then be on
a filesystem every node sees. :class:`Progress` shows a bar with an ETA: by default one
step per finished job, or polled from ``count()`` (e.g. :func:`jsonl_counter`: the lines
the jobs have appended so far).
"""

from __future__ import annotations

import sys
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

__all__ = ["Executor", "Progress", "jsonl_counter", "RAY_HINT"]

RAY_HINT = 'pip install -e ".[ray]"  (or: pip install "ray>=2.9,<3")'


@dataclass(frozen=True)
class Progress:
    """A progress bar for :meth:`Executor.map`: ``desc``, the ``total`` units (episodes),
    and ``count() -> int`` polled every ``poll_s`` seconds (units done so far, counted from
    the value at the start); without ``count`` one unit per finished job."""

    desc: str
    total: int
    count: Callable[[], int] | None = None
    unit: str = "ep"
    poll_s: float = 2.0


def jsonl_counter(folder: str | Path, pattern: str = "*.jsonl") -> Callable[[], int]:
    """``count()`` for :class:`Progress`: the lines of ``folder``'s ``pattern`` files now."""
    folder = Path(folder)

    def count() -> int:
        if not folder.exists():
            return 0
        return sum(len(f.read_text().splitlines()) for f in folder.glob(pattern))

    return count


class Executor:
    """Runs jobs in this process, in local worker processes or on Ray (module doc).

    Args:
        workers: local processes (``1``: this process); ignored with ``ray``.
        ray: ``None``, ``"auto"`` or a Ray address.
        num_cpus: CPUs each Ray task reserves (e.g. the torch threads a job uses).
    """

    def __init__(self, workers: int = 1, ray: str | None = None, num_cpus: float = 1) -> None:
        if not (isinstance(workers, int) and workers >= 1):
            raise ValueError(f"workers must be an int >= 1, got {workers!r}")
        if ray is not None and not str(ray).strip():
            raise ValueError("ray must be 'auto' or a Ray address, got an empty string")
        if not num_cpus > 0:
            raise ValueError(f"num_cpus must be > 0, got {num_cpus!r}")
        self.workers, self.ray_address, self.num_cpus = int(workers), ray, float(num_cpus)
        self._pool = None
        self._ray = None
        self._started_ray = False

    @property
    def backend(self) -> str:
        """``"ray"``, ``"processes"`` or ``"local"``."""
        return "ray" if self.ray_address is not None else "processes" if self.workers > 1 else "local"

    # ---------------------------------------------------------------- lifecycle
    def __enter__(self) -> "Executor":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        """Stop the worker processes (and a Ray instance this executor started)."""
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None
        if self._started_ray and self._ray is not None:
            self._ray.shutdown()
        self._ray, self._started_ray = None, False

    def _ray_module(self):
        if self._ray is None:
            try:
                import ray
            except ImportError:
                raise ImportError(f"--ray needs Ray, which is not installed: {RAY_HINT}") from None
            if not ray.is_initialized():
                address = None if self.ray_address == "auto" else self.ray_address
                ray.init(address=address, include_dashboard=False, log_to_driver=True)
                self._started_ray = True
            self._ray = ray
        return self._ray

    def _process_pool(self):
        if self._pool is None:
            import multiprocessing as mp
            from concurrent.futures import ProcessPoolExecutor

            self._pool = ProcessPoolExecutor(self.workers, mp_context=mp.get_context("spawn"))
        return self._pool

    # ---------------------------------------------------------------- running
    def map(self, fn: Callable, jobs: Sequence[tuple], progress: Progress | None = None) -> list[Any]:
        """``[fn(*job) for job in jobs]`` on the executor's backend, in the jobs' order."""
        jobs = [tuple(j) for j in jobs]
        bar = _Bar(progress, len(jobs)) if progress is not None and progress.total > 0 else None
        try:
            if self.backend == "local":
                out = []
                for j in jobs:
                    out.append(fn(*j))
                    if bar is not None:
                        bar.job_done()
                return out
            if self.backend == "processes":
                futs = [self._process_pool().submit(fn, *j) for j in jobs]
                for f in futs:
                    f.add_done_callback(lambda _f: bar.job_done() if bar is not None else None)
                return [f.result() for f in futs]
            ray = self._ray_module()
            remote = ray.remote(num_cpus=self.num_cpus, max_retries=0)(_call)
            refs = [remote.remote(fn, *j) for j in jobs]
            pending = list(refs)
            while pending:
                done, pending = ray.wait(pending, num_returns=1)
                ray.get(done)  # raises the job's error here
                if bar is not None:
                    bar.job_done()
            return ray.get(refs)
        finally:
            if bar is not None:
                bar.close()


def _call(fn: Callable, *args):
    """``fn(*args)``: the one Ray task every job runs as (any picklable callable, builtins included)."""
    return fn(*args)


class _Bar:
    """tqdm driven by job completions or by polling ``progress.count``."""

    def __init__(self, progress: Progress, n_jobs: int) -> None:
        from tqdm import tqdm

        self.p, self.n_jobs, self.jobs_done = progress, n_jobs, 0
        self.start = progress.count() if progress.count is not None else 0
        self.bar = tqdm(total=progress.total, desc=progress.desc, unit=progress.unit, smoothing=0.05, file=sys.stderr)
        self.lock = threading.Lock()
        self.stop = threading.Event()
        if progress.count is not None:
            threading.Thread(target=self._poll, daemon=True).start()

    def _update(self) -> None:
        with self.lock:
            if self.p.count is not None:
                self.bar.n = min(self.p.count() - self.start, self.p.total)
            else:
                self.bar.n = min(round(self.jobs_done * self.p.total / max(self.n_jobs, 1)), self.p.total)
            self.bar.refresh()

    def _poll(self) -> None:
        while not self.stop.wait(self.p.poll_s):
            self._update()

    def job_done(self) -> None:
        self.jobs_done += 1
        self._update()

    def close(self) -> None:
        self.stop.set()
        self._update()
        self.bar.close()
