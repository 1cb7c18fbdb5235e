import os
from collections.abc import Callable, Iterator

import pytest
import torch

# One thread keeps timing noise and nondeterministic reductions out of the tests on small boxes.
torch.set_num_threads(1)
os.environ.setdefault("SDL_VIDEODRIVER", "dummy")


@pytest.fixture
def torch_threads() -> Iterator[Callable[[int], None]]:
    """``torch_threads(n)`` sets torch's thread count for the rest of a test; the count from
    before comes back when it ends, failed or not."""
    before = torch.get_num_threads()
    yield torch.set_num_threads
    torch.set_num_threads(before)
