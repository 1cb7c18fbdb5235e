import copy
import json
import warnings

import numpy as np
import pytest
import torch

from smppi_gym.envs.kart.spaces import LOOKAHEAD
from smppi_gym.models.learned_vehicle import (
    FRICTION_LOOKAHEAD,
    FRICTION_STATE,
    LearnedVehicleModel,
    friction_along_path,
)
from smppi_gym.models.vehicle_mlp import TrainingConfig, VehicleMLP, make_windows, train_mlp
from smppi_gym.models.vehicle_mlp_files import ModelMetadata, load_model, save_model


def metadata(h=2, plant="abc", friction=False):
    return ModelMetadata(
        friction_input=friction,
        history=h,
        state_dim=3,
        action_dim=2,
        dt=0.1,
        plant_hash=plant,
        data_hash="d",
        errors={},
        training={},
    )


def test_architecture_follows_the_paper_table():
    net = VehicleMLP(history=4)
    n = 5 * 4
    linears = [m for m in net.net if isinstance(m, torch.nn.Linear)]
    assert [(m.in_features, m.out_features) for m in linears] == [
        (n, 2 * n),
        (2 * n, 4 * n),
        (4 * n, 6 * n),
        (6 * n, 2 * n),
        (2 * n, 3),
    ]
    assert sum(isinstance(m, torch.nn.ReLU) for m in net.net) == 3


def test_windows_pair_history_with_the_next_change():
    states = np.arange(12, dtype=float).reshape(4, 3)
    actions = 100 + np.arange(6, dtype=float).reshape(3, 2)
    inputs, targets = make_windows(states, actions, history=2)
    assert inputs.shape == (2, 10) and targets.shape == (2, 3)
    np.testing.assert_array_equal(inputs[0], [0, 1, 2, 100, 101, 3, 4, 5, 102, 103])
    np.testing.assert_array_equal(targets[0], states[2] - states[1])
    with pytest.raises(ValueError, match="one row more"):
        make_windows(states, actions[:2], 2)


def test_training_learns_a_linear_system_and_is_seeded():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(600, 10))
    y = x[:, :3] * 0.3 - 0.1 * x[:, 3:6] + 0.05
    net_a, log = train_mlp(x, y, history=2, config=TrainingConfig(epochs=40, batch_size=32, seed=1))
    net_b, _ = train_mlp(x, y, history=2, config=TrainingConfig(epochs=40, batch_size=32, seed=1))
    with torch.no_grad():
        pred = net_a(torch.as_tensor(x, dtype=torch.float32)).numpy()
        same = net_b(torch.as_tensor(x, dtype=torch.float32)).numpy()
    np.testing.assert_array_equal(pred, same)
    assert np.sqrt(np.mean((pred - y) ** 2)) < 0.1 * y.std()
    assert log["epochs_run"] <= 40


def test_batched_rollout_equals_single_sample_rollouts():
    torch.manual_seed(0)
    model = LearnedVehicleModel(VehicleMLP(history=3), dtype=torch.float64)
    rng = np.random.default_rng(1)
    states = torch.as_tensor(rng.normal(size=(6, model.state_size)))
    actions = torch.as_tensor(rng.normal(size=(5, 6, 2)))
    batched = states
    for t in range(5):
        batched = model.step(batched, actions[t])
    for k in range(6):
        single = states[k : k + 1]
        for t in range(5):
            single = model.step(single, actions[t, k : k + 1])
        torch.testing.assert_close(single[0], batched[k], rtol=1e-12, atol=1e-12)


def assert_rollout_is_stepping(model, state, actions, running):
    """T calls of ``step`` and one fused ``rollout`` of ``actions`` ``(K, T, 2)`` from ``state``
    under the same ``running`` cost (plus a terminal cost) see the same states at every t, the
    same final planning state and give the same total, which is returned."""
    k, horizon = actions.shape[:2]
    seen: dict[str, list[torch.Tensor]] = {"step": [], "rollout": []}
    finals: list[torch.Tensor] = []

    def recording(key):
        def cost(states, acts, t):
            seen[key].append(states[:, :6].clone())
            return running(states, acts, t)

        return cost

    def terminal(states):
        finals.append(states.clone())
        return states.sum(dim=1)

    x, expected = state.expand(k, -1), torch.zeros(k, dtype=torch.float64)
    for t in range(horizon):
        x = model.step(x, actions[:, t])
        expected += recording("step")(x, actions[:, t], t)
    expected += terminal(x)
    total = model.rollout(state, actions, recording("rollout"), terminal)
    torch.testing.assert_close(total, expected, rtol=1e-12, atol=1e-12)
    assert len(seen["step"]) == len(seen["rollout"]) == horizon
    for a, b in zip(seen["step"], seen["rollout"], strict=True):
        torch.testing.assert_close(a, b, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(finals[0], finals[1], rtol=1e-12, atol=1e-12)
    return total


@pytest.mark.parametrize("history", [1, 2, 4])
def test_fused_rollout_scores_what_stepping_scores(history):
    """``rollout`` (rolling buffer, biases in the weights) is the function of T ``step`` calls:
    the same running-cost states at every t, the same terminal state, the same total."""
    torch.manual_seed(history)
    net = VehicleMLP(history=history).double()
    net.set_normalisation(torch.randn(80, 5 * history).double() * 2, torch.randn(80, 3).double())
    model = LearnedVehicleModel(net, dtype=torch.float64)
    rng = np.random.default_rng(history)
    state = torch.as_tensor(rng.normal(size=model.state_size))
    actions = torch.as_tensor(rng.normal(size=(7, 5, 2)))
    assert_rollout_is_stepping(
        model, state, actions, lambda s, a, t: s[:, 0] ** 2 + t * s[:, 4] + a[:, 1]
    )
    # A second call reuses the buffers and must not see the first call's data.
    again = model.rollout(state, actions, lambda s, a, t: s[:, 3], None)
    x, direct = state.expand(7, -1), torch.zeros(7, dtype=torch.float64)
    for t in range(5):
        x = model.step(x, actions[:, t])
        direct += x[:, 3]
    torch.testing.assert_close(again, direct, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("friction", [False, True])
@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_compiled_advance_equals_the_tensor_ops(dtype, friction):
    """The CPU's numba pass and the tensor ops other devices run advance a rollout step alike
    (frame, next history row, distance and friction there): to the last bits in float64, to
    float32 rounding in float32; the last step (no row) writes no row."""
    model = LearnedVehicleModel(VehicleMLP(history=2, friction=friction), dtype=dtype)
    gen = torch.Generator().manual_seed(0)
    k, rows = 5000, model.pair + friction + 1
    frame = torch.randn(6, k, generator=gen, dtype=dtype) * 5.0
    delta = torch.randn(3, k, generator=gen, dtype=dtype)
    pairs = torch.randn(k, 4, rows, generator=gen, dtype=dtype)
    distance = torch.rand(k * friction, generator=gen, dtype=dtype) * 50.0
    state = torch.zeros(model.state_size, dtype=dtype)
    if friction:
        state[-FRICTION_STATE:-1] = torch.tensor([0.9, 0.5, 0.5, 0.7])
    np_dtype = frame.numpy().dtype
    terms = model._friction_terms(state, np_dtype) if friction else np.empty(0, np_dtype)
    assert terms.dtype == np_dtype
    expected_terms = [0.9, 0.0, 10.0, -0.04, 20.0, 20.0, 0.01] if friction else []  # 10-20 flat
    assert terms.tolist() == pytest.approx(expected_terms)
    after = {}
    for compiled in (True, False):
        state_of = [frame.clone(), pairs.clone(), distance.clone()]
        advance = model._advance(state_of[0], delta, state_of[1], state_of[2], terms, compiled)
        for row in (1, 2, None):
            advance(row)
        after[compiled] = state_of
    tol = 1e-12 if dtype == torch.float64 else 1e-5
    for a, b in zip(after[True], after[False], strict=True):
        torch.testing.assert_close(a, b, rtol=tol, atol=tol)
    new_frame, new_pairs, new_distance = after[True]
    assert not torch.equal(new_frame, frame)
    torch.testing.assert_close(new_pairs[:, [0, 3]], pairs[:, [0, 3]], rtol=0, atol=0)  # untouched
    if friction:
        # v_x dt, then (v_x + dv_x) dt to the row-2 friction, then (v_x + 2 dv_x) dt
        travelled = distance + model.dt * (2 * frame[3] + delta[0])
        mu = friction_along_path(state[-FRICTION_STATE:-1].expand(k, -1), travelled)
        final = travelled + model.dt * (frame[3] + 2 * delta[0])
        torch.testing.assert_close(new_distance, final, rtol=tol, atol=tol)
        torch.testing.assert_close(new_pairs[:, 2, model.pair], mu, rtol=tol, atol=tol)


def test_history_shifts_and_pose_integrates_velocity():
    net = VehicleMLP(history=2)
    torch.nn.init.zeros_(net.net[-1].weight)
    torch.nn.init.zeros_(net.net[-1].bias)  # predicts no change: constant velocity
    model = LearnedVehicleModel(net, dtype=torch.float64)
    state = torch.tensor([[0.0, 0.0, 0.0, 10.0, 0.0, 0.0, 9, 9, 9, 9, 9]], dtype=torch.float64)
    nxt = model.step(state, torch.tensor([[0.5, 11.0]], dtype=torch.float64))
    expected_pose = torch.tensor([1.0, 0, 0, 10, 0, 0], dtype=torch.float64)
    torch.testing.assert_close(nxt[0, :6], expected_pose)
    expected_past = torch.tensor([10.0, 0, 0, 0.5, 11.0], dtype=torch.float64)
    torch.testing.assert_close(nxt[0, 6:], expected_past)


def test_folded_layers_compute_the_same_function():
    net = VehicleMLP(history=4).double()
    net.set_normalisation(
        torch.randn(80, 20, dtype=torch.float64) * 3 + 1, torch.randn(80, 3).double()
    )
    model = LearnedVehicleModel(net, dtype=torch.float64)
    x = torch.randn(64, 20, dtype=torch.float64) * 3
    torch.testing.assert_close(model.predict_change(x), net(x), rtol=1e-10, atol=1e-10)
    assert len(model.layers) == 4


def test_save_load_round_trip(tmp_path):
    net = VehicleMLP(history=2)
    net.set_normalisation(torch.randn(50, 10), torch.randn(50, 3))
    save_model(net, tmp_path / "m", metadata())
    loaded, meta = load_model(tmp_path / "m", history=2, plant_hash="abc")
    x = torch.randn(4, 10)
    torch.testing.assert_close(loaded(x), net(x))
    assert meta.history == 2
    assert "input_mean" in json.loads((tmp_path / "m.json").read_text())["normalisation"]


def test_each_mismatch_raises_a_clear_error(tmp_path):
    save_model(VehicleMLP(history=2), tmp_path / "m", metadata())
    with pytest.raises(ValueError, match=r"m\.pt: model has history=2, expected history=4"):
        load_model(tmp_path / "m", history=4)
    with pytest.raises(ValueError, match="state_dim=3, expected state_dim=4"):
        load_model(tmp_path / "m", state_dim=4)
    with pytest.raises(ValueError, match="action_dim"):
        load_model(tmp_path / "m", action_dim=1)
    with pytest.warns(UserWarning, match=r"m\.pt: trained on plant abc"):
        load_model(tmp_path / "m", plant_hash="other")
    (tmp_path / "m.pt").write_bytes(b"not a torch file")
    with pytest.raises(ValueError, match=r"m\.pt: corrupt or changed weights: its sha256"):
        load_model(tmp_path / "m")
    meta = json.loads((tmp_path / "m.json").read_text())
    (tmp_path / "m.json").write_text(json.dumps(meta | {"weights_sha256": None}))
    with pytest.warns(UserWarning, match=r"m\.json: no weights_sha256"):
        with pytest.raises(ValueError, match=r"m\.pt: corrupt model weights"):
            load_model(tmp_path / "m")
    (tmp_path / "m.json").write_text("{broken")
    with pytest.raises(ValueError, match=r"m\.json: corrupt model metadata"):
        load_model(tmp_path / "m")
    with pytest.raises(ValueError, match="not found"):
        load_model(tmp_path / "absent")


def test_weights_for_another_h_are_rejected(tmp_path):
    save_model(VehicleMLP(history=4), tmp_path / "m", metadata(h=4))
    meta = json.loads((tmp_path / "m.json").read_text())
    meta["history"] = 2
    (tmp_path / "m.json").write_text(json.dumps(meta))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(ValueError, match=r"take 20 inputs.*h=2, friction_input=False.*10"):
            load_model(tmp_path / "m")


def friction_net(history):
    torch.manual_seed(history)
    net = VehicleMLP(history=history, friction=True).double()
    n = net.input_size
    net.set_normalisation(torch.randn(80, n).double() * 2, torch.randn(80, 3).double())
    return net


def test_friction_along_the_path_interpolates_the_four_values_by_hand():
    assert FRICTION_LOOKAHEAD == LOOKAHEAD  # the observation's points are the model's
    ahead = torch.tensor([[0.9, 0.5, 0.5, 0.7]], dtype=torch.float64).expand(6, -1)
    d = torch.tensor([0.0, 5.0, 15.0, 30.0, 40.0, 55.0], dtype=torch.float64)
    # 0 m: 0.9; 5 m: halfway 0.9 -> 0.5; 15 m: flat 0.5; 30 m: halfway 0.5 -> 0.7; then held
    expected = torch.tensor([0.9, 0.7, 0.5, 0.6, 0.7, 0.7], dtype=torch.float64)
    torch.testing.assert_close(friction_along_path(ahead, d), expected)


def test_friction_windows_read_the_step_friction_and_the_net_widens_by_one():
    states = np.arange(12, dtype=float).reshape(4, 3)
    actions = 100 + np.arange(6, dtype=float).reshape(3, 2)
    mu = np.array([0.4, 0.5, 0.6, 0.7])
    inputs, _ = make_windows(states, actions, history=2, mu=mu)
    np.testing.assert_array_equal(inputs[:, -1], [0.5, 0.6])  # mu at each window's last state
    np.testing.assert_array_equal(inputs[:, :-1], make_windows(states, actions, 2)[0])
    assert VehicleMLP(history=2, friction=True).input_size == 11
    with pytest.raises(ValueError, match="one value per state"):
        make_windows(states, actions, 2, mu=mu[:3])
    with pytest.raises(ValueError, match="11 columns"):
        train_mlp(inputs[:, :-1], np.zeros((2, 3)), 2, friction=True)


@pytest.mark.parametrize("history", [1, 3])
def test_friction_fused_rollout_agrees_with_the_tensor_steps(history):
    """The fused rollout (friction written into the pair buffer, the distance accumulated in
    place) and T calls of ``step`` (the tensor form) give the same costs, states and totals, on
    a road whose friction changes along the look-ahead; the friction does change the result."""
    model = LearnedVehicleModel(friction_net(history), dtype=torch.float64)
    rng = np.random.default_rng(history)
    state = torch.as_tensor(rng.normal(size=model.state_size))
    state[3] = 12.0  # v_x: 4.8 m per 4 steps, so the path crosses look-ahead points
    state[-5:] = torch.tensor([0.95, 0.45, 0.8, 0.6, 3.0], dtype=torch.float64)
    actions = torch.as_tensor(rng.normal(size=(7, 4, 2)))

    def running(states, acts, t):
        return states[:, 4] ** 2 + t * states[:, 5] + acts[:, 0]

    total = assert_rollout_is_stepping(model, state, actions, running)
    flat = state.clone()
    flat[-5:-1] = 0.95
    flat_total = model.rollout(flat, actions, running, lambda states: states.sum(dim=1))
    assert not torch.allclose(flat_total, total)


def test_friction_fused_rollout_in_float32_is_the_float64_one_rounded():
    """The planning dtype (float32, as the agents run) takes the same path as float64: the
    friction written into the buffer, the costs equal to float32 rounding."""
    net = friction_net(2)
    rng = np.random.default_rng(5)
    state = torch.as_tensor(rng.normal(size=LearnedVehicleModel(net).state_size))
    state[3] = 12.0
    state[-5:] = torch.tensor([0.95, 0.45, 0.8, 0.6, 3.0], dtype=torch.float64)
    actions = torch.as_tensor(rng.normal(size=(9, 6, 2)))
    totals = {}
    for dtype in (torch.float64, torch.float32):
        model = LearnedVehicleModel(copy.deepcopy(net), dtype=dtype)
        totals[dtype] = model.rollout(
            state.to(dtype), actions.to(dtype), lambda s, a, t: s[:, 3] ** 2 + s[:, 4] + a[:, 0]
        )
    assert totals[torch.float32].dtype == torch.float32
    torch.testing.assert_close(
        totals[torch.float32].double(), totals[torch.float64], rtol=1e-4, atol=1e-4
    )


def test_friction_model_steps_the_distance_and_reads_the_interpolated_friction():
    net = friction_net(2)
    model = LearnedVehicleModel(net, dtype=torch.float64)
    assert model.state_size == 6 + 5 + 5
    state = torch.zeros(1, model.state_size, dtype=torch.float64)
    state[0, 3] = 10.0
    state[0, -5:] = torch.tensor([0.9, 0.5, 0.5, 0.7, 5.0])
    action = torch.tensor([[0.5, 11.0]], dtype=torch.float64)
    nxt = model.step(state, action)
    assert nxt[0, -1].item() == pytest.approx(5.0 + 10.0 * 0.1)  # d + v_x dt
    torch.testing.assert_close(nxt[0, -5:-1], state[0, -5:-1])
    features = torch.cat((state[:, 6:11], state[:, 3:6], action, torch.tensor([[0.7]])), dim=1)
    torch.testing.assert_close(nxt[0, 3:6] - state[0, 3:6], net(features)[0])


def test_a_model_file_with_a_mismatched_input_size_is_refused(tmp_path):
    save_model(friction_net(2).float(), tmp_path / "m", metadata(friction=True))
    _, meta = load_model(tmp_path / "m", friction_input=True)
    assert meta.friction_input
    with pytest.raises(ValueError, match="friction_input=True, expected friction_input=False"):
        load_model(tmp_path / "m", friction_input=False)
    raw = json.loads((tmp_path / "m.json").read_text())
    (tmp_path / "m.json").write_text(json.dumps(raw | {"friction_input": False}))
    with pytest.raises(ValueError, match=r"take 11 inputs.*friction_input=False\) means 10"):
        load_model(tmp_path / "m")
    with pytest.raises(ValueError, match="friction_input=True but the net has friction=False"):
        save_model(VehicleMLP(history=2), tmp_path / "n", metadata(friction=True))
    (tmp_path / "m.json").write_text(json.dumps(raw | {"friction_input": "yes"}))
    with pytest.raises(ValueError, match="friction_input must be true or false"):
        load_model(tmp_path / "m")


@pytest.mark.parametrize("friction", [False, True])
def test_rollout_in_sample_blocks_on_threads_equals_one_block(monkeypatch, friction, torch_threads):
    """With torch at 2 threads the CPU rollout splits the samples into 2 blocks run on 2
    threads (torch at 1 thread meanwhile, restored after; inference mode carried over): the
    same totals and the same per-sample running-cost states as one block on one thread."""
    import threading

    import smppi_gym.parallel as parallel

    monkeypatch.setattr(parallel, "MIN_BLOCK_SAMPLES", 8)
    net = friction_net(2) if friction else VehicleMLP(history=2).double()
    model = LearnedVehicleModel(net, dtype=torch.float64)
    rng = np.random.default_rng(3)
    state = torch.as_tensor(rng.normal(size=model.state_size))
    if friction:
        state[-5:] = torch.tensor([0.95, 0.45, 0.8, 0.6, 3.0], dtype=torch.float64)
    actions = torch.as_tensor(rng.normal(size=(21, 4, 2)))  # blocks of 10 and 11
    seen: dict[int, list] = {}

    def running(states, acts, t):
        seen.setdefault(threading.get_ident(), []).append(
            (t, states.shape[0], torch.get_num_threads(), torch.is_inference_mode_enabled())
        )
        return states[:, 0] ** 2 + t * states[:, 4] + acts[:, 1]

    torch_threads(1)
    with torch.inference_mode():
        whole = model.rollout(state, actions, running)
    assert len(seen) == 1 and len(model._buffers) == 1
    seen.clear()
    torch_threads(2)
    with torch.inference_mode():
        blocked = model.rollout(state, actions, running)
    assert torch.get_num_threads() == 2
    torch.testing.assert_close(blocked, whole, rtol=1e-12, atol=1e-12)
    assert len(seen) == 2 and len(model._buffers) == 2
    calls = sorted(c for per_thread in seen.values() for c in per_thread)
    assert calls == sorted((t, n, 1, True) for t in range(4) for n in (10, 11))


@pytest.mark.parametrize("variant", ["friction", "paper", None])
def test_the_cpu_float32_rollout_runs_onednn_to_the_bits_of_mm(variant, torch_threads):
    """On the CPU in float32 the hidden layers run through oneDNN's fused linear + ReLU (the
    last one with weights and input swapped, so its output is feature-major); every planning
    state the cost sees is bit for bit the one of the same layers through torch's ``mm``, on
    the shipped nets, for a block whose size is a multiple of 8 and one that is not. float64,
    other devices and blocks under ONEDNN_MIN_SAMPLES take the ``mm``."""
    from smppi_gym.models import learned_vehicle
    from smppi_gym.models.vehicle_training import load_default_vehicle_model, load_vehicle_variant

    net, _ = load_default_vehicle_model() if variant is None else load_vehicle_variant(variant)
    model = LearnedVehicleModel(net)
    assert model._linear is learned_vehicle._LINEAR_ONEDNN
    assert LearnedVehicleModel(net, dtype=torch.float64)._linear is learned_vehicle._LINEAR_MM
    # Each hidden layer passes on the 1 its successor's bias weighs.
    widths = [w.shape[0] for w in model.hidden_layers]
    assert [w.shape[1] for w in model.hidden_layers[1:]] == widths[:-1]
    assert model.output_layer.shape == (3, widths[-1])
    rng = np.random.default_rng(0)
    state = torch.zeros(model.state_size)
    state[3:6] = torch.tensor([10.0, 0.3, 0.1])
    if model.friction:
        state[-5:] = torch.tensor([0.9, 0.6, 0.6, 0.8, 0.0])
    torch_threads(1)
    sizes = (1000, 1003)
    assert min(sizes) >= learned_vehicle.ONEDNN_MIN_SAMPLES
    for k in sizes:
        actions = torch.as_tensor(
            rng.normal(size=(k, 12, 2)) * [0.3, 2.0] + [0.0, 11.0], dtype=torch.float32
        )
        seen: dict[str, list[torch.Tensor]] = {"onednn": [], "mm": []}
        for name, linear in (
            ("onednn", learned_vehicle._LINEAR_ONEDNN),
            ("mm", learned_vehicle._LINEAR_MM),
        ):
            model._linear = linear

            def record(states, acts, t, seen_here=seen[name]):
                seen_here.append(states.clone())
                return states[:, 0]

            with torch.inference_mode():
                model.rollout(state, actions, record)
        onednn, mm = torch.stack(seen["onednn"]), torch.stack(seen["mm"])
        assert torch.isfinite(onednn).all() and onednn.abs().max() > 1.0
        assert torch.equal(onednn, mm)

    def refuse(*args):
        raise AssertionError("oneDNN called")

    # A block below ONEDNN_MIN_SAMPLES takes the mm.
    model._linear = (refuse, refuse)
    small = learned_vehicle.ONEDNN_MIN_SAMPLES - 1
    with torch.inference_mode():
        model.rollout(state, actions[:small], lambda s, a, t: s[:, 0])
        with pytest.raises(AssertionError, match="oneDNN called"):
            model.rollout(state, actions[: small + 1], lambda s, a, t: s[:, 0])


def test_map_blocks_restores_the_thread_count_when_a_block_raises(torch_threads):
    import smppi_gym.parallel as parallel

    def fn(i, start, stop):
        if i == 1:
            raise RuntimeError("block 1 failed")
        return start, stop

    torch_threads(2)
    assert parallel.map_blocks(fn, 10, 1) == [(0, 10)]
    with pytest.raises(RuntimeError, match="block 1 failed"):
        parallel.map_blocks(fn, 10, 2)
    assert torch.get_num_threads() == 2
    assert parallel.map_blocks(lambda i, a, b: (i, a, b), 10, 3) == [
        (0, 0, 3),
        (1, 3, 6),
        (2, 6, 10),
    ]


def test_one_torch_thread_holds_torch_at_one_and_keeps_the_block_count(monkeypatch, torch_threads):
    """Inside, torch runs on one thread while fused rollouts still split into as many blocks as
    torch had threads; nested it changes nothing; the count comes back, after an error too."""
    import smppi_gym.parallel as parallel

    monkeypatch.setattr(parallel, "MIN_BLOCK_SAMPLES", 8)
    cpu = torch.device("cpu")
    torch_threads(2)
    assert parallel.blocks_for(100, cpu) == 2
    with parallel.one_torch_thread():
        assert torch.get_num_threads() == 1
        assert parallel.blocks_for(100, cpu) == 2
        assert parallel.blocks_for(12, cpu) == 1  # no block under MIN_BLOCK_SAMPLES
        with parallel.one_torch_thread():
            assert torch.get_num_threads() == 1 and parallel.blocks_for(100, cpu) == 2
        assert torch.get_num_threads() == 1  # the inner exit does not restore
    assert torch.get_num_threads() == 2
    with pytest.raises(RuntimeError, match="inside"):
        with parallel.one_torch_thread():
            raise RuntimeError("inside")
    assert torch.get_num_threads() == 2
    torch_threads(1)
    assert parallel.blocks_for(100, cpu) == 1
