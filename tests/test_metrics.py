import numpy as np
import pytest

from smppi_gym.metrics import (
    amplitude_spectrum,
    mean_abs_diff,
    mean_abs_diff2,
    smoothness_sm,
    smoothness_summary,
    total_variation,
)


def test_step_total_variation_and_mean_abs_diff():
    a = np.r_[np.zeros(10), np.full(10, 3.0)]
    assert total_variation(a)[0] == pytest.approx(3.0)
    assert total_variation(a, action_range=6.0)[0] == pytest.approx(0.5)
    assert mean_abs_diff(a)[0] == pytest.approx(3.0 / 19)
    assert mean_abs_diff2(a)[0] == pytest.approx(6.0 / 18)


def test_sine_sm_matches_hand_computation():
    fs, n, f0, amp = 20.0, 200, 2.0, 0.5
    t = np.arange(n) / fs
    a = amp * np.sin(2 * np.pi * f0 * t)
    freqs, amps = amplitude_spectrum(a, fs)
    assert freqs[np.argmax(amps[:, 0])] == pytest.approx(f0)
    assert amps[:, 0].max() == pytest.approx(amp, rel=1e-9)
    bins = n // 2  # rfft bins without DC
    assert smoothness_sm(a, fs)[0] == pytest.approx(2 * amp * f0 / (bins * fs), rel=1e-9)


def test_faster_sine_scores_higher_and_dimensions_are_separate():
    t = np.arange(400) / 20.0
    slow, fast = np.sin(2 * np.pi * 0.5 * t), np.sin(2 * np.pi * 4.0 * t)
    sm = smoothness_sm(np.column_stack([slow, fast]), 20.0)
    assert sm[1] == pytest.approx(8 * sm[0], rel=1e-6)
    summary = smoothness_summary(np.column_stack([slow, 2 * fast]), 20.0, action_range=[1.0, 2.0])
    assert set(summary) == {"mean_abs_diff", "mean_abs_diff2", "total_variation", "smoothness_sm"}
    assert all(v.shape == (2,) for v in summary.values())


def test_bad_range_is_rejected():
    with pytest.raises(ValueError, match="action_range"):
        total_variation(np.zeros(5), action_range=0.0)
