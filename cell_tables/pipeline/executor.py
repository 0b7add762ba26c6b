"""Where the compile's chunks run: a local process pool (default) or a Dask cluster.

Every chunk is a pure function of a shared, read-only job and a cell range, so the result does
not depend on where or in which order chunks run: results are put back in chunk order, and the
local and the distributed compile give the same bytes. The job (model, cells, sample set) is
sent once per worker, not once per chunk: the pool's initializer holds it, Dask scatters it.

Dask is imported only when a scheduler address is given (``pip install "dask[distributed]"``).
Progress: a tqdm bar when tqdm is installed and ``progress`` is on, else a log line every 10 %.
"""

from __future__ import annotations

import concurrent.futures
import logging
import multiprocessing
import os

from ..errors import ConfigError

_log = logging.getLogger(__name__)

#: The job of a local pool worker, set once by the pool's initializer.
_WORKER_JOB = None


def _init_worker(job, log_level=logging.WARNING):
    global _WORKER_JOB
    _WORKER_JOB = job
    # A spawned worker starts with logging unconfigured: the parent's level, to its stderr.
    logging.basicConfig(level=log_level, format="%(levelname)s %(name)s: %(message)s")


def _run_in_worker(function, start, stop):
    return function(_WORKER_JOB, start, stop)


def _run_with_job(function, job, start, stop):
    return function(job, start, stop)


def chunk_ranges(n_items: int, chunk_size: int) -> list:
    """[(start, stop), …] covering 0 … n_items in chunks of at most ``chunk_size``."""
    if chunk_size < 1:
        raise ConfigError(f"chunk_size: expected ≥ 1 instead of {chunk_size}")
    return [(s, min(s + chunk_size, n_items)) for s in range(0, n_items, chunk_size)]


class _Progress:
    def __init__(self, total, label, enabled):
        self.total, self.label, self.done, self._bar = total, label, 0, None
        self._next_log = 0.1
        if enabled:
            try:
                from tqdm import tqdm
                self._bar = tqdm(total=total, desc=label, unit="chunk", leave=False)
            except ImportError:
                pass

    def step(self):
        self.done += 1
        if self._bar is not None:
            self._bar.update(1)
        elif self.done >= self._next_log * self.total:
            _log.info("%s: %d/%d chunks", self.label, self.done, self.total)
            self._next_log += 0.1

    def close(self):
        if self._bar is not None:
            self._bar.close()


def run_chunks(function, job, ranges, *, scheduler: str | None = None,
               workers: int | None = None, progress: bool = True, label: str = "chunks"):
    """``[function(job, start, stop) for (start, stop) in ranges]``, computed in parallel.

    ``scheduler``: a Dask distributed scheduler address (``tcp://host:8786``) or a
    ``distributed.Client``; None for a local process pool of ``workers`` processes (default:
    every core). ``workers=0`` runs in this process (debugging, tiny jobs). ``function``
    must be importable by the workers (a module-level function).
    """
    ranges = list(ranges)
    bar = _Progress(len(ranges), label, progress)
    results = [None] * len(ranges)
    try:
        if scheduler is not None:
            _run_dask(function, job, ranges, scheduler, results, bar)
        elif workers == 0 or len(ranges) <= 1:
            for i, (start, stop) in enumerate(ranges):
                results[i] = function(job, start, stop)
                bar.step()
        else:
            n = workers or os.cpu_count() or 1
            # spawn, not fork: the parent may hold Pinocchio/OpenMP threads.
            with concurrent.futures.ProcessPoolExecutor(
                    max_workers=min(n, len(ranges)),
                    mp_context=multiprocessing.get_context("spawn"),
                    initializer=_init_worker,
                    initargs=(job, logging.getLogger().getEffectiveLevel())) as pool:
                futures = {pool.submit(_run_in_worker, function, start, stop): i
                           for i, (start, stop) in enumerate(ranges)}
                for future in concurrent.futures.as_completed(futures):
                    results[futures[future]] = future.result()
                    bar.step()
    finally:
        bar.close()
    return results


def _run_dask(function, job, ranges, scheduler, results, bar):
    try:
        import distributed
    except ImportError as exc:
        raise ConfigError('--scheduler needs Dask: pip install "dask[distributed]"') from exc
    own_client = not isinstance(scheduler, distributed.Client)
    client = distributed.Client(scheduler) if own_client else scheduler
    try:
        shared = client.scatter(job, broadcast=True)
        futures = [client.submit(_run_with_job, function, shared, start, stop, pure=False)
                   for start, stop in ranges]
        index = {future.key: i for i, future in enumerate(futures)}
        for future in distributed.as_completed(futures):
            results[index[future.key]] = future.result()
            bar.step()
            future.release()
    finally:
        if own_client:
            client.close()
