"""Which ``rgb_array`` backend draws KartTrack-v0, and the renderer it builds.

Two backends of the same frame: highway-env's road and vehicle graphics on pygame
(:mod:`~smppi_gym.envs.kart.render_highway`, imported at the first frame only) or a matplotlib
background drawn once with the car and path rasterised in numpy
(:mod:`~smppi_gym.envs.kart.render_numpy`, the fallback without highway-env).
"""

from __future__ import annotations

import importlib.util
import warnings
from typing import Any

from smppi_gym.envs.kart.checks import check_choice
from smppi_gym.envs.kart.friction import FrictionProfile
from smppi_gym.envs.kart.render_numpy import NumpyRenderer
from smppi_gym.envs.kart.skidpad import Course

RENDER_BACKENDS = ("auto", "highway", "numpy")


def _importable(name: str) -> bool:
    try:
        return importlib.util.find_spec(name) is not None
    except (ImportError, ValueError):
        return False


def resolve_render_backend(backend: str, rendering: bool = True) -> str:
    """``"highway"`` or ``"numpy"`` for the ``render_backend`` argument, without importing.

    ``"auto"`` is ``"highway"`` when highway-env and pygame can be found, else ``"numpy"``.
    ``"highway"`` when they cannot be found raises ``ImportError`` if ``rendering``.
    """
    check_choice("render_backend", backend, RENDER_BACKENDS)
    found = _importable("highway_env") and _importable("pygame")
    if backend == "auto":
        return "highway" if found else "numpy"
    if backend == "highway" and rendering and not found:
        raise ImportError(
            "render_backend='highway' needs highway-env and pygame "
            "(pip install 'smppi-gym[bench]'); use render_backend='numpy' or 'auto'"
        )
    return backend


def make_renderer(backend: str, course: Course, friction: FrictionProfile, size: int = 600) -> Any:
    """A renderer with ``frame(state, path, params) -> (H, W, 3) uint8`` and ``backend``.

    ``backend`` is a ``render_backend`` argument (``"auto"`` resolved by
    :func:`resolve_render_backend`). ``"highway"`` imports
    :mod:`smppi_gym.envs.kart.render_highway` (pygame, highway-env) here, not before; if that
    import fails under ``"auto"`` the numpy renderer is used, with a warning.
    """
    if resolve_render_backend(backend) == "highway":
        try:
            from smppi_gym.envs.kart.render_highway import HighwayRenderer
        except ImportError as exc:
            if backend == "highway":
                raise
            warnings.warn(
                f"highway-env rendering unavailable ({exc}); using the numpy renderer",
                stacklevel=3,
            )
        else:
            return HighwayRenderer(course, friction, size)
    return NumpyRenderer(course, friction, size)
