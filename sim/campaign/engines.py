"""Where a campaign's flights run: local processes (the default) or a Dask distributed cluster.

Both engines sit behind one small interface, :class:`Engine`:

* ``Engine.run(fn, shared, jobs)`` yields ``(job, result)`` pairs as the flights finish, in
  whatever order they finish; ``fn(shared, job)`` runs in a worker, ``shared`` (the mission) is
  sent to each worker once;
* ``Engine.close()`` stops the workers (also on an interrupt: running flights are abandoned,
  their rows are simply missing, and ``--resume`` flies them again).

The scheduling itself is the libraries': :class:`concurrent.futures.ProcessPoolExecutor` for
:class:`LocalEngine`, ``distributed.Client`` for :class:`DaskEngine` (an existing scheduler at
an address, or a ``LocalCluster`` started here with one thread per worker process). Results do
not depend on the engine or on the number of workers: every flight is a pure function of its
job.

An exception raised by ``fn`` itself is a bug of the campaign code (flights catch their own
errors and return them as rows), so it propagates. Local workers ignore SIGINT: a Ctrl-C on the
terminal reaches the whole process group, and only the parent decides what an interrupt means
(it is never recorded as a flight's error). Dask's worker processes cannot be kept out of the
terminal's Ctrl-C (a flight's QP solve catches it there): the interrupted task ends with
``KeyboardInterrupt`` (Dask prints its own lines about it), which is no ``Exception`` and so never
a row; the parent stops the cluster and exits 130 all the same.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import signal
import sys
import warnings
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from typing import Any

log = logging.getLogger(__name__)

_SHARED: Any = None
_FN: Callable | None = None


def _init_worker(fn, shared) -> None:
    global _SHARED, _FN
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _FN, _SHARED = fn, shared


def _call(job):
    return _FN(_SHARED, job)


class Engine:
    """The interface both engines implement."""

    name = "engine"
    workers = 1

    def run(self, fn: Callable, shared: Any, jobs: Iterable) -> Iterator[tuple[Any, Any]]:  # pragma: no cover
        raise NotImplementedError

    def close(self) -> None:  # pragma: no cover
        raise NotImplementedError

    def describe(self) -> str:
        return f"{self.name}, {self.workers} worker{'s' if self.workers != 1 else ''}"

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


class LocalEngine(Engine):
    """A local process pool of ``workers`` processes."""

    name = "local processes"

    def __init__(self, workers: int):
        self.workers = int(workers)
        self._ex: ProcessPoolExecutor | None = None

    def run(self, fn, shared, jobs):
        jobs = list(jobs)
        # fork where the platform has it (Linux): workers start at once with the parent's imports
        ctx = multiprocessing.get_context("fork") if sys.platform.startswith("linux") else None
        self._ex = ProcessPoolExecutor(max_workers=self.workers, mp_context=ctx, initializer=_init_worker,
                                       initargs=(fn, shared))
        # at most 2 x workers flights queued: what is not submitted yet is never lost on an interrupt
        it = iter(jobs)
        pending = {}

        def top_up():
            while len(pending) < 2 * self.workers:
                try:
                    job = next(it)
                except StopIteration:
                    return
                pending[self._ex.submit(_call, job)] = job

        top_up()
        while pending:
            done, _ = wait(list(pending), return_when=FIRST_COMPLETED)
            for f in done:
                job = pending.pop(f)
                yield job, f.result()
            top_up()

    def close(self) -> None:
        ex, self._ex = self._ex, None
        if ex is None:
            return
        # stop at once: running flights are abandoned (an interrupt, or the end of the campaign)
        procs = list(getattr(ex, "_processes", {}).values())  # CPython's pool keeps its processes here
        ex.shutdown(wait=False, cancel_futures=True)
        for p in procs:
            if p.is_alive():
                p.terminate()
        for p in procs:
            p.join(timeout=5)


class DaskEngine(Engine):
    """A Dask distributed cluster: ``address`` of a running scheduler, or ``"local"`` for a
    ``LocalCluster`` of ``workers`` processes with one thread each, started (and stopped) here."""

    def __init__(self, address: str, workers: int):
        from distributed import Client, LocalCluster

        _quiet_dask(logging.ERROR)
        self._cluster = None
        self.address = address
        if address == "local":
            self.name = "Dask LocalCluster"
            self.workers = int(workers)
            # Dask's nannies start fresh interpreters: the flight function is imported there by name
            with warnings.catch_warnings():  # e.g. "Port 8787 is already in use" (another cluster's)
                warnings.simplefilter("ignore", UserWarning)
                self._cluster = LocalCluster(n_workers=self.workers, threads_per_worker=1, processes=True,
                                             dashboard_address=None, silence_logs=logging.ERROR,
                                             scheduler_kwargs={"dashboard": False})
            self.client = Client(self._cluster)
        else:
            self.name = f"Dask scheduler {address}"
            self.client = Client(address, timeout="10s")
            self.workers = max(1, sum(w.get("nthreads", 1) for w in self.client.scheduler_info()["workers"].values()))
        self._futures = []

    def run(self, fn, shared, jobs):
        from distributed import as_completed

        shared_f = self.client.scatter(shared, broadcast=True)
        futs = {}
        for job in jobs:
            f = self.client.submit(fn, shared_f, job, pure=False, retries=0)
            futs[f.key] = job
            self._futures.append(f)
        for f in as_completed(self._futures):
            yield futs[f.key], f.result()

    def close(self) -> None:
        _quiet_dask(logging.CRITICAL)  # the comms closing on the way down are not news
        try:
            pending = [f for f in self._futures if not f.done()]
            if pending:  # an interrupt: abandon the running flights
                self.client.cancel(pending)
            self.client.close()
        finally:
            if self._cluster is not None:
                self._cluster.close()
                self._cluster = None


def _quiet_dask(level: int) -> None:
    """Dask's own INFO lines (scheduler, nannies, comms) are not the campaign's output."""
    for name in ("distributed", "tornado", "bokeh"):
        logging.getLogger(name).setLevel(level)


def make_engine(scheduler: str | None, workers: int) -> Engine:
    """The engine for ``--scheduler`` (None: local processes)."""
    if scheduler is None:
        return LocalEngine(workers)
    return DaskEngine(scheduler, workers)


def cpu_count() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
