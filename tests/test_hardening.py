"""Bad files and bad values (issue 11, items 1, 6 and 7): every rejection names the file or field.

Weight files: corrupted bytes, non-finite weights and normalisation, metadata that is not a JSON
object of valid fields, a policy file that needs code to unpickle. The pendulum: its parameters,
reset options and actions.
"""

import hashlib
import json
import shutil
import struct
import warnings
import zipfile
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from smppi_gym.agents.sb3 import SB3Agent, resolve_policy_path
from smppi_gym.envs.pendulum import PendulumParams, PendulumSwingUpEnv
from smppi_gym.models.vehicle_mlp import VehicleMLP
from smppi_gym.models.vehicle_mlp_files import ModelMetadata, load_model, save_model
from smppi_gym.models.vehicle_training import DEFAULT_WEIGHTS

SHIPPED_POLICY = resolve_policy_path("pendulum_swingup_sac")
PENDULUM_ID = "smppi_gym/PendulumSwingUp-v0"


def copy_pair(weights: Path, to: Path, stem: str) -> Path:
    """Copy ``weights`` and its ``.json`` into ``to`` as ``stem.pt`` / ``stem.json``."""
    out = to / f"{stem}.pt"
    shutil.copyfile(weights, out)
    shutil.copyfile(weights.with_suffix(".json"), out.with_suffix(".json"))
    return out


def flip_tensor_bytes(path: Path, n: int = 16) -> None:
    """Invert ``n`` bytes in the middle of the largest tensor of a torch zip archive: the archive
    stays readable (torch does not check the zip CRCs), the weights change."""
    data = bytearray(path.read_bytes())
    with zipfile.ZipFile(path) as zf:
        info = max((i for i in zf.infolist() if "/data/" in i.filename), key=lambda i: i.file_size)
    name_len, extra_len = struct.unpack(
        "<HH", data[info.header_offset + 26 : info.header_offset + 30]
    )
    start = info.header_offset + 30 + name_len + extra_len + info.file_size // 2
    data[start : start + n] = bytes(b ^ 0xFF for b in data[start : start + n])
    path.write_bytes(bytes(data))


def rewrite_json(path: Path, **changes) -> None:
    meta = json.loads(path.read_text())
    path.write_text(json.dumps(meta | changes))


def rehash(weights: Path) -> None:
    """Store the current sha256 of ``weights`` in its metadata, as a save would."""
    rewrite_json(weights.with_suffix(".json"), weights_sha256=sha256(weights))


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def vehicle_metadata() -> ModelMetadata:
    return ModelMetadata(
        history=2,
        state_dim=3,
        action_dim=2,
        dt=0.1,
        plant_hash="p",
        data_hash="d",
        errors={},
        training={},
    )


def saved_vehicle_model(tmp_path: Path) -> Path:
    net = VehicleMLP(history=2)
    net.set_normalisation(torch.randn(50, 10), torch.randn(50, 3))
    return save_model(net, tmp_path / "m", vehicle_metadata())[0]


# Item 1: corrupted weights.


def test_shipped_metadata_holds_the_sha256_of_the_shipped_weights():
    shipped = (
        *sorted(DEFAULT_WEIGHTS.parent.glob("*.pt")),
        *sorted(SHIPPED_POLICY.parent.glob("*.pt")),
    )
    assert len(shipped) >= 4  # the vehicle models (default, paper, friction-aware) and a policy
    for weights in shipped:
        assert json.loads(weights.with_suffix(".json").read_text())["weights_sha256"] == sha256(
            weights
        )
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # checked, so no "cannot be checked" warning
        load_model(DEFAULT_WEIGHTS)
        load_model(DEFAULT_WEIGHTS.with_name("vehicle_mlp_mu.pt"), friction_input=True)
        SB3Agent.load(SHIPPED_POLICY)


def test_flipped_bytes_in_the_shipped_vehicle_weights_are_rejected(tmp_path):
    path = copy_pair(DEFAULT_WEIGHTS, tmp_path, "vehicle")
    flip_tensor_bytes(path)
    with pytest.raises(ValueError, match=r"vehicle\.pt: corrupt or changed weights: its sha256"):
        load_model(path)


def test_flipped_bytes_in_the_shipped_sac_policy_are_rejected(tmp_path):
    path = copy_pair(SHIPPED_POLICY, tmp_path, "sac")
    flip_tensor_bytes(path)
    with pytest.raises(ValueError, match=r"sac\.pt: corrupt or changed weights.*sac\.json"):
        SB3Agent.load(path)


@pytest.mark.parametrize(
    ("key", "value", "message"),
    [
        ("net.0.weight", float("nan"), r"'net\.0\.weight' has 1 non-finite"),
        ("output_mean", float("inf"), r"'output_mean' has 1 non-finite"),
        ("input_std", 0.0, r"normalisation input_std must be > 0, got 0\.0 at index 3"),
        ("output_std", -1.0, r"normalisation output_std must be > 0"),
    ],
)
def test_non_finite_weights_and_bad_normalisation_are_rejected(tmp_path, key, value, message):
    path = saved_vehicle_model(tmp_path)
    state = torch.load(path, weights_only=True)
    state[key].view(-1)[3 if key == "input_std" else 0] = value
    torch.save(state, path)
    rehash(path)  # a consistent file: only the values are wrong
    with pytest.raises(ValueError, match=r"m\.pt: .*" + message):
        load_model(path)
    net = VehicleMLP(history=2)
    net.load_state_dict(state)
    with pytest.raises(ValueError, match=message):  # and save refuses to write such weights
        save_model(net, tmp_path / "other", vehicle_metadata())
    assert not (tmp_path / "other.pt").exists()


def test_vehicle_model_saved_without_a_hash_loads_with_a_warning(tmp_path):
    path = saved_vehicle_model(tmp_path)
    meta = json.loads(path.with_suffix(".json").read_text())
    del meta["weights_sha256"]
    path.with_suffix(".json").write_text(json.dumps(meta))
    with pytest.warns(UserWarning, match=r"m\.json: no weights_sha256"):
        net, loaded = load_model(path)
    assert loaded.weights_sha256 is None and net.history == 2


def test_non_finite_policy_weights_are_rejected(tmp_path):
    path = tmp_path / "sac.pt"
    shutil.copyfile(SHIPPED_POLICY.with_suffix(".json"), path.with_suffix(".json"))
    saved = torch.load(SHIPPED_POLICY, weights_only=False)
    key = next(k for k in saved["state_dict"] if k.endswith("weight"))
    saved["state_dict"][key].view(-1)[0] = float("nan")
    torch.save(saved, path)
    rehash(path)
    with pytest.raises(ValueError, match=rf"sac\.pt: tensor '{key}' has 1 non-finite"):
        SB3Agent.load(path)


def test_policy_metadata_without_a_hash_loads_with_a_warning(tmp_path):
    path = copy_pair(SHIPPED_POLICY, tmp_path, "sac")
    meta = json.loads(path.with_suffix(".json").read_text())
    meta["sha"] = meta.pop("weights_sha256")
    path.with_suffix(".json").write_text(json.dumps(meta))
    with pytest.warns(UserWarning, match=r"sac\.json: no weights_sha256"):
        SB3Agent.load(path)


# Item 6: loader messages name the file and the key.


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (b"\xff\xfe\x00garbage\x9c", r"m\.json: corrupt model metadata: not UTF-8"),
        (b"42", r"m\.json: corrupt model metadata: must be a JSON object, got int"),
        (b"[1, 2]", r"m\.json: corrupt model metadata: must be a JSON object, got list"),
    ],
)
def test_unreadable_vehicle_metadata_names_the_json(tmp_path, content, message):
    path = saved_vehicle_model(tmp_path)
    path.with_suffix(".json").write_bytes(content)
    with pytest.raises(ValueError, match=message):
        load_model(path)


@pytest.mark.parametrize(
    ("key", "value", "error"),
    [
        ("history", "2", "history must be an integer >= 1, got '2'"),
        ("history", 0, "history must be an integer >= 1, got 0"),
        ("history", True, "history must be an integer >= 1, got True"),
        ("state_dim", 2.5, "state_dim must be an integer"),
        ("dt", float("nan"), "dt must be finite and > 0"),
        ("plant_hash", 7, "plant_hash must be a string"),
        ("errors", [], "errors must be a JSON object"),
    ],
)
def test_bad_vehicle_metadata_fields_name_the_json_and_the_key(tmp_path, key, value, error):
    path = saved_vehicle_model(tmp_path)
    rewrite_json(path.with_suffix(".json"), **{key: value})
    with pytest.raises(ValueError, match=r"m\.json: corrupt model metadata \(" + error):
        load_model(path)


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (b"\x80\x81binary", r"sac\.json: corrupt policy metadata: not UTF-8"),
        (b"[1, 2, 3]", r"sac\.json: corrupt policy metadata: must be a JSON object, got list"),
        (b'{"algo": 5}', r"sac\.json: algo must be a str, got 5"),
        (b'{"algo": "dqn"}', r"sac\.json: algo must be one of \['sac', 'td3', 'ppo'\]"),
        (b'{"env_kwargs": [1]}', r"sac\.json: env_kwargs must be a dict"),
        (b'{"policy_class": "os.system"}', r"sac\.json: policy_class must be a stable_baselines3"),
    ],
)
def test_bad_policy_metadata_names_the_json(tmp_path, content, message):
    path = copy_pair(SHIPPED_POLICY, tmp_path, "sac")
    path.with_suffix(".json").write_bytes(content)
    with pytest.raises(ValueError, match=message):
        SB3Agent.load(path)


def test_an_algo_that_disagrees_with_the_policy_names_the_json(tmp_path):
    path = copy_pair(SHIPPED_POLICY, tmp_path, "sac")
    rewrite_json(path.with_suffix(".json"), algo="ppo")
    with pytest.raises(ValueError, match=r"sac\.json: algo 'ppo' and policy_class .*disagree"):
        SB3Agent.load(path)
    meta = json.loads(path.with_suffix(".json").read_text())
    del meta["policy_class"]  # the class then comes from algo alone
    path.with_suffix(".json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match=r"do not fit .*ActorCriticPolicy.*'algo'.*sac\.json"):
        SB3Agent.load(path)


UNPICKLED: list[str] = []


def _record(tag: str) -> str:
    UNPICKLED.append(tag)
    return tag


class _RunsOnUnpickle:
    def __reduce__(self):
        return (_record, ("ran",))


def test_policy_file_that_needs_code_is_refused_unless_trusted(tmp_path):
    path = tmp_path / "sac.pt"
    shutil.copyfile(SHIPPED_POLICY.with_suffix(".json"), path.with_suffix(".json"))
    saved = torch.load(SHIPPED_POLICY, weights_only=False)
    saved["data"]["features_extractor_kwargs"] = {"payload": _RunsOnUnpickle()}
    torch.save(saved, path)
    rehash(path)
    UNPICKLED.clear()
    with pytest.raises(ValueError, match=r"sac\.pt: not loadable as a weights-only.*trusted=True"):
        SB3Agent.load(path)
    assert UNPICKLED == []  # refused before anything in the file ran
    with pytest.raises(ValueError, match=r"sac\.pt"):  # trusted: it runs, then does not fit
        SB3Agent.load(path, trusted=True)
    assert UNPICKLED == ["ran"]
    agent = SB3Agent.load(SHIPPED_POLICY, trusted=True)
    assert agent.observation_shape == (3,)


# Item 7: pendulum parameters, reset options and actions.


@pytest.mark.parametrize(
    ("field", "value", "error", "message"),
    [
        ("mass", 0.0, ValueError, r"mass must be in \[1e-06, 1e\+06\], got 0\.0"),
        ("dt", float("nan"), ValueError, r"dt must be in \[1e-06, 1e\+06\], got nan"),
        ("length", -1.0, ValueError, r"length must be in \[1e-06, 1e\+06\], got -1\.0"),
        ("max_torque", -2.0, ValueError, r"max_torque must be in \[0, 1e\+06\], got -2\.0"),
        ("gravity", float("inf"), ValueError, r"gravity must be in \[0, 1e\+06\], got inf"),
        ("max_speed", 1e7, ValueError, r"max_speed must be in \[1e-06, 1e\+06\]"),
        ("max_speed", "8", TypeError, r"max_speed must be a real number, got '8'"),
        ("mass", True, TypeError, r"mass must be a real number, got True"),
    ],
)
def test_pendulum_params_are_validated(field, value, error, message):
    with pytest.raises(error, match=message):
        PendulumParams(**{field: value})


def test_pendulum_params_accept_ints_and_numpy_numbers_as_floats():
    params = PendulumParams(mass=2, length=np.float32(0.5), max_torque=0)
    assert (params.mass, params.length, params.max_torque) == (2.0, 0.5, 0.0)
    assert all(type(getattr(params, k)) is float for k in ("mass", "length", "max_torque"))


@pytest.mark.parametrize(
    ("value", "error", "message"),
    [
        ("abc", TypeError, r"reset option 'theta_dot' must be a real number, got 'abc'"),
        ("1.5", TypeError, r"reset option 'theta_dot' must be a real number, got '1\.5'"),
        (True, TypeError, r"reset option 'theta_dot' must be a real number, got True"),
        (None, TypeError, r"reset option 'theta_dot' must be a real number, got None"),
        (float("inf"), ValueError, r"reset option 'theta_dot' must be finite, got inf"),
    ],
)
def test_pendulum_reset_options_must_be_real_numbers(value, error, message):
    env = PendulumSwingUpEnv()
    env.reset(seed=0, options={"theta": 0.5, "theta_dot": 1.0})
    before = env.state.copy()
    with pytest.raises(error, match=message):
        env.reset(options={"theta_dot": value})
    np.testing.assert_array_equal(env.state, before)
    _, info = env.reset(options={"theta": np.float32(0.25), "theta_dot": np.int64(2)})
    np.testing.assert_allclose(info["state"], [0.25, 2.0])


@pytest.mark.parametrize("action", [None, "1.0", [None], np.array(["a"])])
def test_pendulum_action_that_is_not_a_number_says_so(action):
    env = gym.make(PENDULUM_ID)
    env.reset(seed=0)
    before = env.unwrapped.state.copy()
    with pytest.raises(TypeError, match=r"action must be a number or an array of shape \(1,\)"):
        env.step(action)
    np.testing.assert_array_equal(env.unwrapped.state, before)


ANY_VALUE = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(-(10**6), 10**6),
    st.booleans(),
    st.none(),
    st.text(max_size=4),
    st.sampled_from(["1.5", "nan", b"1"]),
)
PARAM_FIELDS = ("dt", "gravity", "mass", "length", "max_speed", "max_torque")


@settings(max_examples=200, deadline=None)
@given(st.dictionaries(st.sampled_from(PARAM_FIELDS), ANY_VALUE, min_size=1, max_size=3))
def test_fuzz_pendulum_params_reject_by_field_or_step_finitely(values):
    try:
        params = PendulumParams(**values)
    except (ValueError, TypeError) as err:
        assert any(str(err).startswith(f"{k} must be") for k in values), err
        return
    for key in PARAM_FIELDS:
        value = getattr(params, key)
        assert type(value) is float and np.isfinite(value)
        assert value > 0 or (value == 0 and key in ("gravity", "max_torque"))
    env = PendulumSwingUpEnv(params=params)
    obs, _ = env.reset(seed=0)
    for torque in (params.max_torque, -params.max_torque, 0.0):
        obs, reward, *_ = env.step(np.array([torque]))
        assert np.all(np.isfinite(obs)) and np.isfinite(reward)
        assert env.observation_space.contains(obs)


@settings(max_examples=200, deadline=None)
@given(st.dictionaries(st.sampled_from(["theta", "theta_dot"]), ANY_VALUE, max_size=2))
def test_fuzz_pendulum_reset_options_reject_by_option_name(options):
    env = PendulumSwingUpEnv()
    try:
        obs, info = env.reset(seed=0, options=options)
    except (ValueError, TypeError) as err:
        assert any(f"reset option {k!r}" in str(err) for k in options), err
        bad = [
            v
            for v in options.values()
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v)
        ]
        assert bad, f"{options} rejected: {err}"
        return
    for value in options.values():
        assert not isinstance(value, bool) and isinstance(value, (int, float))
    assert np.all(np.isfinite(info["state"])) and obs.shape == (3,)
