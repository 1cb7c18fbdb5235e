"""Resumed and shared output folders, and arguments checked before any episode runs: an episode
is resumed only while everything it depends on is unchanged; another run's episodes are never
overwritten; one run at a time writes a folder; every file, figures included, is written
complete or not at all; outputs describe the run that wrote them."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from compare_helpers import TINY_ENV as ENV
from compare_helpers import TINY_MPPI as MPPI

from smppi_gym.cli import main
from smppi_gym.compare import run_comparison

ROOT = Path(__file__).resolve().parent.parent
POLICIES = ROOT / "smppi_gym" / "policies"
FLAKY = """[default]
kind = "python"
label = "flaky"
entry_point = "compare_helpers:make_flaky"
kwargs = {{ bad_seed = {bad_seed}, mode = "raise" }}
"""


@pytest.fixture
def setup(tmp_path: Path) -> tuple[Path, str, str]:
    (tmp_path / "env.toml").write_text(ENV.format(steps=12))
    (tmp_path / "mppi_t.toml").write_text(MPPI)
    return tmp_path, str(tmp_path / "env.toml"), str(tmp_path / "mppi_t.toml")


def cli(tmp: Path, env: str, agents: list[str], *extra: str) -> list[str]:
    return ["compare", "--env-preset", env, "--agents", *agents, "--out", str(tmp / "out"), *extra]


# --- resume: an episode's identity covers everything it depends on ---


def retrain_in_place(policy: Path) -> None:
    """Overwrite ``policy`` (and its metadata's sha256) with a policy whose mean action is 0:
    the same file name, another policy."""
    import torch

    saved = torch.load(policy, weights_only=False)
    for key in ("actor.mu.weight", "actor.mu.bias"):
        saved["state_dict"][key] = torch.zeros_like(saved["state_dict"][key])
    torch.save(saved, policy)
    meta_file = policy.with_suffix(".json")
    meta = json.loads(meta_file.read_text())
    meta["weights_sha256"] = hashlib.sha256(policy.read_bytes()).hexdigest()
    meta_file.write_text(json.dumps(meta))


def test_a_policy_retrained_in_place_reruns_its_episodes_and_says_why(setup, capsys):
    tmp, env, _ = setup
    policy = tmp / "policy" / "sac_here.pt"
    policy.parent.mkdir()
    for suffix in (".pt", ".json"):
        shutil.copy(POLICIES / f"pendulum_swingup_sac{suffix}", policy.with_suffix(suffix))
    agent = tmp / "sac_here.toml"
    agent.write_text(f'extends = "sac"\n["smppi_gym/PendulumSwingUp-v0"]\npolicy = "{policy}"\n')
    assert main(cli(tmp, env, [str(agent)], "--workers", "1", "--no-figures")) == 0
    before = np.load(tmp / "out" / "actions.npz")["sac_here__s0__o0/actions"]
    assert np.abs(before).max() > 0.1
    capsys.readouterr()
    retrain_in_place(policy)
    assert main(cli(tmp, env, [str(agent)], "--workers", "1", "--no-figures")) == 0
    out = capsys.readouterr().out
    assert "rerunning 1 episode(s)" in out and f"file {policy.resolve()} changed" in out
    assert "(1 episodes run, 0 already on disk" in out
    after = np.load(tmp / "out" / "actions.npz")["sac_here__s0__o0/actions"]
    np.testing.assert_allclose(after, 0.0, atol=1e-6)  # the new policy's result, not the old


def test_a_new_package_version_reruns_and_an_unchanged_run_resumes(setup, monkeypatch, capsys):
    from smppi_gym.runner import specs

    tmp, env, agent = setup
    first = run_comparison(env, [agent], tmp / "out", workers=1, figures=False)
    again = run_comparison(env, [agent], tmp / "out", workers=1, figures=False)
    assert (first.ran, again.ran, again.skipped) == (1, 0, 1)
    monkeypatch.setattr(specs, "__version__", "99.0")
    capsys.readouterr()
    third = run_comparison(env, [agent], tmp / "out", workers=1, figures=False)
    assert third.ran == 1
    assert "this is 99.0" in capsys.readouterr().out


def test_a_spec_records_the_files_its_agent_reads_with_their_sha256():
    from smppi_gym.presets import load_env_preset
    from smppi_gym.runner.checks import check_specs
    from smppi_gym.runner.specs import make_specs

    preset = load_env_preset("pendulum_compare")
    (spec,) = check_specs(make_specs(preset, ["sac"], seeds=[0], steps=3)[:1])
    policy = (POLICIES / "pendulum_swingup_sac.pt").resolve()
    assert spec.inputs[str(policy)] == hashlib.sha256(policy.read_bytes()).hexdigest()
    assert str(policy.with_suffix(".json")) in spec.inputs
    assert not [p for p in spec.inputs if "site-packages" in p or p.endswith(".py")]


# --- another run's episodes are never overwritten ---


def test_other_steps_into_the_same_folder_are_refused_and_keep_the_first_run(setup, capsys):
    tmp, env, agent = setup
    assert main(cli(tmp, env, [agent], "--workers", "1", "--no-figures")) == 0
    episode = tmp / "out" / "episodes" / "mppi_t__s0__o0.npz"
    kept = {p.name: p.read_bytes() for p in (tmp / "out").iterdir() if p.is_file()}
    kept_episode = episode.read_bytes()
    capsys.readouterr()
    assert main(cli(tmp, env, [agent], "--workers", "1", "--steps", "7")) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--out" in err[0] and "steps 12 there, 7 here" in err[0]
    assert episode.read_bytes() == kept_episode
    assert {p.name: p.read_bytes() for p in (tmp / "out").iterdir() if p.is_file()} == kept


# --- outputs describe the run that wrote them ---


def test_a_rerun_whose_every_episode_fails_removes_the_earlier_outputs(setup, capsys):
    tmp, env, _ = setup
    flaky = tmp / "flaky.toml"
    flaky.write_text(FLAKY.format(bad_seed=1))
    assert main(cli(tmp, env, [str(flaky)], "--workers", "1", "--trusted")) == 0
    for name in ("episodes.csv", "actions.npz", "costs.png", "spectra.png"):
        assert (tmp / "out" / name).is_file(), name
    flaky.write_text(FLAKY.format(bad_seed=0))  # the preset changed: the episode reruns, fails
    capsys.readouterr()
    assert main(cli(tmp, env, [str(flaky)], "--workers", "1", "--trusted")) == 1
    out, err = capsys.readouterr()
    for name in ("episodes.csv", "actions.npz", "costs.png", "actions.png", "spectra.png"):
        assert not (tmp / "out" / name).exists(), name
    wrote, removed = out.splitlines()[-1].split("; ")
    assert "episodes.csv" not in wrote and removed.startswith("removed the earlier run's")
    assert "0 episodes run" in out and "1 failed" in out and "FAILED episode flaky__s0__o0" in err
    summary = json.loads((tmp / "out" / "summary.json").read_text())
    assert summary["episodes_finished"] == 0 and summary["outputs"] == []
    assert not list((tmp / "out" / "episodes").glob("*.npz"))  # the stale episode is gone too


def test_a_rerun_without_figures_removes_the_figures_of_the_earlier_run(setup):
    tmp, env, agent = setup
    first = run_comparison(env, [agent], tmp / "out", workers=1, progress=False)
    assert "costs.png" in first.outputs and (tmp / "out" / "costs.png").is_file()
    second = run_comparison(env, [agent], tmp / "out", workers=1, progress=False, figures=False)
    assert set(second.removed) == {"costs.png", "actions.png", "spectra.png"}
    assert not (tmp / "out" / "costs.png").exists() and (tmp / "out" / "episodes.csv").is_file()


@pytest.mark.filterwarnings("ignore:No artists with labels")  # no required method in the figure
def test_a_pendulum_study_whose_every_episode_fails_exits_1_and_removes_its_outputs(setup, capsys):
    tmp, _, _ = setup
    flaky = tmp / "flaky.toml"
    flaky.write_text(FLAKY.format(bad_seed=1))
    argv = ["pendulum-study", "--quick", "--methods", str(flaky), "--steps", "20", "--workers"]
    argv += ["1", "--no-progress", "--trusted", "--out", str(tmp / "study")]
    assert main(argv) == 0
    outputs = ["episodes.csv", "costs.npz", "table.md", "pendulum_costs_online_mlp.png"]
    assert all((tmp / "study" / name).is_file() for name in outputs)
    flaky.write_text(FLAKY.format(bad_seed=0))
    capsys.readouterr()
    assert main(argv) == 1  # episodes failed: not bad input
    last = capsys.readouterr().err.strip().splitlines()[-1]
    assert last.startswith("smppi-gym: 7 study episode(s) failed: flaky__online_mlp__s0__o0")
    assert not [name for name in outputs if (tmp / "study" / name).exists()]


def test_a_kart_study_whose_every_episode_fails_removes_its_outputs(setup):
    from smppi_gym.presets import load_env_preset
    from smppi_gym.runner.outputs import EpisodesFailed
    from smppi_gym.runner.specs import make_specs
    from smppi_gym.studies import kart

    tmp, env, _ = setup
    (tmp / "flaky.toml").write_text(FLAKY.format(bad_seed=0))
    folder = tmp / "validation"
    folder.mkdir()
    for name in ("episodes.csv", "table.md", "kart_paths_learned.png", "notes.txt"):
        (folder / name).write_text("an earlier run")
    specs = make_specs(load_env_preset(env), [str(tmp / "flaky.toml")])
    with pytest.raises(EpisodesFailed, match="every study episode failed: flaky__s0__o0"):
        kart._run(specs, folder / "episodes", 1, "local", False, kart.OUTPUTS, trusted=True)
    assert sorted(p.name for p in folder.iterdir() if p.is_file()) == ["notes.txt"]


def test_study_sizes_are_checked_before_anything_runs():
    from smppi_gym.studies import kart

    for size, message in [
        (kart.StudySize(steps=0), "steps must be a positive integer, got 0"),
        (kart.StudySize(tuning_steps=-5), "tuning_steps must be a positive integer, got -5"),
    ]:
        with pytest.raises(ValueError, match=message):
            kart.study_preset("validation", size, tuning="tuning" in message)
    with pytest.raises(ValueError, match="seeds must be distinct"):
        kart.study_preset("validation", kart.StudySize(), [1, 1])


# --- one run at a time per folder; temporary files ---


def hold_lock(out: Path) -> subprocess.Popen[str]:
    """A process holding ``out``'s lock until killed (returns once it holds it)."""
    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import sys, time\nfrom smppi_gym.runner.outputs import locked\n"
            "with locked(sys.argv[1]):\n    print('held', flush=True)\n    time.sleep(120)\n",
            str(out),
        ],
        stdout=subprocess.PIPE,
        text=True,
        env=dict(os.environ, PYTHONPATH=str(ROOT)),
    )
    assert holder.stdout is not None and holder.stdout.readline().strip() == "held"
    return holder


@pytest.mark.parametrize(
    "argv",
    [
        ["pendulum-study", "--quick", "--steps", "20"],
        ["kart-study", "--quick"],
        ["collect-data", "--duration", "1"],
        ["train-rl", "--timesteps", "10"],
    ],
)
def test_every_command_refuses_an_out_in_use(tmp_path, capsys, argv):
    out = tmp_path / ("policy.pt" if argv[0] == "train-rl" else "out")
    holder = hold_lock(out)
    try:
        assert main([*argv, "--out", str(out)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and f"--out {out}: in use by another smppi-gym run" in err[0]
        assert not out.exists()
    finally:
        holder.kill()
        holder.wait()


def test_a_second_run_into_a_folder_in_use_exits_2_naming_it(setup, capsys):
    tmp, env, agent = setup
    out = tmp / "out"
    holder = hold_lock(out)
    try:
        assert main(cli(tmp, env, [agent], "--workers", "1", "--no-figures")) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and f"--out {out}" in err[0] and "in use by another" in err[0]
        assert f"pid {holder.pid}" in err[0]
        assert not list(out.glob("episodes/*.npz"))
    finally:
        holder.kill()
        holder.wait()
    assert main(cli(tmp, env, [agent], "--workers", "1", "--no-figures")) == 0  # released
    assert not [p.name for p in tmp.iterdir() if p.name.endswith(".lock")]  # removed when let go


def test_temporary_files_are_unique_and_removed_on_failure_and_after_a_kill(tmp_path):
    from smppi_gym.runner.outputs import locked, write_atomic

    target = tmp_path / "table.md"
    target.write_text("old")

    def nested(f):  # another writer of the same file while this one writes
        f.write(b"outer")
        write_atomic(target, lambda g: g.write(b"inner"))

    write_atomic(target, nested)
    assert target.read_bytes() == b"outer"

    def full_disk(f):
        f.write(b"part")
        raise OSError(28, "No space left on device")

    with pytest.raises(OSError, match="No space"):
        write_atomic(target, full_disk)
    assert target.read_bytes() == b"outer"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["table.md"]
    (tmp_path / ".actions.npz.k1ll3d.tmp").write_bytes(b"left by a killed run")
    with locked(tmp_path):
        assert sorted(p.name for p in tmp_path.iterdir()) == ["table.md"]


def test_a_figure_that_fails_half_written_leaves_no_partial_png(setup, monkeypatch):
    import matplotlib.figure

    from smppi_gym.runner.episodes import load_episode
    from smppi_gym.runner.figures import plot_figures

    tmp, env, agent = setup
    run_comparison(env, [agent], tmp / "out", workers=1, progress=False)
    png = tmp / "out" / "costs.png"
    good = png.read_bytes()
    episodes = [load_episode(p) for p in (tmp / "out" / "episodes").glob("*.npz")]

    def dies_mid_write(self, fname, **kwargs):
        with open(fname, "wb") if isinstance(fname, (str, Path)) else _Keep(fname) as f:
            f.write(b"\x89PNG")
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", dies_mid_write)
    with pytest.raises(OSError):
        plot_figures(episodes, tmp / "out")
    assert png.read_bytes() == good
    assert not [p.name for p in (tmp / "out").iterdir() if p.name.endswith(".tmp")]


class _Keep:
    """A file object used as a context manager without closing it."""

    def __init__(self, f):
        self.f = f

    def __enter__(self):
        return self.f

    def __exit__(self, *exc):
        return False


# --- arguments checked before any episode runs: exit 2, one line naming the flag ---


@pytest.mark.parametrize(
    ("extra", "flag", "accepts"),
    [
        (["--steps", "0"], "--steps", "integer >= 1"),
        (["--steps", "-5"], "--steps", "integer >= 1"),
        (["--workers", "-3"], "--workers", "integer >= 1"),
        (["--seeds", "-1"], "--seeds", "integer >= 0"),
        (["--seeds", "0", "0"], "--seeds", "at most once"),
        (["--seeds", "x"], "--seeds", "integer >= 0"),
    ],
)
@pytest.mark.parametrize("command", ["compare", "pendulum-study", "kart-study"])
def test_a_bad_number_exits_2_in_one_line_before_anything_runs(
    tmp_path, capsys, command, extra, flag, accepts
):
    out = tmp_path / "out"
    assert main([command, "--out", str(out), *extra]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"argument {flag}" in err[0] and accepts in err[0], err
    assert not out.exists() and not list(tmp_path.iterdir())


@pytest.mark.parametrize(
    "argv",
    [
        ["train-rl", "--timesteps", "0"],
        ["train-rl", "--seed", "-1"],
        ["collect-data", "--duration", "0"],
        ["collect-data", "--mu", "nan"],
        ["train-model", "--epochs", "0"],
        ["dagger", "--rounds", "-1"],
        ["model-errors", "--model", "a=b", "--steps", "0"],
    ],
)
def test_other_commands_check_their_numbers_too(tmp_path, capsys, argv):
    assert main([*argv, "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"argument {argv[-2]}" in err[0]
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize("command", ["compare", "pendulum-study", "kart-study", "collect-data"])
def test_an_out_folder_under_a_file_exits_2_naming_out(tmp_path, capsys, command):
    (tmp_path / "file").write_text("x")
    assert main([command, "--out", str(tmp_path / "file" / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "argument --out" in err[0] and "is a file" in err[0]


def test_an_out_folder_on_a_read_only_file_system_exits_2_naming_out(tmp_path, capsys, monkeypatch):
    from smppi_gym.runner import outputs

    real_access = os.access  # as on a read-only mount: access(W_OK) fails with EROFS

    def read_only(path, mode, **kw):
        return False if mode & os.W_OK and Path(path) == tmp_path else real_access(path, mode)

    monkeypatch.setattr(outputs.os, "access", read_only)
    assert main(["compare", "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "argument --out" in err[0] and "cannot write" in err[0]


def test_the_python_api_refuses_bad_steps_seeds_workers_and_out(setup):
    tmp, env, agent = setup
    (tmp / "file").write_text("x")
    for kwargs, message in [
        ({"steps": 0}, "steps must be a positive integer, got 0"),
        ({"seeds": [0, 0]}, "seeds must be distinct, got 0 more than once"),
        ({"seeds": [-1]}, "seeds must be integers >= 0, got -1"),
        ({"workers": -3}, "workers must be at least 1, got -3"),
    ]:
        with pytest.raises(ValueError, match=message):
            run_comparison(env, [agent], tmp / "out", progress=False, **kwargs)
    with pytest.raises(ValueError, match=r"--out .*cannot"):
        run_comparison(env, [agent], tmp / "file" / "out", workers=1, progress=False)
    assert not (tmp / "out").exists()


@pytest.mark.parametrize("command", ["pendulum-study", "kart-study"])
def test_a_missing_or_malformed_tuned_file_exits_2_with_one_line(tmp_path, capsys, command):
    (tmp_path / "bad.json").write_text('{"not chosen": 1}')
    for tuned, why in [
        (tmp_path / "missing.json", "FileNotFoundError"),
        (tmp_path / "bad.json", "KeyError"),
    ]:
        argv = [command, "--tuned", str(tuned), "--out", str(tmp_path / "out")]
        assert main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and f"--tuned {tuned}: not a {command} tuning.json" in err[0]
        assert why in err[0]
    assert not (tmp_path / "out").exists()
