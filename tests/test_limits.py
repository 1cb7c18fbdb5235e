"""Sizes and waits with a documented limit: a controller's memory per command, the time an
existing Ray cluster may take to answer. Both fail at once with a message naming the setting."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from smppi_gym.agents.factory import make_mpc_agent
from smppi_gym.cli import main
from smppi_gym.control.config import MPPIConfig, SMPPIConfig
from smppi_gym.control.controllers import MPPI, SMPPI
from smppi_gym.control.memory import MAX_ACT_MEMORY_ENV, RolloutMemory, act_memory_bytes
from smppi_gym.presets import load_agent_preset
from smppi_gym.runner.backends import RAY_TIMEOUT_ENV, ray_timeout_s, wait_for_ray

PENDULUM = "smppi_gym/PendulumSwingUp-v0"
ENV = """env_id = "smppi_gym/PendulumSwingUp-v0"
steps = 5
seeds = [0]
"""
MPC = """[default]
controller = "mppi"
model = "analytic"
[default.config]
num_samples = {k}
horizon = {t}
action_low = -2.0
action_high = 2.0
"""


def dynamics(x, a):  # type: ignore[no-untyped-def]
    return x + a


def cost(x, a, t):  # type: ignore[no-untyped-def]
    return x.square().sum(-1)


@pytest.mark.parametrize("cls, config", [(MPPI, MPPIConfig), (SMPPI, SMPPIConfig)])
def test_absurd_sizes_are_refused_at_construction_naming_k_t_and_the_limit(cls, config):
    start = time.perf_counter()
    for k, t in ((10**9, 15), (1000, 1_000_000)):
        with pytest.raises(ValueError, match=rf"\(K\) = {k} and horizon \(T\) = {t}.*GiB"):
            cls(dynamics, cost, config(num_samples=k, horizon=t), action_dim=1)
    assert time.perf_counter() - start < 2.0  # refused before anything is allocated


def test_the_limit_is_overridable_and_checked(monkeypatch):
    cfg = MPPIConfig(num_samples=1000, horizon=15)
    assert act_memory_bytes(cfg, 1) < 2**20  # about 0.6 MiB
    monkeypatch.setenv(MAX_ACT_MEMORY_ENV, "0.0001")  # 0.1 MiB
    with pytest.raises(ValueError, match=rf"above the limit of 0.0001 GiB.*{MAX_ACT_MEMORY_ENV}"):
        MPPI(dynamics, cost, cfg, action_dim=1)
    monkeypatch.setenv(MAX_ACT_MEMORY_ENV, "1")
    assert MPPI(dynamics, cost, cfg, action_dim=1).K == 1000
    for bad in ("lots", "0", "-1", "nan"):
        monkeypatch.setenv(MAX_ACT_MEMORY_ENV, bad)
        with pytest.raises(ValueError, match=rf"{MAX_ACT_MEMORY_ENV} must be a positive"):
            MPPI(dynamics, cost, cfg, action_dim=1)


def test_the_estimate_counts_buffers_dtype_and_the_models_share():
    k, t = 1000, 10
    plain = act_memory_bytes(MPPIConfig(num_samples=k, horizon=t), 2)
    assert plain == 4 * k * (t * 3 * 2 + RolloutMemory.per_sample)  # noise x 2, eps
    smoothed = act_memory_bytes(MPPIConfig(num_samples=k, horizon=t, action_diff_weight=1.0), 2)
    assert smoothed - plain == 4 * k * t * 2
    assert act_memory_bytes(MPPIConfig(num_samples=k, horizon=t), 2, torch.float64) == 2 * plain
    fused = act_memory_bytes(
        MPPIConfig(num_samples=k, horizon=t), 2, rollout=RolloutMemory(per_step=6, per_sample=0)
    )
    assert fused == 4 * k * t * (3 * 2 + 6)


def test_the_learned_kart_model_declares_its_rollout_buffer():
    """The kart's fused rollout keeps T + h - 1 rows of (velocities, actions, ones) per sample
    and a row per hidden unit: its agent's estimate has them on top of the controller's."""
    _, table = load_agent_preset("smppi", "smppi_gym/KartTrack-v0")
    controller = make_mpc_agent("smppi_gym/KartTrack-v0", table).controller
    k, t = controller.K, controller.T
    bare = act_memory_bytes(controller.config, 2, rollout=RolloutMemory(per_sample=0))
    per_sample = (controller.act_memory - bare) / (4 * k)
    assert per_sample - t * 6 > RolloutMemory.per_sample  # 6 rows per step, plus hidden units


def test_cli_refuses_an_absurd_horizon_before_any_episode(tmp_path, capsys):
    (tmp_path / "env.toml").write_text(ENV)
    (tmp_path / "long.toml").write_text(MPC.format(k=1000, t=1_000_000))
    out = tmp_path / "out"
    argv = ["compare", "--env-preset", str(tmp_path / "env.toml"), "--out", str(out)]
    assert main([*argv, "--agents", str(tmp_path / "long.toml"), "--workers", "1"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert "long.toml" in err and "horizon (T) = 1000000" in err and MAX_ACT_MEMORY_ENV in err
    assert not (out / "episodes").exists()


def test_wait_for_ray_gives_up_within_the_timeout_naming_the_address():
    start = time.perf_counter()
    with pytest.raises(ValueError, match=r"no Ray cluster answers at --address 127\.0\.0\.1:1 "):
        wait_for_ray("127.0.0.1:1", 1.0)
    assert time.perf_counter() - start < 3.0


def test_wait_for_ray_returns_once_the_port_answers():
    with socket.create_server(("127.0.0.1", 0)) as server:
        port = server.getsockname()[1]
        start = time.perf_counter()
        wait_for_ray(f"ray://127.0.0.1:{port}", 5.0)
        wait_for_ray(f"127.0.0.1:{port}", 5.0)
    assert time.perf_counter() - start < 1.0
    wait_for_ray("auto", 0.1)  # left to Ray, which finds the address itself


def test_the_ray_timeout_is_read_from_the_environment(monkeypatch):
    monkeypatch.delenv(RAY_TIMEOUT_ENV, raising=False)
    assert ray_timeout_s() == 60.0
    monkeypatch.setenv(RAY_TIMEOUT_ENV, "2.5")
    assert ray_timeout_s() == 2.5
    monkeypatch.setenv(RAY_TIMEOUT_ENV, "soon")
    with pytest.raises(ValueError, match=rf"{RAY_TIMEOUT_ENV} must be a positive number"):
        ray_timeout_s()


def test_cli_gives_up_on_an_unreachable_ray_address(tmp_path):
    """``compare --backend ray --address 127.0.0.1:1`` stops within the timeout (here 2 s):
    exit 2 and one line naming the address (Ray alone retries it for minutes)."""
    pytest.importorskip("ray")
    (tmp_path / "env.toml").write_text(ENV)
    (tmp_path / "mpc.toml").write_text(MPC.format(k=16, t=4))
    argv = [
        *("compare", "--env-preset", str(tmp_path / "env.toml")),
        *("--agents", str(tmp_path / "mpc.toml"), "--out", str(tmp_path / "out")),
        *("--backend", "ray", "--address", "127.0.0.1:1"),
    ]
    env = dict(os.environ, **{RAY_TIMEOUT_ENV: "2"})
    done = subprocess.run(
        [sys.executable, "-m", "smppi_gym.cli", *argv],
        capture_output=True,
        text=True,
        env=env,
        timeout=240,  # imports and the preflight; Ray alone kept retrying for over 300 s
        cwd=Path(__file__).resolve().parent.parent,
    )
    assert done.returncode == 2, done.stderr
    assert done.stderr.count("\n") == 1 and "Traceback" not in done.stderr, done.stderr
    assert "127.0.0.1:1" in done.stderr and "within 2 s" in done.stderr
