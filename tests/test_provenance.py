"""Every study row names its scenario, model weights, track margin and tuning, from its spec."""

import pytest

from smppi_gym.presets import load_env_preset
from smppi_gym.runner.provenance import PROVENANCE_COLUMNS, provenance, tuning_label
from smppi_gym.studies import kart, pendulum


def _by_agent(specs):
    return {(s.agent, s.table_updates.get("model", "none")): s for s in specs}


def test_kart_rows_name_the_weights_and_margin_each_agent_ran_with():
    size = kart.StudySize(track_margin=1.0, weights="vehicle_mlp_mu")
    preset = kart.study_preset("appendix", size, [0])
    specs = kart.make_specs(
        preset, ["smppi", "sac", "reference_driver"], ["learned", "oracle"], "appendix", size
    )
    rows = {k: provenance(s, preset.name, "t.json") for k, s in _by_agent(specs).items()}
    assert rows[("smppi", "learned")] == {
        "scenario": "kart_study_appendix",
        "weights": "vehicle_mlp_mu",
        "track_margin_m": 1.0,
        "tuning": "t.json",
    }
    assert rows[("smppi", "oracle")]["weights"] == "none"
    assert rows[("smppi", "oracle")]["track_margin_m"] == 1.0
    assert rows[("sac", "none")]["weights"] == "kart_track_sac"
    assert rows[("sac", "none")]["track_margin_m"] == ""
    assert rows[("reference_driver", "none")]["weights"] == "none"


def test_kart_defaults_are_the_shipped_model_and_the_papers_edge():
    preset = kart.study_preset("validation", kart.StudySize(), [0])
    (spec,) = kart.make_specs(preset, ["mppi"], ["learned"], "validation", kart.StudySize())
    row = provenance(spec, preset.name, tuning_label(None))
    assert row == {
        "scenario": "kart_study",
        "weights": "vehicle_mlp",
        "track_margin_m": 0.0,
        "tuning": "preset",
    }
    # the smppi_mu preset names its weights in its own table
    (mu,) = kart.make_specs(preset, ["smppi_mu"], ["learned"], "validation", kart.StudySize())
    assert provenance(mu, preset.name, "preset")["weights"] == "vehicle_mlp_mu"


def test_pendulum_rows_carry_the_columns_in_their_csv_order():
    preset = load_env_preset("pendulum_swingup")
    (spec, *_) = pendulum.make_specs(preset, ["smppi"], ["online_mlp"], [0], 5)
    row = provenance(spec, preset.name, "runs/x/tuning.json")
    assert tuple(row) == PROVENANCE_COLUMNS
    assert row["weights"] == "none" and row["track_margin_m"] == ""
    fields = list(pendulum.StudyRow.__dataclass_fields__)
    assert fields[-4:] == list(PROVENANCE_COLUMNS)


@pytest.mark.parametrize("tuned", [None, "a/tuning.json"])
def test_tuning_label_is_the_file_as_given_or_preset(tuned):
    assert tuning_label(tuned) == (tuned or "preset")
