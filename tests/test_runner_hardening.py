"""The comparison runner under failing agents, bad presets and killed runs (#11 items 2, 3, 5)."""

import csv
import json
import re
from pathlib import Path

import numpy as np
import pytest
from compare_helpers import TINY_ENV as ENV
from compare_helpers import TINY_MPPI as MPPI
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from smppi_gym.cli import main
from smppi_gym.compare import NonFiniteCommandsWarning, run_comparison
from smppi_gym.runner.backends import Execution

NAN_MPC = """[default]
kind = "python"
label = "NaN model"
entry_point = "compare_helpers:make_nan_mpc"
"""


@pytest.fixture
def nan_setup(tmp_path: Path) -> tuple[Path, str, list[str]]:
    (tmp_path / "env.toml").write_text(ENV.format(steps=12))
    (tmp_path / "nan_mpc.toml").write_text(NAN_MPC)
    (tmp_path / "mppi_s.toml").write_text(MPPI)
    return (
        tmp_path,
        str(tmp_path / "env.toml"),
        [str(tmp_path / n) for n in ("nan_mpc.toml", "mppi_s.toml")],
    )


def test_a_model_that_returns_nan_is_counted_shown_and_warned_about(nan_setup):
    tmp, env, agents = nan_setup
    with pytest.warns(NonFiniteCommandsWarning, match="'nan_mpc': 12 of 12 commands"):
        res = run_comparison(
            env, agents, tmp / "out", workers=1, progress=False, figures=False, trusted=True
        )
    assert len(res.warnings) == 1 and "nan_mpc" in res.warnings[0]
    assert res.summary["warnings"] == res.warnings
    # what made it look perfect: zero actions throughout
    np.testing.assert_array_equal(
        np.load(tmp / "out" / "actions.npz")["nan_mpc__s0__o0/actions"], 0.0
    )
    rows = {r["agent"]: r for r in csv.DictReader((tmp / "out" / "episodes.csv").open())}
    assert rows["nan_mpc"]["nonfinite_commands"] == "12"
    assert rows["mppi_s"]["nonfinite_commands"] == "0"
    header, _, *lines = [
        [c.strip() for c in line.strip("|").split("|")] for line in res.table.splitlines()
    ]
    col = header.index("non-finite cmds")
    cells = {row[0]: row[col] for row in lines}
    assert cells == {"NaN model": "12", "MPPI": "0"}
    summary = json.loads((tmp / "out" / "summary.json").read_text())
    assert summary["per_agent"]["nan_mpc"]["nonfinite_commands"]["mean"] == 12.0
    # the count survives the episode file (a resumed run reads it back)
    with pytest.warns(NonFiniteCommandsWarning):
        again = run_comparison(
            env, agents, tmp / "out", workers=1, progress=False, figures=False, trusted=True
        )
    assert again.ran == 0 and again.warnings == res.warnings


def test_cli_prints_the_nan_warning_and_no_figures_claim_under_no_figures(nan_setup, capsys):
    tmp, env, agents = nan_setup
    argv = ["compare", "--env-preset", env, "--agents", *agents, "--out", str(tmp / "o")]
    assert main([*argv, "--workers", "1", "--no-figures", "--trusted"]) == 0
    out, err = capsys.readouterr()
    assert "figures" not in out.splitlines()[-1]
    assert [line for line in err.splitlines() if line.startswith("WARNING: agent 'nan_mpc'")]
    assert "mppi_s" not in err


# --- presets checked before the first episode (#11 item 5) ---

SMPPI_FIELDS = {
    "num_samples": 16,
    "horizon": 5,
    "temperature": 10.0,
    "noise_sigma": 400.0,
    "derivative_low": -160.0,
    "derivative_high": 160.0,
    "action_low": -2.0,
    "action_high": 2.0,
    "dt": 0.05,
    "zero_mean_fraction": 0.01,
}


def toml_value(value: object) -> str:
    """``value`` as a TOML value (enough for the scalars, lists and tables used here)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return (
            "nan"
            if value != value
            else ("inf" if value > 0 else "-inf")
            if abs(value) == float("inf")
            else repr(value)
        )
    if isinstance(value, (int, str)):
        return json.dumps(value)
    if isinstance(value, list):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{ " + ", ".join(f"{k} = {toml_value(v)}" for k, v in value.items()) + " }"
    raise TypeError(value)


def write_smppi(path: Path, **config: object) -> str:
    lines = ["[default]", 'controller = "smppi"', 'label = "SMPPI"', 'model = "analytic"']
    lines.append("[default.config]")
    lines += [f"{k} = {toml_value(v)}" for k, v in (SMPPI_FIELDS | config).items()]
    path.write_text("\n".join(lines) + "\n")
    return str(path)


def write_env(path: Path, **fields: object) -> str:
    table = {"env_id": "smppi_gym/PendulumSwingUp-v0", "steps": 5, "seeds": [0]} | fields
    path.write_text("".join(f"{k} = {toml_value(v)}\n" for k, v in table.items()))
    return str(path)


@pytest.mark.parametrize(
    ("field", "value", "error"),
    [
        ("temperature", "10", TypeError),
        ("dt", "0.05", TypeError),
        ("zero_mean_fraction", "0.01", TypeError),
        ("num_samples", True, TypeError),
        ("noise_sigma", "1.0", TypeError),
        ("action_low", -50.0, ValueError),
        ("action_high", 50.0, ValueError),
        ("action_low", [-2.0, -2.0, -2.0], ValueError),
        ("derivative_high", [1.0, 2.0], ValueError),
        ("integration", "sideways", ValueError),
        ("noise_sigma", [], ValueError),
        ("omega", [[1.0, 0.0]], ValueError),
    ],
)
def test_bad_agent_config_fails_the_run_before_any_episode(tmp_path, field, value, error):
    good = write_smppi(tmp_path / "good.toml")
    bad = write_smppi(tmp_path / "bad.toml", **{field: value})
    env = write_env(tmp_path / "env.toml")
    with pytest.raises(error) as info:
        run_comparison(env, [good, bad], tmp_path / "out", workers=1, progress=False)
    message = str(info.value)
    assert bad in message and ".config" in message and field in message
    assert not list((tmp_path / "out").glob("episodes/*.npz"))  # the good agent did not run


def test_pendulum_bounds_of_50_name_the_action_space(tmp_path):
    bad = write_smppi(tmp_path / "bad.toml", action_low=-50.0, action_high=50.0)
    with pytest.raises(ValueError, match=r"action_low: \[-50.0\] must lie inside the env's action"):
        run_comparison(write_env(tmp_path / "env.toml"), [bad], tmp_path / "out", progress=False)


@pytest.mark.parametrize(
    ("field", "value", "error", "message"),
    [
        ("seeds", 5, TypeError, "seeds must be a list of integers"),
        ("seeds", [0, "1"], TypeError, "seeds must be a list of integers"),
        ("tuning_seeds", [True], TypeError, "tuning_seeds must be a list of integers"),
        ("steps", "ten", TypeError, "steps must be a positive integer"),
        ("steps", 0, ValueError, "steps must be a positive integer"),
        ("env_id", "smppi_gym/NoSuchEnv-v0", ValueError, "not a registered gymnasium env"),
        ("env_id", 3, TypeError, "env_id must be a string"),
        ("kwargs", 3, TypeError, "kwargs must be a table"),
        ("reset_options", {"theta_dot": 1.0}, TypeError, "reset_options must be a list of tables"),
        ("seeds", [], ValueError, "must not be empty"),
    ],
)
def test_bad_env_preset_fields_name_the_file_and_the_key(tmp_path, field, value, error, message):
    from smppi_gym.presets import load_env_preset

    path = write_env(tmp_path / "env.toml", **{field: value})
    with pytest.raises(error, match=message) as info:
        load_env_preset(path)
    assert path in str(info.value)


@pytest.mark.parametrize(
    ("fields", "error", "message"),
    [
        ({"kwargs": {"mass": 2.0}}, TypeError, "mass"),
        ({"kwargs": {"render_mode": "film"}}, ValueError, "render_mode"),
        ({"kwargs": {"render_mode": 0.0}}, TypeError, "render_mode"),
        ({"reset_options": [{"theta_dot": "abc"}]}, TypeError, "theta_dot"),
        ({"reset_options": [{}, {"spin": 1.0}]}, ValueError, "spin"),
    ],
)
def test_bad_env_kwargs_and_reset_options_fail_before_any_episode(tmp_path, fields, error, message):
    env = write_env(tmp_path / "env.toml", **fields)
    with pytest.raises(error, match=message) as info:
        run_comparison(env, [write_smppi(tmp_path / "a.toml")], tmp_path / "out", progress=False)
    assert env in str(info.value)
    assert not list((tmp_path / "out").glob("episodes/*.npz"))


def test_cli_reports_a_preset_type_error_in_one_line(tmp_path, capsys):
    bad = write_smppi(tmp_path / "bad.toml", temperature="10")
    argv = ["compare", "--env-preset", write_env(tmp_path / "env.toml"), "--agents", bad]
    assert main([*argv, "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("smppi-gym: error: ") and "temperature" in err[0]


# --- fuzz: every rejection is a ValueError/TypeError naming the field and the file ---


SCALARS = st.one_of(
    st.booleans(),
    st.integers(-5, 3000),
    st.floats(allow_nan=True, allow_infinity=True, width=32),
    st.text(alphabet="abc019.-e", max_size=5),
)
VALUES = st.one_of(
    SCALARS, st.lists(SCALARS, max_size=3), st.lists(st.lists(SCALARS, max_size=2), max_size=2)
)
CONFIG_FIELDS = sorted(
    {"seed", "omega", "integration", "include_last_action", "control_cost_weight", "initial_action"}
    | set(SMPPI_FIELDS)
)
ENV_FIELDS = ["steps", "seeds", "tuning_seeds", "reset_options", "kwargs", "env_id"]
ENV_VALUES = st.one_of(
    VALUES,
    st.dictionaries(
        st.sampled_from(["theta", "theta_dot", "render_mode", "spin"]), SCALARS, max_size=2
    ),
    st.lists(
        st.dictionaries(st.sampled_from(["theta", "theta_dot", "x"]), SCALARS, max_size=2),
        max_size=2,
    ),
)


def check_rejection(err: Exception, names: list[str], file: str) -> None:
    """A ValueError/TypeError naming the file and one of ``names``."""
    assert isinstance(err, (ValueError, TypeError)), repr(err)
    assert file in str(err) and any(n in str(err) for n in names), str(err)


@settings(
    max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(field=st.sampled_from(CONFIG_FIELDS), value=VALUES)
def test_fuzz_agent_config_values_are_rejected_by_field_and_file(tmp_path, field, value):
    from smppi_gym.presets import load_env_preset
    from smppi_gym.runner.checks import check_specs
    from smppi_gym.runner.specs import make_specs

    agent = write_smppi(tmp_path / "fuzz.toml", **{field: value})
    preset = load_env_preset(write_env(tmp_path / "env.toml"))
    try:
        check_specs(make_specs(preset, [agent]), preset.origin)
    except Exception as err:
        check_rejection(err, [field], agent)


@settings(
    max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(field=st.sampled_from(ENV_FIELDS), value=ENV_VALUES)
def test_fuzz_env_preset_values_are_rejected_by_field_and_file(tmp_path, field, value):
    from smppi_gym.presets import load_env_preset
    from smppi_gym.runner.checks import check_specs
    from smppi_gym.runner.specs import make_specs

    path = write_env(tmp_path / "env.toml", **{field: value})
    agent = write_smppi(tmp_path / "a.toml")
    try:
        preset = load_env_preset(path)
        check_specs(make_specs(preset, [agent], steps=5), preset.origin)
    except Exception as err:
        # the env's own checks name their kwarg or option (a key inside the field's table)
        names = [field, *(value if isinstance(value, dict) else {})]
        if isinstance(value, list):
            names += [k for v in value if isinstance(v, dict) for k in v]
        check_rejection(err, names, path)


def test_figure_titles_read_as_text_and_axes_carry_units(nan_setup):
    from smppi_gym.runner.figures import _Legend, option_text

    assert option_text({"theta_dot": -2.0}) == "theta_dot = -2"
    assert option_text({"theta": 3.14159, "theta_dot": 0.5}) == "theta = 3.14159, theta_dot = 0.5"
    assert option_text({}) == "default reset"
    tmp, env, agents = nan_setup
    with pytest.warns(NonFiniteCommandsWarning):
        run_comparison(
            env, agents, tmp / "out", workers=1, progress=False, figures=False, trusted=True
        )
    from smppi_gym.runner.episodes import load_episode

    episodes = [load_episode(p) for p in sorted((tmp / "out" / "episodes").glob("*.npz"))]
    legend = _Legend(episodes)
    assert legend.action_labels == ["torque (N m)"]
    assert legend.option_text == {0: "theta_dot = 0.5"}


def test_an_observation_of_the_wrong_shape_points_at_agent_env_kwargs():
    from smppi_gym.agents import agent_env_kwargs, check_observation

    assert callable(agent_env_kwargs)
    with pytest.raises(ValueError, match=r"shape \(15,\), got \(6,\).*agent_env_kwargs"):
        check_observation(np.zeros(6), (15,), "sac")


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"backend": "dask"}, "backend must be 'local' or 'ray', got 'dask'"),
        ({"address": "10.0.0.1:6379"}, "--address needs --backend ray"),
        ({"workers": 0}, "workers must be at least 1, got 0"),
    ],
)
def test_a_bad_execution_setting_is_refused_naming_it(kwargs, message):
    with pytest.raises(ValueError, match=re.escape(message)):
        Execution(**kwargs)


def test_pendulum_study_refuses_an_address_without_ray_before_any_episode(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["pendulum-study", "--address", "10.0.0.1:6379", "--out", str(out)]) != 0
    assert "--address needs --backend ray" in capsys.readouterr().err
    assert not out.exists()
