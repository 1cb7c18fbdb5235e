"""Check every episode spec before the first episode runs: the env is built from each distinct
set of kwargs and reset with each reset option, and each agent is built once against that env's
spaces. A bad preset value then fails the whole run at once, naming the file and the key,
instead of failing each of its episodes in a worker (or worse, running).

Building each agent also records the files it reads (weights, policy and metadata files; a
Python audit hook on ``open``, active only while an agent is built here), and their sha256
becomes part of each spec's identity (:attr:`~smppi_gym.runner.specs.EpisodeSpec.inputs`): a
policy retrained in place reruns its episodes instead of resuming from the old ones.

:func:`check_trusted` refuses, before anything is built, agents that would run code from a file
(``kind = "python"`` presets, full SB3 model archives) unless the caller passed ``trusted``."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import sys
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any, NoReturn

from smppi_gym.presets import agent_preset_file
from smppi_gym.runner.specs import EpisodeSpec, agent_table

CODE_SUFFIXES = frozenset({".py", ".pyc", ".so", ".pyd", ".dylib"})
"""Files an import reads: code, covered by the package version, not inputs."""
LIBRARY_DIRS = frozenset({"site-packages", "dist-packages"})
SYSTEM_ROOTS = (("proc",), ("dev",), ("sys",))
_recording: list[set[str]] = []
_hooked = [False]
_hashes: dict[tuple[str, int, int], str] = {}
"""sha256 by (path, size, mtime_ns): each file is read once per process."""


def _audit(event: str, args: tuple[Any, ...]) -> None:
    if event == "open" and _recording and isinstance(args[0], (str, bytes, os.PathLike)):
        _recording[-1].add(os.path.abspath(os.fsdecode(args[0])))


def _is_input(path: Path) -> bool:
    """A data file an agent read: not code, not a system file, not part of an installed library
    (the package's own shipped files are inputs)."""
    if path.suffix in CODE_SUFFIXES or path.parts[1:2] in SYSTEM_ROOTS or not path.is_file():
        return False
    package = Path(__file__).resolve().parent.parent
    if path.is_relative_to(package):
        return True
    if LIBRARY_DIRS & set(path.parts):
        return False
    prefixes = {Path(p).resolve() for p in (sys.prefix, sys.base_prefix, sys.exec_prefix)}
    return not any(path.is_relative_to(p) for p in prefixes)


def file_sha256(path: Path) -> str:
    """The sha256 of ``path``'s content (cached while its size and mtime stay)."""
    st = path.stat()
    key = (str(path), st.st_size, st.st_mtime_ns)
    if key not in _hashes:
        digest = hashlib.sha256()
        with path.open("rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                digest.update(block)
        _hashes[key] = digest.hexdigest()
    return _hashes[key]


@contextmanager
def recorded_inputs() -> Iterator[dict[str, str]]:
    """Record the files opened in the block; on exit the dict holds ``{path: sha256}`` of the
    data files among them (see :func:`_is_input`)."""
    if not _hooked[0]:
        sys.addaudithook(_audit)  # hooks cannot be removed: it records only inside this block
        _hooked[0] = True
    opened: set[str] = set()
    found: dict[str, str] = {}
    _recording.append(opened)
    try:
        yield found
    finally:
        _recording.pop()
        for name in sorted(opened):
            path = Path(name).resolve()
            if _is_input(path):
                found[str(path)] = file_sha256(path)


def _reraise(err: ValueError | TypeError, where: str) -> NoReturn:
    """``err`` (its type kept as ValueError or TypeError) with ``where`` in front."""
    cls = TypeError if isinstance(err, TypeError) else ValueError
    raise cls(f"{where}: {err}") from err


def _env_spaces(spec: EpisodeSpec, options: list[dict[str, Any]], source: str) -> Any:
    """Build the spec's env, reset it with each of ``options``; its ``(obs, action)`` spaces."""
    import gymnasium as gym

    import smppi_gym  # noqa: F401  (registers the envs)

    mode = spec.env_kwargs.get("render_mode")
    if mode is not None and not isinstance(mode, str):  # gymnasium.make calls str methods on it
        raise TypeError(f"{source}: kwargs render_mode must be a string or absent, got {mode!r}")
    try:
        env = gym.make(spec.env_id, **spec.env_kwargs)
    except (ValueError, TypeError) as err:
        _reraise(err, f"{source}: env {spec.env_id} with kwargs {spec.env_kwargs}")
    try:
        for opt in options:
            try:
                env.reset(seed=spec.seed, options=opt)
            except (ValueError, TypeError) as err:
                _reraise(err, f"{source}: reset_options {opt}")
        return env.observation_space, env.action_space
    finally:
        env.close()


def _where(spec: EpisodeSpec) -> str:
    """The spec's agent preset file and env table, for error messages."""
    where = f"{agent_preset_file(spec.agent)} [{spec.env_id}]"
    if spec.table_updates:
        where += f" with the updates {spec.table_updates}"
    return where


def _check_agent(spec: EpisodeSpec, spaces: Any, trusted: bool) -> None:
    """Build the spec's agent once (configs, models, policy files) against the env's spaces."""
    from smppi_gym.agents.factory import make_agent_from_table

    try:
        make_agent_from_table(
            spec.env_id,
            agent_table(spec),
            name=spec.agent_name,
            env_kwargs=spec.env_kwargs,
            spaces=spaces,
            trusted=trusted,
        )
    except (ValueError, TypeError) as err:
        _reraise(err, _where(spec))


def check_trusted(specs: Sequence[EpisodeSpec], trusted: bool) -> None:
    """Unless ``trusted``, raise :class:`~smppi_gym.agents.base.UntrustedCodeError` naming the
    agent preset file and why, for the first spec whose agent would run code from a file
    (:func:`smppi_gym.agents.factory.untrusted_code`). Reads tables and zip members only."""
    from smppi_gym.agents.base import UntrustedCodeError
    from smppi_gym.agents.factory import untrusted_code

    if trusted:
        return
    for spec in {(s.agent, s.env_id, s.fingerprint): s for s in specs}.values():
        reason = untrusted_code(agent_table(spec), spec.agent_name)
        if reason is not None:
            raise UntrustedCodeError(f"{_where(spec)}: {reason}")


def check_specs(
    specs: Sequence[EpisodeSpec], source: str = "env preset", *, trusted: bool = False
) -> list[EpisodeSpec]:
    """Raise ``ValueError``/``TypeError`` for the first spec whose env kwargs, reset options or
    agent table cannot work, naming ``source`` (the env preset's file) or the agent preset's
    file and its env table, then the key and the expected value. Each distinct env (kwargs) and
    agent (table, env) is built once; nothing runs an episode. Agents that run code from a file
    are refused first unless ``trusted`` (:func:`check_trusted`). Returns the specs with
    ``inputs`` set: the files each one's agent read while built, with their sha256."""
    check_trusted(specs, trusted)
    by_env: dict[str, list[EpisodeSpec]] = {}
    for spec in specs:
        by_env.setdefault(_env_key(spec), []).append(spec)
    read: dict[tuple[str, str, str], dict[str, str]] = {}
    for key, group in by_env.items():
        options = list({json.dumps(s.options, sort_keys=True): s.options for s in group}.values())
        spaces = _env_spaces(group[0], options, source)
        agents = {(s.agent, s.fingerprint): s for s in group}
        for agent_key, spec in agents.items():
            with recorded_inputs() as inputs:
                _check_agent(spec, spaces, trusted)
            read[(key, agent_key[0], agent_key[1])] = inputs
    return [
        dataclasses.replace(s, inputs=read[(_env_key(s), s.agent, s.fingerprint)]) for s in specs
    ]


def _env_key(spec: EpisodeSpec) -> str:
    return json.dumps(spec.env_kwargs, sort_keys=True, default=str)
