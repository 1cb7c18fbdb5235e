"""The online friction estimator against known answers: transitions simulated by the
friction-aware learned model itself at a known friction (near the limit it must recover that
friction, below it hold what it had), the acceleration bound, a sudden drop, and bad settings."""

import numpy as np
import pytest
import torch

from smppi_gym.models.friction_estimator import FrictionEstimator, FrictionEstimatorConfig
from smppi_gym.models.vehicle_mlp_files import load_model
from smppi_gym.models.vehicle_training import WEIGHTS_DIR

DT = 0.1
LENGTH = 1000.0


@pytest.fixture(scope="module")
def net():
    model, _ = load_model(WEIGHTS_DIR / "vehicle_mlp_mu_low.pt", friction_input=True)
    return model.double()


def simulate(net, mu, actions, v0=(10.0, 0.0, 0.0)):
    """Velocities ``(N + 1, 3)`` of the learned model itself at friction ``mu`` under
    ``actions`` ``(N, 2)``, the history filled with the first state and action at the start."""
    vs = [np.asarray(v0, np.float64)]
    pairs = []
    with torch.no_grad():
        for a in actions:
            pairs.append(np.concatenate([vs[-1], a]))
            window = ([pairs[0]] * net.history + pairs)[-net.history :]
            x = torch.as_tensor(np.concatenate([*window, [mu]]))[None]
            vs.append(vs[-1] + net(x)[0].numpy())
    return np.array(vs)


def drive(estimator, velocities, actions, s0=0.0):
    """Feed the estimator one transition per action; returns the s reached."""
    s = s0
    estimator.observe(s, velocities[0], None)
    for i, a in enumerate(actions):
        s += velocities[i][0] * DT
        estimator.observe(s, velocities[i + 1], a)
    return s


def corner(steer, steps=40, speed=10.0):
    """Steering ramped up to ``steer`` (rad at the wheel) at a constant desired speed."""
    return np.array([[min(steer, 0.2 * i), speed] for i in range(steps)])


@pytest.mark.parametrize("mu", [0.45, 0.6, 0.75])
def test_near_the_limit_it_recovers_the_friction_the_model_was_simulated_at(net, mu):
    actions = corner(5.0)  # at 10 m/s, 0.9-0.95 of mu g
    est = FrictionEstimator(net, LENGTH)
    s = drive(est, simulate(net, mu, actions), actions)
    assert est.last_verdict is not None and est.last_verdict.bounded(est._hyp)
    assert abs(est.value_at(s) - mu) <= 0.05
    assert abs(est.ahead(s, (0.0,))[0] - mu) <= 0.05  # unmeasured road ahead reads the live value


@pytest.mark.parametrize("prior", [0.5, 0.8])
def test_below_the_limit_every_hypothesis_predicts_alike_and_the_prior_holds(net, prior):
    actions = corner(0.3)  # a gentle bend: about 0.05 g
    est = FrictionEstimator(net, LENGTH, FrictionEstimatorConfig(prior=prior))
    s = drive(est, simulate(net, 0.9, actions), actions)
    assert not est.measured().any()
    assert est.value_at(s) == prior and est.live == prior


def test_a_bound_from_one_side_moves_only_a_value_outside_it(net):
    """At 0.9 with a moderate corner only the low hypotheses are refuted: a prior above the
    bound holds, a prior below it is raised to it."""
    actions = corner(2.0)
    vs = simulate(net, 0.9, actions)
    held = FrictionEstimator(net, LENGTH, FrictionEstimatorConfig(prior=0.8))
    s = drive(held, vs, actions)
    assert held.value_at(s) == pytest.approx(0.8)
    raised = FrictionEstimator(net, LENGTH, FrictionEstimatorConfig(prior=0.4))
    s = drive(raised, vs, actions)
    verdict = raised.last_verdict
    assert verdict is not None and not verdict.bounded(raised._hyp)
    assert raised.value_at(s) == pytest.approx(verdict.lo)
    # Raised no further than the grip the car used vouches for (it used about 0.42 g), even
    # though the model's best guess lies higher.
    grip = max(t.grip for t in raised._window if t.informative)
    limit = grip / raised.config.limit_share
    assert verdict.lo == pytest.approx(limit) and 0.5 < verdict.lo < verdict.best


def cruise(estimator, speed, steps=30):
    v = np.array([speed, 0.0, 0.0])
    for i in range(steps):
        estimator.observe(i * speed * DT, v, None if i == 0 else np.array([0.0, speed]))


def test_a_verdict_the_used_grip_cannot_vouch_for_is_only_a_bound():
    """Cruising straight (no measured acceleration) the model claims mu = 0.5 from both sides:
    with limit_share = 0 the map follows it, with the default the car was nowhere near a limit
    of 0.5, so the prior holds."""
    trusting = FrictionEstimator(
        Fake(history=1, slope=10.0), LENGTH, FrictionEstimatorConfig(limit_share=0.0)
    )
    cruise(trusting, 10.0)
    assert trusting.last_verdict.bounded(trusting._hyp)
    assert trusting.value_at(100.0) == pytest.approx(0.5)
    default = FrictionEstimator(Fake(history=1, slope=10.0), LENGTH)
    cruise(default, 10.0)
    assert not default.last_verdict.bounded(default._hyp)
    assert default.value_at(100.0) == default.config.prior


def test_transitions_slower_than_min_speed_are_not_scored():
    slow = FrictionEstimator(
        Fake(history=1, slope=10.0), LENGTH, FrictionEstimatorConfig(limit_share=0.0)
    )
    cruise(slow, 3.9)  # below the default min_speed of 4 m/s
    assert slow.last_verdict is None and len(slow._window) == 0
    cruise(slow, 4.0)
    assert slow.last_verdict is not None


class Fake(torch.nn.Module):
    """A friction-aware model in form whose prediction of v_y's change is ``slope (mu - 0.5)``
    per step and of everything else none. ``slope = 0`` (blind): the hypotheses never disagree,
    so only the acceleration bound can move the map. ``slope = 10`` (stubborn): a car that holds
    its v_y refutes every hypothesis but 0.5, however gently it drives."""

    friction = True

    def __init__(self, history=2, slope=0.0):
        super().__init__()
        self.history, self.slope = history, slope
        self.register_buffer("output_std", torch.ones(3, dtype=torch.float64))

    def forward(self, x):
        out = torch.zeros(x.shape[0], 3, dtype=x.dtype)
        out[:, 1] = self.slope * (x[:, -1] - 0.5)
        return out


def test_the_measured_acceleration_is_a_hard_lower_bound():
    cfg = FrictionEstimatorConfig(prior=0.4, accel_margin=0.05)
    est = FrictionEstimator(Fake(), LENGTH, cfg)
    # A steady circle at 10 m/s and r = 0.7 rad/s: a_y = r v_x = 7 m/s^2, 0.714 g.
    v = np.array([10.0, 0.0, 0.7])
    est.observe(100.0, v, None)
    est.observe(101.0, v, np.array([2.0, 10.0]))
    assert est.value_at(100.0) == pytest.approx(7.0 / 9.81 - 0.05)
    assert est.measured().sum() == 1
    # Braking at 3 m/s^2 while turning at a_y = 4 m/s^2: 5 m/s^2 in all; a prior above holds.
    est2 = FrictionEstimator(Fake(), LENGTH, FrictionEstimatorConfig(prior=0.8))
    est2.observe(200.0, np.array([10.15, 0.0, 0.4]), None)
    est2.observe(201.0, np.array([9.85, 0.0, 0.4]), np.array([1.0, 5.0]))
    assert est2.floor[est2.bin_of(200.0)] == pytest.approx(np.hypot(3.0, 4.0) / 9.81 - 0.06)
    assert est2.value_at(200.0) == 0.8 and not est2.measured().any()


def test_a_sudden_drop_is_followed_and_the_stale_map_is_scaled_down(net):
    actions, straight = corner(5.0), np.array([[0.0, 10.0]] * 60)
    est = FrictionEstimator(net, LENGTH, FrictionEstimatorConfig(pass_gap=50))
    dry = simulate(net, 0.8, actions)
    s_a = drive(est, dry, actions, s0=0.0)  # corner A
    s_b = drive(est, dry, actions, s0=500.0)  # corner B
    for s in (s_a, s_b):
        assert abs(est.value_at(s) - 0.8) <= 0.05
    drive(est, simulate(net, 0.8, straight), straight, s0=600.0)  # uninformative: nothing moves
    assert abs(est.value_at(s_a) - 0.8) <= 0.05
    est.restart()
    wet = simulate(net, 0.5, actions)
    s_a = drive(est, wet, actions, s0=0.0)  # corner A again, a lap later, in the wet
    assert abs(est.value_at(s_a) - 0.5) <= 0.05
    # Corner B has not been driven since: its dry value was scaled by the drop seen at A.
    assert est.value_at(s_b) < 0.9 * 0.8
    assert abs(est.value_at(s_b) - 0.5) <= 0.1


def test_a_drop_also_scales_what_was_written_just_before_it(net):
    """The corner before the start line is written moments before the first wet corner of the
    next lap, well within ``pass_gap``: it is as stale as the rest and is scaled too."""
    actions, straight = corner(5.0), np.array([[0.0, 10.0]] * 20)
    est = FrictionEstimator(net, LENGTH, FrictionEstimatorConfig(pass_gap=50))
    dry = simulate(net, 0.8, actions)
    drive(est, dry, actions, s0=0.0)  # corner A
    drive(est, simulate(net, 0.8, straight), straight, s0=200.0)
    est.restart()
    s_c = drive(est, dry, actions, s0=900.0)  # corner C, just before the line
    drive(est, simulate(net, 0.8, straight), straight, s0=960.0)
    assert abs(est.value_at(s_c) - 0.8) <= 0.05
    step_c = est.step
    est.restart()
    drive(est, simulate(net, 0.5, actions), actions, s0=0.0)  # corner A in the wet
    assert est.step - step_c < est.config.pass_gap  # C is recent by the pass rule
    assert est.value_at(s_c) < 0.9 * 0.8


def test_restart_keeps_the_map_and_reset_returns_it_to_the_prior(net):
    actions = corner(3.0)
    est = FrictionEstimator(net, LENGTH)
    s = drive(est, simulate(net, 0.6, actions), actions)
    value = est.value_at(s)
    est.restart()
    assert est.value_at(s) == value
    est.observe(0.0, np.array([10.0, 0.0, 0.0]), np.array([0.0, 10.0]))  # nothing spans a jump
    assert est.value_at(s) == value and len(est._window) == 0
    est.reset()
    assert est.value_at(s) == est.config.prior and not est.measured().any()


def test_bins_wrap_around_the_loop(net):
    est = FrictionEstimator(net, LENGTH, FrictionEstimatorConfig(bin_length=2.0))
    assert est.n_bins == 500
    assert est.bin_of(LENGTH + 1.0) == est.bin_of(1.0) == 0
    assert est.bin_of(-1.0) == 499


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [
        ("hypotheses", (0.5, 0.4), "increasing"),
        ("prior", 0.2, "prior must lie within"),
        ("window", 0, "window"),
        ("min_informative", 11, "min_informative"),
        ("tolerance", -1.0, "tolerance"),
        ("bin_length", 0.0, "bin_length"),
        ("drop_ratio", 1.5, "drop_ratio"),
        ("limit_share", 1.5, "limit_share must lie in"),
        ("min_speed", -1.0, "min_speed must be"),
    ],
)
def test_bad_settings_name_the_field(field, value, match):
    with pytest.raises(ValueError, match=match):
        FrictionEstimatorConfig(**{field: value})


def test_a_friction_blind_model_is_refused():
    model, _ = load_model(WEIGHTS_DIR / "vehicle_mlp.pt")
    with pytest.raises(ValueError, match="friction-aware"):
        FrictionEstimator(model, LENGTH)
