"""The controllers' Gaussian noise: ``(K, T, m)`` draws with covariance Sigma from one generator,
the next command's drawn ahead on a thread the command leaves idle.

A K = 10000, T = 40, m = 2 draw takes about 2-3 ms on one core, and torch's generator is
sequential: inside :func:`~smppi_gym.parallel.one_torch_thread` the other core would wait through
it. So :class:`GaussianNoise` draws the next command's noise into a second buffer on a spare
thread (:func:`~smppi_gym.parallel.spare_threads`) while the command runs its own serial parts:
its sampling and integration before the rollout, its update after it. The draw is cut into
chunks so that it can stop for the rollout, which needs both cores, and go on after it.

The numbers are the generator's, in its order, whether drawn ahead or not: a draw ahead runs
chunk by chunk, each chunk's length a multiple of 16 m (torch fills a contiguous tensor of
standard normals 16 values at a time, from one uniform draw per value, so a chunked fill of such
lengths is the whole fill bit for bit; a test holds it). The draw ahead runs on a copy of the
generator; the next command takes it, and moves the generator on to where the copy ended, only if
the generator is still where the copy started (nothing reseeded it or drew from it in between);
otherwise it draws anew from the generator as it finds it. So the controller's generator and
its numbers are those of drawing in each command, whatever is done with it between commands.
"""

from __future__ import annotations

import threading
from concurrent.futures import Future

import numpy as np
import torch

from smppi_gym.parallel import run_aside, spare_threads

CHUNKS = 32
"""Chunks per draw: the rollout waits for at most one (about 0.1 ms at the kart's size)."""

DRAW_AHEAD_MIN_VALUES = 400_000
"""Draws of fewer values are made in the command: handing a draw to another thread and back
costs some 0.4 ms a command, more than a draw of K = 2000, T = 40, m = 2 takes (kart acts 0.4-0.6
ms slower with it at K = 1000 and 2000, as fast at K = 5000, 2 ms faster at 10000)."""


class GaussianNoise:
    """``(K, T, m)`` samples of N(0, Sigma) from ``generator``, for one controller.

    Per command: :meth:`take` (the command's noise, valid until the next :meth:`take`), then
    :meth:`pause` before and :meth:`resume` after the rollout, and :meth:`finish` before the
    command returns. ``draw_ahead = False`` draws each command's noise in its :meth:`take`, as
    every draw of fewer than :data:`DRAW_AHEAD_MIN_VALUES` values is.
    """

    def __init__(
        self,
        shape: tuple[int, int, int],
        sigma: np.ndarray,
        generator: torch.Generator,
        device: torch.device,
        dtype: torch.dtype,
    ) -> None:
        k, t, m = shape
        self.shape, self.generator, self.device = shape, generator, device
        self.draw_ahead = True
        as_tensor = lambda a: torch.as_tensor(np.asarray(a), device=device, dtype=dtype)  # noqa: E731
        self.chol_t = as_tensor(np.linalg.cholesky(sigma).T)
        # A diagonal Sigma scales each action's noise by its std: one multiply, no matmul, with
        # Python floats, per action or all at once when they share one: a (K, T, m) tensor
        # times an (m,) one runs 1.7x (per action) to 7x (shared) slower on the CPU for the
        # same float32 products (0.89 ms against 0.53 for K = 10000, T = 40, m = 2).
        diagonal = np.count_nonzero(sigma - np.diag(np.diag(sigma))) == 0
        stds = as_tensor(np.sqrt(np.diag(sigma))).tolist() if diagonal else []  # in dtype
        self._scales: list[tuple[int | None, float]] | None = None
        if diagonal:
            self._scales = [(None, stds[0])] if len(set(stds)) == 1 else list(enumerate(stds))
        # The command's buffer and the one the next command's noise is drawn into.
        self._buffers = [torch.empty(shape, device=device, dtype=dtype) for _ in range(2)]
        size, unit = k * t * m, 16 * m
        chunk = max(unit, -(-size // (CHUNKS * unit)) * unit)
        self._edges = [i * chunk for i in range(max(1, size // chunk))] + [size]
        self._drawing = False  # a draw ahead is under way in this command
        self._next_chunk = 0  # its first chunk not yet drawn
        self._stop = threading.Event()
        self._pending: Future[None] | None = None
        self._ahead = torch.Generator(device=device)  # the copy the draw ahead runs on
        self._start = self._ahead.get_state()  # the generator's state the draw ahead began at
        # That state and the copy's after the draw ahead, once it is complete.
        self._drawn: tuple[torch.Tensor, torch.Tensor] | None = None

    def take(self) -> torch.Tensor:
        """This command's noise ``(K, T, m)``: the draw made ahead if the generator is still
        where that draw left it, else a new one; then, where a thread is spare, the next
        command's draw starts on it."""
        drawn, self._drawn = self._drawn, None
        if drawn is not None and torch.equal(self.generator.get_state(), drawn[0]):
            self.generator.set_state(drawn[1])
            self._buffers.reverse()
        else:
            self._draw(self._buffers[0], 0, len(self._edges) - 1, self.generator)
        size = self._edges[-1]
        if (
            self.draw_ahead
            and size >= DRAW_AHEAD_MIN_VALUES
            and self.device.type == "cpu"
            and spare_threads() > 0
        ):
            self._start = self.generator.get_state()
            self._ahead.set_state(self._start)
            self._drawing, self._next_chunk = True, 0
            self.resume()
        return self._buffers[0]

    def pause(self) -> None:
        """Let the draw ahead stop after its current chunk (the rollout needs the thread)."""
        self._stop.set()

    def resume(self) -> None:
        """Go on with the draw ahead, if one is under way."""
        self._wait()
        if self._drawing and self._next_chunk < len(self._edges) - 1:
            self._stop.clear()
            self._pending = run_aside(self._draw_ahead)

    def finish(self) -> None:
        """Complete the draw ahead (what is left of it, on this thread) for the next command."""
        self._wait()
        if not self._drawing:
            return
        self._drawing = False
        self._stop.clear()
        self._draw_ahead()
        self._drawn = (self._start, self._ahead.get_state())

    def _wait(self) -> None:
        pending, self._pending = self._pending, None
        if pending is not None:
            pending.result()

    def _draw_ahead(self) -> None:
        while self._next_chunk < len(self._edges) - 1 and not self._stop.is_set():
            self._draw(self._buffers[1], self._next_chunk, self._next_chunk + 1, self._ahead)
            self._next_chunk += 1

    def _draw(
        self, buffer: torch.Tensor, first: int, stop: int, generator: torch.Generator
    ) -> None:
        """Chunks ``first`` to ``stop - 1`` of ``buffer``'s flat values, in one fill: standard
        normals from ``generator``, then scaled by Sigma's factor (rows of m values)."""
        m = self.shape[2]
        z = buffer.view(-1)[self._edges[first] : self._edges[stop]].normal_(generator=generator)
        rows = z.view(-1, m)
        if self._scales is None:
            rows.copy_(rows @ self.chol_t)
            return
        for dim, std in self._scales:
            (rows if dim is None else rows.select(-1, dim)).mul_(std)
