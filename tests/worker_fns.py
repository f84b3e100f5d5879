"""Functions for spawned worker processes in tests: importable without torch, so fast."""

from __future__ import annotations

import os
import time
from pathlib import Path


def square(x: int) -> int:
    return x * x


def die_on_two(x: int) -> int:
    """Kills its worker process outright (as a crash or the OOM killer would) for job 2."""
    if x == 2:
        os._exit(3)
    return x


def fail_or_touch(job: tuple[int, str]) -> int:
    """Job 0 raises; every other job waits 1 s, then leaves a file named after it in a folder."""
    i, folder = job
    if i == 0:
        raise ValueError("job 0 failed")
    time.sleep(1.0)
    (Path(folder) / f"{i}.done").touch()
    return i


def pid(_: int) -> int:
    return os.getpid()
