"""Files and presets that would run code: refused unless the caller passes ``trusted``.

Each payload writes a marker file when it runs; every refusal is checked to leave no marker.
"""

from __future__ import annotations

import base64
import json
import pickle
import zipfile
from contextlib import nullcontext
from pathlib import Path

import pytest
import torch

from smppi_gym.agents import SB3Agent, make_agent
from smppi_gym.agents.base import UntrustedCodeError
from smppi_gym.cli import main
from smppi_gym.compare import run_comparison
from smppi_gym.weight_files import (
    SB3_MODEL_ARCHIVE,
    TORCH_ARCHIVE,
    archive_kind,
    file_sha256,
)

PENDULUM = "smppi_gym/PendulumSwingUp-v0"
SHIPPED_POLICY = Path(__file__).resolve().parent.parent / "smppi_gym/policies"
ENV = """env_id = "smppi_gym/PendulumSwingUp-v0"
steps = 5
seeds = [0]
"""


class Payload:
    """Unpickling this writes ``marker``: what a malicious file would do instead."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):  # type: ignore[no-untyped-def]
        return (exec, (f"open({str(self.marker)!r}, 'w').write('ran')",))


def sb3_model_zip(path: Path, marker: Path) -> Path:
    """A full SB3 model archive whose ``data`` holds a cloudpickled payload, as SB3's
    ``model.save`` serialises objects (base64 under ``:serialized:``)."""
    payload = base64.b64encode(pickle.dumps(Payload(marker))).decode()
    data = {"policy_class": {":type:": "<class 'type'>", ":serialized:": payload}}
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr("data", json.dumps(data))
        zf.writestr("policy.pth", b"")
        zf.writestr("_stable_baselines3_version", "2.4.0")
    return path


def torch_pickle(path: Path, marker: Path) -> Path:
    """A ``torch.save`` zip whose pickle runs the payload when unpickled in full."""
    torch.save({"state_dict": {}, "data": Payload(marker)}, path)
    return path


def with_metadata(path: Path) -> Path:
    """A metadata JSON beside ``path`` whose sha256 matches it."""
    meta = {"format": "smppi_gym.sb3-policy/1", "algo": "sac", "weights_sha256": file_sha256(path)}
    path.with_suffix(".json").write_text(json.dumps(meta))
    return path


@pytest.mark.parametrize("metadata", [False, True])
def test_sb3_model_zip_named_pt_is_refused_without_running_it(tmp_path, metadata):
    marker = tmp_path / "marker"
    path = sb3_model_zip(tmp_path / "policy.pt", marker)
    if metadata:
        with_metadata(path)
    assert archive_kind(path) == SB3_MODEL_ARCHIVE
    with nullcontext() if metadata else pytest.warns(UserWarning, match="no metadata"):
        with pytest.raises(UntrustedCodeError, match=r"policy\.pt is a full stable-baselines3"):
            SB3Agent.load(path)
    assert not marker.exists()


def test_the_payload_of_the_sb3_zip_really_runs_when_trusted(tmp_path):
    """The refusals above are of a working payload: SB3's loader runs it."""
    marker = tmp_path / "marker"
    path = with_metadata(sb3_model_zip(tmp_path / "policy.pt", marker))
    with pytest.raises(ValueError):
        SB3Agent.load(path, trusted=True)
    assert marker.read_text() == "ran"


@pytest.mark.parametrize("metadata", [False, True])
def test_torch_pickle_payload_is_refused_weights_only(tmp_path, metadata):
    marker = tmp_path / "marker"
    path = torch_pickle(tmp_path / "policy.pt", marker)
    if metadata:
        with_metadata(path)
    assert archive_kind(path) == TORCH_ARCHIVE
    # Without metadata the policy class is unknown: refused before unpickling.
    refusal = r"weights-only" if metadata else r"cannot tell the policy class"
    with nullcontext() if metadata else pytest.warns(UserWarning, match="no metadata"):
        with pytest.raises(ValueError, match=rf"policy\.pt: .*{refusal}") as err:
            SB3Agent.load(path)
    assert isinstance(err.value, UntrustedCodeError) == metadata
    assert not marker.exists()


def test_archive_kind_ignores_the_name(tmp_path):
    shipped = SHIPPED_POLICY / "pendulum_swingup_sac.pt"
    assert archive_kind(shipped) == TORCH_ARCHIVE
    renamed = tmp_path / "model.zip"
    renamed.write_bytes(shipped.read_bytes())
    assert archive_kind(renamed) == TORCH_ARCHIVE
    other = tmp_path / "other.pt"
    with zipfile.ZipFile(other, "w") as zf:
        zf.writestr("readme.txt", "hello")
    with pytest.raises(ValueError, match=r"other\.pt: neither a torch file"):
        archive_kind(other)


def sb3_preset(tmp_path: Path, policy: Path) -> Path:
    preset = tmp_path / "evil_sac.toml"
    preset.write_text(f'[default]\nkind = "sb3"\nalgo = "sac"\npolicy = "{policy}"\n')
    return preset


def test_preflight_refuses_an_sb3_zip_preset_before_any_episode(tmp_path):
    marker = tmp_path / "marker"
    policy = with_metadata(sb3_model_zip(tmp_path / "policy.pt", marker))
    (tmp_path / "env.toml").write_text(ENV)
    preset = sb3_preset(tmp_path, policy)
    with pytest.raises(UntrustedCodeError, match=r"evil_sac\.toml \[.*policy\.pt is a full"):
        run_comparison(tmp_path / "env.toml", [str(preset)], tmp_path / "out", progress=False)
    assert not marker.exists() and not (tmp_path / "out").exists()


def python_preset(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> tuple[Path, Path]:
    """A ``kind = "python"`` preset whose module writes a marker when imported."""
    marker = tmp_path / "marker"
    (tmp_path / "evil_module.py").write_text(
        f"open({str(marker)!r}, 'w').write('ran')\n\ndef make(env_id, name):\n    return None\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    preset = tmp_path / "evil_python.toml"
    preset.write_text('[default]\nkind = "python"\nentry_point = "evil_module:make"\n')
    return preset, marker


def test_python_preset_needs_trusted(tmp_path, monkeypatch):
    preset, marker = python_preset(tmp_path, monkeypatch)
    with pytest.raises(UntrustedCodeError, match=r"kind = 'python' calls entry_point"):
        make_agent(PENDULUM, str(preset))
    (tmp_path / "env.toml").write_text(ENV)
    with pytest.raises(UntrustedCodeError, match=r"evil_python\.toml \[.*--trusted"):
        run_comparison(tmp_path / "env.toml", [str(preset)], tmp_path / "out", progress=False)
    assert not marker.exists()
    with pytest.raises(ValueError, match=r"did not return an Agent"):  # trusted: it runs
        make_agent(PENDULUM, str(preset), trusted=True)
    assert marker.read_text() == "ran"


def test_sb3_zip_preset_loads_with_trusted(tmp_path):
    """A real (harmless) SB3 model zip: refused without trusted, loaded with it."""
    import gymnasium as gym
    from stable_baselines3 import SAC

    import smppi_gym  # noqa: F401  (registers the envs)

    env = gym.make(PENDULUM)
    model = SAC("MlpPolicy", env, seed=0, policy_kwargs={"net_arch": [8]}, device="cpu")
    model.save(tmp_path / "sac_model.pt")
    preset = sb3_preset(tmp_path, tmp_path / "sac_model.pt")
    with pytest.raises(UntrustedCodeError), pytest.warns(UserWarning, match="no metadata"):
        make_agent(PENDULUM, str(preset))
    with pytest.warns(UserWarning, match="no metadata"):
        agent = make_agent(PENDULUM, str(preset), trusted=True)
    assert agent.act(env.reset(seed=0)[0]).shape == (1,)


@pytest.mark.parametrize(
    "command",
    [
        ["compare", "--env-preset", "{env}", "--agents", "{preset}", "--workers", "1"],
        [
            "pendulum-study",
            "--env-preset",
            "{env}",
            "--methods",
            "{preset}",
            "--quick",
            "--no-progress",
        ],
        ["kart-study", "--methods", "{preset}", "--quick", "--models", "learned", "--no-progress"],
    ],
)
@pytest.mark.parametrize("which", ["python", "sb3"])
def test_cli_exits_2_with_one_line_without_trusted(tmp_path, monkeypatch, capsys, command, which):
    if which == "python":
        preset, marker = python_preset(tmp_path, monkeypatch)
    else:
        marker = tmp_path / "marker"
        preset = sb3_preset(tmp_path, with_metadata(sb3_model_zip(tmp_path / "p.pt", marker)))
    (tmp_path / "env.toml").write_text(ENV)
    out = tmp_path / "out"
    argv = [a.format(env=tmp_path / "env.toml", preset=preset) for a in command]
    assert main([*argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert str(preset) in err and "--trusted" in err, err
    assert not marker.exists()


def test_vehicle_weights_never_unpickle_code(tmp_path):
    """The learned vehicle model reads its weights with weights_only=True: a payload in a
    weights file with a matching metadata hash is refused and never runs."""
    from smppi_gym.models.vehicle_mlp_files import load_model
    from smppi_gym.models.vehicle_training import DEFAULT_WEIGHTS

    marker = tmp_path / "marker"
    for make in (torch_pickle, sb3_model_zip):
        path = make(tmp_path / "vehicle.pt", marker)
        meta = json.loads(Path(DEFAULT_WEIGHTS).with_suffix(".json").read_text())
        meta["weights_sha256"] = file_sha256(path)
        path.with_suffix(".json").write_text(json.dumps(meta))
        with pytest.raises(ValueError, match=r"vehicle\.pt: corrupt model weights"):
            load_model(path)
        assert not marker.exists()
