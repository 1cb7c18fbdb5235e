"""A killed or interrupted comparison leaves no process behind and keeps its finished episodes
(#11 item 3). The comparison runs as ``smppi-gym compare`` in a subprocess; its process tree is
read from /proc before the signal, so that children re-parented after it are still found."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from smppi_gym.runner.episodes import load_episode

ROOT = Path(__file__).resolve().parent.parent
pytestmark = pytest.mark.skipif(not Path("/proc/self/stat").is_file(), reason="needs /proc")

# 30 episodes of a few seconds each: the run lasts long enough that no test's signal can come
# after its end, even with the test process starved on a loaded machine. The tests stop it
# early, so this costs no time.
EPISODES = 30
ENV = f"""env_id = "smppi_gym/PendulumSwingUp-v0"
steps = 1000
seeds = {list(range(EPISODES // 3))}
reset_options = [{{ theta_dot = -1.0 }}, {{ theta_dot = 0.0 }}, {{ theta_dot = 1.0 }}]
"""
MPPI = """[default]
controller = "mppi"
label = "MPPI"
model = "analytic"
[default.config]
num_samples = {samples}
horizon = 10
noise_sigma = 1.0
action_low = -2.0
action_high = 2.0
"""


def _stat(pid: int) -> tuple[int, str, str] | None:
    """(ppid, state, start time) of ``pid`` from /proc, or None if it is gone."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return int(fields[1]), fields[0], fields[19]


def process_tree(root: int) -> dict[int, str]:
    """Every descendant of ``root``: pid -> start time (a pid reused later is another process)."""
    children: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit() and (st := _stat(int(entry.name))) is not None:
            children.setdefault(st[0], []).append(int(entry.name))
    out: dict[int, str] = {}
    todo = [root]
    while todo:
        for child in children.get(todo.pop(), []):
            st = _stat(child)
            if st is not None and child not in out:
                out[child] = st[2]
                todo.append(child)
    return out


def survivors(tree: dict[int, str]) -> list[int]:
    """The processes of ``tree`` still running (zombies are dead: only their entry is left)."""
    return [
        pid for pid, start in tree.items() if (st := _stat(pid)) and st[2] == start and st[1] != "Z"
    ]


def start_compare(tmp_path: Path, samples: int, *extra: str) -> subprocess.Popen[str]:
    (tmp_path / "env.toml").write_text(ENV)
    (tmp_path / "mppi_k.toml").write_text(MPPI.format(samples=samples))
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), str(ROOT / "tests")]))
    argv = [sys.executable, "-m", "smppi_gym.cli", "compare", "--env-preset"]
    argv += [str(tmp_path / "env.toml"), "--agents", str(tmp_path / "mppi_k.toml")]
    argv += ["--out", str(tmp_path / "out"), "--no-figures", *extra]
    return subprocess.Popen(
        argv,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=_default_sigint,
    )


def _default_sigint() -> None:
    """A shell without job control starts background jobs with SIGINT ignored, and Python keeps
    an ignored SIGINT ignored: under ``.ci/run &`` the Ctrl-C test's signal did nothing and the
    run finished with 0. The child starts with the default disposition instead, as from a
    terminal."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def wait_for(condition, timeout: float, what: str, proc: subprocess.Popen[str]) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        if proc.poll() is not None:
            out, err = proc.communicate()
            pytest.fail(f"compare exited ({proc.returncode}) before {what}:\n{out}\n{err}")
        if time.monotonic() > deadline:
            proc.kill()
            pytest.fail(f"timed out waiting for {what}")
        time.sleep(0.2)


def workers_running(proc: subprocess.Popen[str], count: int, marker: bytes) -> bool:
    """``count`` processes of ``proc``'s tree have ``marker`` in their command line."""
    return sum(marker in _cmdline(pid) for pid in process_tree(proc.pid)) >= count


RAY_AGENTS = (b"ray::DashboardAgent", b"ray::RuntimeEnvAgent")
"""Ray's node agents: they exit on their own once the raylet has died, but only after Ray's
60 s attempt to report that death to the (dead) GCS."""


def _cmdline(pid: int) -> bytes:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return b""


def kill_and_check(
    proc: subprocess.Popen[str],
    settle: float = 1.0,
    within: float = 10.0,
    spare: tuple[bytes, ...] = (),
) -> None:
    """SIGKILL ``proc`` once its workers are inside an episode; every process of its tree but
    those whose command line holds one of ``spare`` must be gone ``within`` seconds."""
    time.sleep(settle)
    tree = process_tree(proc.pid)
    assert tree
    proc.send_signal(signal.SIGKILL)
    proc.wait()

    def left() -> dict[int, bytes]:  # an agent names itself once started: read it now
        alive = {p: _cmdline(p) for p in survivors(tree)}
        return {p: c[:80] for p, c in alive.items() if not any(s in c for s in spare)}

    deadline = time.monotonic() + within
    while left() and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not left(), f"processes outlived the killed comparison: {left()}"


def test_sigkill_of_the_comparison_leaves_no_worker_running(tmp_path):
    proc = start_compare(tmp_path, 1000, "--workers", "2")
    wait_for(lambda: workers_running(proc, 2, b"spawn_main"), 120, "two workers", proc)
    kill_and_check(proc)


def _ray_kill_test(tmp_path: Path, within: float, spare: tuple[bytes, ...]) -> None:
    pytest.importorskip("ray")
    proc = start_compare(tmp_path, 1000, "--workers", "2", "--backend", "ray")
    # Ray names a worker after its task once it runs one (a worker killed while it still
    # connects lingers until Ray's own timeouts, like the agents)
    wait_for(lambda: workers_running(proc, 2, b"ray::run_spec"), 180, "two Ray tasks", proc)
    kill_and_check(proc, settle=1.0, within=within, spare=spare)


def test_sigkill_of_a_ray_comparison_stops_its_workers_and_its_instance(tmp_path):
    """The local instance the runner starts shares the driver's fate (Ray starts it with
    PR_SET_PDEATHSIG on Linux): GCS, raylet and workers die at once."""
    _ray_kill_test(tmp_path, within=10.0, spare=RAY_AGENTS)


@pytest.mark.slow
def test_sigkill_of_a_ray_comparison_leaves_no_ray_process_after_a_minute(tmp_path):
    _ray_kill_test(tmp_path, within=90.0, spare=())


def test_ctrl_c_prints_one_line_and_keeps_the_finished_episodes(tmp_path):
    # K = 1000 keeps each episode a few seconds long (at K = 32 the run sometimes finished
    # between the first saved episode and the signal on an idle machine).
    proc = start_compare(tmp_path, 1000, "--workers", "2")
    folder = tmp_path / "out" / "episodes"
    wait_for(lambda: len(list(folder.glob("*.npz"))) >= 1, 180, "a finished episode", proc)
    tree = process_tree(proc.pid)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err
    lines = [line for line in err.splitlines() if line.strip()]
    assert lines == [f"smppi-gym: interrupted; finished episodes are kept in {tmp_path / 'out'}"]
    kept = sorted(folder.glob("*.npz"))
    assert 1 <= len(kept) < EPISODES
    for path in kept:
        assert len(load_episode(path).costs) > 0
    time.sleep(1.0)
    assert not survivors(tree)
