import numpy as np
import pytest
import torch

from smppi_gym.envs.kart.task import KartCost, KartCostWeights, KartHistoryTask, _atan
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


def test_cpu_kernel_equals_the_tensor_cost_on_and_off_the_track():
    """The compiled CPU pass and the tensor formula (any device) give the same cost."""
    track = make_track()
    cost = KartCost(track, dtype=torch.float64)
    gen = torch.Generator().manual_seed(0)
    n = 20000
    states = torch.zeros(n, 6, dtype=torch.float64)
    s = torch.rand(n, generator=gen, dtype=torch.float64) * track.length
    x, y, _, _ = track.centerline(s.numpy())
    lateral = (torch.rand(n, generator=gen, dtype=torch.float64) - 0.5) * 12.0
    states[:, 0] = torch.as_tensor(x) + lateral
    states[:, 1] = torch.as_tensor(y) - lateral
    states[:, 3] = torch.rand(n, generator=gen, dtype=torch.float64) * 25.0 - 2.0
    states[:, 4] = torch.randn(n, generator=gen, dtype=torch.float64) * 2.0
    states[:5, 0] = torch.tensor([float("nan"), float("inf"), -1e6, 1e6, 0.0])
    actions = torch.zeros(n, 2, dtype=torch.float64)
    for t in (0, 7):
        fused, tensor = cost(states, actions, t), cost.cost_tensor(states, t)
        torch.testing.assert_close(fused, tensor, rtol=1e-12, atol=1e-9)
    off_track = cost.cost_map.lookup(states[:, 0], states[:, 1])
    assert 0.1 < float(off_track.mean()) < 0.9  # the test covers both sides of the edge


def test_track_margin_penalises_states_that_close_to_the_edge_in_both_paths():
    """With a 1 m margin a state 3.5 m off the centre line (0.5 m inside the 4 m edge) pays the
    track penalty and one 2.5 m off does not; without the margin neither does."""
    track = make_track()
    s = np.array([5.0, 5.0])  # on the start straight, heading +x: lateral is +y
    x, y, _, _ = track.centerline(s)
    states = torch.zeros(2, 6, dtype=torch.float64)
    states[:, 0] = torch.as_tensor(x)
    states[:, 1] = torch.as_tensor(y) + torch.tensor([3.5, 2.5], dtype=torch.float64)
    states[:, 3] = 40 / 3.6
    actions = torch.zeros(2, 2, dtype=torch.float64)
    paper = KartCost(track, dtype=torch.float64)
    margin = KartCost(track, KartCostWeights(track_margin=1.0), dtype=torch.float64)
    assert paper(states, actions, 0).tolist() == pytest.approx([0.0, 0.0])
    for values in (margin(states, actions, 0), margin.cost_tensor(states, 0)):
        assert values.tolist() == pytest.approx([10000.0, 0.0])


@pytest.mark.parametrize("value", [-0.5, float("nan"), 4.0])
def test_track_margin_outside_the_half_width_is_refused(value):
    with pytest.raises(ValueError, match="track_margin"):
        KartCost(make_track(), KartCostWeights(track_margin=value))


def test_the_kernels_arctangent_is_libms_to_one_ulp():
    rng = np.random.default_rng(0)
    special = [0.0, -0.0, 0.66, -0.66, 2.414213562373095, 1e-300, 1e300, np.inf, -np.inf]
    xs = np.concatenate([rng.normal(0.0, s, 20000) for s in (0.01, 0.5, 2.0, 1e4)] + [special])
    ours = np.array([_atan(float(x)) for x in xs])
    np.testing.assert_allclose(ours, np.arctan(xs), rtol=2.3e-16, atol=0.0)
    assert np.isnan(_atan(float("nan")))


def test_the_cost_kernel_runs_on_torchs_thread_count_with_the_same_result():
    import numba

    from smppi_gym.parallel import MIN_PARALLEL_SAMPLES, threads_for

    cost = KartCost(make_track(), dtype=torch.float32)
    k = MIN_PARALLEL_SAMPLES
    states = torch.randn(k, 6, generator=torch.Generator().manual_seed(1)) * 20.0
    before = torch.get_num_threads()
    try:
        results = []
        for threads in (1, 2):
            torch.set_num_threads(threads)
            results.append(cost(states, torch.zeros(k, 2), 3))
            expected = min(threads, numba.config.NUMBA_NUM_THREADS)
            assert threads_for(k) == expected
            assert threads_for(k - 1) == 1  # too few samples to wake a second thread
            if expected > 1:
                assert numba.get_num_threads() == expected
    finally:
        torch.set_num_threads(before)
    assert torch.equal(results[0], results[1])
    torch.testing.assert_close(results[0], cost.cost_tensor(states, 3), rtol=1e-5, atol=1e-3)


def test_friction_task_carries_the_friction_ahead_and_a_zero_distance():
    task = KartHistoryTask(history=2, friction=True)
    assert task.observation_shape == (10,)
    obs = np.array([5.0, 0.1, 0.01, 1.0, 2.0, 0.3, 0.45, 0.8, 0.8, 0.95])
    state = task.state_from(obs)
    np.testing.assert_allclose(state[:6], [1.0, 2.0, 0.3, 5.0, 0.1, 0.01])
    np.testing.assert_allclose(state[6:11], [5.0, 0.1, 0.01, 0.0, 5.0])  # the filler pair
    np.testing.assert_allclose(state[11:], [0.45, 0.8, 0.8, 0.95, 0.0])
    with pytest.raises(ValueError, match="paper_mu observation"):
        task.state_from(obs[:6])
