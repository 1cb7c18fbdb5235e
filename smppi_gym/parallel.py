"""The threads of the compiled (numba) kernels: as many as torch's, on numba's workqueue layer.

The kart cost and the learned model's pose update are numba ``prange`` loops over the K
samples, run between torch ops in every horizon step. Numba's OpenMP layer is a second GNU
OpenMP runtime beside the one torch ships, and the two pools' spinning threads fight over the
cores: on the 2-core machine a K = 10000 kart act took 5-10x longer with it, against the same
CPU time as the serial loops on the workqueue layer. So, unless ``NUMBA_THREADING_LAYER`` says
otherwise, numba uses the workqueue (fork-safe; a parallel kernel must not be entered from two
Python threads at once, which nothing in this package does: the runner uses processes).
"""

from __future__ import annotations

import os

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
