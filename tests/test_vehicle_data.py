import numpy as np
import pytest

from smppi_gym.envs.kart.vehicle import VehicleParams
from smppi_gym.models.vehicle_data import load_segments, save_segments
from smppi_gym.models.vehicle_training import (
    held_out_segments,
    load_default_vehicle_model,
    one_step_errors,
    rollout_errors,
    split_windows,
)
from smppi_gym.studies.vehicle_data import collect, collect_validation

SMALL = {
    "mu_values": [0.6],
    "manoeuvres": [("zigzag", "cw"), ("sliding", "open")],
    "duration": 20.0,
}


def test_collection_is_deterministic_for_a_seed_and_differs_across_seeds():
    a = collect(seed=3, progress=False, **SMALL)
    b = collect(seed=3, progress=False, **SMALL)
    c = collect(seed=4, progress=False, **SMALL)
    assert [s.meta for s in a] == [s.meta for s in b]
    for sa, sb in zip(a, b, strict=True):
        np.testing.assert_array_equal(sa.states, sb.states)
        np.testing.assert_array_equal(sa.actions, sb.actions)
    assert not np.array_equal(a[-1].actions, c[-1].actions)
    assert {s.meta["manoeuvre"] for s in a} == {"zigzag", "sliding"}
    assert sum(len(s.actions) for s in a) == 2 * 200


def test_manoeuvres_cover_what_the_paper_asks():
    segs = collect(mu_values=[0.8], duration=60.0, progress=False)
    by = {(s.meta["manoeuvre"], s.meta["direction"]): s for s in segs}
    zig, fast, slide = by[("zigzag", "ccw")], by[("highspeed", "cw")], by[("sliding", "open")]
    kmh = 3.6
    assert 18 < zig.states[100:, 0].mean() * kmh < 26  # 20-25 km/h
    assert fast.states[:, 0].max() * kmh > 38  # holds ~40 km/h where it can
    assert np.abs(slide.states[:, 1]).max() > np.abs(fast.states[:, 1]).max()  # it slides


def test_save_load_round_trip_and_corrupt_file(tmp_path):
    segs = collect(progress=False, **SMALL)
    path = save_segments(tmp_path / "d.npz", segs, plant_hash=VehicleParams().plant_hash(), seed=0)
    loaded, meta = load_segments(path)
    assert meta["plant_hash"] == VehicleParams().plant_hash()
    for a, b in zip(segs, loaded, strict=True):
        np.testing.assert_array_equal(a.states, b.states)
        np.testing.assert_array_equal(a.poses, b.poses)
        assert a.meta == b.meta
    (tmp_path / "bad.npz").write_bytes(b"junk")
    with pytest.raises(ValueError, match=r"bad\.npz"):
        load_segments(tmp_path / "bad.npz")


def test_split_is_chronological_per_segment():
    segs = collect(progress=False, **SMALL)
    (train_x, _), (test_x, _) = split_windows(segs, history=2)
    assert len(train_x) + len(test_x) == sum(len(s.actions) - 1 for s in segs)
    tails = held_out_segments(segs)
    assert all(
        len(t.actions) == len(s.actions) - int(0.7 * len(s.actions))
        for t, s in zip(tails, segs, strict=True)
    )


def test_shipped_model_beats_constant_velocity_on_validation_by_a_wide_margin():
    net, meta = load_default_vehicle_model(plant=VehicleParams().plant_hash())
    validation = collect_validation(duration=40.0)
    ours = one_step_errors(net, validation, meta.history)
    base = one_step_errors(None, validation, meta.history)
    for name in ("v_x", "v_y", "r"):
        assert ours[name]["rms"] < 0.5 * base[name]["rms"], (name, ours[name], base[name])
    roll = rollout_errors(net, validation, meta.history)
    roll_base = rollout_errors(None, validation, meta.history)
    for name in ("v_x", "v_y", "r"):
        assert roll[name]["rms"] < 0.5 * roll_base[name]["rms"], name


def test_blind_high_speed_runs_reach_the_grip_limit_and_are_cut_at_each_reset():
    kwargs = {"mu_values": [0.5], "manoeuvres": [("highspeed", "ccw")], "duration": 60.0}
    aware = collect(progress=False, **kwargs)
    blind = collect(progress=False, highspeed="blind", **kwargs)
    assert len(aware) == 1 and len(blind) > 1  # the blind driver leaves the track
    with pytest.raises(ValueError, match="highspeed"):
        collect(progress=False, highspeed="fast", **kwargs)


@pytest.mark.parametrize("duration", [0.0, -5.0, float("nan"), float("inf")])
def test_bad_duration_is_rejected_by_name(duration):
    with pytest.raises(ValueError, match="duration"):
        collect(progress=False, duration=duration, mu_values=[0.5])
    with pytest.raises(ValueError, match="duration"):
        collect_validation(duration=duration)


def test_limit_circles_sit_near_the_grip_limit_at_speed():
    from smppi_gym.models.vehicle_training import grip_usage
    from smppi_gym.studies.vehicle_data import LIMIT_MANOEUVRE

    (seg,) = collect(mu_values=[0.6], manoeuvres=[LIMIT_MANOEUVRE], duration=30.0, progress=False)
    usage, speed = grip_usage(seg), seg.states[:, 0]
    at_limit = (usage > 0.8) & (usage < 1.05) & (speed > 9.0)
    assert at_limit.mean() > 0.3, at_limit.mean()
    # the paper's sliding manoeuvre, for contrast, rarely holds the limit at speed
    (slide,) = collect(
        mu_values=[0.6], manoeuvres=[("sliding", "open")], duration=30.0, progress=False
    )
    slide_usage = grip_usage(slide)
    assert ((slide_usage > 0.8) & (slide.states[:, 0] > 9.0)).mean() < at_limit.mean() / 2


def test_low_grip_values_come_after_the_paper_set_so_its_data_is_unchanged():
    """collect-data --mu 0.4 ... 1.0 0.3 0.35 (the low-grip model's data) holds the 0.4-1.0
    data segment for segment, then the low-grip segments: each job's seed is its index."""
    from smppi_gym.studies.vehicle_data import LOW_GRIP_MU, TRAINING_MU, TRAINING_MU_LOW

    assert TRAINING_MU_LOW == (*TRAINING_MU, *LOW_GRIP_MU) and max(LOW_GRIP_MU) < min(TRAINING_MU)
    small = {"manoeuvres": [("sliding", "open")], "duration": 8.0, "progress": False}
    base = collect(mu_values=[0.6, 0.8], **small)
    extended = collect(mu_values=[0.6, 0.8, *LOW_GRIP_MU], **small)
    assert [s.meta for s in extended[: len(base)]] == [s.meta for s in base]
    for a, b in zip(base, extended, strict=False):
        np.testing.assert_array_equal(a.states, b.states)
        np.testing.assert_array_equal(a.actions, b.actions)
    assert {s.meta["mu"] for s in extended[len(base) :]} == set(LOW_GRIP_MU)
