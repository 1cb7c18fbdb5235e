"""Check every episode spec before the first episode runs: the env is built from each distinct
set of kwargs and reset with each reset option, and each agent is built once against that env's
spaces. A bad preset value then fails the whole run at once, naming the file and the key,
instead of failing each of its episodes in a worker (or worse, running).

:func:`check_trusted` refuses, before anything is built, agents that would run code from a file
(``kind = "python"`` presets, full SB3 model archives) unless the caller passed ``trusted``."""

from __future__ import annotations

import json
from collections.abc import Sequence
from typing import Any, NoReturn

from smppi_gym.presets import agent_preset_file
from smppi_gym.runner.specs import EpisodeSpec, agent_table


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
) -> None:
    """Raise ``ValueError``/``TypeError`` for the first spec whose env kwargs, reset options or
    agent table cannot work, naming ``source`` (the env preset's file) or the agent preset's
    file and its env table, then the key and the expected value. Each distinct env (kwargs) and
    agent (table, env) is built once; nothing runs an episode. Agents that run code from a file
    are refused first unless ``trusted`` (:func:`check_trusted`)."""
    check_trusted(specs, trusted)
    by_env: dict[str, list[EpisodeSpec]] = {}
    for spec in specs:
        by_env.setdefault(json.dumps(spec.env_kwargs, sort_keys=True, default=str), []).append(spec)
    for group in by_env.values():
        options = list({json.dumps(s.options, sort_keys=True): s.options for s in group}.values())
        spaces = _env_spaces(group[0], options, source)
        agents = {(s.agent, s.fingerprint): s for s in group}
        for spec in agents.values():
            _check_agent(spec, spaces, trusted)
