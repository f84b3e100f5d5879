"""Simulated worlds for hmpc: the SAPIEN + cloth dressing env as a TorchRL `EnvBase`."""

import warnings

# SAPIEN 3 warns on import when the system has no libvulkan and falls back to its own copy.
# hmpc uses SAPIEN's physics only (no rendering), which needs no Vulkan at all: the warning
# says nothing about hmpc, so it is silenced here, before the first import of sapien.
warnings.filterwarnings("ignore", message="Failed to find system libvulkan", category=UserWarning)

from hmpc.envs.dressing.anthropometry import Anthropometry  # noqa: E402
from hmpc.envs.dressing.cloth import ClothSolver, SolverConfig  # noqa: E402
from hmpc.envs.dressing.env import DressingConfig, DressingEnv  # noqa: E402
from hmpc.envs.dressing.garment import GarmentConfig  # noqa: E402

__all__ = [
    "Anthropometry",
    "ClothSolver",
    "DressingConfig",
    "DressingEnv",
    "GarmentConfig",
    "SolverConfig",
]
