"""Geometry, projection, cost map, friction and difficulty checks of the kart circuit."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
import torch

from smppi_gym.envs.kart.cost_map import CostMap
from smppi_gym.envs.kart.friction import SCENARIOS, friction_profile
from smppi_gym.envs.kart.layout import KART_CORNERS, Segment, kart_segments, solve_straights
from smppi_gym.envs.kart.skidpad import Skidpad
from smppi_gym.envs.kart.track import Track, make_track, unwrap_s, wrap_angle
from smppi_gym.envs.kart.track_checks import (
    cost_map_error,
    difficulty_table,
    format_difficulty_table,
)
from smppi_gym.envs.kart.track_plot import plot_track

L = 1016.0


@pytest.fixture(scope="module")
def built() -> tuple[Track, float]:
    """A fresh track (no cached map) and the time its default cost map took to build (s)."""
    track = Track(kart_segments())
    start = time.perf_counter()
    track.cost_map()
    return track, time.perf_counter() - start


@pytest.fixture(scope="module")
def track(built: tuple[Track, float]) -> Track:
    return built[0]


@pytest.fixture(scope="module", params=["ccw", "cw"])
def either(request: pytest.FixtureRequest, track: Track) -> Track:
    return track if request.param == "ccw" else track.reversed()


def _far_pairs(track: Track, ds: float, separation: float) -> tuple[np.ndarray, np.ndarray]:
    """Centre-line samples every ``ds`` m and the mask of pairs > ``separation`` m apart along s."""
    s = np.arange(0.0, track.length, ds)
    x, y, _, _ = track.centerline(s)
    along = np.abs(unwrap_s(s[:, None], s[None, :], track.length))
    return np.hypot(x[:, None] - x, y[:, None] - y), along > separation


# --- layout -------------------------------------------------------------------------------------


def test_layout_matches_design_table(track: Track) -> None:
    straights = [seg.length for seg in track.segments if seg.kind == "straight"]
    np.testing.assert_allclose(
        straights, [45.0, 197.9181895, 45.0, 45.0, 227.9206628, 283.9443480], atol=1e-7
    )
    arcs = [seg for seg in track.segments if seg.kind == "arc"]
    got = [(float(seg.corner_id or 0), abs(seg.radius), math.degrees(seg.turn)) for seg in arcs]
    np.testing.assert_allclose(np.array(got), np.array(KART_CORNERS, dtype=float), atol=1e-12)
    assert [seg.kind for seg in track.segments] == ["straight", "arc"] * 6
    assert track.width == 8.0
    assert track.start_pose == (0.0, 0.0, 0.0)


def test_length_closure_and_total_turn(either: Track) -> None:
    assert either.length == pytest.approx(L, abs=1e-6)
    gap = np.hypot(*(either.poses[-1, :2] - either.poses[0, :2]))
    assert gap < 1e-6
    turn = math.degrees(either.poses[-1, 2] - either.poses[0, 2])
    assert turn == pytest.approx(360.0 if either.direction == "ccw" else -360.0, abs=1e-9)
    x, y, h, _ = either.centerline(np.array([0.0, L, 2 * L - 1e-9]))
    np.testing.assert_allclose(x, x[0], atol=1e-6)
    np.testing.assert_allclose(y, y[0], atol=1e-6)
    assert np.abs(wrap_angle(h - h[0])).max() < 1e-9


def test_no_self_overlap(track: Track) -> None:
    distance, far = _far_pairs(track, 0.5, 60.0)
    # The closest such pair is the two legs of hairpin C1, 17.39 m apart: 9.39 m of ground
    # between the edges.
    assert distance[far].min() > 17.0


def test_centerline_is_consistent_with_its_heading_and_curvature(track: Track) -> None:
    ds = 1e-4
    s = np.linspace(0.0, L, 5001)
    x, y, h, k = track.centerline(s)
    x1, y1, _, _ = track.centerline(s + ds)
    # The chord over ds points along the heading at its middle.
    np.testing.assert_allclose(np.hypot(x1 - x, y1 - y), ds, rtol=1e-6)
    chord = np.arctan2(y1 - y, x1 - x)
    assert np.abs(wrap_angle(chord - h - 0.5 * k * ds)).max() < 1e-5
    assert x.shape == s.shape and track.centerline(3.0)[0].shape == ()


def test_layout_errors() -> None:
    with pytest.raises(ValueError, match="kind"):
        Segment("curve", 1.0)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="length"):
        Segment.straight(-1.0)
    with pytest.raises(ValueError, match="radius"):
        Segment.arc(0.0, 90.0)
    with pytest.raises(ValueError, match="exactly 3"):
        solve_straights([Segment.arc(10.0, 360.0)], [None], 100.0)
    with pytest.raises(ValueError, match="close"):
        Track([Segment.straight(10.0), Segment.arc(5.0, 180.0)])


# --- projection ---------------------------------------------------------------------------------


def test_projection_round_trip(either: Track) -> None:
    rng = np.random.default_rng(0)
    s = rng.uniform(0.0, L, 20_000)
    lateral = rng.uniform(-4.0, 4.0, s.size)
    x, y = either.to_xy(s, lateral)
    ps, pl, ph = either.project(x, y)
    assert np.abs(unwrap_s(s, ps, L)).max() < 1e-6
    assert np.abs(pl - lateral).max() < 1e-6
    assert np.abs(wrap_angle(ph - either.centerline(s)[2])).max() < 1e-9
    assert np.all((ps >= 0.0) & (ps < L))
    assert not either.off_track(x, y).any()
    np.testing.assert_allclose(either.distance(x, y), np.abs(lateral), atol=1e-9)
    hinted, _, _ = either.project(x, y, s_hint=s + rng.uniform(-40.0, 40.0, s.size))
    assert np.abs(unwrap_s(s, hinted, L)).max() < 1e-6


def test_projection_shapes_and_off_track() -> None:
    track = make_track()
    s, lateral, heading = track.project(np.zeros((2, 3)), 1.0)
    assert s.shape == lateral.shape == heading.shape == (2, 3)
    np.testing.assert_allclose(lateral, 1.0)
    x, y = track.to_xy([100.0, 100.0, 100.0], [3.9, 4.1, -4.1])
    np.testing.assert_array_equal(track.off_track(x, y), [False, True, True])


def test_projection_is_continuous_along_the_loop(track: Track) -> None:
    ds = 0.05
    s = np.arange(0.0, 2 * L, ds)
    for lateral in (-4.0, 0.0, 3.99):
        ps, pl, _ = track.project(*track.to_xy(s, lateral))
        step = unwrap_s(ps[:-1], ps[1:], L)
        # Along an offset line, s advances by ds / (1 - k * lateral) with |k * lateral| <= 4 / 7.
        assert step.min() > 0.0 and step.max() < ds / (1.0 - 4.0 / 7.0) + 1e-9
        np.testing.assert_allclose(pl, lateral, atol=1e-6)


def test_s_hint_keeps_an_off_track_point_on_its_leg(track: Track) -> None:
    distance, far = _far_pairs(track, 1.0, 60.0)
    i, j = np.unravel_index(np.argmin(np.where(far, distance, np.inf)), distance.shape)
    s_a, s_b = float(i), float(j)
    (xa, ya), (xb, yb) = (np.array(track.centerline(v)[:2]) for v in (s_a, s_b))
    # Off the track, between the two legs, a little nearer leg b.
    x, y = 0.45 * xa + 0.55 * xb, 0.45 * ya + 0.55 * yb
    s_free, _, _ = track.project(x, y)
    s_hinted, _, _ = track.project(x, y, s_hint=s_a)
    assert abs(unwrap_s(s_b, s_free, L)) < 5.0
    assert abs(unwrap_s(s_a, s_hinted, L)) < 5.0


def test_unwrap_s() -> None:
    assert unwrap_s(1010.0, 4.0, L) == pytest.approx(10.0)
    assert unwrap_s(4.0, 1010.0, L) == pytest.approx(-10.0)
    assert unwrap_s(0.0, 508.0, L) == pytest.approx(508.0)
    assert unwrap_s(508.0, 0.0, L) == pytest.approx(508.0)
    values = unwrap_s(0.0, np.linspace(-3000.0, 3000.0, 10_001), L)
    assert values.min() > -L / 2 and values.max() <= L / 2
    assert torch.allclose(
        unwrap_s(torch.tensor([1010.0]), torch.tensor([4.0]), L), torch.tensor([10.0])
    )
    assert unwrap_s(3.0, 1e6, math.inf) == 1e6 - 3.0


# --- both directions ----------------------------------------------------------------------------


def test_reversed_track_traces_the_same_circuit(track: Track) -> None:
    rev = track.reversed()
    assert rev.direction == "cw" and rev.reversed().direction == "ccw"
    assert rev.start_pose[:2] == pytest.approx((0.0, 0.0), abs=1e-12)
    assert abs(wrap_angle(rev.start_pose[2] - math.pi)) < 1e-12
    s = np.linspace(0.0, L, 3001)
    x, y, h, _ = track.centerline(s)
    xr, yr, hr, _ = rev.centerline(L - s)
    np.testing.assert_allclose(xr, x, atol=1e-9)
    np.testing.assert_allclose(yr, y, atol=1e-9)
    assert np.abs(wrap_angle(hr - h - math.pi)).max() < 1e-9
    interior = (s > 1.0) & (s < L - 1.0)
    sampled = s[interior][::50]
    np.testing.assert_allclose(rev.centerline(L - sampled)[3], -track.centerline(sampled)[3])
    rng = np.random.default_rng(1)
    px, py = track.to_xy(rng.uniform(0, L, 2000), rng.uniform(-4, 4, 2000))
    s_f, l_f, _ = track.project(px, py)
    s_r, l_r, _ = rev.project(px, py)
    assert np.abs(unwrap_s(L - s_f, s_r, L)).max() < 1e-6
    np.testing.assert_allclose(l_r, -l_f, atol=1e-9)
    validation = friction_profile("validation")
    np.testing.assert_array_equal(
        rev.mu_at_xy(px, py, validation), track.mu_at_xy(px, py, validation)
    )
    assert [z.corner_id for z in rev.corner_zones] == [1, 2, 3, 4, 5, 6]
    assert rev.cost_map() is track.cost_map()


def test_make_track_is_shared_per_direction() -> None:
    assert make_track() is make_track("ccw")
    assert make_track("cw").direction == "cw"
    assert make_track("cw").segments == make_track("ccw").reversed().segments
    with pytest.raises(ValueError, match="direction"):
        make_track("left")  # type: ignore[arg-type]


# --- cost map -----------------------------------------------------------------------------------


def test_cost_map_grid_and_sign(built: tuple[Track, float]) -> None:
    # Build time is reported in docs/track.md, not asserted: this machine is shared and noisy.
    track, _ = built
    cmap = track.cost_map()
    assert track.cost_map() is cmap
    assert cmap.resolution == 0.25
    ny, nx = cmap.sdf.shape
    x, y, _, _ = track.centerline(np.arange(0.0, L, 0.5))
    assert x.min() - track.half_width - cmap.origin[0] >= 10.0
    assert y.min() - track.half_width - cmap.origin[1] >= 10.0
    assert cmap.origin[0] + (nx - 1) * cmap.resolution - x.max() - track.half_width >= 10.0
    assert cmap.origin[1] + (ny - 1) * cmap.resolution - y.max() - track.half_width >= 10.0
    # Negative inside, positive outside and beyond the grid. (On the centre line itself the
    # distance has a kink, which bilinear interpolation rounds off by up to resolution / 2.)
    assert cmap.lookup(x, y).max() == 0.0
    assert cmap.signed_distance(x, y).max() < -4.0 + 0.5 * cmap.resolution
    s = np.arange(0.0, L, 0.5)
    for lateral, expected in ((2.0, -2.0), (-2.0, -2.0), (6.0, 2.0), (-6.0, 2.0)):
        sdf = cmap.signed_distance(*track.to_xy(s, lateral))
        np.testing.assert_allclose(sdf, expected, atol=0.01)
    far = cmap.signed_distance([1e4, -1e4, 0.0], [0.0, 0.0, 1e5])
    assert np.all(far > 1e3)
    np.testing.assert_array_equal(cmap.lookup([1e4, 0.0], [0.0, 0.0]), [1.0, 0.0])


def test_cost_map_classification_error(track: Track) -> None:
    error = cost_map_error(track, n_points=100_000, band=1.0, seed=3)
    assert error.fraction < 1e-3
    assert error.max_edge_distance < 0.05


def test_torch_lookup_matches_numpy(track: Track) -> None:
    cmap = track.cost_map()
    rng = np.random.default_rng(2)
    s = rng.uniform(0.0, L, (4, 50, 3))
    x, y = track.to_xy(s, rng.uniform(-6.0, 6.0, s.shape))
    x[0, 0] = (1e4, -1e4, math.nan)  # beyond the grid, or not a position: off the track
    reference = cmap.signed_distance(x, y)
    np.testing.assert_array_equal(cmap.lookup(x, y)[0, 0], 1.0)
    devices = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])
    for device in devices:
        tx, ty = torch.as_tensor(x, device=device), torch.as_tensor(y, device=device)
        exact = cmap.to_torch(device, torch.float64)
        np.testing.assert_allclose(exact.signed_distance(tx, ty).cpu().numpy(), reference)
        lookup = exact.lookup(tx, ty)
        assert lookup.shape == x.shape and lookup.dtype == torch.float64
        assert lookup[0, 0].tolist() == [1.0, 1.0, 1.0]
        np.testing.assert_array_equal(lookup.cpu().numpy(), cmap.lookup(x, y))
        single = cmap.to_torch(device)
        m32 = single.lookup(tx.float(), ty.float())
        assert m32.dtype == torch.float32 and m32.device.type == device
        clear = np.abs(reference) > 1e-3
        np.testing.assert_array_equal(m32.cpu().numpy()[clear], cmap.lookup(x, y)[clear])
        scalar = single.lookup(torch.tensor(0.0, device=device), torch.tensor(0.0, device=device))
        assert scalar.shape == () and scalar.item() == 0.0


# --- friction -----------------------------------------------------------------------------------


def test_friction_scenarios() -> None:
    validation = friction_profile()
    assert validation.corner_mu == (0.95, 0.85, 0.75, 0.65, 0.55, 0.45)
    assert validation.base_mu == 0.8 and validation.name == "validation"
    appendix = friction_profile("appendix")
    assert appendix.corner_mu == (1.0, 0.95, 0.9, 0.85, 0.8, 0.75) and appendix.base_mu == 0.9
    uniform = friction_profile("uniform", mu=0.6)
    assert uniform.is_uniform and uniform.base_mu == 0.6
    custom = friction_profile("custom", corner_mu=[0.5] * 6, base_mu=0.7)
    assert custom.corner_mu == (0.5,) * 6 and not custom.is_uniform
    overridden = friction_profile("validation", base_mu=0.7)
    assert overridden.corner_mu == validation.corner_mu and overridden.base_mu == 0.7


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"scenario": "wet"}, "valid: validation, appendix, uniform, custom"),
        ({"scenario": "uniform"}, "needs the keyword mu"),
        ({"scenario": "uniform", "mu": 0.0}, "mu must be finite and > 0"),
        ({"scenario": "uniform", "mu": 0.5, "base_mu": 0.5}, "takes mu only"),
        ({"scenario": "validation", "mu": 0.5}, "mu is for scenario 'uniform'"),
        ({"scenario": "custom", "corner_mu": [0.5] * 6}, "needs both"),
        ({"corner_mu": [0.5] * 5}, "corner_mu: 6 values expected, got 5"),
        ({"corner_mu": [0.5, 0.5, -0.1, 0.5, 0.5, 0.5]}, r"corner_mu\[2\] must be finite"),
        ({"corner_mu": [0.5, math.nan, 0.5, 0.5, 0.5, 0.5]}, r"corner_mu\[1\]"),
        ({"base_mu": math.inf}, "base_mu must be finite and > 0"),
    ],
)
def test_friction_errors(kwargs: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        friction_profile(**kwargs)


def test_friction_zones_cover_arcs_and_run_in(either: Track) -> None:
    validation = friction_profile("validation")
    for zone in either.corner_zones:
        mu = validation.corner_mu[zone.corner_id - 1]
        middle = 0.5 * (zone.arc_start + zone.arc_end)
        inside = np.array(
            [zone.arc_start - 14.9, zone.arc_start, middle, zone.arc_end, zone.arc_end + 14.9]
        )
        np.testing.assert_array_equal(either.mu_at(inside, validation), mu)
        assert np.all(either.zone_at(inside) == zone.corner_id)
        outside = np.array([zone.arc_start - 15.1, zone.arc_end + 15.1])
        np.testing.assert_array_equal(either.mu_at(outside, validation), 0.8)
    assert either.mu_at(np.zeros((2, 5)), validation).shape == (2, 5)


# --- difficulty ---------------------------------------------------------------------------------


def test_difficulty_validation(track: Track) -> None:
    rows = difficulty_table(track, friction_profile("validation"))
    assert [row.corner_id for row in rows] == [1, 2, 3, 4, 5, 6]
    braking = {row.corner_id: row.needs_braking for row in rows}
    assert braking == {1: True, 2: True, 3: True, 4: False, 5: True, 6: False}
    np.testing.assert_allclose(
        [row.line_radius for row in rows], [11.8, 12.8, 14.7, 51.3, 16.8, 85.7], atol=0.05
    )
    np.testing.assert_allclose(
        [row.v_max for row in rows], [10.5, 10.3, 10.4, 18.1, 9.5, 19.5], atol=0.05
    )
    print(format_difficulty_table(rows))


def test_difficulty_appendix(track: Track) -> None:
    appendix = friction_profile("appendix")
    rows = difficulty_table(track, appendix)
    np.testing.assert_allclose(
        [row.v_max for row in rows], [10.7, 10.9, 11.4, 20.7, 11.5, 25.1], atol=0.05
    )
    print(format_difficulty_table(rows))
    # The paper's appendix runs at 60 km/h, where every sharp corner needs braking again.
    at_60 = difficulty_table(track, appendix, v_ref=60.0 / 3.6)
    assert [row.needs_braking for row in at_60] == [True, True, True, False, True, False]
    print(format_difficulty_table(at_60))


# --- skidpad and figure -------------------------------------------------------------------------


def test_skidpad() -> None:
    pad = Skidpad()
    uniform = friction_profile("uniform", mu=0.4)
    s, lateral, heading = pad.project(np.array([3.0, -200.0]), np.array([1.0, 50.0]))
    np.testing.assert_array_equal(s, [3.0, -200.0])
    np.testing.assert_array_equal(lateral, [1.0, 50.0])
    np.testing.assert_array_equal(heading, 0.0)
    np.testing.assert_array_equal(pad.to_xy(s, lateral), (s, lateral))
    assert not pad.off_track(np.full(4, 1e5), 0.0).any()
    np.testing.assert_array_equal(pad.distance(np.zeros(2), [-3.0, 2.0]), [3.0, 2.0])
    np.testing.assert_array_equal(pad.mu_at(np.arange(3.0), uniform), 0.4)
    np.testing.assert_array_equal(pad.mu_at_xy(1.0, np.arange(3.0), uniform), 0.4)
    with pytest.raises(ValueError, match="one friction"):
        pad.mu_at(0.0, friction_profile("validation"))
    cmap = pad.cost_map()
    assert isinstance(cmap, CostMap)
    np.testing.assert_array_equal(cmap.lookup([0.0, 1e6], [0.0, -1e6]), 0.0)
    tmap = cmap.to_torch("cpu", torch.float64)
    assert tmap.lookup(torch.randn(5, 2) * 1e4, torch.randn(5, 2)).abs().sum().item() == 0.0
    assert pad.reversed() is pad and pad.start_pose == (0.0, 0.0, 0.0)
    assert unwrap_s(0.0, 5.0, pad.length) == 5.0


def test_plot_track_draws_without_pyplot(track: Track) -> None:
    from matplotlib.figure import Figure

    fig = Figure()
    ax = fig.add_subplot()
    mappable = plot_track(ax, track, friction_profile("appendix"))
    labels = sorted(text.get_text() for text in ax.texts if text.get_text())
    assert labels == ["C1", "C2", "C3", "C4", "C5", "C6", "start"]
    assert mappable.get_clim() == (0.4, 1.0)
    # Six zones and six base stretches; C6's zone wraps past s = 0, so it is drawn in two.
    assert len(ax.patches) == 13


def test_scenario_names_are_exported() -> None:
    assert SCENARIOS == ("validation", "appendix", "uniform", "custom")
