import os

import torch

# One thread keeps timing noise and nondeterministic reductions out of the tests on small boxes.
torch.set_num_threads(1)
os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
