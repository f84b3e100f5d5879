"""Inference latency of the haptic model (F, G, F o G) on one CPU thread; prints JSON.

Measures, after warm-up, over ``--reps`` repetitions each:

- ``estimator_step``: one 100 Hz ``HapticModel.estimate`` at batch 1;
- ``forecast_batched``: ``HapticModel.forecast`` of 28 candidates, H = 20, in one batch;
- ``forecast_per_candidate_loop`` (baseline): the same 28 forecasts one candidate at a time.

Without checkpoints the paper's architecture (3 x 50 LSTMs) runs with random weights: latency
does not depend on the weight values.

Example:
    .venv/bin/python benchmarks/model_inference.py --reps 300
    .venv/bin/python benchmarks/model_inference.py \
        --estimator outputs/train/estimator/estimator.pt \
        --predictor outputs/train/predictor/predictor.pt
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time
from collections.abc import Callable

import torch

from hmpc.keys import ACTION_DIM, MEAS_DIM
from hmpc.modules import ForceMapEstimator, HapticModel, MeasurementPredictor, load_haptic_model


def measure(fn: Callable[[], object], reps: int, warmup: int) -> dict:
    """Latency statistics of ``fn()`` in milliseconds."""
    for _ in range(warmup):
        fn()
    samples = []
    for _ in range(reps):
        start = time.perf_counter_ns()
        fn()
        samples.append((time.perf_counter_ns() - start) / 1e6)
    q = statistics.quantiles(samples, n=100, method="inclusive")
    return {
        "p50_ms": statistics.median(samples),
        "p95_ms": q[94],
        "p5_ms": q[4],
        "min_ms": min(samples),
        "max_ms": max(samples),
        "spread_p95_over_p50": q[94] / statistics.median(samples),
        "reps": reps,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reps", type=int, default=300)
    parser.add_argument("--warmup", type=int, default=50)
    parser.add_argument("--candidates", type=int, default=28)
    parser.add_argument("--horizon", type=int, default=20)
    parser.add_argument("--estimator", help="estimator checkpoint (default: random weights)")
    parser.add_argument("--predictor", help="predictor checkpoint (default: random weights)")
    args = parser.parse_args()
    if args.reps < 200:
        parser.error("--reps must be >= 200 for stable percentiles")
    if (args.estimator is None) != (args.predictor is None):
        parser.error("give both --estimator and --predictor, or neither")

    torch.set_num_threads(1)
    torch.manual_seed(0)
    if args.estimator:
        model = load_haptic_model(args.estimator, args.predictor)
    else:
        model = HapticModel(ForceMapEstimator(), MeasurementPredictor()).eval()
    k, horizon = args.candidates, args.horizon
    x = torch.randn(1, MEAS_DIM)
    actions = torch.randn(1, k, ACTION_DIM) * 0.1

    def per_candidate_loop() -> list:
        return [model.forecast(x, state, actions[:, i : i + 1], horizon) for i in range(k)]

    with torch.inference_mode():  # as in HapticMPCController.step
        _, state = model.estimate(x, model.initial_state(1))
        results = {
            "estimator_step": measure(lambda: model.estimate(x, state), args.reps, args.warmup),
            "forecast_batched": measure(
                lambda: model.forecast(x, state, actions, horizon), args.reps, args.warmup
            ),
            "forecast_per_candidate_loop": measure(
                lambda: [
                    model.forecast(x, state, actions[:, i : i + 1], horizon) for i in range(k)
                ],
                args.reps,
                args.warmup,
            ),
        }
    batched = results["forecast_batched"]["p50_ms"]
    loop = results["forecast_per_candidate_loop"]["p50_ms"]
    report = {
        "setup": {
            "threads": torch.get_num_threads(),
            "torch": torch.__version__,
            "machine": platform.machine(),
            "processor": platform.processor() or platform.platform(),
            "weights": "checkpoints" if args.estimator else "random (paper architecture)",
            "estimator_batch": 1,
            "candidates": k,
            "horizon_steps": horizon,
        },
        **results,
        "speedup_batched_vs_loop_p50": loop / batched,
        "estimator_steps_per_s_p50": 1e3 / results["estimator_step"]["p50_ms"],
        "decisions_per_s_p50": 1e3 / batched,
    }
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
