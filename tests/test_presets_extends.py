"""``extends``: an agent preset as a variant of another, holding only what differs."""

from pathlib import Path

import pytest

from smppi_gym.presets import load_agent_file, load_agent_preset

KART_ID = "smppi_gym/KartTrack-v0"
PENDULUM_ID = "smppi_gym/PendulumSwingUp-v0"

PARENT = """
[default]
controller = "mppi"
label = "parent"
[default.config]
num_samples = 100
temperature = 10.0
update_law = "plain"
["smppi_gym/KartTrack-v0".config]
num_samples = 1000
"""


def _write(folder: Path, name: str, text: str) -> Path:
    path = folder / f"{name}.toml"
    path.write_text(text)
    return path


def test_a_variant_overrides_key_by_key_and_follows_its_parent(tmp_path):
    parent = _write(tmp_path, "parent", PARENT)
    child = _write(
        tmp_path,
        "child",
        'extends = "parent.toml"\n[default]\nlabel = "child"\n'
        '["smppi_gym/KartTrack-v0".config]\nupdate_law = "sgf_noise"\n',
    )
    _, pendulum = load_agent_preset(str(child), PENDULUM_ID)
    _, kart = load_agent_preset(str(child), KART_ID)
    assert pendulum["label"] == "child" and pendulum["config"]["update_law"] == "plain"
    assert kart["config"] == {"num_samples": 1000, "temperature": 10.0, "update_law": "sgf_noise"}
    assert "extends" not in load_agent_file(child)

    parent.write_text(PARENT.replace("temperature = 10.0", "temperature = 3.0"))
    assert load_agent_preset(str(child), KART_ID)[1]["config"]["temperature"] == 3.0


def test_extends_chains_and_resolves_a_shipped_name_from_any_folder(tmp_path):
    middle = _write(tmp_path, "middle", 'extends = "smppi"\n[default.config]\nomega = 0.0\n')
    leaf = _write(tmp_path, "leaf", 'extends = "middle.toml"\n[default]\nlabel = "leaf"\n')
    _, table = load_agent_preset(str(leaf), PENDULUM_ID)
    _, smppi = load_agent_preset("smppi", PENDULUM_ID)
    assert table["label"] == "leaf" and table["config"]["omega"] == 0.0
    assert {k: v for k, v in table["config"].items() if k != "omega"} == {
        k: v for k, v in smppi["config"].items() if k != "omega"
    }
    assert load_agent_file(middle)["default"]["controller"] == "smppi"


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ('extends = "no_such_preset"\n', r"child.toml: extends 'no_such_preset': unknown agent"),
        ("extends = 3\n", r"child.toml: extends must name an agent preset .* got 3"),
        ('extends = "missing.toml"\n', r"child.toml: extends 'missing.toml': no such file"),
        ('extends = "child.toml"\n', r"extends forms a cycle"),
    ],
)
def test_a_bad_extends_is_refused_naming_the_file(tmp_path, text, match):
    child = _write(tmp_path, "child", text + "[default]\ncontroller = 'mppi'\n")
    with pytest.raises(ValueError, match=match):
        load_agent_preset(str(child), PENDULUM_ID)


def test_a_cycle_through_two_files_is_named(tmp_path):
    _write(tmp_path, "a", 'extends = "b.toml"\n')
    b = _write(tmp_path, "b", 'extends = "a.toml"\n')
    with pytest.raises(ValueError, match=r"cycle: .*b.toml -> .*a.toml -> .*b.toml"):
        load_agent_preset(str(b), PENDULUM_ID)


# Each shipped variant differs from its parent in exactly these controller-config fields (on
# the pendulum and the kart alike), plus its label and, for the _mu presets, the kart model.
VARIANTS = {
    "mppi_sgf_noise": ("mppi", {"update_law"}),
    "mppi_sgf_control": ("mppi", {"update_law"}),
    "mppi_action_cost": ("mppi", {"action_diff_weight"}),
    "mppi_mu": ("mppi", set()),
    "smppi_no_omega": ("smppi", {"omega"}),
    "smppi_offset": ("smppi", {"integration"}),
    "smppi_last_action": ("smppi", {"include_last_action"}),
    "smppi_explore": ("smppi", {"explore_steps", "explore_zero_mean_fraction"}),
    "smppi_mu": ("smppi", set()),
    "smppi_mu_low": ("smppi_mu", set()),
    "mppi_mu_low": ("mppi_mu", set()),
}


@pytest.mark.parametrize("env_id", [PENDULUM_ID, KART_ID])
@pytest.mark.parametrize("name", sorted(VARIANTS))
def test_each_shipped_variant_differs_from_its_parent_only_where_it_says(name, env_id):
    parent_name, fields = VARIANTS[name]
    _, table = load_agent_preset(name, env_id)
    _, parent = load_agent_preset(parent_name, env_id)
    config, parent_config = table["config"], parent["config"]
    differs = {
        k for k in config.keys() | parent_config.keys() if config.get(k) != parent_config.get(k)
    }
    assert differs == fields
    assert table["label"] != parent["label"]
    rest = {k for k in table.keys() | parent.keys() if table.get(k) != parent.get(k)}
    model_keys = set()
    if env_id == KART_ID and name.endswith("_mu"):
        model_keys = {"model_options", "env_kwargs"}
    elif env_id == KART_ID and name.endswith("_mu_low"):  # the weights only
        model_keys = {"model_options"}
        assert table["model_options"] == {"weights": "vehicle_mlp_mu_low"}
    assert rest == {"config", "label"} - ({"config"} if not fields else set()) | model_keys
