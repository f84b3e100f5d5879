"""System identification speed: CMA-ES generations per minute (one batched replay each).

Records ``--trials`` catch trials of ``--seconds`` in the simulator (the shipped record recipe's
hidden garment), then runs ``hmpc sysid`` on them for ``--generations`` generations of
``--population`` candidates (the shipped recipe's four parameters, wandb off) and reads each
generation's wall time from its log (every generation settles its new garments, then replays
population x trials envs). Prints JSON: generations per minute, median and spread (min/max).

    python benchmarks/sysid_generations.py [--population 8] [--trials 3] [--seconds 1.6]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
from pathlib import Path

import torch

from hmpc.config import load_recipe
from hmpc.sysid.fit import run_sysid
from hmpc.sysid.record import record

ROOT = Path(__file__).parents[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--population", type=int, default=8)
    parser.add_argument("--trials", type=int, default=3)
    parser.add_argument("--seconds", type=float, default=1.6)
    parser.add_argument("--generations", type=int, default=4)
    args = parser.parse_args()
    torch.set_num_threads(1)
    os.chdir(ROOT)
    with tempfile.TemporaryDirectory() as tmp:
        rec = load_recipe("recipes/sysid_record.yaml")
        trial = {"start": "catch", "segments": [[[0.2, 0.0, 0.0, 0.0], args.seconds]]}
        rec.update(out_dir=tmp, sets={"fit": [trial] * args.trials})
        record(rec)
        recipe = load_recipe("recipes/sysid.yaml")
        recipe.update(
            out_dir=f"{tmp}/run",
            trials=f"{tmp}/fit",
            heldout=None,
            generations=args.generations,
            population=args.population,
            landscape_points=0,
            progress=False,
            wandb={"mode": "disabled"},
        )
        run_sysid(recipe)
        log = [json.loads(line) for line in Path(f"{tmp}/run/log.jsonl").read_text().splitlines()]
    per_minute = [60.0 / r["wall_s"] for r in log]
    print(
        json.dumps(
            {
                "population": args.population,
                "trials": args.trials,
                "trial_s": args.seconds,
                "batch": args.population * args.trials,
                "generations": len(log),
                "generations_per_minute": {
                    "median": statistics.median(per_minute),
                    "min": min(per_minute),
                    "max": max(per_minute),
                },
                "cpu_count": os.cpu_count(),
            },
            indent=1,
        )
    )


if __name__ == "__main__":
    main()
