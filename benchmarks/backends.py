"""Collection throughput by backend: trials per minute, process vs Ray, 1 and 2 workers.

Runs ``hmpc collect`` (``recipes/collect.yaml``: random driver, guard, strain readout) on a
small collection, end to end as the command does (spawning workers or starting a local Ray,
their imports, simulation, the summary), once per backend and worker count per repetition,
the configurations interleaved so that a change of load on a shared machine hits them alike.
Prints JSON: per configuration the median and spread (min, max) of trials per minute over the
repetitions, and the chunks' own simulation time per trial (the same work on every backend: the
difference in trials per minute is the backend's start-up, which a longer collection
amortises), and each configuration's speed relative to one process worker in the same
repetition (``speed_vs_process_1``).

    python benchmarks/backends.py [--trials 16] [--trials-per-chunk 4] [--steps 100] [--reps 3]

Needs the ray extra (``pip install -e '.[ray]'``).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import tempfile
import time
from pathlib import Path

import ray
import torch

from hmpc.config import load_recipe
from hmpc.data.collect import collect

CONFIGS = [("process", 1), ("process", 2), ("ray", 1), ("ray", 2)]


def run_once(backend: str, workers: int, args: argparse.Namespace, out: Path) -> dict:
    """One collection into ``out``: its wall time and its chunks' summed simulation time."""
    cfg = load_recipe(
        "recipes/collect.yaml",
        {
            "out_dir": str(out),
            "trials": args.trials,
            "trials_per_chunk": args.trials_per_chunk,
            "steps": args.steps,
            "workers": workers,
            "backend": backend,
            "progress": False,
        },
    )
    t0 = time.perf_counter()
    summary = collect(cfg)
    wall = time.perf_counter() - t0
    return {"wall_s": wall, "chunk_s": summary["chunk_wall_s_total"]}


def spread(values: list[float]) -> dict:
    return {
        "median": round(statistics.median(values), 2),
        "min": round(min(values), 2),
        "max": round(max(values), 2),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=16)
    parser.add_argument("--trials-per-chunk", type=int, default=4)
    parser.add_argument("--steps", type=int, default=100, help="per trial (multiple of 20)")
    parser.add_argument("--reps", type=int, default=3)
    args = parser.parse_args()
    torch.set_num_threads(1)
    runs: dict[tuple[str, int], list[dict]] = {c: [] for c in CONFIGS}
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        for rep in range(args.reps):
            for backend, workers in CONFIGS:
                out = Path(tmp) / f"{backend}_{workers}_{rep}"
                runs[backend, workers].append(run_once(backend, workers, args, out))
    results = []
    baseline = runs[CONFIGS[0]]  # one process worker: the ratios' reference, rep by rep
    for (backend, workers), reps in runs.items():
        results.append(
            {
                "backend": backend,
                "workers": workers,
                "trials_per_min": spread([args.trials * 60 / r["wall_s"] for r in reps]),
                "speed_vs_process_1": spread(
                    [b["wall_s"] / r["wall_s"] for b, r in zip(baseline, reps, strict=True)]
                ),
                "wall_s": spread([r["wall_s"] for r in reps]),
                "chunk_s_per_trial": spread([r["chunk_s"] / args.trials for r in reps]),
            }
        )
    print(
        json.dumps(
            {
                "benchmark": "collect throughput by backend (recipes/collect.yaml, end to end)",
                "trials": args.trials,
                "trials_per_chunk": args.trials_per_chunk,
                "steps_per_trial": args.steps,
                "reps": args.reps,
                "results": results,
                "total_s": round(time.perf_counter() - t0, 1),
                "cpus": os.cpu_count(),
                "load_average_1min_at_end": round(os.getloadavg()[0], 2),
                "torch": torch.__version__,
                "ray": ray.__version__,
                "python": platform.python_version(),
            },
            indent=1,
        )
    )


if __name__ == "__main__":
    main()
