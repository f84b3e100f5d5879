"""Decision quality of learned models: their choices scored by the oracle, on the same states.

Held-out RMSE says how close F o G's numbers are; MPC only needs the *ranking* of the 28
candidates to be right where it matters. Here one model (the driver) runs Algorithm 1 in the
simulator; at every decision the oracle (:class:`~hmpc.oracle.OraclePlanner`) scores all
candidates on exact clones of the true state, and every model under test scores them with its
own F o G, each following the driver's trajectory in shadow (it estimates every measurement
and commits the candidate the driver executed). A model's **regret** at a decision is the true
J of its choice minus the true J of the best candidate whose true rollout does not end the
trial; choosing one that does end it (10 N stop, collision, ...) is counted apart. Decisions are
grouped by the true total arm force at decision time.

Example:
    >>> from hmpc.modules import ForceMapEstimator, HapticModel, MeasurementPredictor
    >>> model = HapticModel(ForceMapEstimator(), MeasurementPredictor())
    >>> report = score_decisions("recipes/mpc.yaml", {"untrained": model}, "untrained",
    ...                          trials=1, max_steps=40)
    >>> report["untrained"]["all"]["decisions"]
    2
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import torch
from tensordict import TensorDict
from torch import nn

from hmpc import keys
from hmpc.candidates import CandidateSet
from hmpc.controller import HapticMPCController, load_recipe
from hmpc.cost import HapticCost
from hmpc.envs import DressingConfig, DressingEnv
from hmpc.oracle import OraclePlanner

# Upper edges [N] of the true total arm force bins decisions are grouped by.
FORCE_BINS_N = (1.0, 3.0, 6.0, float("inf"))


def _bin_name(i: int) -> str:
    low = 0.0 if i == 0 else FORCE_BINS_N[i - 1]
    high = FORCE_BINS_N[i]
    return f">= {low:g} N" if high == float("inf") else f"{low:g}-{high:g} N"


def score_decisions(
    recipe: Mapping | str | Path,
    models: Mapping[str, nn.Module],
    driver: str,
    scenario: str = "full_arm",
    trials: int = 8,
    max_steps: int = 1500,
    seed: int = 0,
) -> dict:
    """Regret of each model's choices against the oracle along the driver's trials.

    Args:
        recipe: the MPC recipe (cost, candidates, horizon, timing, safety).
        models: name -> F o G (``HapticModel``) to score; ``driver`` is one of them.
        driver: the model whose controller moves the envs.
        scenario, trials, max_steps, seed: the trials (one batched env).

    Returns:
        ``{name: {bin: {"decisions", "mean_regret", "oracle_agreement", "chose_failing"}}}``
        with the bins of :data:`FORCE_BINS_N` and ``"all"``, plus ``"driver_success"`` (the
        share of trials the driver dressed).
    """
    if driver not in models:
        raise ValueError(f"driver {driver!r} is not one of the models {sorted(models)}")
    if trials < 1 or max_steps < 1:
        raise ValueError(f"trials and max_steps must be >= 1, got {trials} and {max_steps}")
    recipe = load_recipe(recipe)
    controllers = {
        name: HapticMPCController.from_recipe(recipe, model=model, batch_size=trials)
        for name, model in models.items()
    }
    env = DressingEnv(DressingConfig(scenario=scenario), batch_size=trials, seed=seed)
    oracle = OraclePlanner(
        env.config,
        trials,
        CandidateSet.from_config(recipe["candidates"]),
        HapticCost.from_config(recipe["cost"]),
        int(recipe["horizon_steps"]),
    )
    drive = controllers[driver]
    states = {name: c.env.model.initial_state(trials) for name, c in controllers.items()}
    edges = torch.tensor(FORCE_BINS_N)
    n_bins = len(FORCE_BINS_N) + 1  # the bins and "all"
    sums = {name: torch.zeros(n_bins, 4) for name in models}  # n, regret, agree, failing
    td = env.reset()
    done = torch.zeros(trials, dtype=torch.bool)
    success = torch.zeros(trials, dtype=torch.bool)
    with torch.inference_mode():
        for _ in range(max_steps):
            x = td[keys.MEASUREMENT]
            for name, c in controllers.items():
                if name != driver:
                    _, states[name] = c.env.model.estimate(x, states[name])
            decided = drive.decisions
            action = drive.step(x).clone()
            if drive.decisions > decided:  # the driver replanned at this step
                truth = oracle.plan_from_state(env.get_state(), list(env.participants))
                executed = drive.last_plan.index
                force = td[keys.FORCE_MAP].abs().sum(-1)
                bins = torch.bucketize(force, edges)
                valid_cost = truth.costs.masked_fill(truth.failed, torch.inf)
                best = valid_cost.min(-1).values
                # Decisions where every candidate fails have no regret to measure.
                counted = ~done & torch.isfinite(best)
                for name, c in controllers.items():
                    if name == driver:
                        costs = drive.last_plan.costs
                    else:
                        view = TensorDict(
                            {keys.MEASUREMENT: x.clone(), keys.MODEL_STATE: states[name]},
                            batch_size=[trials],
                        )
                        candidates = c.planner.candidates.expand(trials, -1, -1)
                        costs, forecast = c.env.score(view, candidates)
                        states[name] = c.env.model.commit(states[name], forecast, executed)
                    choice = costs.argmin(-1, keepdim=True)
                    failing = truth.failed.gather(-1, choice)[:, 0]
                    regret = truth.costs.gather(-1, choice)[:, 0] - best
                    rows = torch.stack(
                        [
                            torch.ones(trials),
                            torch.where(failing, 0.0, regret),
                            (choice[:, 0] == truth.index).float(),
                            failing.float(),
                        ],
                        -1,
                    )[counted]
                    sums[name].index_add_(0, bins[counted], rows)
                    sums[name][-1] += rows.sum(0)
            action[done] = 0.0
            td[keys.ACTION] = action
            nxt = env.step(td)["next"]
            success = torch.where(done, success, nxt[keys.SUCCESS][:, 0])
            done |= nxt["done"][:, 0]
            if done.all():
                break
            td = nxt
    report: dict = {"driver": driver, "driver_success": float(success.float().mean())}
    for name, s in sums.items():
        report[name] = {}
        for i in range(n_bins):
            n, regret, agree, failing = s[i].tolist()
            if n == 0:
                continue
            kept = n - failing  # regret is averaged over choices that do not end the trial
            report[name]["all" if i == n_bins - 1 else _bin_name(i)] = {
                "decisions": int(n),
                "mean_regret": regret / kept if kept else None,
                "oracle_agreement": agree / n,
                "chose_failing": int(failing),
            }
    return report
