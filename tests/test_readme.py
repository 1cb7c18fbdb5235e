"""The README's Python examples run as written."""

import re
from pathlib import Path

import torch

README = Path(__file__).resolve().parent.parent / "README.md"


def test_readme_python_blocks_run_and_the_example_controls_its_system():
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)
    assert blocks
    for block in blocks:
        namespace: dict = {}
        exec(compile(block, str(README), "exec"), namespace)
    # The SMPPI example drives its double integrator from x = 1 towards the origin.
    assert abs(float(namespace["state"][0])) < 0.2
    assert isinstance(namespace["state"], torch.Tensor)
