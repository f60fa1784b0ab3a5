"""Sweeps on a Dask cluster (the only dask import; the optional extra ``hil[dask]``).

:class:`DaskRunner` meets :class:`hil.analysis.tune.TaskRunner`: it runs the sweep's pure tasks
on a scheduler the user names (``--scheduler tcp://host:8786``) or on a local cluster of worker
processes (``--workers N``), and yields each result as it finishes. Each source's arrays go to the
workers once (scattered), not once per task. On every worker numba runs one thread (the cluster
already runs one task per core) and compiles into a cache of that worker's own, so workers never
write one cache file at once; a local cluster's workers keep their names, so their caches are
reused from run to run.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

from hil.errors import UsageError

EXTRA = "pip install 'hil[dask]'"


def require():
    """dask.distributed, or a one-line UsageError naming the extra."""
    return _distributed()


def _distributed():
    try:
        import distributed
    except ImportError:
        raise UsageError(f"--scheduler/--workers: expected the dask extra ({EXTRA}), but dask.distributed is not installed") from None
    return distributed


def numba_cache_root() -> Path:
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "hil" / "numba-workers"


def _worker_setup(dask_worker, cache_root: str) -> None:
    """On each worker before any task: numba's threads and cache directory (read when numba is
    first imported, which a task does; a worker that imported it already gets its threads cut)."""
    os.environ["NUMBA_NUM_THREADS"] = "1"
    os.environ["NUMBA_CACHE_DIR"] = str(Path(cache_root) / str(dask_worker.name))
    import sys

    if "numba" in sys.modules:
        from hil.core import kernels

        kernels.set_threads(1)


class DaskRunner:
    """A context manager: ``with DaskRunner(workers=2) as r: tune_many(..., runner=r)``."""

    def __init__(self, scheduler: str | None = None, workers: int | None = None):
        if (scheduler is None) == (workers is None):
            raise UsageError("--scheduler/--workers: expected one of them, but got " + ("both" if scheduler else "neither"))
        if workers is not None and not 1 <= workers <= 256:
            raise UsageError(f"--workers: expected a count from 1 to 256, but got {workers}")
        self.scheduler, self.workers = scheduler, workers
        self._dist = _distributed()
        self.client = None
        self._cluster = None

    def __enter__(self) -> DaskRunner:
        d = self._dist
        try:
            if self.workers is not None:
                self._cluster = d.LocalCluster(n_workers=self.workers, threads_per_worker=1, processes=True,
                                               dashboard_address=None, host="127.0.0.1", silence_logs=40)
                self.client = d.Client(self._cluster)
            else:
                self.client = d.Client(self.scheduler, timeout="10s")
        except (OSError, TimeoutError) as e:
            self.close()
            raise UsageError(f"--scheduler: expected a Dask scheduler at {self.scheduler!r}, but got: {e}") from None
        # on the workers there are now (a worker that joins later keeps numba's defaults)
        self.client.run(_worker_setup, cache_root=str(numba_cache_root()))
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        if self.client is not None:
            self.client.close()
        if self._cluster is not None:
            self._cluster.close()
        self.client = self._cluster = None

    def workers_count(self) -> int:
        return len(self.client.scheduler_info()["workers"])

    def run(self, fn, tasks: list[tuple]) -> Iterator[tuple[int, object]]:
        c = self.client
        # each distinct array tuple once to every worker (the sources), tasks refer to the copies
        scattered: dict[int, object] = {}
        for args in tasks:
            if id(args[0]) not in scattered:
                # unique keys (hash=False): a run right after another must not share keys that the
                # first one's clean-up is releasing on the scheduler
                scattered[id(args[0])] = c.scatter(args[0], broadcast=True, hash=False)
        futures = {c.submit(fn, scattered[id(args[0])], *args[1:], pure=False): i for i, args in enumerate(tasks)}
        for fut in self._dist.as_completed(futures):
            yield futures[fut], fut.result()

