"""The README's and the sampling-core page's Python examples run as written."""

import re
from pathlib import Path

import numpy as np
import pytest
import torch

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
SAMPLING_CORE = ROOT / "docs" / "sampling_core.md"


def python_blocks(path: Path) -> list[str]:
    return re.findall(r"```python\n(.*?)```", path.read_text(), flags=re.S)


def run_block(block: str, path: Path) -> dict:
    namespace: dict = {}
    exec(compile(block, str(path), "exec"), namespace)
    return namespace


def test_readme_has_one_example_per_env():
    blocks = python_blocks(README)
    ids = [re.search(r'env_id = "([^"]+)"', b) for b in blocks]
    assert [m.group(1) for m in ids if m] == [
        "smppi_gym/PendulumSwingUp-v0",
        "smppi_gym/KartTrack-v0",
    ]


def test_readme_pendulum_example_acts_within_the_torque_bound():
    ns = run_block(python_blocks(README)[0], README)
    assert np.all(np.abs(ns["action"]) <= 2.0) and np.isfinite(ns["total"])
    assert ns["env"].unwrapped.observation_space.shape == (3,)


@pytest.mark.filterwarnings("ignore::UserWarning")
def test_readme_kart_example_drives_forward_on_the_observation_its_preset_needs():
    ns = run_block(python_blocks(README)[1], README)
    assert ns["kwargs"]["observation"] == "paper_mu"
    assert ns["info"]["s"] > 1.0 and ns["info"]["resets"] == 0


def test_sampling_core_example_controls_its_system():
    blocks = python_blocks(SAMPLING_CORE)
    assert blocks
    for block in blocks:
        namespace = run_block(block, SAMPLING_CORE)
    # The SMPPI example drives its double integrator from x = 1 towards the origin.
    assert abs(float(namespace["state"][0])) < 0.2
    assert isinstance(namespace["state"], torch.Tensor)


def test_the_readme_is_a_five_minute_read():
    """The front page stays short (at most 250 lines); the details live in docs/."""
    lines = README.read_text(encoding="utf-8").splitlines()
    assert len(lines) <= 250, f"README.md has {len(lines)} lines"
