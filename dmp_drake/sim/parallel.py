"""Rollouts over worker processes: one RolloutEngine per process."""

from __future__ import annotations

import os
import threading
from concurrent.futures import Executor, Future, ProcessPoolExecutor

import numpy as np
from ..errors import UsageError
from .engine import Batch, Outcome, RolloutEngine


_WORKER = threading.local()  # one engine per process (and per thread, for thread pools)


def _die_with_parent(parent_pid: int) -> None:
    """Ask Linux to SIGKILL this worker when its parent dies (prctl PR_SET_PDEATHSIG).

    Without it a SIGKILLed or OOM-killed parent leaves its pool workers running. Where prctl
    is not available (not Linux) nothing happens. The parent may have died before the call:
    then the worker is already orphaned and leaves at once.
    """
    try:
        import ctypes
        import signal
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGKILL, 0, 0, 0)  # 1 = PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        return
    if os.getppid() != parent_pid:
        os._exit(1)


def _init_worker(kwargs: dict, parent_pid: int | None = None) -> None:
    if parent_pid is not None:
        _die_with_parent(parent_pid)
        import signal
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle
    _WORKER.engine = RolloutEngine(**kwargs)
    _WORKER.kwargs = kwargs


def _run_in_worker(batch: Batch, with_violations: bool, kwargs: dict) -> Outcome:
    if getattr(_WORKER, "kwargs", None) != kwargs:  # any Executor works: build on first use
        _init_worker(kwargs)
    return _WORKER.engine.run(batch, with_violations=with_violations)


def fork_pool(workers: int, initializer, initargs) -> ProcessPoolExecutor:
    """A process pool of ``workers`` fork-started processes, each set up by ``initializer``
    (which should call :func:`_die_with_parent`, as :func:`_init_worker` does)."""
    import multiprocessing as mp
    return ProcessPoolExecutor(workers, mp_context=mp.get_context("fork"),
                               initializer=initializer, initargs=initargs)


def available_cores() -> int:
    return max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity")
               else os.cpu_count() or 1)


def default_workers() -> int:
    return available_cores()


def max_workers() -> int:
    """The most worker processes any command starts: twice the cores this process may use.

    More only adds memory (each worker holds its own Drake Diagrams, ~130 MB) and no speed.
    """
    return 2 * available_cores()


def check_workers(workers: int | None) -> int:
    """``workers`` (None: the default) validated against 1 <= N <= :func:`max_workers`."""
    if workers is None:
        return default_workers()
    if isinstance(workers, bool) or not isinstance(workers, (int, np.integer)):
        raise UsageError(f"workers must be an integer, got {workers!r}")
    if not 1 <= workers <= max_workers():
        raise UsageError(f"workers must lie in [1, {max_workers()}] (twice the "
                         f"{available_cores()} cores here), got {workers}")
    return int(workers)


def chunk_result(start: int, stop: int, future) -> Outcome:
    """The Outcome of the chunk ``start:stop`` of a batch, which must hold exactly its
    ``stop - start`` rollouts: a lost or repeated rollout would shift every later one."""
    part = future.result()
    if len(part.error_m) != stop - start:
        raise RuntimeError(f"the chunk {start}:{stop} came back with {len(part.error_m)} "
                           "rollouts")
    return part


class ParallelEngine:
    """A RolloutEngine per worker process; a Batch is split into bank-sized chunks.

    Drake Diagrams and Contexts do not pickle, so each worker builds its own engine on first
    use (a fork-started process pool by default; any ``concurrent.futures.Executor`` works).
    ``workers=1`` runs in this process.
    """

    def __init__(self, *, workers: int | None = None, executor: Executor | None = None,
                 **engine_kwargs):
        if workers is None and executor is not None:
            workers = getattr(executor, "_max_workers", None)
        self.workers = check_workers(workers) if executor is None else int(workers or 1)
        self.engine_kwargs = engine_kwargs
        self.local = RolloutEngine(**engine_kwargs)
        self._own_executor = executor is None and self.workers > 1
        if self._own_executor:
            executor = fork_pool(self.workers, _init_worker, (engine_kwargs, os.getpid()))
        self.executor = executor

    @property
    def bank_size(self) -> int:
        return self.local.bank_size

    def run(self, batch: Batch, *, with_violations: bool = False) -> Outcome:
        parts = [chunk_result(*c) for c in self.submit(batch, with_violations=with_violations)]
        return parts[0] if len(parts) == 1 else Outcome.concatenate(parts)

    def submit(self, batch: Batch, *, with_violations: bool = False) -> list[tuple]:
        """Start ``batch``; its chunks as ``(start, stop, future)`` in order.

        The futures' Outcomes, concatenated, are :meth:`run`'s result (the same chunks, bit for
        bit). A caller can work on the first chunks' results while the workers still run the
        others. Without worker processes (or for a batch of at most one bank) the batch runs
        here, at once, and the one future is already done.
        """
        if self.executor is None or len(batch) <= self.bank_size:
            done = Future()
            done.set_result(self.local.run(batch, with_violations=with_violations))
            return [(0, len(batch), done)]
        # Chunks of whole banks, spread evenly over the workers.
        # Equal chunks of at most one bank each, as many as a multiple of the workers: every
        # worker runs the same number of equally full banks (216 rollouts on 2 workers: 6 x 36,
        # not 4 x 50 + 16 padded to 50, which left one worker idle for a third of the time).
        n_banks = int(np.ceil(len(batch) / self.bank_size))
        n_chunks = self.workers * int(np.ceil(n_banks / self.workers))
        bounds = np.linspace(0, len(batch), n_chunks + 1).astype(int)
        return [(int(a), int(b), self.executor.submit(_run_in_worker, batch.take(slice(a, b)),
                                                      with_violations, self.engine_kwargs))
                for a, b in zip(bounds[:-1], bounds[1:]) if b > a]

    def close(self, *, abort: bool = False) -> None:
        """Shut the worker pool down; ``abort`` kills the workers instead of waiting for them."""
        if self._own_executor and self.executor is not None:
            if abort:
                for proc in list(getattr(self.executor, "_processes", {}).values()):
                    proc.kill()
            # Joined even on abort: the pool's manager thread, seeing the killed workers, closes
            # its wake-up pipe; left running, it races the interpreter's exit hook writing to
            # that pipe (an "Exception ignored ... Bad file descriptor" traceback on stderr).
            self.executor.shutdown(wait=True, cancel_futures=abort)
            self.executor = None

    def __enter__(self):
        return self

    def __exit__(self, exc_type, *exc):
        self.close(abort=exc_type is not None)
