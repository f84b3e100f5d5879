"""Where one oracle decision's time goes, and the oracle rows' trials before and after the cut.

The oracle (``hmpc.mpc.oracle``) scores the 28 candidates on clones of the simulator. For B envs
of a ``full_arm`` trial in contact (a straight pull that has brought the seam onto the forearm)
it times ``OraclePlanner.plan_from_state`` at H = 1, 5 and 20 env steps, one thread, and splits
each decision into

- ``clone``: ``DressingEnv.set_state`` of the B x 28 clones (of which ``set_participants``: every
  clone's arm re-read from its SAPIEN scene),
- ``step``: the shadow's H steps (of which ``solver``: ``ClothSolver.step``; the rest is the
  env's observation: force map, flags, piercing),
- ``scoring``: the rest (the state repeated per candidate, J, the clearance constraint, the
  choice);

besides the once-per-process costs: ``settle`` (the hanging sleeve, ``settled_sleeve``'s first
call) and ``build`` (the shadow env of B x 28 SAPIEN scenes). Then it runs the oracle rows of a
Table I chunk (``--trial-horizons``, one env per validation arm, ``--trial-scenario``) twice in
the same process: ``before``, the oracle planning for every env at every decision, as it did,
and ``after``, planning only for the envs whose trial is live; the two rollouts must be
bit-identical (``same_trials``).

    python benchmarks/oracle_decision.py [--batch 4] [--reps 5] [--trial-steps 1500]
                                         [--trial-arms 2] [--trial-horizons 1 5 20]

Prints JSON: seconds, median and [min, max] over the repetitions.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from collections.abc import Callable
from pathlib import Path

import torch
from tensordict import TensorDict

from hmpc import keys
from hmpc.envs import DressingConfig, DressingEnv
from hmpc.envs.dressing.env import settled_sleeve
from hmpc.mpc.controllers import ControllerFactory, ControllerSpec
from hmpc.mpc.oracle import OraclePlanner
from hmpc.runtime.participants import load_participants
from hmpc.runtime.rollout import run_row_groups

ROOT = Path(__file__).resolve().parents[1]
RECIPE = ROOT / "recipes" / "mpc.yaml"
CONTACT_STEPS = 450  # 4.5 s of a straight pull at 0.1 m/s: the seam lies on the forearm


def summary(samples: list[float]) -> dict[str, float | list[float]]:
    return {
        "median_s": round(statistics.median(samples), 5),
        "range_s": [round(min(samples), 5), round(max(samples), 5)],
    }


class Timer:
    """Accumulates the wall time of the calls of the methods it wraps, per name."""

    def __init__(self) -> None:
        self.totals: dict[str, float] = {}

    def wrap(self, owner: object, method: str, name: str) -> None:
        inner: Callable = getattr(owner, method)

        def timed(*args, **kwargs):
            start = time.perf_counter()
            try:
                return inner(*args, **kwargs)
            finally:
                self.totals[name] = self.totals.get(name, 0.0) + time.perf_counter() - start

        setattr(owner, method, timed)


def contact_state(batch: int) -> tuple[DressingEnv, list]:
    """B envs of the first validation arms, pulled straight along +X into contact."""
    arms = load_participants(ROOT / "recipes" / "participants.yaml", "validation")[:batch]
    env = DressingEnv(DressingConfig(scenario="full_arm"), batch_size=batch, seed=0)
    env.set_participants(arms)
    env.reset()
    pull = TensorDict({keys.ACTION: torch.tensor([[0.1, 0.0, 0.0, 0.0]] * batch)}, [batch])
    for _ in range(CONTACT_STEPS):
        env.step(pull)
    return env, list(env.participants)


def time_decisions(batch: int, reps: int, horizons: list[int]) -> dict:
    config = DressingConfig(scenario="full_arm")
    settled_sleeve.cache_clear()
    start = time.perf_counter()
    settled_sleeve(config.garment, config.solver, config.settle_steps, "cpu")
    out: dict = {"settle_s": round(time.perf_counter() - start, 4), "horizons": {}}
    env, participants = contact_state(batch)
    state = env.get_state()
    out["gripper_force_N"] = [
        round(float(f), 2)
        for f in state["observation", keys.MEASUREMENT][:, keys.FORCE].norm(dim=-1)
    ]
    for h in horizons:
        start = time.perf_counter()
        oracle = OraclePlanner.from_recipe(RECIPE, config, batch, h)
        build = time.perf_counter() - start
        oracle.plan_from_state(state, participants)  # warm-up: the arms are built once
        timer, shadow = Timer(), oracle.shadow
        timer.wrap(shadow, "set_state", "clone")
        timer.wrap(shadow, "set_participants", "set_participants")
        timer.wrap(shadow, "step", "step")
        timer.wrap(shadow.solver, "step", "solver")
        parts: dict[str, list[float]] = {}
        for _ in range(reps):
            timer.totals.clear()
            start = time.perf_counter()
            oracle.plan_from_state(state, participants)
            t = {"total": time.perf_counter() - start, **timer.totals}
            t["scoring"] = t["total"] - t["clone"] - t["step"]
            for name, value in t.items():
                parts.setdefault(name, []).append(value)
        out["horizons"][str(h)] = {
            "build_s": round(build, 4),
            **{name: summary(v) for name, v in parts.items()},
            "env_steps_per_decision": batch * oracle.k * h,
            "step_s_per_env_step": round(
                statistics.median(parts["step"]) / (batch * oracle.k * h), 6
            ),
        }
    return out


def time_trials(scenario: str, arms: int, steps: int, horizons: list[int]) -> dict:
    """The oracle rows of a Table I chunk, planning for every env (before) and for the live
    envs (after): wall time of each and whether the two rollouts are identical."""
    participants = load_participants(ROOT / "recipes" / "participants.yaml", "validation")[:arms]
    config = DressingConfig(scenario=scenario)
    make = ControllerFactory(RECIPE)
    rows = [ControllerSpec("oracle", h) for h in horizons]
    out: dict = {
        "scenario": scenario,
        "arms": arms,
        "max_steps": steps,
        "rows": [r.name for r in rows],
    }
    rollouts = {}
    for label in ("before", "after"):
        planned: list[int] = []

        def build(row, env, envs, label=label, planned=planned):
            policy = make(row, env, envs)
            plan = policy.planner.plan_from_state
            policy.planner.plan_from_state = lambda s, p: planned.append(len(p)) or plan(s, p)
            if label == "before":  # the oracle as it was: every env at every decision
                policy.decide = lambda td, state, x, due: policy.plan_now().action
            return policy

        start = time.perf_counter()
        _, rollout, final = run_row_groups(config, participants, rows, build, steps, seed=0)
        out[label] = {
            "wall_s": round(time.perf_counter() - start, 2),
            "env_decisions_planned": sum(planned),
        }
        out["trial_steps"] = final["steps"].tolist()
        rollouts[label] = rollout
    live = torch.tensor(out["trial_steps"])
    same = all(
        torch.equal(rollouts["before"][key][b, :n], rollouts["after"][key][b, :n])
        for key in (keys.ACTION, ("next", keys.MEASUREMENT), ("next", keys.FORCE_MAP))
        for b, n in enumerate(live.tolist())
    )
    out["same_trials"] = same
    out["after_over_before"] = round(out["after"]["wall_s"] / out["before"]["wall_s"], 3)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=4, help="envs per decision (B)")
    parser.add_argument("--reps", type=int, default=5)
    parser.add_argument("--horizons", type=int, nargs="+", default=[1, 5, 20])
    parser.add_argument("--trial-scenario", default="catch")
    parser.add_argument("--trial-arms", type=int, default=2, help="0: no trials")
    parser.add_argument("--trial-steps", type=int, default=1500)
    parser.add_argument("--trial-horizons", type=int, nargs="+", default=[1, 5, 20])
    args = parser.parse_args()
    torch.set_num_threads(1)
    report = {
        "benchmark": "oracle_decision",
        "batch": args.batch,
        "threads": torch.get_num_threads(),
        "cpu_count": os.cpu_count(),
        # Other processes on the machine inflate the times: compare runs at similar load.
        "load_average_1min_before": round(os.getloadavg()[0], 2),
        "decision": time_decisions(args.batch, args.reps, args.horizons),
    }
    if args.trial_arms:
        report["trials"] = time_trials(
            args.trial_scenario, args.trial_arms, args.trial_steps, args.trial_horizons
        )
    report["load_average_1min_after"] = round(os.getloadavg()[0], 2)
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
