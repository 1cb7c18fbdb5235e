"""SMPPI's integration inside the action bounds: no wind-up of the plan, U the true derivative of A,
and the plain arithmetic when the actions are unbounded."""

import math

import pytest
import torch

from smppi_gym.control import SMPPI, SMPPIConfig
from smppi_gym.control.bounds import Box, Cumulative, Offset

DT = 0.1
BOUND = 1.0


def integrator(x, u):
    """A 1-D integrator x' = x + u dt."""
    return x + u * DT


def slope_cost(slope):
    """``slope * x``: the total cost falls with every action step toward ``-sign(slope)``, so the
    best plan sits on that bound all along the horizon."""
    return lambda x, u, t: slope * x[:, 0]


def pressing_smppi(integration, seed=0, **kw):
    cfg = dict(
        num_samples=500,
        horizon=40,
        temperature=1.0,
        noise_sigma=1.0,
        derivative_low=-10.0,
        derivative_high=10.0,
        action_low=-BOUND,
        action_high=BOUND,
        dt=DT,
        omega=0.0,
        control_cost_weight=0.0,
        integration=integration,
        seed=seed,
    )
    cfg.update(kw)
    return SMPPI(integrator, slope_cost(-1.0), SMPPIConfig(**cfg), action_dim=1)


def _start(ctrl):
    return ctrl.initial_action if ctrl.last_action is None else ctrl.last_action


def _clipped_scan(start, rates, low, high):
    """The reference: a_t = clip(a_{t-1} + v_t dt), one step at a time, along dim -2."""
    out, prev = [], start
    for v in rates.unbind(-2):
        prev = torch.maximum(torch.minimum(prev + v * DT, high), low)
        out.append(prev)
    return torch.stack(out, dim=-2)


@pytest.mark.parametrize("integration", ["offset", "cumulative"])
def test_the_nominal_plan_never_winds_past_the_bound(integration):
    """Under a cost that pushes hard against the bound, the plan's integral stays inside it and
    U is the finite difference of A (cumulative: from the last applied action; offset: from the
    plan before the update). Today's clamp-after-integration let U's integral run past it."""
    ctrl = pressing_smppi(integration)
    x = torch.zeros(1)
    pressed = 0
    for _ in range(60):
        start, before = _start(ctrl).clone(), ctrl.A.clone()
        a = ctrl.command(x)
        x = integrator(x[None], a[None])[0]
        u, plan = ctrl.diagnostics.nominal, ctrl.diagnostics.nominal_actions
        if integration == "cumulative":
            integral = start + torch.cumsum(u, 0) * DT
            previous = torch.cat((start[None], plan[:-1]))
        else:
            integral, previous = before + u * DT, before
        assert float(integral.abs().max()) <= BOUND + 1e-5
        torch.testing.assert_close(u, (plan - previous) / DT, rtol=0, atol=1e-4)
        pressed += int(float(plan.max()) > BOUND - 0.05)
    assert pressed > 40  # the plan did press on the bound, so the test bites


@pytest.mark.parametrize("integration", ["offset", "cumulative"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_action_leaves_the_bound_the_step_after_the_cost_reverses(integration, seed):
    """After pressing against the bound, the first command under the reversed cost is off it.

    What the bounded integration guarantees: a plan on the bound has U = 0 there (U is re-derived
    from the clipped A), so about half the samples step off the bound at t = 0, and the applied
    a_0 = sum_k w_k a_0^k is below the bound as soon as any of them has a weight, which the
    reversed cost gives them. A wound-up plan (U > 0 with A clipped) instead keeps the samples on
    the bound at t = 0 until the updates have brought U down: main stayed on it for 1-3 steps."""
    ctrl = pressing_smppi(integration, seed=seed)
    x = torch.zeros(1)
    for _ in range(60):
        a = ctrl.command(x)
        x = integrator(x[None], a[None])[0]
    assert float(a) > BOUND - 0.1  # pressing on the bound
    ctrl.running_cost = slope_cost(1.0)
    assert float(ctrl.command(x)) < BOUND - 1e-3


def test_clipped_scan_matches_the_step_by_step_reference_and_its_realised_derivatives():
    gen = torch.Generator().manual_seed(0)
    k, t, m = 64, 12, 3
    low = torch.tensor([-1.0, -math.inf, 0.0])
    high = torch.tensor([1.0, 0.5, math.inf])
    integ = Cumulative(DT, Box(low, high), (k, t, m), torch.empty(0))
    derivs = torch.randn(k, t, m, generator=gen) * 8
    plan_u = torch.randn(t, m, generator=gen)
    start = torch.tensor([0.9, -0.2, 0.1])
    actions, eps = integ.samples(derivs, plan_u, torch.zeros(t, m), start)
    torch.testing.assert_close(actions, _clipped_scan(start, derivs, low, high))
    assert bool(((actions >= low) & (actions <= high)).all())
    previous = torch.cat((start.expand(k, 1, m), actions[:, :-1]), dim=1)
    torch.testing.assert_close(plan_u + eps, (actions - previous) / DT, rtol=0, atol=1e-5)
    # A realised derivative lies between 0 and the sampled one: the clip only shortens a step.
    realised = plan_u + eps
    assert bool(
        (realised * derivs >= -1e-5).all() and (realised.abs() <= derivs.abs() + 1e-5).all()
    )
    # The plan: the same scan, and U re-derived from it.
    new_u, new_a = integ.plan(plan_u * 20, torch.zeros(t, m), start)
    torch.testing.assert_close(new_a, _clipped_scan(start, plan_u * 20, low, high))
    previous = torch.cat((start[None], new_a[:-1]))
    torch.testing.assert_close(new_u, (new_a - previous) / DT, rtol=0, atol=1e-5)


def test_offset_samples_are_clamped_and_their_noise_is_the_realised_offset():
    gen = torch.Generator().manual_seed(1)
    k, t, m = 32, 6, 2
    low, high = torch.tensor([-1.0, -2.0]), torch.tensor([1.0, 2.0])
    integ = Offset(DT, Box(low, high), (k, t, m), torch.empty(0))
    derivs = torch.randn(k, t, m, generator=gen) * 30
    plan_u, plan_a = torch.randn(t, m, generator=gen), torch.rand(t, m, generator=gen) - 0.5
    actions, eps = integ.samples(derivs, plan_u, plan_a, torch.zeros(m))
    torch.testing.assert_close(actions, torch.clamp(plan_a + derivs * DT, low, high))
    torch.testing.assert_close(plan_u + eps, (actions - plan_a) / DT, rtol=0, atol=1e-5)
    new_u, new_a = integ.plan(plan_u * 50, plan_a, torch.zeros(m))
    torch.testing.assert_close(new_a, torch.clamp(plan_a + plan_u * 50 * DT, low, high))
    torch.testing.assert_close(new_u, (new_a - plan_a) / DT, rtol=0, atol=1e-5)


@pytest.mark.parametrize("integration", ["offset", "cumulative"])
def test_unbounded_actions_integrate_with_the_plain_arithmetic_bit_for_bit(integration):
    free = dict(action_low=-math.inf, action_high=math.inf)
    ctrl = pressing_smppi(integration, **free)
    k, t, m = ctrl.K, ctrl.T, ctrl.m
    derivs = torch.randn(k, t, m, generator=torch.Generator().manual_seed(2))
    plan_u, plan_a, start = torch.randn(t, m), torch.randn(t, m), torch.tensor([0.3])
    actions, eps = ctrl.integration.samples(derivs, plan_u, plan_a, start)
    if integration == "cumulative":
        expected = torch.cumsum(derivs, dim=-2).mul_(DT).add_(start)
    else:
        expected = torch.add(plan_a, derivs, alpha=DT)
    assert torch.equal(actions, expected)
    assert torch.equal(eps, derivs - plan_u)
    x = torch.zeros(1)
    for _ in range(20):
        start = _start(ctrl).clone()
        x = integrator(x[None], ctrl.command(x)[None])[0]
    d = ctrl.diagnostics
    if integration == "cumulative":
        assert torch.equal(d.nominal_actions, torch.cumsum(d.nominal, 0).mul_(DT).add_(start))
    assert float(d.nominal_actions.max()) > 1.5 * BOUND  # nothing held the plan back


def test_box_clamps_shared_and_per_dimension_bounds_like_a_tensor_clamp():
    values = torch.randn(50, 7, 3) * 5
    low = torch.tensor([-1.0, -math.inf, -2.0])
    high = torch.tensor([1.0, 3.0, math.inf])
    expected = torch.clamp(values, low, high)
    assert torch.equal(Box(low, high).clamp_(values), expected)
    rows = torch.randn(3, 40) * 5  # dimension first, as in the cumulative scan
    assert torch.equal(Box(low, high).clamp_(rows.clone(), dim=0), torch.clamp(rows.T, low, high).T)
    shared = torch.randn(20, 4, 2) * 5
    bounds = torch.tensor([-2.0, -2.0]), torch.tensor([2.0, 2.0])
    assert torch.equal(Box(*bounds).clamp_(shared.clone()), torch.clamp(shared, *bounds))
    free = torch.randn(5, 2)
    box = Box(torch.full((2,), -math.inf), torch.full((2,), math.inf))
    assert not box.bounded and torch.equal(box.clamp_(free.clone()), free)
