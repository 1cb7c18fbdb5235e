"""Backends: each runs episode specs and calls ``done(spec, episode)`` or ``failed(spec,
message)`` per episode; :func:`run_episodes` adds resuming from per-episode files and progress.

``local`` runs episodes in spawned processes with one torch thread each (in-process when
``workers <= 1``); ``ray`` runs them as Ray tasks on a local instance bound to 127.0.0.1
(dashboard and usage statistics off) or on an existing cluster (``address``). The episode
function is the same, so both give the same numbers for the same seeds. An existing cluster
must answer at ``address`` within :data:`DEFAULT_RAY_TIMEOUT_S` seconds (or the number of seconds
in the ``SMPPI_GYM_RAY_TIMEOUT_S`` environment variable), else the run stops with a
``ValueError`` naming the address before any episode starts. A failing episode is
reported with its id and does not stop the others; a worker process that dies is retried in
isolation so that only the episode that kills it fails.

No process outlives the runner: local workers die with it (:func:`die_with_parent`), and the
local Ray instance the runner starts shares the driver's fate (Ray starts its GCS and raylet
with ``PR_SET_PDEATHSIG`` on Linux; their workers exit when the raylet is gone, Ray's two node
agents within about a minute). Ctrl-C stops the workers at once; finished episodes stay on
disk and a rerun resumes from them.

``trusted`` (:func:`run_episodes`) is passed to every worker's agent builder: without it, agents
that run code from a file are refused before any episode starts
(:func:`smppi_gym.runner.checks.check_trusted`).
"""

from __future__ import annotations

import math
import os
import socket
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from smppi_gym.runner.checks import check_specs, check_trusted
from smppi_gym.runner.episodes import (
    EpisodeResult,
    load_episode,
    run_spec,
    save_episode,
    stored_episode,
)
from smppi_gym.runner.outputs import OutputConflict, locked, make_folder
from smppi_gym.runner.specs import EpisodeSpec

BACKENDS = ("local", "ray")
RAY_TIMEOUT_ENV = "SMPPI_GYM_RAY_TIMEOUT_S"
DEFAULT_RAY_TIMEOUT_S = 60.0
"""How long an existing Ray cluster (``address``) may take to answer; ``RAY_TIMEOUT_ENV``
overrides it. Ray itself retries an unreachable address for minutes."""

Done = Callable[[EpisodeSpec, EpisodeResult], None]
Failed = Callable[[EpisodeSpec, str], None]


PR_SET_PDEATHSIG = 1
"""Linux ``prctl`` option: the signal this process gets when its parent dies."""


def die_with_parent(poll_s: float = 1.0) -> None:
    """Make this (worker) process exit when its parent dies, so that a killed comparison leaves
    no worker finishing its episode and idling for ever.

    On Linux the kernel sends SIGKILL at the parent's death (``prctl(PR_SET_PDEATHSIG)``); a
    daemon thread is the portable fallback: it waits on the multiprocessing parent's sentinel
    (a pipe that closes when the parent dies), or polls ``os.getppid()`` (which changes when an
    orphan is re-parented) in a process not started by multiprocessing, then calls ``os._exit``."""
    import ctypes
    import multiprocessing as mp
    import signal
    import threading

    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
        except (OSError, AttributeError):  # pragma: no cover - no prctl: the thread remains
            pass
    parent = mp.parent_process()
    parent_pid = parent.pid if parent is not None else os.getppid()
    if os.getppid() != parent_pid:  # the parent died before the prctl above
        os._exit(1)

    def watch() -> None:
        if parent is not None:
            parent.join()
        else:
            while os.getppid() == parent_pid:
                time.sleep(poll_s)
        os._exit(1)

    threading.Thread(target=watch, name="parent-watchdog", daemon=True).start()


def _init_worker() -> None:
    """A worker: one torch thread, dies with the runner, leaves Ctrl-C to it (the runner then
    stops the workers and keeps what has finished)."""
    import signal

    import torch

    torch.set_num_threads(1)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    die_with_parent()


def _stop_pool(pool: ProcessPoolExecutor) -> None:
    """Shut ``pool`` down without waiting for the episodes in flight: cancel the queued ones and
    terminate the workers (an interrupted run keeps only finished episodes; without this the
    interpreter's exit would wait for the running ones to finish)."""
    workers = list((getattr(pool, "_processes", None) or {}).values())  # no public API < 3.14
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in workers:
        proc.terminate()
    for proc in workers:
        proc.join(timeout=5)


@contextmanager
def _pool(workers: int, ctx: Any) -> Iterator[ProcessPoolExecutor]:
    """A pool of ``workers`` spawned processes (:func:`_init_worker`), stopped at once on any
    exception (Ctrl-C included) and shut down normally otherwise."""
    pool = ProcessPoolExecutor(workers, mp_context=ctx, initializer=_init_worker)
    try:
        yield pool
    except BaseException:
        _stop_pool(pool)
        raise
    pool.shutdown(wait=True, cancel_futures=True)


def run_serial(
    specs: Sequence[EpisodeSpec], done: Done, failed: Failed, trusted: bool = False
) -> None:
    for spec in specs:
        try:
            episode = run_spec(spec, trusted=trusted)
        except Exception as err:
            failed(spec, f"{type(err).__name__}: {err}")
        else:
            done(spec, episode)


def run_local(
    specs: Sequence[EpisodeSpec], workers: int, done: Done, failed: Failed, trusted: bool = False
) -> None:
    """Spawned worker processes (one torch thread each). A process that dies breaks the pool:
    the episodes then in flight are rerun one per fresh process (so only the culprit fails) and
    the queued ones go to a fresh pool."""
    import multiprocessing as mp

    if workers <= 1:
        run_serial(specs, done, failed, trusted)
        return
    ctx = mp.get_context("spawn")
    in_flight: list[EpisodeSpec] = []
    queued: list[EpisodeSpec] = []
    with _pool(min(workers, len(specs)), ctx) as pool:
        futures: dict[Future[EpisodeResult], EpisodeSpec] = {
            pool.submit(run_spec, s, trusted=trusted): s for s in specs
        }
        pending: set[Future[EpisodeResult]] = set(futures)
        while pending:
            finished, pending = wait(pending, return_when=FIRST_COMPLETED)
            broken = False
            for fut in finished:
                spec = futures[fut]
                try:
                    episode = fut.result()
                except BrokenProcessPool:
                    broken = True
                    in_flight.append(spec)
                except Exception as err:
                    failed(spec, f"{type(err).__name__}: {err}")
                else:
                    done(spec, episode)
            if broken:  # the rest fail with BrokenProcessPool too; split running from queued
                for fut in pending:
                    (in_flight if fut.running() or fut.done() else queued).append(futures[fut])
                pending = set()
    for spec in in_flight:  # isolate: one process per episode that was running
        with _pool(1, ctx) as single:
            try:
                episode = single.submit(run_spec, spec, trusted=trusted).result()
            except BrokenProcessPool:
                failed(spec, "the worker process died (killed or crashed) running this episode")
            except Exception as err:
                failed(spec, f"{type(err).__name__}: {err}")
            else:
                done(spec, episode)
    if queued:
        run_local(queued, workers, done, failed, trusted)


LOOPBACK_ENV = {
    "RAY_USAGE_STATS_ENABLED": "0",
    # Ray (2.61) turns a node IP of 127.0.0.1 into the host's routable address and binds its gRPC
    # servers there (or on ::) unless it believes it runs single-node, as on macOS/Windows.
    "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0",
}


def ray_init_kwargs(address: str | None, workers: int) -> dict[str, Any]:
    """``ray.init`` arguments: a local instance bound to loopback, or an existing cluster.

    For a local instance this also sets :data:`LOOPBACK_ENV` (inherited by Ray's processes),
    so call it before ``ray.init``.
    """
    kwargs: dict[str, Any] = {
        "address": address,
        "include_dashboard": False,
        "log_to_driver": False,
    }
    if address is None:
        os.environ.update(LOOPBACK_ENV)
        try:  # read at call time by ray._private.services.get_node_ip_address
            from ray._private import ray_constants

            ray_constants.ENABLE_RAY_CLUSTER = False
        except (ImportError, AttributeError):  # pragma: no cover - other Ray versions
            pass
        kwargs.update(num_cpus=max(1, workers), _node_ip_address="127.0.0.1")
    return kwargs


def ray_timeout_s() -> float:
    """The seconds an existing Ray cluster may take to answer: ``SMPPI_GYM_RAY_TIMEOUT_S``, else
    :data:`DEFAULT_RAY_TIMEOUT_S`; ``ValueError`` naming the variable for a bad value."""
    raw = os.environ.get(RAY_TIMEOUT_ENV)
    if raw is None:
        return DEFAULT_RAY_TIMEOUT_S
    try:
        value = float(raw)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"{RAY_TIMEOUT_ENV} must be a positive number of seconds, got {raw!r}")
    return value


def _host_port(address: str) -> tuple[str, int] | None:
    """``(host, port)`` of a Ray address ``host:port`` or ``ray://host:port`` (IPv6 in
    brackets); ``None`` for the forms Ray resolves itself (``auto``, ``local``)."""
    hostport = address.removeprefix("ray://").rstrip("/")
    host, sep, port = hostport.rpartition(":")
    if not sep or not port.isdigit():
        return None
    return host.strip("[]") or "127.0.0.1", int(port)


def wait_for_ray(address: str, timeout_s: float, poll_s: float = 0.5) -> None:
    """Return once the Ray cluster at ``address`` accepts a TCP connection; ``ValueError``
    naming the address and the last error after ``timeout_s`` seconds of refused or timed-out
    connections (Ray's own connect would retry for minutes)."""
    target = _host_port(address)
    if target is None:
        return
    deadline = time.monotonic() + timeout_s
    while True:
        left = deadline - time.monotonic()
        try:
            with socket.create_connection(target, timeout=max(0.05, min(left, 5.0))):
                return
        except OSError as err:
            if time.monotonic() + poll_s >= deadline:
                raise ValueError(
                    f"no Ray cluster answers at --address {address} within {timeout_s:g} s "
                    f"({type(err).__name__}: {err}); check the address, or allow more time "
                    f"with {RAY_TIMEOUT_ENV}"
                ) from err
        time.sleep(poll_s)


def run_ray(
    specs: Sequence[EpisodeSpec],
    workers: int,
    done: Done,
    failed: Failed,
    address: str | None = None,
    trusted: bool = False,
) -> None:
    """Episodes as Ray tasks (``num_cpus=1`` each, no retries). Starts (and stops) a local
    instance bound to 127.0.0.1 unless Ray is already initialised or ``address`` is given; a
    remote cluster needs smppi-gym installed on its nodes and must answer within
    :func:`ray_timeout_s` (:func:`wait_for_ray`)."""
    os.environ["RAY_USAGE_STATS_ENABLED"] = "0"
    if address is None:
        os.environ.update(LOOPBACK_ENV)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    package_root = str(Path(__file__).resolve().parent.parent.parent)
    paths = os.environ.get("PYTHONPATH", "").split(os.pathsep)
    if package_root not in paths:  # local workers inherit this: they find smppi_gym
        os.environ["PYTHONPATH"] = os.pathsep.join([package_root, *[p for p in paths if p]])
    try:
        import ray
    except ImportError as err:
        raise ValueError(
            "the ray backend needs Ray: pip install 'smppi-gym[ray]' (or pip install ray)"
        ) from err
    started = not ray.is_initialized()
    if started:
        if address is not None:
            wait_for_ray(address, ray_timeout_s())
        ray.init(**ray_init_kwargs(address, workers))
    try:
        remote = ray.remote(num_cpus=1, max_retries=0)(run_spec)
        # Ray's stubs type .remote() by positional parameters only; run_spec takes the keyword.
        refs = {remote.remote(s, trusted=trusted): s for s in specs}  # type: ignore[call-arg]
        while refs:
            ready, _ = ray.wait(list(refs), num_returns=1)
            for ref in ready:
                spec = refs.pop(ref)
                try:
                    episode = ray.get(ref)
                except Exception as err:
                    cause = getattr(err, "cause", None) or err
                    failed(spec, f"{type(cause).__name__}: {cause}")
                else:
                    done(spec, episode)
    finally:
        if started:
            ray.shutdown()


def check_backend(backend: str, address: str | None) -> None:
    """``ValueError`` naming the setting unless ``backend`` is one of :data:`BACKENDS` and
    ``address`` comes with the Ray backend only."""
    if backend not in BACKENDS:
        raise ValueError(f"backend must be 'local' or 'ray', got {backend!r}")
    if address is not None and backend != "ray":
        raise ValueError("--address needs --backend ray")


def check_execution(backend: str, address: str | None, workers: int) -> None:
    """:func:`check_backend`, and ``workers`` must be an integer >= 1 (``ValueError``)."""
    check_backend(backend, address)
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be at least 1, got {workers!r}")


@dataclass(frozen=True)
class Execution:
    """Where a study's episodes run, as one value for functions that pass it on to
    :func:`run_episodes`: ``workers`` processes (``local``) or Ray tasks at once (``ray``, on a
    local instance, or on the cluster at ``address``), with a progress line per episode.
    ``trusted``: allow agents that run code from files (see :func:`run_episodes`)."""

    workers: int = 2
    backend: str = "local"
    address: str | None = None
    progress: bool = True
    trusted: bool = False

    def __post_init__(self) -> None:
        check_execution(self.backend, self.address, self.workers)

    def run(
        self, specs: Sequence[EpisodeSpec], folder: Path, *, source: str = "env preset"
    ) -> tuple[list[EpisodeResult], list[dict[str, str]], int]:
        """:func:`run_episodes` with these settings (the specs checked first, errors naming
        ``source``)."""
        return run_episodes(
            specs,
            folder,
            backend=self.backend,
            workers=self.workers,
            address=self.address,
            progress=self.progress,
            source=source,
            trusted=self.trusted,
        )


def run_episodes(
    specs: Sequence[EpisodeSpec],
    folder: Path,
    *,
    backend: str = "local",
    workers: int = 2,
    address: str | None = None,
    progress: bool = True,
    check: bool = True,
    source: str = "env preset",
    trusted: bool = False,
) -> tuple[list[EpisodeResult], list[dict[str, str]], int]:
    """Run the specs not yet finished in ``folder`` (each episode saved there as it finishes,
    so a rerun skips it) on ``backend``. Returns the finished episodes in spec order, the
    failures (``episode_id``, ``error``) and how many episodes this call ran.

    ``check`` first checks the specs (:func:`~smppi_gym.runner.checks.check_specs`, errors
    naming ``source``), which also records the files each agent reads; pass ``check=False``
    only with specs that came out of ``check_specs``. Then, holding ``folder``'s lock
    (:func:`~smppi_gym.runner.outputs.locked`), each stored episode is kept if it answers the
    same request with the same inputs, rerun (its file removed first, the reasons printed)
    if an input changed, and if it answers another request (other steps, seeds' options,
    kwargs or updates: another run's result) nothing runs: :class:`OutputConflict` names the
    folder and the difference. Agents that run code from a file (``kind = "python"``, a full
    SB3 model archive) need ``trusted``: without it
    :class:`~smppi_gym.agents.base.UntrustedCodeError` is raised before anything runs
    (:func:`~smppi_gym.runner.checks.check_trusted`)."""
    check_execution(backend, address, workers)
    if check:
        specs = check_specs(specs, source, trusted=trusted)
    else:
        check_trusted(specs, trusted)
    with locked(folder):
        return _resume_and_run(specs, folder, backend, workers, address, progress, trusted)


def _resume_and_run(
    specs: Sequence[EpisodeSpec],
    folder: Path,
    backend: str,
    workers: int,
    address: str | None,
    progress: bool,
    trusted: bool,
) -> tuple[list[EpisodeResult], list[dict[str, str]], int]:
    """:func:`run_episodes` once the specs are checked and the folder is locked."""
    make_folder(folder)
    episodes: dict[str, EpisodeResult] = {}
    stale: dict[str, tuple[str, ...]] = {}
    conflicts: dict[str, tuple[str, ...]] = {}
    for spec in specs:
        stored = stored_episode(folder, spec)
        if stored.episode is not None:
            episodes[spec.episode_id] = stored.episode
        elif stored.conflict:
            conflicts[spec.episode_id] = stored.conflict
        elif stored.stale:
            stale[spec.episode_id] = stored.stale
    if conflicts:
        first, why = next(iter(conflicts.items()))
        raise OutputConflict(
            f"--out: {folder} holds {len(conflicts)} episode(s) of another run, which this one "
            f"would overwrite ({first}: {'; '.join(why)}); use another --out, or delete {folder} "
            "to replace them"
        )
    for episode_id in stale:
        (folder / f"{episode_id}.npz").unlink(missing_ok=True)
    todo = [s for s in specs if s.episode_id not in episodes]
    failures: list[dict[str, str]] = []
    start = time.perf_counter()
    count = [0]

    def done(spec: EpisodeSpec, episode: EpisodeResult) -> None:
        save_episode(folder, episode)
        episodes[spec.episode_id] = load_episode(folder / f"{spec.episode_id}.npz")
        count[0] += 1
        if progress:
            costs = np.asarray(episode.costs)
            extra = "".join(f" {k}={v:g}" for k, v in episode.scores.items())
            if episode.nonfinite_commands:
                extra += f" NON-FINITE commands={episode.nonfinite_commands}"
            print(
                f"[{count[0]}/{len(todo)} {time.perf_counter() - start:5.0f}s] "
                f"{spec.episode_id:28s} cost={costs.sum():.1f}{extra}",
                flush=True,
            )

    def failed(spec: EpisodeSpec, message: str) -> None:
        failures.append({"episode_id": spec.episode_id, "error": message})
        count[0] += 1
        print(f"[{count[0]}/{len(todo)}] FAILED {spec.episode_id}: {message}", file=sys.stderr)

    if progress and len(todo) < len(specs):
        print(f"skipping {len(specs) - len(todo)} finished episode(s) found in {folder}")
    if stale:  # printed even without progress: the folder's results are being replaced
        listed = "; ".join(f"{k} ({', '.join(v)})" for k, v in stale.items())
        print(
            f"rerunning {len(stale)} episode(s) in {folder} whose stored result is out of "
            f"date: {listed}"
        )
    if todo:
        if backend == "ray":
            run_ray(todo, workers, done, failed, address, trusted)
        else:
            run_local(todo, workers, done, failed, trusted)
    finished = [episodes[s.episode_id] for s in specs if s.episode_id in episodes]
    return finished, failures, len(todo) - len(failures)
