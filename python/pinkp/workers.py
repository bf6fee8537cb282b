"""Worker processes for work spread over the cores: dataset synthesis
(:func:`pinkp.synth.generate.generate`) and import (:func:`pinkp.mocap.importer.import_recordings`),
each job a top-level function of picklable arguments, with the same results whatever the number
of workers. Processes, not threads: most of a job's time is numpy on small arrays, which holds
the GIL (measured: two threads import Bandai's clips 0-30 % faster than one).

A script that calls those functions must do it under ``if __name__ == "__main__":``, as each
worker imports the script's main module again.
"""

from __future__ import annotations

import multiprocessing
import os
import warnings
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from contextlib import contextmanager
from typing import Any, TypeVar

import torch

from pinkp.errors import InputError, PinkpError

#: Environment variables that size the thread pools of the libraries a worker uses: OpenMP
#: (torch), the BLAS libraries (numpy, scipy), rayon (the Rust kinematics) and polars.
THREAD_VARIABLES = (
    "OMP_NUM_THREADS",
    "MKL_NUM_THREADS",
    "OPENBLAS_NUM_THREADS",
    "RAYON_NUM_THREADS",
    "POLARS_MAX_THREADS",
)
_Job = TypeVar("_Job")
_Result = TypeVar("_Result")


def usable_cores() -> int:
    """The cores this process may run on: its CPU affinity where the system has one (Linux:
    what ``taskset`` or a cpuset leaves it), else :func:`os.cpu_count`."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # macOS, Windows
        return os.cpu_count() or 1


def worker_count(workers: int | None, jobs: int) -> int:
    """``workers`` (``None``: :func:`usable_cores`), no more than there are ``jobs``: 1 means
    the jobs run in this process. :class:`~pinkp.errors.InputError` if ``workers < 1``."""
    if workers is not None and workers < 1:
        raise InputError(f"workers must be at least 1, got {workers}")
    return max(1, min(usable_cores() if workers is None else workers, jobs))


def _limit_threads(threads: int) -> None:
    """Initializer of a worker process: torch's and rayon's thread pools sized to its share
    of the cores, so that the workers together run no more threads than there are cores.
    Neither has started its pool yet (rayon reads the variable when first used)."""
    for name in THREAD_VARIABLES:
        os.environ[name] = str(threads)
    torch.set_num_threads(threads)
    # torch's own deprecation warnings (torch.func imports jit-scripted decompositions) are
    # nothing a user can act on, and every worker would print them again.
    warnings.filterwarnings("ignore", category=FutureWarning, module=r"torch\.")


def _ready() -> None:
    """A job that does nothing: submitted once per worker to start the processes."""


@contextmanager
def _environment(values: dict[str, str]) -> Iterator[None]:
    """``os.environ`` with ``values`` set, restored afterwards."""
    saved = {name: os.environ.get(name) for name in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for name, value in saved.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value


#: What the fork server imports once, before it forks the workers (:func:`_start_method`).
PRELOAD = ("pinkp.synth.generate", "pinkp.mocap.importer")


def _start_method() -> multiprocessing.context.BaseContext:
    """How worker processes start: forked from a fork server where the system has one (Linux,
    macOS), else spawned (Windows); never forked from this process, whose torch and rayon
    thread pools may hold locks that a forked child would inherit held (and hang on).

    The fork server is a fresh process that imports :data:`PRELOAD` (torch, scipy, polars,
    the Rust extension: seconds) and no more, starts no thread pool, and forks each worker
    from itself, safely and in milliseconds; it serves every later pool of this process too.
    A spawned worker imports everything itself."""
    if "forkserver" not in multiprocessing.get_all_start_methods():
        return multiprocessing.get_context("spawn")
    context = multiprocessing.get_context("forkserver")
    # Read when the server starts; without it, each worker imports what it unpickles.
    context.set_forkserver_preload(list(PRELOAD))
    return context


@contextmanager
def worker_pool(workers: int) -> Iterator[ProcessPoolExecutor | None]:
    """A pool of ``workers`` processes for :func:`run_jobs` (:func:`_start_method`), or
    ``None`` (the jobs run in this process) when ``workers`` is 1.

    Each worker runs ``cores // workers`` threads in torch and rayon (:func:`_limit_threads`);
    BLAS and polars get as many from the environment the first pool's workers (or their fork
    server) start with. When the block raises, the jobs not yet started are cancelled and the
    running ones waited for, so none writes into a staging folder that is being deleted."""
    if workers <= 1:
        yield None
        return
    threads = max(1, usable_cores() // workers)
    pool = ProcessPoolExecutor(
        workers, mp_context=_start_method(), initializer=_limit_threads, initargs=(threads,)
    )
    try:
        # The pool starts a process (and the fork server, the first time) per job submitted
        # while none is idle: start them all now, while the environment that sizes their
        # libraries' thread pools is set (numpy's BLAS reads it on import, before the
        # initializer runs). This process's own pools are running already or start after the
        # environment is restored.
        with _environment(dict.fromkeys(THREAD_VARIABLES, str(threads))):
            for _ in range(workers):
                pool.submit(_ready)
        yield pool
    except BaseException:
        pool.shutdown(wait=True, cancel_futures=True)
        raise
    pool.shutdown(wait=True)


def run_jobs(
    pool: ProcessPoolExecutor | None,
    function: Callable[[_Job], _Result],
    jobs: Sequence[_Job],
    what: str,
) -> Iterator[tuple[int, _Result | PinkpError]]:
    """``function(job)`` for every job, in ``pool`` (a top-level function and picklable jobs),
    or in order in this process when ``pool`` is ``None``. Yields ``(index, result)`` as each
    job finishes, the :class:`~pinkp.errors.PinkpError` a job raised as its result; any other
    exception propagates. A worker process that dies (killed, out of memory) raises
    :class:`~concurrent.futures.process.BrokenProcessPool` saying so, ``what`` naming the
    work."""
    if pool is None:
        for index, job in enumerate(jobs):
            try:
                yield index, function(job)
            except PinkpError as e:
                yield index, e
        return
    futures = {pool.submit(function, job): index for index, job in enumerate(jobs)}
    for future in as_completed(futures):
        try:
            result: Any = future.result()
        except PinkpError as e:
            result = e
        except BrokenProcessPool as e:
            raise BrokenProcessPool(
                f"a worker process died while {what}: killed, out of memory (rerun with "
                "fewer --workers), or started by a script that runs this outside "
                "`if __name__ == '__main__':`"
            ) from e
        yield futures[future], result
