"""The Ray backend for real: a small run on a local instance bound to 127.0.0.1."""

import ipaddress
import os
from pathlib import Path

import numpy as np
import pytest

from smppi_gym.compare import LOOPBACK_ENV, ray_init_kwargs, run_comparison

os.environ.update(LOOPBACK_ENV)  # before Ray reads its constants
ray = pytest.importorskip("ray")

ENV = """env_id = "smppi_gym/PendulumSwingUp-v0"
steps = 25
seeds = [0, 1]
reset_options = [{ theta_dot = 1.0 }]
"""
MPC = """[default]
controller = "smppi"
label = "SMPPI"
model = "online_mlp"
[default.config]
num_samples = 32
horizon = 6
noise_sigma = 400.0
dt = 0.05
derivative_low = -160.0
derivative_high = 160.0
action_low = -2.0
action_high = 2.0
control_cost_weight = 0.1
"""


def _descendants(root: int) -> set[int]:
    children: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            ppid = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, IndexError, ValueError):
            continue
        children.setdefault(ppid, []).append(int(entry.name))
    out, todo = set(), [root]
    while todo:
        pid = todo.pop()
        for child in children.get(pid, []):
            if child not in out:
                out.add(child)
                todo.append(child)
    return out


def _hex_ip(text: str) -> ipaddress.IPv4Address | ipaddress.IPv6Address:
    raw = bytes.fromhex(text)
    if len(raw) == 4:
        return ipaddress.IPv4Address(raw[::-1])
    words = b"".join(raw[i : i + 4][::-1] for i in range(0, 16, 4))
    ip = ipaddress.IPv6Address(words)
    return ip.ipv4_mapped or ip


def _sockets_of(pids: set[int]) -> list[tuple[str, str, str, str]]:
    """(proto, state, local ip, remote ip) of every inet socket the processes hold."""
    inodes = set()
    for pid in pids:
        try:
            for fd in Path(f"/proc/{pid}/fd").iterdir():
                target = os.readlink(fd)
                if target.startswith("socket:["):
                    inodes.add(target[8:-1])
        except OSError:
            continue
    found = []
    for proto in ("tcp", "tcp6", "udp", "udp6"):
        path = Path(f"/proc/net/{proto}")
        if not path.is_file():
            continue
        for line in path.read_text().splitlines()[1:]:
            cols = line.split()
            if cols[9] in inodes:
                local, remote = cols[1].split(":")[0], cols[2].split(":")[0]
                found.append((proto, cols[3], str(_hex_ip(local)), str(_hex_ip(remote))))
    return found


def test_ray_matches_local_and_stays_on_loopback(tmp_path):
    (tmp_path / "env.toml").write_text(ENV)
    (tmp_path / "smppi_s.toml").write_text(MPC)
    env, agents = str(tmp_path / "env.toml"), [str(tmp_path / "smppi_s.toml"), "sac"]
    local = run_comparison(
        env, agents, tmp_path / "local", workers=1, progress=False, figures=False
    )
    ray.init(**ray_init_kwargs(None, 2))
    try:
        remote = run_comparison(
            env, agents, tmp_path / "ray", workers=2, backend="ray", progress=False, figures=False
        )
        sockets = _sockets_of(_descendants(os.getpid()) | {os.getpid()})
    finally:
        ray.shutdown()
    assert local.ran == remote.ran == 4 and not remote.failures
    a, b = np.load(tmp_path / "local" / "actions.npz"), np.load(tmp_path / "ray" / "actions.npz")
    assert sorted(a.files) == sorted(b.files)
    for key in a.files:
        if not key.endswith("act_seconds"):
            np.testing.assert_array_equal(a[key], b[key])
    if not Path("/proc/net/tcp").is_file():
        pytest.skip("no /proc/net/tcp: cannot list Ray's sockets here")
    assert sockets, "found no sockets of the Ray processes"
    listening = [s for s in sockets if s[0].startswith("tcp") and s[1] == "0A"]
    assert listening
    outside = [
        s
        for s in sockets
        if not ipaddress.ip_address(s[2]).is_loopback
        or (
            s[1] != "0A"
            and not ipaddress.ip_address(s[3]).is_loopback
            and not ipaddress.ip_address(s[3]).is_unspecified
        )
    ]
    assert not outside, f"Ray sockets off loopback: {outside}"


def test_ray_backend_starts_and_stops_its_own_local_instance(tmp_path):
    (tmp_path / "env.toml").write_text(ENV)
    res = run_comparison(
        str(tmp_path / "env.toml"),
        ["sac"],
        tmp_path / "out",
        workers=1,
        backend="ray",
        progress=False,
        figures=False,
    )
    assert res.ran == 2 and not res.failures and not ray.is_initialized()
    again = run_comparison(
        str(tmp_path / "env.toml"),
        ["sac"],
        tmp_path / "out",
        workers=1,
        backend="ray",
        progress=False,
        figures=False,
    )
    assert (again.ran, again.skipped) == (0, 2)  # resumed: Ray is not even started


def test_pendulum_study_on_ray_gives_the_local_numbers(tmp_path, monkeypatch):
    """``pendulum-study --backend ray`` runs its episodes as Ray tasks, with the local numbers."""
    from smppi_gym.cli import main
    from smppi_gym.runner import backends

    ray_runs = []

    def counting_run_ray(specs, *args, **kwargs):
        ray_runs.append(len(specs))
        return real_run_ray(specs, *args, **kwargs)

    real_run_ray = backends.run_ray
    monkeypatch.setattr(backends, "run_ray", counting_run_ray)

    (tmp_path / "env.toml").write_text(ENV.replace("steps = 25", "steps = 12"))
    common = ["pendulum-study", "--env-preset", str(tmp_path / "env.toml"), "--no-progress"]
    common += ["--methods", "mppi", "smppi", "--seeds", "0", "--workers", "2"]
    assert main([*common, "--out", str(tmp_path / "local")]) == 0
    assert ray_runs == []
    assert main([*common, "--backend", "ray", "--out", str(tmp_path / "ray")]) == 0
    assert ray_runs == [2] and not ray.is_initialized()
    a, b = np.load(tmp_path / "local" / "costs.npz"), np.load(tmp_path / "ray" / "costs.npz")
    assert sorted(a.files) == sorted(b.files) and len(a.files) == 4  # 2 methods, costs + actions
    for key in a.files:
        np.testing.assert_array_equal(a[key], b[key])
