"""Latency of one replanning call (28 candidates) on one CPU thread; prints JSON.

Runs the real ``hmpc.modules.HapticModel`` (3 x 50 LSTM estimator and predictor, random
weights: latency does not depend on training) through :class:`hmpc.mpc.planner.FixedSetPlanner`
for B = 1 and 32 envs and H = 20 (one G step) and 100 (1 s, by recursion). For each it also
times ``model.forecast`` alone (the floor: the planner's own overhead is the difference) and a
naive baseline that scores the candidates one by one in a Python loop, and the planner with the
recipe's clearance constraint and stop avoidance. Everything runs under
``torch.inference_mode()``, as in ``HapticMPCController.step``.

Usage::

    .venv/bin/python benchmarks/planner_latency.py [--reps 200]

Times are per call, in milliseconds: p50, p95 and spread (p95 - p5).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import torch
import yaml
from tensordict import TensorDict

from hmpc.keys import ARM_CLEARANCE, ARM_NORMAL, MEAS_DIM, MEASUREMENT, MODEL_STATE
from hmpc.mpc.candidates import CandidateSet
from hmpc.mpc.clearance import ClearanceConstraint
from hmpc.mpc.cost import HapticCost
from hmpc.mpc.model_env import HapticModelEnv
from hmpc.mpc.planner import FixedSetPlanner
from hmpc.mpc.stop_avoidance import StopAvoidance

RECIPE = Path(__file__).resolve().parents[1] / "recipes" / "mpc.yaml"
CASES = [  # (B envs, H env steps, repetitions relative to --reps)
    (1, 20, 1.0),
    (32, 20, 0.1),
    (1, 100, 0.5),
    (32, 100, 0.05),
]
TARGETS_MS = {(1, 20): 2.0, (1, 100): 10.0}  # p50 targets of issue 4
UP = torch.tensor([0.0, 0.0, 1.0])  # the skin's normal below the gripper


def percentiles(samples: list[float]) -> dict[str, float]:
    ms = sorted(1e3 * s for s in samples)
    q = statistics.quantiles(ms, n=20, method="inclusive")  # q[0] = p5, q[18] = p95
    return {
        "p50_ms": round(statistics.median(ms), 4),
        "p95_ms": round(q[18], 4),
        "spread_ms": round(q[18] - q[0], 4),
    }


def timed(fn, reps: int, warmup: int = 5) -> list[float]:
    for _ in range(warmup):
        fn()
    samples = []
    for _ in range(reps):
        start = time.perf_counter()
        fn()
        samples.append(time.perf_counter() - start)
    return samples


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reps", type=int, default=200, help="repetitions for B=1, H=20")
    args = parser.parse_args()
    torch.set_num_threads(1)
    torch.manual_seed(0)
    try:
        from hmpc.modules import ForceMapEstimator, HapticModel, MeasurementPredictor
    except ImportError as err:
        print(json.dumps({"error": f"hmpc.modules.HapticModel is missing: {err}"}))
        return 1

    recipe = yaml.safe_load(RECIPE.read_text())
    candidates = CandidateSet.from_config(recipe["candidates"])
    model = HapticModel(ForceMapEstimator(), MeasurementPredictor()).eval()
    report = {
        "benchmark": "planner_latency",
        "model": "hmpc.modules.HapticModel (random weights)",
        "candidates": len(candidates),
        "threads": torch.get_num_threads(),
        "torch": torch.__version__,
        "cpu": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        # Other processes on the machine inflate the times: compare runs at similar load.
        "load_average_1min_before": round(os.getloadavg()[0], 2),
        "cases": [],
    }
    with torch.inference_mode():
        for batch, horizon, share in CASES:
            reps = max(5, int(args.reps * share))
            env = HapticModelEnv(model, HapticCost(), horizon_steps=horizon)
            planner = FixedSetPlanner(env, candidates)
            # A state that has seen half a second of measurements, as mid-trial.
            state = model.initial_state(batch)
            for _ in range(50):
                x = 0.05 * torch.randn(batch, MEAS_DIM)
                _, state = model.estimate(x, state)
            td = TensorDict({MEASUREMENT: x, MODEL_STATE: state}, batch_size=[batch])
            actions = candidates.actions.expand(batch, *candidates.actions.shape)

            def naive(x=x, state=state, env=env, horizon=horizon, batch=batch):
                costs = []
                for action in candidates.actions:  # one model call per candidate
                    held = action.expand(batch, 1, 4)
                    fc = model.forecast(x, state, held, horizon)
                    costs.append(env.cost(fc.force_map, held, horizon))
                return torch.cat(costs, dim=-1).argmin(-1)

            same_choice = torch.equal(naive(), planner.plan(td).index)
            planned = percentiles(timed(lambda td=td, p=planner: p.plan(td), reps))
            # The recipe's clearance constraint (the arm 5 cm below) and stop avoidance.
            clear_env = HapticModelEnv(
                model,
                HapticCost(),
                horizon_steps=horizon,
                clearance=ClearanceConstraint.from_config(recipe["clearance"]),
                stop_avoidance=StopAvoidance.from_config(
                    recipe["stop_avoidance"], recipe["safety"]["max_force"]
                ),
            )
            arm = td.clone(recurse=False).update(
                {ARM_CLEARANCE: torch.full((batch, 1), 0.05), ARM_NORMAL: UP.expand(batch, 3)}
            )
            clear_planner = FixedSetPlanner(clear_env, candidates)
            constrained = percentiles(timed(lambda td=arm, p=clear_planner: p.plan(td), reps))
            floor = percentiles(
                timed(lambda x=x, s=state, a=actions, h=horizon: model.forecast(x, s, a, h), reps)
            )
            loop = percentiles(timed(naive, max(3, reps // 4)))
            case = {
                "batch": batch,
                "horizon_steps": horizon,
                "reps": reps,
                "planner": planned,
                "planner_with_constraints": constrained,
                "constraints_over_plain_p50": round(constrained["p50_ms"] / planned["p50_ms"], 3),
                "model_forecast_only": floor,
                "naive_loop": loop,
                "naive_over_batched_p50": round(loop["p50_ms"] / planned["p50_ms"], 2),
                "same_choice_as_naive": same_choice,
            }
            target = TARGETS_MS.get((batch, horizon))
            if target is not None:
                case["target_p50_ms"] = target
                case["meets_target"] = planned["p50_ms"] <= target
            report["cases"].append(case)
    report["load_average_1min_after"] = round(os.getloadavg()[0], 2)
    print(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
