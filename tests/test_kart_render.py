"""KartTrack-v0 rendering: the highway-env backend, the numpy fallback and lazy imports."""

from __future__ import annotations

import math
import subprocess
import sys
import textwrap

import gymnasium as gym
import numpy as np
import pytest

import smppi_gym  # noqa: F401  (registers the ids)
from smppi_gym.envs.kart.env import RENDER_BACKENDS, KartTrackEnv
from smppi_gym.envs.kart.track import make_track

ENV_ID = "smppi_gym/KartTrack-v0"


def _run(code: str) -> str:
    out = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    return out.stdout


def _drive(env: gym.Env, steps: int = 40) -> None:
    env.reset(seed=0)
    for _ in range(steps):
        env.step(np.array([0.0, 10.0]))


def _pixel(affine: np.ndarray, x: float, y: float) -> tuple[int, int]:
    """(row, col) of world (x, y)."""
    return int(affine[1, 1] * y + affine[1, 2]), int(affine[0, 0] * x + affine[0, 2])


def test_lazy_imports_and_numpy_fallback():
    """Importing the package, making and stepping the env (even with render_mode set) imports
    neither highway-env nor pygame; without them, "auto" renders through numpy."""
    out = _run(
        """
        import sys
        import gymnasium as gym
        import numpy as np
        import smppi_gym
        env = gym.make("smppi_gym/KartTrack-v0")
        env.reset(seed=0)
        env.step(np.array([0.0, 5.0]))
        env = gym.make("smppi_gym/KartTrack-v0", render_mode="rgb_array")
        env.reset(seed=0)
        env.step(np.array([0.0, 5.0]))
        print(sorted(m for m in ("highway_env", "pygame") if m in sys.modules))
        env = gym.make("smppi_gym/KartTrack-v0", render_mode="rgb_array", render_backend="numpy")
        env.reset(seed=0)
        frame = env.render()
        print(env.unwrapped.render_backend, frame.shape, frame.dtype)
        print(sorted(m for m in ("highway_env", "pygame") if m in sys.modules))
        """
    ).split("\n")
    assert out[0] == "[]"
    assert out[1].startswith("numpy (600, 473, 3) uint8")
    assert out[2] == "[]"
    # highway-env missing: sys.modules[name] = None makes both find_spec and import fail.
    out = _run(
        """
        import sys
        sys.modules["highway_env"] = None
        import gymnasium as gym
        import smppi_gym
        env = gym.make("smppi_gym/KartTrack-v0", render_mode="rgb_array")
        env.reset(seed=0)
        frame = env.render()
        print(env.unwrapped.render_backend, frame.shape, frame.dtype)
        try:
            gym.make("smppi_gym/KartTrack-v0", render_mode="rgb_array", render_backend="highway")
        except ImportError as exc:
            print("ImportError", "bench" in str(exc))
        """
    ).split("\n")
    assert out[0] == "numpy (600, 473, 3) uint8"
    assert out[1] == "ImportError True"


def test_invalid_backend():
    with pytest.raises(ValueError, match=r"render_backend.*'auto', 'highway', 'numpy'"):
        KartTrackEnv(render_mode="rgb_array", render_backend="opengl")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="'auto', 'highway', 'numpy'"):
        gym.make(ENV_ID, render_backend="")
    assert RENDER_BACKENDS == ("auto", "highway", "numpy")


def test_lanes_match_track():
    """The highway-env lanes (mirrored frame) reproduce the centre line and edges exactly; arcs
    are at most 90 degrees and each piece lies in one friction zone."""
    pytest.importorskip("highway_env")
    from smppi_gym.envs.kart.render_highway import MAX_ARC, track_lanes

    for direction in ("ccw", "cw"):
        track = make_track(direction)
        pieces = track_lanes(track)
        assert math.isclose(sum(p.length for p in pieces), track.length, rel_tol=1e-12)
        for piece in pieces:
            lane = piece.lane
            assert math.isclose(lane.length, piece.length, rel_tol=1e-9)
            if hasattr(lane, "radius"):
                assert piece.length / lane.radius <= MAX_ARC + 1e-9
            along = np.linspace(0.0, piece.length, 7)
            s = piece.s_start + along
            np.testing.assert_array_equal(track.zone_at(s[1:-1]), piece.zone)
            for lat in (0.0, track.half_width):
                got = np.array([lane.position(a, lat) for a in along])
                x, y = track.to_xy(s, -lat)
                np.testing.assert_allclose(got[:, 0], x, atol=1e-9)
                np.testing.assert_allclose(got[:, 1], -y, atol=1e-9)


def test_highway_frame():
    pytest.importorskip("highway_env")
    from smppi_gym.envs.kart.render_highway import BACKGROUND, CAR_COLOR, PATH_COLOR, _mu_colors

    env = gym.make(ENV_ID, render_mode="rgb_array", render_backend="highway")
    _drive(env)
    frame = env.render()
    base = env.unwrapped
    assert base.render_backend == "highway" and base._renderer.backend == "highway"
    assert frame.dtype == np.uint8 and frame.shape == (600, 473, 3)
    assert frame.flags.c_contiguous
    affine = base._renderer.affine
    track = base.course
    # The car: its colour within a few pixels of its position.
    row, col = _pixel(affine, base.state[0], base.state[1])
    patch = frame[max(row - 8, 0) : row + 9, max(col - 8, 0) : col + 9]
    assert np.all(patch == CAR_COLOR, axis=-1).sum() >= 10
    assert np.all(frame == PATH_COLOR, axis=-1).any()
    # The track: no background pixel on the centre line; +y world is up (the numpy layout).
    xs, ys, _, _ = track.centerline(np.linspace(0.0, track.length, 400, endpoint=False))
    rows, cols = zip(*(_pixel(affine, x, y) for x, y in zip(xs, ys, strict=True)), strict=True)
    on_line = frame[np.array(rows), np.array(cols)]
    assert not np.all(on_line == BACKGROUND, axis=-1).any()
    assert rows[int(np.argmax(ys))] == min(rows)
    # Each corner's friction zone is shaded with its mu's colour (1.5 m off the centre line).
    colors = _mu_colors(base.friction)
    for zone in track.corner_zones:
        mid = 0.5 * (zone.arc_start + zone.arc_end)
        x, y = track.to_xy(mid, 1.5)
        r, c = _pixel(affine, float(x), float(y))
        assert tuple(frame[r, c]) == colors[zone.corner_id]
    # A later frame reuses the cached road surface and still shows the moved car.
    road = base._renderer.road.surface
    env.step(np.array([0.0, 10.0]))
    assert base._renderer.road.surface is road
    assert not np.array_equal(env.render(), frame)
    # The same road for a second env with the same friction (module cache).
    other = KartTrackEnv(render_mode="rgb_array", render_backend="highway")
    other.render()
    assert other._renderer.road.surface is road


def test_backends_same_size():
    pytest.importorskip("highway_env")
    frames = {}
    for backend in ("highway", "numpy", "auto"):
        env = gym.make(ENV_ID, render_mode="rgb_array", render_backend=backend, direction="cw")
        _drive(env, 10)
        frames[backend] = env.render()
        assert env.unwrapped.render_backend == ("numpy" if backend == "numpy" else "highway")
    assert frames["highway"].shape == frames["numpy"].shape == frames["auto"].shape
    # The numpy frame also has the car and the path in the shared colours.
    assert np.all(frames["numpy"] == (20, 60, 200), axis=-1).any()
    for backend in ("highway", "numpy"):
        env = KartTrackEnv(open_area=True, render_mode="rgb_array", render_backend=backend)
        env.reset()
        frame = env.render()
        assert frame.shape == (600, 600, 3) and frame.dtype == np.uint8
        assert np.all(frame == (20, 60, 200), axis=-1).sum() >= 10  # the car, mid-frame
