import numpy as np
import pytest
import torch

from smppi_gym.envs.kart.task import KartCost, KartCostWeights, KartHistoryTask
from smppi_gym.envs.kart.track import make_track


def test_cost_terms_follow_the_paper():
    track = make_track()
    cost = KartCost(track, dtype=torch.float64)
    v_ref = 40 / 3.6
    inside = [10.0, 0.0, 0.0, v_ref, 0.0, 0.0]
    outside = [10.0, -20.0, 0.0, v_ref, 0.0, 0.0]
    slow = [10.0, 0.0, 0.0, v_ref - 2.0, 0.0, 0.0]
    slipping = [10.0, 0.0, 0.0, 10.0, -3.0, 0.0]  # sigma = atan(0.3) = 0.291 > 0.2
    states = torch.tensor([inside, outside, slow, slipping], dtype=torch.float64)
    actions = torch.zeros(4, 2, dtype=torch.float64)
    c0 = cost(states, actions, 0)
    c3 = cost(states, actions, 3)
    assert c0[0].item() == pytest.approx(0.0)
    assert c0[1].item() == pytest.approx(10000.0)
    assert c3[1].item() == pytest.approx(10000.0 * 0.9**3)
    assert c0[2].item() == pytest.approx(4.0)
    sigma = np.arctan(0.3)
    assert c0[3].item() == pytest.approx((10.0 - v_ref) ** 2 + sigma**2 + 10000.0)


def test_cost_weights_scale_each_term():
    cost = KartCost(make_track(), KartCostWeights(speed=2.0, v_ref=5.0), dtype=torch.float64)
    c = cost(torch.tensor([[10.0, 0, 0, 7.0, 0, 0]], dtype=torch.float64), torch.zeros(1, 2), 0)
    assert c.item() == pytest.approx(8.0)


def test_history_task_builds_the_planning_state_and_restarts_after_a_reset():
    task = KartHistoryTask(history=3)
    obs0 = np.array([5.0, 0.1, 0.01, 1.0, 2.0, 0.3])
    s0 = task.state_from(obs0)
    np.testing.assert_allclose(s0[:6], [1.0, 2.0, 0.3, 5.0, 0.1, 0.01])
    np.testing.assert_allclose(s0[6:], [5.0, 0.1, 0.01, 0.0, 5.0] * 2)  # filler pairs
    task.record(np.array([0.5, 6.0]))
    obs1 = np.array([5.5, 0.0, 0.02, 1.5, 2.0, 0.31])
    s1 = task.state_from(obs1)
    np.testing.assert_allclose(s1[11:], [5.0, 0.1, 0.01, 0.5, 6.0])  # the newest pair last
    task.record(np.array([0.4, 6.0]))
    far = np.array([0.0, 0.0, 0.0, 100.0, 2.0, 0.0])  # put back elsewhere: history restarts
    s2 = task.state_from(far)
    np.testing.assert_allclose(s2[6:], [0.0, 0.0, 0.0, 0.0, 0.0] * 2)
    task.record(np.array([0.0, 1.0]))
    s3 = task.state_from(far, {"off_track": True})
    assert s3.shape == (16,)
    with pytest.raises(RuntimeError, match="record"):
        KartHistoryTask(history=2).record(np.zeros(2))
