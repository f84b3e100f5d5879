"""Simulator throughput: env steps per second and simulated seconds per wall second.

For each batch size B it times ``DressingEnv.step`` (full_arm start, straight pull, the physics
of the shipped defaults) with the native (C) solver and, as the in-run baseline, the torch
backend of the same solver; then runs one native process per core to measure the machine's
combined throughput. Prints JSON with the median and spread (min/max over repetitions) of each
measurement.

The sleeve hangs free at the full_arm start, where the collision pass's broad phase skips
almost every vertex; ``--contact`` times the catch pull instead, after ``CONTACT_STEPS`` steps
that hook the seam on the fist (the sleeve then lies on the arm, as in most collected steps).

    python benchmarks/sim_throughput.py [--batch 1 8 32 128] [--reps 5] [--steps 10] [--contact]
                                        [--grasp-sweeps N]

``--grasp-sweeps N`` also times the solver with ``SolverConfig.grasp_sweeps = N`` (extra sweeps
near the pinch; the default is 2, so ``--grasp-sweeps 0`` gives the solver without them) and
reports the default's cost against it as the ratio of medians, same run. ``--set KEY=VALUE``
(``hmpc.envs.DressingConfig`` keys, as ``hmpc check-scenarios --set``: ``garment.*``,
``participant.*``, ``start_offset``...) times a design instead of the shipped physics, and the
shipped physics beside it as the baseline (``design_vs_shipped``: the ratio of medians).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import multiprocessing as mp
import os
import statistics
import time

import torch

from hmpc import keys
from hmpc.config import nest_overrides, parse_overrides
from hmpc.envs import DressingConfig, DressingEnv

CONTACT_STEPS = 250  # 2.5 s of the catch pull at 0.1 m/s: the seam is on the fist


def time_env(
    batch: int,
    backend: str,
    steps: int,
    reps: int,
    device: str,
    contact: bool = False,
    grasp_sweeps: int | None = None,
    env: dict | None = None,
) -> list[float]:
    """Seconds per env step, one value per repetition (after one warm-up repetition);
    ``grasp_sweeps`` None: the default solver's; ``env``: simulator overrides (nested)."""
    torch.set_num_threads(1)
    scenario = "catch" if contact else "full_arm"
    base = DressingConfig.from_dict({**(env or {}), "scenario": scenario, "force_limit": 1e3})
    solver = dataclasses.replace(base.solver, backend=backend)
    if grasp_sweeps is not None:
        solver = dataclasses.replace(solver, grasp_sweeps=grasp_sweeps)
    cfg = dataclasses.replace(base, solver=solver)
    env = DressingEnv(cfg, batch_size=batch, device=device)
    td = env.reset()
    action = torch.zeros(batch, keys.ACTION_DIM, device=device)
    action[:, 0] = 0.1
    for _ in range(CONTACT_STEPS if contact else 0):
        td[keys.ACTION] = action
        td = env.step(td)["next"]
    out = []
    for r in range(reps + 1):
        if device == "cuda":
            torch.cuda.synchronize()
        t0 = time.perf_counter()
        for _ in range(steps):
            td[keys.ACTION] = action
            td = env.step(td)["next"]
        if device == "cuda":
            torch.cuda.synchronize()
        if r > 0:  # the first repetition is a warm-up
            out.append((time.perf_counter() - t0) / steps)
    return out


def summary(per_step: list[float], batch: int, procs: int = 1) -> dict:
    sps = [batch * procs / s for s in per_step]
    return {
        "env_steps_per_s": {"median": statistics.median(sps), "min": min(sps), "max": max(sps)},
        "sim_s_per_wall_s": {
            "median": statistics.median(sps) * keys.CONTROL_DT,
            "min": min(sps) * keys.CONTROL_DT,
            "max": max(sps) * keys.CONTROL_DT,
        },
    }


def _worker(args: tuple) -> list[float]:
    return time_env(*args)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--batch", type=int, nargs="+", default=[1, 8, 32, 128])
    p.add_argument("--reps", type=int, default=5)
    p.add_argument("--steps", type=int, default=10)
    p.add_argument(
        "--torch-max-batch", type=int, default=1, help="largest B for the (slow) torch baseline"
    )
    p.add_argument("--contact", action="store_true", help="time the hooked catch pull")
    p.add_argument(
        "--grasp-sweeps", type=int, default=None, help="also time SolverConfig.grasp_sweeps=N"
    )
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a simulator override (DressingConfig keys); the shipped physics is the baseline",
    )
    args = p.parse_args()
    env = nest_overrides(parse_overrides(args.set)) or None
    devices = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])
    cores = os.cpu_count() or 1
    results = []
    for device in devices:
        for b in args.batch:
            row = {"device": device, "batch": b, "contact": args.contact}
            fast = "native" if device == "cpu" else "torch"
            main = time_env(b, fast, args.steps, args.reps, device, args.contact, env=env)
            row[fast] = summary(main, b)
            if env:
                row["design"] = env
                shipped = time_env(b, fast, args.steps, args.reps, device, args.contact)
                row["shipped"] = summary(shipped, b)
                # time per step of the design over that of the shipped physics
                row["design_vs_shipped"] = statistics.median(main) / statistics.median(shipped)
            if device == "cpu" and b <= args.torch_max_batch:
                ref = time_env(b, "torch", args.steps, args.reps, device, args.contact)
                row["torch"] = summary(ref, b)
                row["speedup_native_vs_torch"] = statistics.median(ref) / statistics.median(main)
            if args.grasp_sweeps is not None:
                other = time_env(
                    b, fast, args.steps, args.reps, device, args.contact, args.grasp_sweeps
                )
                row[f"grasp_sweeps_{args.grasp_sweeps}"] = summary(other, b)
                # time per step of the default solver over that of grasp_sweeps=N
                cost = statistics.median(main) / statistics.median(other)
                row[f"default_vs_grasp_sweeps_{args.grasp_sweeps}"] = cost
            if device == "cpu" and cores > 1:
                with mp.get_context("spawn").Pool(cores) as pool:
                    job = (b, fast, args.steps, args.reps, device, args.contact, None, env)
                    per = pool.map(_worker, [job] * cores)
                # Every process ran the same repetitions concurrently: combine rep by rep.
                combined = [max(s) for s in zip(*per, strict=True)]
                row[f"native_{cores}_procs"] = summary(combined, b, cores)
            results.append(row)
            print(json.dumps(row), flush=True)
    print(
        json.dumps(
            {"target_sim_s_per_wall_s": {"cpu_2_cores": 10, "gpu": 500}, "results": results},
            indent=1,
        )
    )


if __name__ == "__main__":
    main()
