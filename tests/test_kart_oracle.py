import numpy as np
import pytest
import torch

from smppi_gym.agents.reference_driver import ReferenceDriver
from smppi_gym.envs.kart.env import KartTrackEnv
from smppi_gym.envs.kart.friction import friction_profile
from smppi_gym.envs.kart.oracle import FrictionMap, OracleKartModel
from smppi_gym.envs.kart.track import make_track


def test_friction_map_follows_the_zones_and_falls_back_outside():
    track, friction = make_track(), friction_profile("validation")
    fmap = FrictionMap(track, friction, dtype=torch.float64)
    rng = np.random.default_rng(0)
    s = rng.uniform(0, track.length, 500)
    x, y, _, _ = track.centerline(s)
    mu = fmap.lookup(torch.as_tensor(x), torch.as_tensor(y)).numpy()
    exact = track.mu_at(s, friction)
    assert np.mean(mu == exact) > 0.98
    # A mismatch is a cell straddling a zone boundary: the value half a cell away.
    before, after = track.mu_at(s - 0.5, friction), track.mu_at(s + 0.5, friction)
    assert np.all((mu == exact) | (mu == before) | (mu == after))
    far = fmap.lookup(torch.tensor([1e5]), torch.tensor([0.0]))
    assert float(far) == friction.base_mu


def test_oracle_model_reproduces_the_env_step_by_step():
    env = KartTrackEnv("validation", observation="full")
    driver = ReferenceDriver(env.course, env.friction)
    model = OracleKartModel(env.course, env.friction, env.params, dtype=torch.float64)
    _, info = env.reset(seed=0)
    matched, total = 0, 0
    for _ in range(600):
        state = info["state"]
        paper_obs = np.r_[state[3:6], state[0:2], np.angle(np.exp(1j * state[2]))]
        action = driver.act(paper_obs, info)
        _, _, _, _, info = env.step(action)
        pred = model.step(torch.as_tensor(state[None]), torch.as_tensor(action[None]))[0].numpy()
        mu_map = float(model.friction.lookup(torch.tensor(state[0]), torch.tensor(state[1])))
        total += 1
        if abs(mu_map - env.geometry.mu(env.geometry.project(state[0], state[1])[0])) < 1e-12:
            matched += 1
            np.testing.assert_allclose(pred, info["state"], atol=1e-8, rtol=0)
    assert matched / total > 0.97


def test_friction_map_rejects_a_bad_resolution():
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="resolution"):
            FrictionMap(make_track(), friction_profile("validation"), resolution=bad)
