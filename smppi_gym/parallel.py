"""The threads of a command: the compiled (numba) kernels' (as many as torch's, on numba's
workqueue layer), the sample blocks of a fused rollout (:func:`map_blocks`), and torch on one
thread around them (:func:`one_torch_thread`).

The kart cost has a numba ``prange`` loop over the K samples for a rollout outside sample
blocks (the oracle twin's, stepped by the controller). Numba's OpenMP layer is a second GNU
OpenMP runtime beside the one torch ships, and the two pools' spinning threads fight over the
cores: on the 2-core machine a K = 10000 kart act took 5-10x longer with it, against the same
CPU time as the serial loops on the workqueue layer. So, unless ``NUMBA_THREADING_LAYER`` says
otherwise, numba uses the workqueue (fork-safe; a parallel kernel must not be entered from two
Python threads at once, which nothing in this package does: the runner uses processes).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor, wait
from contextlib import contextmanager
from typing import TypeVar

import numba
import torch

if "NUMBA_THREADING_LAYER" not in os.environ:
    numba.config.THREADING_LAYER = "workqueue"  # type: ignore[attr-defined]


MIN_PARALLEL_SAMPLES = 4096
"""Fewer samples than this run on one thread: a kernel pass over them takes some tens of
microseconds, about what waking the workqueue's threads costs."""


def threads_for(samples: int) -> int:
    """The threads for a kernel pass over ``samples`` samples: as many as torch uses (at most
    numba's pool size; numba is set to that many), or 1 below :data:`MIN_PARALLEL_SAMPLES`.

    One setting, ``torch.set_num_threads``, thus governs a whole command. With 1, callers run
    the serial twin of a kernel: a parallel kernel hands even a 1-thread pass to a workqueue
    thread, and waits for the scheduler to run it (milliseconds per call on a loaded machine).
    """
    pool = numba.config.NUMBA_NUM_THREADS  # type: ignore[attr-defined]
    n = 1 if samples < MIN_PARALLEL_SAMPLES else max(1, min(torch.get_num_threads(), pool))
    if n > 1 and numba.get_num_threads() != n:
        numba.set_num_threads(n)
    return n


MIN_BLOCK_SAMPLES = 2048
"""A fused rollout is split into blocks of at least this many samples: each block pays the
per-step Python and dispatch overhead of a whole rollout (some 2-4 ms over T = 40)."""

_T = TypeVar("_T")
_pool: tuple[int, int, ThreadPoolExecutor] | None = None  # (pid, size, executor)


def _executor(workers: int) -> ThreadPoolExecutor:
    """A thread pool of at least ``workers`` threads, made anew in a forked child (whose copy
    of the parent's pool has no threads)."""
    global _pool
    if _pool is None or _pool[0] != os.getpid() or _pool[1] < workers:
        if _pool is not None and _pool[0] == os.getpid():
            _pool[2].shutdown(wait=False)
        _pool = (os.getpid(), workers, ThreadPoolExecutor(workers, "smppi-block"))
    return _pool[2]


_held_threads: int | None = None  # torch's thread count while one_torch_thread() holds it


@contextmanager
def one_torch_thread() -> Iterator[None]:
    """Torch on one thread for the ``with`` body, while the fused rollouts in it still split
    into as many sample blocks as torch had threads (:func:`blocks_for`); nested, a no-op.

    Why: an MPC act runs torch ops (noise, clamps, SMPPI's integration, the update) around its
    blocked rollout. On several threads those ops leave torch's OpenMP threads spinning on the
    cores the block threads then need: on the 2-core machine a K = 10000 kart act took 48 ms
    (MPPI) and 53 ms (SMPPI) that way, against 41 and 45.5 ms with those ops on one thread,
    which costs them under 1 ms. The agent of a blocked rollout wraps each act in this. The count is
    process-wide, as torch's is: not for use from several Python threads at once.
    """
    global _held_threads
    if _held_threads is not None:
        yield
        return
    threads = torch.get_num_threads()
    _held_threads = threads
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(threads)
        _held_threads = None


def spare_threads() -> int:
    """Threads an act holds but leaves idle outside its blocked rollouts: inside
    :func:`one_torch_thread`, all but the one its torch ops then run on; 0 elsewhere (torch's
    own threads serve the act's ops there)."""
    return 0 if _held_threads is None else _held_threads - 1


def run_aside(fn: Callable[[], _T]) -> Future[_T]:
    """``fn()`` started on a pool thread, with the caller's grad and inference mode, for work
    that overlaps the caller's own; the caller waits for its result before it returns."""
    grad, inference = torch.is_grad_enabled(), torch.is_inference_mode_enabled()

    def run() -> _T:
        with torch.inference_mode(inference), torch.set_grad_enabled(grad):
            return fn()

    return _executor(1).submit(run)


def blocks_for(samples: int, device: torch.device) -> int:
    """How many sample blocks a fused rollout over ``samples`` samples runs on ``device``: on
    the CPU, as many as torch's threads (those it had outside :func:`one_torch_thread`) but no
    block under :data:`MIN_BLOCK_SAMPLES`; 1 elsewhere (a GPU parallelises each op itself)."""
    if device.type != "cpu":
        return 1
    threads = torch.get_num_threads() if _held_threads is None else _held_threads
    return max(1, min(threads, samples // MIN_BLOCK_SAMPLES))


def map_blocks(fn: Callable[[int, int, int], _T], samples: int, blocks: int) -> list[_T]:
    """``[fn(i, start, stop) for the i-th of `blocks` even slices of range(samples)]``, run
    at once on as many threads, each with torch's ops on one thread.

    Why: the ops of a rollout over these narrow network layers do not get faster with torch's
    own intra-op threads (on the 2-core machine a 2-thread K = 10000 kart act took 62 ms against
    53 ms on one), but two halves of the samples on two threads do (42 ms): the ops release the
    GIL, and the numba kernels they call are ``nogil``. So for the call's duration torch is
    set to one thread (process-wide: other Python threads using torch meanwhile run on one
    too) and restored after. Grad and inference mode, which are per thread, are carried over.
    ``fn`` must be safe to call from several threads at once on disjoint slices.
    """
    edges = [samples * i // blocks for i in range(blocks + 1)]
    if blocks == 1:
        return [fn(0, 0, samples)]
    grad, inference = torch.is_grad_enabled(), torch.is_inference_mode_enabled()

    def run(i: int) -> _T:
        with torch.inference_mode(inference), torch.set_grad_enabled(grad):
            return fn(i, edges[i], edges[i + 1])

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    rest: list[Future[_T]] = []
    try:
        rest = [_executor(blocks - 1).submit(run, i) for i in range(1, blocks)]
        first = fn(0, edges[0], edges[1])
    finally:  # every block has ended before torch gets its threads back, even on an error
        wait(rest)
        torch.set_num_threads(threads)
    return [first, *(f.result() for f in rest)]
