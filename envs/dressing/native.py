"""Builds and loads `cloth_kernels.c`, the CPU cloth solver's substep, with the C compiler.

The library is compiled once per machine (about a second) into ``$HMPC_CACHE_DIR`` (default
``~/.cache/hmpc``), named by a hash of the source and flags, and shared by every process and
batch size. No compiler, or a failed compile, raises with the compiler's message: there is no
slower fallback that would hide it (``SolverConfig(backend="torch")`` is the explicit one).
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import subprocess
import sys
from pathlib import Path

import torch

SOURCE = Path(__file__).with_name("cloth_kernels.c")
# -fno-math-errno lets sqrtf vectorise, and -fno-trapping-math the selects (`l2 > eps ? l2 : eps`:
# an ordered compare may raise FE_INVALID, so with trapping math gcc keeps every constraint and
# capsule loop scalar, ~4x slower; results are bit-identical). No -ffast-math: NaN must stay NaN
# for the divergence checks, and no reassociation keeps the torch reference comparable.
FLAGS = (
    "-O3",
    "-march=native",
    "-std=c99",
    "-fPIC",
    "-shared",
    "-fno-math-errno",
    "-fno-trapping-math",
    "-mprefer-vector-width=512",
)

_F = ctypes.c_float
_I = ctypes.c_int
_P = ctypes.c_void_p
_LIB: ctypes.CDLL | None = None


def _build() -> Path:
    cc = os.environ.get("CC", "cc")
    source = SOURCE.read_bytes()
    tag = hashlib.sha1(source + " ".join((cc, *FLAGS)).encode()).hexdigest()[:16]
    cache = Path(os.environ.get("HMPC_CACHE_DIR", Path.home() / ".cache" / "hmpc"))
    lib = cache / f"cloth_kernels_{tag}.so"
    if lib.exists():
        return lib
    cache.mkdir(parents=True, exist_ok=True)
    print(
        f"hmpc: building the cloth solver's C kernels into {lib} (once per machine, ~2 s)",
        file=sys.stderr,
        flush=True,
    )
    tmp = lib.with_name(f"{lib.name}.{os.getpid()}.tmp")
    try:
        subprocess.run(
            [cc, *FLAGS, str(SOURCE), "-o", str(tmp), "-lm"],
            check=True,
            capture_output=True,
            text=True,
        )
    except FileNotFoundError as e:
        raise RuntimeError(
            f"no C compiler {cc!r} for the CPU cloth solver (apt-get install gcc), or use "
            "SolverConfig(backend='torch')"
        ) from e
    except subprocess.CalledProcessError as e:
        raise RuntimeError(f"compiling {SOURCE} failed:\n{e.stderr}") from e
    os.replace(tmp, lib)  # atomic, so that parallel workers never load a half-written file
    return lib


def kernels() -> ctypes.CDLL:
    """The loaded library (built on first use)."""
    global _LIB
    if _LIB is None:
        lib = ctypes.CDLL(str(_build()))
        lib.xpbd_step.argtypes = [_I, _I, _I, *[_P] * 5, _I, *[_P] * 6, _I, _F, _F, _P, _P]
        lib.xpbd_step.argtypes += [_F, _I]
        lib.xpbd_step.argtypes += [_P] * 7
        lib.xpbd_step.restype = None
        _LIB = lib
    return _LIB


def ptr(t: torch.Tensor) -> int:
    """Address of a contiguous float32/int32 CPU tensor's data (checked: C reads it raw)."""
    if not t.is_contiguous() or t.device.type != "cpu":
        raise ValueError("native kernels need contiguous CPU tensors")
    if t.dtype not in (torch.float32, torch.int32):
        # C would read another dtype's bytes as float32 / int32: garbage, not an error.
        raise ValueError(f"native kernels need float32 or int32 tensors, got {t.dtype}")
    return t.data_ptr()
