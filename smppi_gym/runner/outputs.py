"""Output folders: one run at a time per folder (a lock), files written complete or not at all
(a uniquely named temporary file in the same folder, then ``os.replace``), and the errors a run
raises about its outputs.

A temporary file is named ``.<name>.<random>.tmp``; it is removed on every exit path that runs
Python (an exception, Ctrl-C, a full disk). A run killed outright (SIGKILL, power loss) can
leave one behind: the next run to take the folder's lock removes them, since no other run can
be writing there then."""

from __future__ import annotations

import csv
import io
import os
import tempfile
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any

TMP_SUFFIX = ".tmp"


class FolderInUse(ValueError):
    """Another run holds the output folder's lock (the CLI exits 2)."""


class OutputConflict(ValueError):
    """The output folder holds results of another run that this one would overwrite (the CLI
    exits 2 before any episode runs)."""


class EpisodesFailed(RuntimeError):
    """Episodes failed (the CLI exits 1); the message names them."""


def _nearest_existing(path: Path) -> Path:
    """``path`` or its closest existing ancestor."""
    path = path.absolute()
    while not path.exists() and path != path.parent:
        path = path.parent
    return path


def check_output_path(path: str | Path, flag: str = "--out", *, is_file: bool = False) -> None:
    """``ValueError`` naming ``flag`` unless ``path`` (a folder, or with ``is_file`` a file) can
    be created and written: nothing on the way is a file, and the closest existing folder is
    writable. Creates nothing."""
    path = Path(path)
    folder = path.parent if is_file else path
    if is_file and path.is_dir():
        raise ValueError(f"{flag} {path}: is a folder; it takes a file path")
    existing = _nearest_existing(folder)
    if not existing.is_dir():
        raise ValueError(f"{flag} {path}: {existing} is a file, not a folder")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise ValueError(f"{flag} {path}: cannot write in {existing} (read-only or no permission)")


_held: dict[Path, tuple[int, int]] = {}
"""The locks this process holds: lock file -> (file descriptor, depth)."""


def lock_path(target: str | Path) -> Path:
    """The lock file of the output ``target`` (a folder or a file): ``.<name>.lock`` beside
    it (symbolic links resolved, so that every spelling of a folder shares one lock), so that
    taking the lock creates nothing in ``target`` itself."""
    target = Path(target).resolve()
    return target.parent / f".{target.name}.lock"


def make_folder(path: Path, flag: str = "--out") -> Path:
    """``path`` created as a folder (parents too); ``ValueError`` naming ``flag`` if it cannot
    be (a file on the way, a read-only file system)."""
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ValueError(
            f"{flag} {path}: cannot create the folder ({err.strerror or err})"
        ) from err
    return path


@contextmanager
def locked(target: str | Path, flag: str = "--out") -> Iterator[Path]:
    """Hold the lock of the output ``target`` (a folder or a file) for the block: one run at a
    time writes there. Re-entrant within a process. Raises :class:`FolderInUse` (naming
    ``flag`` and ``target``) at once when another run holds it, ``ValueError`` naming ``flag``
    when the lock file cannot be created. Taking a folder's lock removes the temporary files a
    killed run left in it; letting it go removes the lock file."""
    target = Path(target)
    lock = lock_path(target)
    if lock in _held:
        fd, depth = _held[lock]
        _held[lock] = (fd, depth + 1)
        try:
            yield target
        finally:
            fd, depth = _held[lock]
            _held[lock] = (fd, depth - 1)
        return
    fd = _acquire(lock, target, flag)
    try:
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        if target.is_dir():
            remove_stale_temporaries(target)
        _held[lock] = (fd, 1)
        yield target
    finally:
        _held.pop(lock, None)
        lock.unlink(missing_ok=True)  # while still held: see _acquire
        os.close(fd)  # closing the descriptor releases the lock


def _acquire(lock: Path, target: Path, flag: str) -> int:
    """Open and ``flock`` the lock file; its descriptor. The holder removes the file before it
    lets go, so a lock taken on a file that is no longer (or not yet again) at ``lock`` is
    retried on the file now there."""
    import fcntl

    try:
        lock.parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ValueError(
            f"{flag} {target}: cannot write in {lock.parent} ({err.strerror or err})"
        ) from err
    while True:
        try:
            fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as err:
            raise ValueError(
                f"{flag} {target}: cannot write in {lock.parent} ({err.strerror or err})"
            ) from err
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 32, 0).decode(errors="replace").strip() or "unknown"
            os.close(fd)
            raise FolderInUse(
                f"{flag} {target}: in use by another smppi-gym run (pid {holder}); wait for it "
                f"to finish or choose another {flag}"
            ) from None
        mine = os.fstat(fd)
        try:
            there = os.stat(lock)
        except FileNotFoundError:
            there = None
        if there is not None and (there.st_dev, there.st_ino) == (mine.st_dev, mine.st_ino):
            return fd
        os.close(fd)


def remove_stale_temporaries(folder: Path) -> list[Path]:
    """Remove the temporary files (``.<name>.<random>.tmp``) in ``folder``: call only with the
    folder's lock held. Returns what it removed."""
    removed = []
    for path in folder.glob(f".*{TMP_SUFFIX}"):
        if path.is_file():
            path.unlink(missing_ok=True)
            removed.append(path)
    return removed


def write_atomic(path: Path, write: Callable[[IO[bytes]], Any], *, fsync: bool = False) -> Path:
    """Write ``path`` through ``write(file)`` on a uniquely named temporary file in the same
    folder, then rename it over ``path``; on any failure the temporary file is removed and
    ``path`` is left as it was. ``fsync`` flushes the data to disk before the rename."""
    fd, name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=TMP_SUFFIX)
    tmp = Path(name)
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            if fsync:
                os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def write_text(path: Path, text: str) -> Path:
    """``path`` with ``text`` (UTF-8), written through :func:`write_atomic`."""
    return write_atomic(path, lambda f: f.write(text.encode()))


def write_csv(path: Path, rows: Sequence[Mapping[str, Any]]) -> Path:
    """``rows`` (dicts with the same keys, in the first row's order) as CSV, written through
    :func:`write_atomic` into ``path``'s folder (made if missing); ``ValueError`` for no rows
    (a CSV needs its header's names from them)."""
    if not rows:
        raise ValueError(f"{path}: no rows to write (a CSV's columns come from its rows)")
    make_folder(path.parent)
    text = io.StringIO(newline="")
    writer = csv.DictWriter(text, fieldnames=list(rows[0].keys()))
    writer.writeheader()
    writer.writerows(rows)
    return write_text(path, text.getvalue())


def save_figure(fig: Any, path: Path, **savefig: Any) -> Path:
    """A matplotlib figure as ``path`` (format from its suffix) through :func:`write_atomic`; the
    figure is closed in any case."""
    import matplotlib.pyplot as plt

    try:
        fmt = path.suffix.lstrip(".") or "png"
        return write_atomic(path, lambda f: fig.savefig(f, format=fmt, **savefig))
    finally:
        plt.close(fig)


def remove_outputs(folder: Path, names: list[str] | tuple[str, ...]) -> list[str]:
    """Remove the files ``names`` (plain names in ``folder``; anything with a path separator is
    ignored) that exist; returns those removed."""
    removed = []
    for name in names:
        if not name or name != Path(name).name or name.startswith("."):
            continue
        path = folder / name
        if path.is_file():
            path.unlink()
            removed.append(name)
    return removed
