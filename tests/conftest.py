"""Shared test settings."""

import torch

# Small batched ops are latency-bound: extra threads only spin on a shared 2-core machine.
torch.set_num_threads(1)
