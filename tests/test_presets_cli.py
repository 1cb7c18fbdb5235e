import subprocess
import sys
from pathlib import Path

import pytest

from smppi_gym.cli import main
from smppi_gym.control import MPPIConfig, config_from_dict
from smppi_gym.presets import (
    PRESET_ROOT,
    agent_kind,
    load_agent_file,
    load_agent_preset,
    load_env_preset,
    load_toml,
    preset_names,
    resolve_agent_table,
)

ROOT = Path(__file__).resolve().parent.parent


AGENT_PRESETS = [
    *("mppi", "mppi_action_cost", "mppi_sgf_control", "mppi_sgf_noise", "mppi_mu"),
    *("smppi", "smppi_explore", "smppi_last_action", "smppi_no_omega", "smppi_offset"),
    *("smppi_mu", "smppi_mu_low", "mppi_mu_low", "smppi_assumed", "mppi_assumed"),
    *("smppi_estimated", "mppi_estimated", "smppi_no_omega_estimated"),
    *("mppi_action_cost_estimated", "mppi_sgf_noise_estimated", "mppi_sgf_control_estimated"),
    *("sac", "sac_heldout", "sac_blind", "td3", "ppo"),
    *("reference_driver", "reference_driver_blind"),
]
ENV_PRESETS = [
    "kart_low",
    "kart_mpc_short",
    "kart_rain",
    "kart_study",
    "kart_study_appendix",
    "kart_tiny",
    "kart_tuning",
    "kart_validation",
    "pendulum_compare",
    "pendulum_swingup",
]


def test_the_package_ships_the_top_level_preset_folders():
    assert preset_names("agents") == sorted(AGENT_PRESETS)
    assert preset_names("envs") == sorted(ENV_PRESETS)
    for kind in ("agents", "envs"):
        top = sorted(p.name for p in (ROOT / kind).glob("*.toml"))
        assert sorted(p.name for p in (PRESET_ROOT / kind).glob("*.toml")) == top
        for name in top:  # the same bytes: the package reads the top-level files themselves
            assert (PRESET_ROOT / kind / name).read_bytes() == (ROOT / kind / name).read_bytes()


def test_the_wheel_globs_cover_every_preset_file():
    from fnmatch import fnmatch

    package_data = load_toml(ROOT / "pyproject.toml")["tool"]["setuptools"]["package-data"]
    globs = package_data["smppi_gym"]
    for kind in ("agents", "envs"):
        for file in (PRESET_ROOT / kind).glob("*.toml"):
            rel = file.relative_to(PRESET_ROOT.parent).as_posix()
            assert any(fnmatch(rel, g) for g in globs), rel


@pytest.mark.parametrize("env_id", ["smppi_gym/PendulumSwingUp-v0", "smppi_gym/KartTrack-v0"])
@pytest.mark.parametrize("name", AGENT_PRESETS)
def test_agent_presets_resolve_by_name_as_from_their_file(name, env_id):
    from_file = resolve_agent_table(load_agent_file(ROOT / "agents" / f"{name}.toml"), env_id, name)
    assert load_agent_preset(name, env_id) == (name, from_file)
    if agent_kind(from_file) == "mpc":  # the controller fields are valid config fields
        from smppi_gym.control import SMPPIConfig

        config_from_dict(
            MPPIConfig if from_file["controller"] == "mppi" else SMPPIConfig, from_file["config"]
        )


@pytest.mark.parametrize("name", ENV_PRESETS)
def test_env_presets_load_by_name_as_from_their_file(name):
    assert load_env_preset(str(ROOT / "envs" / f"{name}.toml")).__dict__ | {"name": name} == (
        load_env_preset(name).__dict__
    )


def test_env_specific_table_overrides_default(tmp_path):
    path = tmp_path / "agent.toml"
    path.write_text(
        '[default]\ncontroller = "mppi"\n[default.config]\nnum_samples = 10\nhorizon = 4\n'
        '["Pendulum-v1".config]\nnum_samples = 20\n'
    )
    _, table = load_agent_preset(str(path), "Pendulum-v1")
    assert table["config"] == {"num_samples": 20, "horizon": 4}
    _, table = load_agent_preset(str(path), "smppi_gym/PendulumSwingUp-v0")
    assert table["config"]["num_samples"] == 10


def test_unknown_keys_list_the_valid_ones(tmp_path):
    with pytest.raises(ValueError, match=r"unknown key\(s\) \['num_sample'\].*num_samples"):
        config_from_dict(MPPIConfig, {"num_sample": 3})
    path = tmp_path / "agent.toml"
    path.write_text('[default]\ncontroller = "mppi"\nspeed = 3\n')
    with pytest.raises(ValueError, match=r"\['speed'\].*valid keys: \['controller'"):
        load_agent_preset(str(path), "Pendulum-v1")
    env = tmp_path / "env.toml"
    env.write_text('env_id = "Pendulum-v1"\nepisodes = 3\n')
    with pytest.raises(ValueError, match=r"\['episodes'\].*env_id"):
        load_env_preset(str(env))
    with pytest.raises(ValueError, match="unknown agent preset"):
        load_agent_preset("nope", "Pendulum-v1")


def test_cli_help_lists_subcommands():
    out = subprocess.run(
        [sys.executable, "-m", "smppi_gym.cli", "--help"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    assert "pendulum-study" in out


def test_cli_smoke_run_writes_outputs(tmp_path, capsys):
    rc = main(
        [
            "pendulum-study",
            "--quick",
            "--steps",
            "40",
            "--methods",
            "mppi",
            "smppi",
            "--workers",
            "1",
            "--out",
            str(tmp_path),
        ]
    )
    assert rc == 0
    for name in ("episodes.csv", "table.md", "costs.npz", "pendulum_costs_online_mlp.png"):
        assert (tmp_path / name).stat().st_size > 0
    lines = (tmp_path / "episodes.csv").read_text().strip().splitlines()
    assert len(lines) == 1 + 2 * 7
    assert "| MPPI |" in capsys.readouterr().out
    table = (tmp_path / "table.md").read_text()
    (tmp_path / "table.md").unlink()
    assert main(["pendulum-study", "--replot", "--out", str(tmp_path)]) == 0
    assert (tmp_path / "table.md").read_text() == table


def test_cli_reports_bad_preset_as_error(tmp_path, capsys):
    bad = tmp_path / "env.toml"
    bad.write_text('env_id = "smppi_gym/PendulumSwingUp-v0"\nsteps = 0\n')
    assert main(["pendulum-study", "--env-preset", str(bad), "--out", str(tmp_path)]) == 2
    assert "steps" in capsys.readouterr().err


def test_cli_tuning_refuses_fewer_than_three_tuning_seeds(tmp_path, capsys):
    # Protocol v2 (studies/pendulum_tuning.py) needs >= 3 tuning seeds; --quick waives it
    # (tests/test_pendulum_study_v2.py runs that end to end).
    args = ["pendulum-study", "--tune", "--steps", "20", "--methods", "mppi"]
    rc = main([*args, "--tuning-seeds", "7", "--out", str(tmp_path)])
    assert rc == 2
    assert "at least 3" in capsys.readouterr().err
    assert not (tmp_path / "tuning.json").exists()
