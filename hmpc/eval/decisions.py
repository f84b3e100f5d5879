"""Decision quality of learned models: their choices scored by the oracle, on the same states.

Held-out RMSE says how close F o G's numbers are; MPC only needs the *ranking* of the 28
candidates to be right where it matters. Here one model (the driver) runs Algorithm 1 in the
simulator; at every decision the oracle (:class:`~hmpc.mpc.oracle.OraclePlanner`) scores all
candidates on exact clones of the true state, and every model under test scores them with its
own F o G, each following the driver's trajectory in shadow (it estimates every measurement
and commits the candidate the driver executed). A model's **regret** at a decision is the true
J of its choice minus the true J of the best candidate whose true rollout does not end the
trial; choosing one that does end it (10 N stop, collision, ...) is counted apart. Decisions are
grouped by the true total arm force at decision time. Every controller, the oracle's included,
has the horizon ``horizon_steps`` (default: the MPC recipe's).

``hmpc decisions`` reads ``recipes/decisions.yaml`` (:func:`decisions_from_recipe`).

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
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import nn

from hmpc import keys
from hmpc.config import UserError, check_keys, write_json
from hmpc.envs import DressingConfig
from hmpc.mpc.controllers import ControllerFactory, ControllerSpec
from hmpc.mpc.oracle import OraclePolicy
from hmpc.mpc.policy import HapticMPCPolicy, load_model, mpc_recipe
from hmpc.runtime.rollout import episode_summary, make_env, run_episodes

DECISIONS_KEYS = {
    "mpc",
    "models",
    "driver",
    "horizon_steps",
    "scenario",
    "trials",
    "max_steps",
    "seed",
    "out",
}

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
    horizon_steps: int | None = None,
) -> dict:
    """Regret of each model's choices against the oracle along the driver's trials.

    Args:
        recipe: the MPC recipe (cost, candidates, horizon, timing, safety).
        models: name -> F o G (``HapticModel``) to score; ``driver`` is one of them.
        driver: the model whose controller moves the envs.
        scenario, trials, max_steps, seed: the trials (one batched env).
        horizon_steps: of every controller and the oracle (``None``: the recipe's).

    Returns:
        ``{name: {bin: {"decisions", "mean_regret", "oracle_agreement", "chose_failing"}}}``
        with the bins of :data:`FORCE_BINS_N` and ``"all"``, plus ``"driver_success"`` (the
        share of trials the driver dressed).
    """
    if driver not in models:
        raise UserError(f"driver {driver!r} is not one of the models {sorted(models)}")
    if trials < 1 or max_steps < 1:
        raise UserError(f"trials and max_steps must be >= 1, got {trials} and {max_steps}")
    recipe = mpc_recipe(recipe)
    spec = ControllerSpec("mpc", horizon_steps)
    policies = {name: ControllerFactory(recipe, model)(spec) for name, model in models.items()}
    env = make_env(DressingConfig(scenario=scenario), policies[driver], trials, seed=seed)
    oracle = ControllerFactory(recipe)(ControllerSpec("oracle", horizon_steps), env.base_env)
    scorer = _DecisionScorer(policies, driver, oracle)
    rollout = run_episodes(env, scorer, max_steps)
    success = episode_summary(rollout, [keys.SUCCESS])[keys.SUCCESS]
    report: dict = {"driver": driver, "driver_success": float(success.float().mean())}
    for name, s in scorer.sums.items():
        report[name] = {}
        for i in range(len(FORCE_BINS_N) + 1):
            n, regret, agree, failing = s[i].tolist()
            if n == 0:
                continue
            kept = n - failing  # regret is averaged over choices that do not end the trial
            report[name]["all" if i == len(FORCE_BINS_N) else _bin_name(i)] = {
                "decisions": int(n),
                "mean_regret": regret / kept if kept else None,
                "oracle_agreement": agree / n,
                "chose_failing": int(failing),
            }
    return report


def decisions_from_recipe(recipe: dict[str, Any]) -> dict:
    """``hmpc decisions``: :func:`score_decisions` of the recipe's ``models`` (name:
    ``{estimator, predictor}`` checkpoints), written to ``out``; returns the report."""
    check_keys(recipe, DECISIONS_KEYS, "decisions")
    models = recipe["models"]
    if not isinstance(models, Mapping) or not models:
        raise UserError(
            "decisions: no models to score: give --model NAME=ESTIMATOR.pt,PREDICTOR.pt or set "
            "models (name: {estimator, predictor})"
        )
    if recipe["driver"] is None:
        raise UserError("decisions: no driver: give --driver NAME (one of the models)")
    report = score_decisions(
        recipe["mpc"],
        {name: load_model(paths) for name, paths in models.items()},
        recipe["driver"],
        recipe["scenario"],
        recipe["trials"],
        recipe["max_steps"],
        recipe["seed"],
        recipe["horizon_steps"],
    )
    write_json(recipe["out"], report)
    return report


class _DecisionScorer(TensorDictModuleBase):
    """The driver's policy, plus, at each of its decisions, the oracle's verdict on the true
    state and every other model's choice from its own F o G following the driver in shadow."""

    def __init__(
        self, policies: Mapping[str, HapticMPCPolicy], driver: str, oracle: OraclePolicy
    ) -> None:
        super().__init__()
        self.driver, self.policies, self.oracle = driver, dict(policies), oracle
        self.in_keys, self.out_keys = policies[driver].in_keys, policies[driver].out_keys
        trials = oracle.sim.batch_size[0]
        self.states = {name: p.model.initial_state(trials) for name, p in policies.items()}
        self.sums = {name: torch.zeros(len(FORCE_BINS_N) + 1, 4) for name in policies}
        self.done = torch.zeros(trials, dtype=torch.bool)  # trials that ended before this step

    @torch.no_grad()
    def forward(self, td: TensorDictBase) -> TensorDictBase:
        x, trials = td[keys.MEASUREMENT], td.batch_size[0]
        self.done |= td["done"][:, 0]
        for name, policy in self.policies.items():
            if name != self.driver:
                _, self.states[name] = policy.model.estimate(x, self.states[name])
        out = self.policies[self.driver](td)
        if not out[keys.DECIDED].any():
            return out
        truth = self.oracle.plan_now()
        executed = out["next", keys.CANDIDATE_INDEX]
        bins = torch.bucketize(td[keys.FORCE_MAP].abs().sum(-1), torch.tensor(FORCE_BINS_N))
        best = truth.costs.masked_fill(truth.failed, torch.inf).min(-1).values
        # Decisions where every candidate fails have no regret to measure.
        counted = ~self.done & torch.isfinite(best)
        for name, policy in self.policies.items():
            if name == self.driver:
                costs = out["next", keys.CANDIDATE_COST]
            else:
                view = policy.planning_view(td, x, self.states[name])
                candidates = policy.planner.candidates.expand(trials, -1, -1)
                costs, forecast = policy.env.score(view, candidates)
                self.states[name] = policy.model.commit(self.states[name], forecast, executed)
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
            self.sums[name].index_add_(0, bins[counted], rows)
            self.sums[name][-1] += rows.sum(0)
        return out
