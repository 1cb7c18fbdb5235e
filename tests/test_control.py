import re

import numpy as np
import pytest
import scipy.linalg
import torch
from scipy.signal import savgol_filter

from smppi_gym.control import MPPI, SMPPI, MPPIConfig, SavitzkyGolay, SMPPIConfig, savgol_matrix
from smppi_gym.envs.pendulum_task import PendulumTask

TASK = PendulumTask()


def pendulum_mppi(**kw):
    cfg = dict(
        num_samples=300,
        horizon=15,
        temperature=10.0,
        noise_sigma=1.0,
        action_low=-2.0,
        action_high=2.0,
        control_cost_weight=0.1,
        seed=3,
    )
    cfg.update(kw)
    return MPPI(TASK.dynamics, TASK.running_cost, MPPIConfig(**cfg), action_dim=1)


def pendulum_smppi(**kw):
    cfg = dict(
        num_samples=300,
        horizon=15,
        temperature=10.0,
        noise_sigma=400.0,
        derivative_low=-160.0,
        derivative_high=160.0,
        action_low=-2.0,
        action_high=2.0,
        dt=0.05,
        control_cost_weight=0.1,
        omega=1.0,
        seed=3,
    )
    cfg.update(kw)
    return SMPPI(TASK.dynamics, TASK.running_cost, SMPPIConfig(**cfg), action_dim=1)


def closed_loop(controller, steps=60, x0=(np.pi, 0.0)):
    x = torch.tensor(x0, dtype=torch.float32)
    actions = []
    for _ in range(steps):
        a = controller.command(x)
        actions.append(a.clone())
        x = TASK.dynamics(x[None], a[None])[0]
    return torch.stack(actions), x


# --- linear-quadratic: MPPI approaches the LQR action -----------------------------------------

A = np.array([[1.0, 0.1], [0.0, 1.0]])
B = np.array([[0.005], [0.1]])
Q = np.eye(2)
R = np.array([[0.1]])


def lqr_open_loop(x0, horizon):
    """The optimal open-loop sequence from x0: the backward Riccati gains, rolled forward."""
    p_inf = scipy.linalg.solve_discrete_are(A, B, Q, R)
    value, gains = p_inf, []
    for _ in range(horizon):
        s = Q + value
        gain = np.linalg.solve(R + B.T @ s @ B, B.T @ s @ A)
        value = A.T @ s @ A - A.T @ s @ B @ gain
        gains.append(gain)
    x, us = np.asarray(x0, dtype=np.float64), []
    for gain in reversed(gains):
        u = -gain @ x
        us.append(u)
        x = A @ x + B @ u
    return np.array(us)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_mppi_converges_to_the_lqr_solution_of_a_linear_quadratic_problem(dtype):
    """Without clamping and with gamma = 0, MPPI's fixed point is the minimiser of the quadratic
    cost: the LQR sequence. Iterating at one state (no shift) must reach it."""
    a_t, b_t = torch.tensor(A, dtype=dtype), torch.tensor(B, dtype=dtype)
    q_t, r_t = torch.tensor(Q, dtype=dtype), torch.tensor(R, dtype=dtype)
    p_t = torch.tensor(scipy.linalg.solve_discrete_are(A, B, Q, R), dtype=dtype)

    def dynamics(x, u):
        return x @ a_t.T + u @ b_t.T

    def cost(x, u, t):
        return torch.einsum("ki,ij,kj->k", x, q_t, x) + torch.einsum("ki,ij,kj->k", u, r_t, u)

    def terminal(x):
        return torch.einsum("ki,ij,kj->k", x, p_t, x)

    horizon, x0 = 20, np.array([1.0, -0.5])
    ctrl = MPPI(
        dynamics,
        cost,
        MPPIConfig(
            num_samples=2000,
            horizon=horizon,
            temperature=0.5,
            noise_sigma=1.0,
            control_cost_weight=0.0,
            seed=0,
        ),
        terminal_cost=terminal,
        action_dim=1,
        dtype=dtype,
    )
    for _ in range(60):
        ctrl.command(torch.tensor(x0, dtype=dtype), shift=False)
    plan = ctrl.U.numpy().astype(np.float64)
    expected = lqr_open_loop(x0, horizon)
    # The first actions carry most of the cost and converge tightly; late ones sit in flat
    # directions of the cost, so the whole plan is checked through its cost.
    assert abs(plan[0, 0] - expected[0, 0]) < 0.05 * abs(expected[0, 0]), (plan[0], expected[0])
    assert np.abs(plan[:3] - expected[:3]).max() < 0.1 * abs(expected[0, 0])

    def total(us):
        x, j = x0.copy(), 0.0
        for u in us:
            x = A @ x + B @ u
            j += x @ Q @ x + u @ R @ u
        return j + x @ scipy.linalg.solve_discrete_are(A, B, Q, R) @ x

    assert total(expected) <= total(plan) < 1.01 * total(expected)


# --- determinism, bounds, diagnostics -----------------------------------------------------------


@pytest.mark.parametrize("factory", [pendulum_mppi, pendulum_smppi])
def test_same_seed_gives_bit_identical_commands(factory):
    a1, _ = closed_loop(factory(), steps=20)
    a2, _ = closed_loop(factory(), steps=20)
    assert torch.equal(a1, a2)
    c = factory()
    a3, _ = closed_loop(c, steps=20)
    c.reset(seed=3)
    a4, _ = closed_loop(c, steps=20)
    assert torch.equal(a3, a4)
    a5, _ = closed_loop(factory(seed=4), steps=20)
    assert not torch.equal(a1, a5)


def test_mppi_swings_up_the_analytic_pendulum():
    _, x = closed_loop(pendulum_mppi(num_samples=500, zero_mean_fraction=0.01), steps=300)
    assert TASK.state_cost(x.numpy()) < 0.1


def test_cumulative_smppi_respects_the_derivative_bound():
    bound, dt = 20.0, 0.05
    ctrl = pendulum_smppi(integration="cumulative", derivative_low=-bound, derivative_high=bound)
    actions, _ = closed_loop(ctrl, steps=80)
    steps = (actions[1:] - actions[:-1]).abs()
    first = actions[0].abs()  # the initial action is 0
    assert float(steps.max()) <= bound * dt + 1e-5
    assert float(first.max()) <= bound * dt + 1e-5
    assert float(steps.max()) > 0.5 * bound * dt  # the bound is reached, so the test bites


@pytest.mark.parametrize("integration", ["offset", "cumulative"])
def test_smppi_clamps_and_diagnostic_shapes(integration):
    ctrl = pendulum_smppi(
        integration=integration,
        derivative_low=-30.0,
        derivative_high=30.0,
        action_low=-1.5,
        action_high=1.0,
    )
    for _ in range(30):
        a = ctrl.command(torch.tensor([np.pi, 0.5]))
        d = ctrl.diagnostics
        assert -1.5 - 1e-6 <= float(a) <= 1.0 + 1e-6
        assert d.nominal.shape == (15, 1) and d.nominal_actions.shape == (15, 1)
        assert d.weighted_noise.shape == (15, 1)
        assert d.sample_costs.shape == (300,) and d.weights.shape == (300,)
        assert 1.0 <= d.effective_sample_size <= 300.0 + 1e-3
        assert float(d.nominal.abs().max()) <= 30.0 + 1e-5
        assert float(d.nominal_actions.max()) <= 1.0 + 1e-6
        assert float(d.nominal_actions.min()) >= -1.5 - 1e-6
        assert torch.isclose(d.weights.sum(), torch.tensor(1.0))


def test_both_readings_differ_and_offset_moves_by_u_dt():
    off = pendulum_smppi(integration="offset")
    cum = pendulum_smppi(integration="cumulative")
    state = torch.tensor([np.pi, 0.0])
    a_off, a_cum = off.command(state), cum.command(state)
    assert not torch.equal(a_off, a_cum)
    # Offset reading: after one update from A = 0, A = clamp(U dt).
    d = off.diagnostics
    torch.testing.assert_close(d.nominal_actions, (d.nominal * 0.05).clamp(-2, 2))
    # Cumulative reading: A = clamp(a_{-1} + cumsum(U) dt) with a_{-1} = 0.
    d = cum.diagnostics
    torch.testing.assert_close(d.nominal_actions, (torch.cumsum(d.nominal, 0) * 0.05).clamp(-2, 2))


@pytest.mark.parametrize("integration", ["offset", "cumulative"])
def test_omega_smooths_smppi_near_upright(integration):
    # Near upright, where SMPPI with and without Omega balances: Omega lowers the chatter. (A
    # large weight, e.g. 30, keeps the pendulum from being caught at all; the paper's point about
    # ad-hoc costs fighting the sampling, seen in the study rather than asserted here.)
    changes = []
    for omega in (0.0, 1.0):
        ctrl = pendulum_smppi(omega=omega, integration=integration)
        actions, x = closed_loop(ctrl, steps=100, x0=(0.2, 0.0))
        assert TASK.state_cost(x.numpy()) < 0.1
        changes.append(float((actions[1:] - actions[:-1]).abs().mean()))
    assert changes[1] < 0.9 * changes[0], changes


def test_action_difference_cost_smooths_mppi():
    # Near upright, where the plain plan chatters; (a large weight chatters again: the paper's
    # point that this cost fights the sampling, seen in the study rather than asserted here).
    x0 = (0.5, 0.0)
    plain, _ = closed_loop(pendulum_mppi(), steps=100, x0=x0)
    costly, _ = closed_loop(
        pendulum_mppi(action_diff_weight=1.0, include_last_action=True), steps=100, x0=x0
    )
    assert (costly[1:] - costly[:-1]).abs().mean() < (plain[1:] - plain[:-1]).abs().mean()


@pytest.mark.parametrize("weight", [[[0.8, 0.0], [0.0, 0.3]], [[0.8, 0.2], [0.2, 0.3]]])
def test_smoothness_cost_is_the_quadratic_form_of_the_action_differences(weight):
    """Diagonal or full W, with and without the last applied action: the cost per sample is
    ``sum_t d_t' W d_t`` over the differences of the sequence (from ``a_{-1}`` when asked),
    on a sample-major and on a permuted (T, m, K) layout alike."""
    ctrl = SMPPI(
        lambda x, a: x,
        lambda x, a, t: x[:, 0],
        SMPPIConfig(num_samples=6, horizon=5, noise_sigma=[1.0, 1.0], omega=weight),
        action_dim=2,
        dtype=torch.float64,
    )
    gen = torch.Generator().manual_seed(0)
    actions = torch.randn(6, 5, 2, generator=gen, dtype=torch.float64)
    last = torch.randn(2, generator=gen, dtype=torch.float64)
    w = torch.tensor(weight, dtype=torch.float64)

    def expected(seq):
        diff = seq[:, 1:] - seq[:, :-1]
        return torch.einsum("ktm,mn,ktn->k", diff, w, diff)

    permuted = actions.permute(1, 2, 0).contiguous().permute(2, 0, 1)
    for seq in (actions, permuted):
        got = ctrl._smoothness_cost(seq, ctrl.omega, include_last=True)  # no last action yet
        torch.testing.assert_close(got, expected(actions), rtol=1e-12, atol=1e-12)
        ctrl.last_action = last
        with_last = torch.cat((last.expand(6, 1, 2), actions), dim=1)
        got = ctrl._smoothness_cost(seq, ctrl.omega, include_last=True)
        torch.testing.assert_close(got, expected(with_last), rtol=1e-12, atol=1e-12)
        got = ctrl._smoothness_cost(seq, ctrl.omega, include_last=False)
        torch.testing.assert_close(got, expected(actions), rtol=1e-12, atol=1e-12)
        ctrl.last_action = None
    assert torch.equal(actions, permuted)  # the differences are fresh, the actions untouched


def test_zero_mean_samples_are_centred_on_the_prior():
    ctrl = pendulum_mppi(
        num_samples=100,
        zero_mean_fraction=0.1,
        noise_sigma=1e-6,
        prior_mean=0.7,
        control_cost_weight=0.0,
    )
    ctrl.U = torch.full((15, 1), -1.0)
    ctrl.command(torch.tensor([np.pi, 0.0]))
    # eps = V - U, and V ~ prior_mean for the last 10 samples.
    costs = ctrl.diagnostics.sample_costs
    assert torch.allclose(costs[-10:], costs[-1].expand(10), rtol=1e-3)
    assert not torch.allclose(costs[0], costs[-1], rtol=1e-3)


# --- Savitzky-Golay ---------------------------------------------------------------------------


@pytest.mark.parametrize("length", [5, 6, 15, 40])
def test_savgol_matrix_matches_scipy(length):
    x = np.random.default_rng(length).normal(size=(length, 2))
    np.testing.assert_allclose(
        savgol_matrix(length) @ x, savgol_filter(x, 5, 3, axis=0), atol=1e-12
    )
    if length >= 7:
        np.testing.assert_allclose(
            savgol_matrix(length, 7, 2) @ x[:, 0], savgol_filter(x[:, 0], 7, 2), atol=1e-12
        )


def test_savgol_with_history_matches_scipy_on_the_concatenation():
    rng = np.random.default_rng(1)
    past, seq = rng.normal(size=(5, 1)), rng.normal(size=(15, 1))
    sgf = SavitzkyGolay(15, history=5, dtype=torch.float64)
    out = sgf(torch.tensor(seq), past=torch.tensor(past)).numpy()
    np.testing.assert_allclose(
        out, savgol_filter(np.vstack([past, seq]), 5, 3, axis=0)[5:], atol=1e-12
    )


def test_sgf_control_update_filters_with_applied_history():
    ctrl = pendulum_mppi(update_law="sgf_control")
    for _ in range(7):
        history_before = ctrl.applied_history.clone()
        u_before = ctrl.U.clone()
        ctrl.command(torch.tensor([np.pi, 0.3]))
        d = ctrl.diagnostics
        raw = (u_before + d.weighted_noise).numpy()
        expected = savgol_filter(np.vstack([history_before.numpy(), raw]), 5, 3, axis=0)[5:]
        np.testing.assert_allclose(d.nominal.numpy(), np.clip(expected, -2, 2), atol=1e-5)


def test_sgf_noise_update_filters_the_weighted_noise():
    ctrl = pendulum_mppi(update_law="sgf_noise")
    ctrl.command(torch.tensor([np.pi, 0.3]))
    u_before = ctrl.U.clone()
    ctrl.command(torch.tensor([np.pi, 0.3]))
    d = ctrl.diagnostics
    expected = u_before.numpy() + savgol_filter(d.weighted_noise.numpy(), 5, 3, axis=0)
    np.testing.assert_allclose(d.nominal.numpy(), np.clip(expected, -2, 2), atol=1e-5)


# --- robustness -------------------------------------------------------------------------------


def test_all_nonfinite_costs_keep_the_plan_and_never_return_nan():
    def bad_dynamics(x, u):
        return x * float("nan")

    ctrl = MPPI(
        bad_dynamics,
        TASK.running_cost,
        MPPIConfig(
            num_samples=50,
            horizon=5,
            noise_sigma=1.0,
            action_low=-2,
            action_high=2,
            initial_action=0.5,
        ),
        action_dim=1,
    )
    plan = ctrl.U.clone()
    a = ctrl.command(torch.tensor([0.0, 0.0]))
    assert torch.isfinite(a).all() and float(a) == 0.5
    assert ctrl.diagnostics.all_nonfinite
    torch.testing.assert_close(ctrl.diagnostics.nominal, plan)


def test_some_nonfinite_costs_get_zero_weight():
    def cost(x, u, t):
        c = TASK.running_cost(x, u, t)
        return torch.where(u[:, 0] > 1.0, torch.full_like(c, float("inf")), c)

    ctrl = MPPI(
        TASK.dynamics,
        cost,
        MPPIConfig(num_samples=200, horizon=5, noise_sigma=1.0, action_low=-2, action_high=2),
        action_dim=1,
    )
    a = ctrl.command(torch.tensor([np.pi, 0.0]))
    assert torch.isfinite(a).all() and not ctrl.diagnostics.all_nonfinite
    assert (ctrl.diagnostics.weights[~torch.isfinite(ctrl.diagnostics.sample_costs)] == 0).all()


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"temperature": 0.0}, "temperature"),
        ({"temperature": -1.0}, "temperature"),
        ({"num_samples": 0}, "num_samples"),
        ({"horizon": -3}, "horizon"),
        ({"noise_sigma": [[1.0, 2.0], [2.0, 1.0]]}, "noise_sigma"),
        ({"noise_sigma": -1.0}, "noise_sigma"),
        ({"action_low": 2.0, "action_high": -2.0}, "action_low"),
        ({"update_law": "median"}, "update_law"),
        ({"control_cost_weight": -0.1}, "control_cost_weight"),
        ({"noise_sigma": [[], [0.0]]}, "noise_sigma must be a number or a list"),  # ragged
        ({"action_high": [1.0, [2.0]]}, "action_high must be a number or a list"),
    ],
)
def test_constructor_rejects_bad_parameters_by_name(kwargs, field):
    with pytest.raises(ValueError, match=field):
        MPPIConfig(**kwargs)


def test_smppi_rejects_bad_derivative_bounds_and_dt():
    with pytest.raises(ValueError, match="derivative_low"):
        SMPPIConfig(derivative_low=1.0, derivative_high=-1.0)
    with pytest.raises(ValueError, match="dt"):
        SMPPIConfig(dt=0.0)
    with pytest.raises(ValueError, match="integration"):
        SMPPIConfig(integration="euler")
    with pytest.raises(ValueError, match="derivative_high must be a number or a list"):
        SMPPIConfig(derivative_high=[[1.0], []])


@pytest.mark.parametrize("factory", [pendulum_mppi, pendulum_smppi])
@pytest.mark.parametrize(
    ("field", "callables", "expected"),
    [
        ("running_cost", {"running_cost": lambda x, u, t: (x**2).sum()}, r"\(K,\) = \(300,\)"),
        ("running_cost", {"running_cost": lambda x, u, t: x[:, :1] ** 2}, r"got shape \(300, 1\)"),
        ("running_cost", {"running_cost": lambda x, u, t: 1.0}, "got float"),
        ("terminal_cost", {"terminal_cost": lambda x: x**2}, r"\(K,\) = \(300,\)"),
        ("dynamics", {"dynamics": lambda x, u: x[:, 0]}, r"\(K, n\) = \(300, 2\)"),
    ],
)
def test_callables_returning_the_wrong_shape_are_named(factory, field, callables, expected):
    ctrl = factory()
    ctrl = type(ctrl)(
        callables.get("dynamics", TASK.dynamics),
        callables.get("running_cost", TASK.running_cost),
        ctrl.config,
        terminal_cost=callables.get("terminal_cost"),
        action_dim=1,
    )
    plan = ctrl.U.clone()
    state = ctrl.generator.get_state()
    with pytest.raises(ValueError, match=field) as info:
        ctrl.command(torch.tensor([np.pi, 0.0]))
    assert re.search(expected, str(info.value)), info.value
    # Nothing moved: the plan, the generator and the history are as before.
    assert torch.equal(ctrl.U, plan) and torch.equal(ctrl.generator.get_state(), state)
    assert ctrl.last_action is None and ctrl.diagnostics is None


def test_state_validation():
    ctrl = pendulum_mppi()
    with pytest.raises(ValueError, match="finite"):
        ctrl.command(torch.tensor([np.nan, 0.0]))
    with pytest.raises(ValueError, match="1-D"):
        ctrl.command(torch.zeros(2, 2))


# --- compile_rollout: the torch.compile path plans what the eager one does --------------------


def _compiled_and_eager(cls, cfg, **kw):
    return [
        cls(TASK.dynamics, TASK.running_cost, cfg, action_dim=1, compile_rollout=c, **kw)
        for c in (False, True)
    ]


def _cat_dynamics(x, u):
    return torch.cat((x[:, :1] + 0.1 * x[:, 1:], x[:, 1:] + 0.1 * u), dim=1)


def test_fold_select_of_cat_reads_columns_from_their_producers():
    """The graph pass behind ``compile_rollout`` is exact and removes the per-step ``cat``."""
    from torch._decomp import get_decompositions
    from torch.fx.experimental.proxy_tensor import make_fx

    from smppi_gym.control.compile import _fold_select_of_cat

    def pendulum_two_steps(x, u):
        return TASK.running_cost(TASK.dynamics(TASK.dynamics(x, u), u), u, 0)

    def cat_two_steps(x, u):
        y = _cat_dynamics(_cat_dynamics(x, u), u)
        return y[:, 0] + y.unbind(-1)[1] + y[:, -1:].sum(1)

    def spanning_slice(x, u):  # reads both parts: the cat must stay
        return _cat_dynamics(x, u)[:, 0:2].sum(1)

    x, u = torch.randn(8, 2, dtype=torch.float64), torch.randn(8, 1, dtype=torch.float64)
    decomps = get_decompositions([torch.ops.aten.stack])
    for fn, folds in ((pendulum_two_steps, True), (cat_two_steps, True), (spanning_slice, False)):
        gm = make_fx(fn, decomposition_table=decomps, tracing_mode="fake")(x, u)
        assert any(n.target is torch.ops.aten.cat.default for n in gm.graph.nodes)
        _fold_select_of_cat(gm.graph)
        gm.recompile()
        left = any(n.target is torch.ops.aten.cat.default for n in gm.graph.nodes)
        assert left is not folds
        torch.testing.assert_close(gm(x, u), fn(x, u), rtol=0, atol=0)


@pytest.mark.slow  # the first torch.compile in a fresh environment takes ~20 s on CPU
def test_compiled_rollout_gives_the_same_commands_as_eager():
    small = dict(num_samples=64, horizon=6, seed=5)
    mppi_cfg = MPPIConfig(noise_sigma=1.0, action_low=-2.0, action_high=2.0, **small)
    smppi_cfg = SMPPIConfig(
        noise_sigma=400.0,
        derivative_low=-160.0,
        derivative_high=160.0,
        action_low=-2.0,
        action_high=2.0,
        dt=0.05,
        **small,
    )
    for cls, cfg in ((MPPI, mppi_cfg), (SMPPI, smppi_cfg)):
        eager, compiled = _compiled_and_eager(cls, cfg)
        x = torch.tensor([np.pi, 0.5])
        for _ in range(8):
            a_eager, a_compiled = eager.command(x), compiled.command(x.numpy())
            torch.testing.assert_close(a_compiled, a_eager, rtol=1e-4, atol=1e-4)
            torch.testing.assert_close(
                compiled.diagnostics.sample_costs,
                eager.diagnostics.sample_costs,
                rtol=1e-5,
                atol=1e-4,
            )
            x = TASK.dynamics(x[None], a_eager[None])[0]


@pytest.mark.slow
def test_compiled_rollout_with_cat_dynamics_and_terminal_cost():
    """A second graph shape: the state built with ``torch.cat`` of columns, a terminal cost."""
    dynamics = _cat_dynamics

    def running_cost(x, u, t):
        return x[:, 0] ** 2 + 0.1 * x[:, 1] ** 2 + 0.01 * u[:, 0] ** 2

    def terminal_cost(x):
        return 10.0 * x[:, 0] ** 2

    cfg = MPPIConfig(num_samples=32, horizon=5, noise_sigma=1.0, seed=2)
    eager, compiled = (
        MPPI(dynamics, running_cost, cfg, terminal_cost=terminal_cost, compile_rollout=c)
        for c in (False, True)
    )
    for _ in range(3):
        x = torch.tensor([1.0, -0.5])
        torch.testing.assert_close(compiled.command(x), eager.command(x), rtol=1e-4, atol=1e-5)


def test_the_returned_action_is_the_callers_to_modify():
    ctrl = pendulum_smppi()
    action = ctrl.command(torch.tensor([np.pi, 0.0]))
    kept = action.clone()
    action.numpy()[:] = 123.0  # a numpy view shares the tensor's memory
    assert torch.equal(ctrl.diagnostics.action, kept)
    assert torch.equal(ctrl.last_action, kept)


def test_a_fused_rollout_replaces_the_horizon_loop_and_excludes_compiling():
    """``rollout=`` is what the controller scores samples with; combined with
    ``compile_rollout`` it is refused."""

    def dynamics(x, a):
        return x + a

    def cost(x, a, t):
        return (x[:, 0] - 1.0) ** 2

    calls = []

    def rollout(state, actions):
        calls.append(actions.shape)
        return ((state[0] + actions.cumsum(1)[..., 0] - 1.0) ** 2).sum(1)

    cfg = MPPIConfig(num_samples=64, horizon=5, noise_sigma=0.3, seed=0)
    fused = MPPI(dynamics, cost, cfg, rollout=rollout, dtype=torch.float64)
    plain = MPPI(dynamics, cost, cfg, dtype=torch.float64)
    for _ in range(3):
        a, b = fused.command(torch.zeros(1)), plain.command(torch.zeros(1))
        torch.testing.assert_close(a, b)
    assert calls == [(64, 5, 1)] * 4  # the first command's shape check, then one per command
    with pytest.raises(ValueError, match="either rollout= or compile_rollout"):
        MPPI(dynamics, cost, cfg, rollout=rollout, compile_rollout=True)
    # A fused rollout of the wrong shape is named on the first command, the plan untouched.
    wrong = MPPI(dynamics, cost, cfg, rollout=lambda s, a: a.sum(dim=(1, 2))[:, None])
    plan = wrong.U.clone()
    with pytest.raises(ValueError, match=r"rollout must return shape \(K,\) = \(64,\)"):
        wrong.command(torch.zeros(1))
    torch.testing.assert_close(wrong.U, plan)


def test_smppi_explore_preset_differs_from_smppi_only_in_the_early_zero_mean_share():
    from smppi_gym.presets import load_agent_preset

    for env_id in ("smppi_gym/PendulumSwingUp-v0", "smppi_gym/KartTrack-v0"):
        base = load_agent_preset("smppi", env_id)[1]
        explore = load_agent_preset("smppi_explore", env_id)[1]
        extra = {"explore_steps", "explore_zero_mean_fraction"}
        assert {k: v for k, v in explore["config"].items() if k not in extra} == base["config"]
        assert explore["config"]["explore_steps"] > 0
        assert (
            explore["config"]["explore_zero_mean_fraction"] > base["config"]["zero_mean_fraction"]
        )
        assert {k: v for k, v in explore.items() if k not in ("config", "label")} == {
            k: v for k, v in base.items() if k not in ("config", "label")
        }


def test_smppi_explores_with_the_larger_zero_mean_share_for_the_first_steps_only():
    # Fed the same states, the explorer matches an SMPPI whose zero-mean share is the explore
    # share for its first explore_steps commands (again after a reset), then leaves it.
    explorer = pendulum_smppi(
        zero_mean_fraction=0.01, explore_steps=3, explore_zero_mean_fraction=0.5
    )
    wide = pendulum_smppi(zero_mean_fraction=0.5)
    states = [torch.tensor([np.pi - 0.1 * i, 0.2 * i]) for i in range(5)]
    for _ in range(2):
        explorer.reset(7)
        wide.reset(7)
        a = [explorer.command(x) for x in states]
        b = [wide.command(x) for x in states]
        assert all(torch.equal(p, q) for p, q in zip(a[:3], b[:3], strict=True))
        assert not torch.equal(a[3], b[3])
    plain = pendulum_smppi(zero_mean_fraction=0.01)
    with pytest.raises(ValueError, match="explore_zero_mean_fraction"):
        SMPPIConfig(explore_zero_mean_fraction=1.0)
    with pytest.raises(ValueError, match="explore_steps"):
        SMPPIConfig(explore_steps=-1)
    unexplored = pendulum_smppi(
        zero_mean_fraction=0.01, explore_steps=0, explore_zero_mean_fraction=0.5
    )
    plain.reset(7)
    unexplored.reset(7)
    assert all(torch.equal(plain.command(x), unexplored.command(x)) for x in states)


# --- the noise, drawn ahead -------------------------------------------------------------------


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("shape", [(1000, 40, 2), (301, 15, 1), (3, 2, 1)])
def test_the_chunked_draw_is_one_draw_of_the_generator(shape, dtype):
    """A command's draw with no thread spare (one fill over the chunk edges): the numbers are
    those of one ``randn`` of the whole shape from the same generator, scaled by each action's
    std, and the generator ends where that draw leaves it (sizes that are and are not
    multiples of 16 m); the chunk by chunk fill is the next test's."""
    from smppi_gym.control.noise import GaussianNoise

    m = shape[2]
    sigma = np.diag([0.3, 2.0] if m == 2 else [0.7])
    generator = torch.Generator().manual_seed(5)
    noise = GaussianNoise(shape, sigma, generator, torch.device("cpu"), dtype)
    assert len(noise._edges) > 2 or shape == (3, 2, 1)
    reference = torch.Generator().manual_seed(5)
    for _ in range(2):
        expected = torch.randn(shape, generator=reference, dtype=dtype)
        for i, std in enumerate(np.sqrt(np.diag(sigma)).tolist()):
            expected[..., i] *= torch.tensor(std, dtype=dtype).item()
        assert torch.equal(noise.take(), expected)
        noise.finish()
        assert torch.equal(generator.get_state(), reference.get_state())


@pytest.mark.parametrize("sigma", [[[0.3, 0.0], [0.0, 2.0]], [[0.3, 0.2], [0.2, 2.0]]])
def test_a_draw_chunk_by_chunk_fills_what_one_draw_fills(sigma):
    """The draw ahead fills its buffer one chunk at a time, a draw in the command in one go:
    the same numbers and generator state, for a diagonal and a full Sigma."""
    from smppi_gym.control.noise import GaussianNoise

    shape = (777, 40, 2)
    noise = GaussianNoise(
        shape, np.array(sigma), torch.Generator(), torch.device("cpu"), torch.float32
    )
    chunks = len(noise._edges) - 1
    assert chunks > 8
    by_chunk, at_once = torch.empty(shape), torch.empty(shape)
    first, second = torch.Generator().manual_seed(2), torch.Generator().manual_seed(2)
    for i in range(chunks):
        noise._draw(by_chunk, i, i + 1, first)
    noise._draw(at_once, 0, chunks, second)
    assert torch.equal(by_chunk, at_once)
    assert torch.equal(first.get_state(), second.get_state())
    covariance = torch.cov(at_once.reshape(-1, 2).T.double())
    np.testing.assert_allclose(covariance.numpy(), sigma, atol=0.03)


def _twins(factory):
    """A controller drawing its noise ahead and one drawing it in each command."""
    ahead, inline = factory(num_samples=2000), factory(num_samples=2000)
    inline.noise.draw_ahead = False
    return ahead, inline


@pytest.mark.parametrize("factory", [pendulum_mppi, pendulum_smppi])
def test_noise_drawn_ahead_on_a_spare_thread_changes_no_command(
    factory, monkeypatch, torch_threads
):
    """Inside one_torch_thread with 2 threads a command draws the next one's noise on the
    spare thread; the commands are those of drawing it in each command, bit for bit, also when
    the generator is reseeded or drawn from between commands (the draw ahead is then dropped)
    and across reset(seed). Outside one_torch_thread, or for a draw below the size that pays
    for the handover, nothing is drawn ahead."""
    from smppi_gym.control import noise
    from smppi_gym.parallel import one_torch_thread

    monkeypatch.setattr(noise, "DRAW_AHEAD_MIN_VALUES", 0)
    ahead, inline = _twins(factory)
    small, _ = _twins(factory)
    x = torch.tensor([np.pi, 0.0])
    torch_threads(2)
    with one_torch_thread():
        for step in range(8):
            if step == 3:
                for c in (ahead, inline):
                    c.generator.manual_seed(11)
            if step == 5:
                for c in (ahead, inline):
                    torch.rand(3, generator=c.generator)
            if step == 6:
                for c in (ahead, inline):
                    c.reset(seed=4)
            spare = ahead.noise._buffers[1]
            a = ahead.command(x)
            assert torch.equal(a, inline.command(x))
            # The draw ahead was taken (its buffer is the command's), or dropped.
            assert (ahead.noise._buffers[0] is spare) == (step not in (0, 3, 5, 6))
            assert ahead.noise._drawn is not None
            assert inline.noise._drawn is None
            x = TASK.dynamics(x[None], a[None])[0]
        monkeypatch.setattr(noise, "DRAW_AHEAD_MIN_VALUES", 2000 * 15 + 1)  # K T m + 1
        small.command(x)
        assert small.noise._drawn is None
    fresh, _ = _twins(factory)
    fresh.command(x)
    assert fresh.noise._drawn is None


def test_a_failing_rollout_leaves_no_draw_running_and_the_stream_intact(monkeypatch, torch_threads):
    """A rollout that raises: the command's draw ahead is completed before the error leaves
    it, so the next command's numbers are the ones it would have drawn anyway."""
    from smppi_gym.control import noise
    from smppi_gym.parallel import one_torch_thread

    monkeypatch.setattr(noise, "DRAW_AHEAD_MIN_VALUES", 0)

    ahead, inline = _twins(pendulum_smppi)
    x = torch.tensor([np.pi, 0.0])
    torch_threads(2)
    with one_torch_thread():
        for c in (ahead, inline):
            c.command(x)
            rollout = c._rollout

            def failing(state, actions):
                raise RuntimeError("model diverged")

            c._rollout = failing
            with pytest.raises(RuntimeError, match="model diverged"):
                c.command(x)
            c._rollout = rollout
        assert ahead.noise._pending is None and ahead.noise._drawn is not None
        assert torch.equal(ahead.command(x), inline.command(x))
