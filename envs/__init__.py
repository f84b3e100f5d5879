"""Simulated worlds for hmpc: the SAPIEN + cloth dressing env as a TorchRL `EnvBase`."""

from hmpc.envs.dressing.anthropometry import Anthropometry
from hmpc.envs.dressing.cloth import ClothSolver, SolverConfig
from hmpc.envs.dressing.env import DressingConfig, DressingEnv
from hmpc.envs.dressing.garment import GarmentConfig

__all__ = [
    "Anthropometry",
    "ClothSolver",
    "DressingConfig",
    "DressingEnv",
    "GarmentConfig",
    "SolverConfig",
]
