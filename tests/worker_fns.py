"""Functions for spawned worker processes in tests: importable without torch, so fast."""

from __future__ import annotations

import os


def square(x: int) -> int:
    return x * x


def die_on_two(x: int) -> int:
    """Kills its worker process outright (as a crash or the OOM killer would) for job 2."""
    if x == 2:
        os._exit(3)
    return x
