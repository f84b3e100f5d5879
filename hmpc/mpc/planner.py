"""Planners over :class:`~hmpc.mpc.model_env.HapticModelEnv`: the paper's fixed set, CEM and MPPI.

:class:`FixedSetPlanner` is the paper's planner (random shooting over a fixed set of 28 held
actions, eq. (2)); torchrl's ``CEMPlanner`` and ``MPPIPlanner`` run unchanged on the same model
env as alternatives (``planner:`` in ``recipes/mpc.yaml``, built by :func:`build_planner`). The
env's action spec has ``vx >= 0``, so their Gaussian samples are projected into the +X
hemisphere before they are scored.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import torch
from tensordict import TensorDictBase
from torch import nn
from torchrl.modules.planners import CEMPlanner, MPCPlannerBase, MPPIPlanner

from hmpc.keys import ACTION, ACTION_DIM, CANDIDATE_COST, CANDIDATE_INDEX
from hmpc.mpc.candidates import CandidateSet, validate_candidates
from hmpc.mpc.model_env import HapticModelEnv

PLANNERS = ("fixed_set", "cem", "mppi")


@dataclass
class Plan:
    """One decision for B envs.

    Attributes:
        action: (B, 4) the action to hold for the next decision.
        index: (B,) int64, the position of ``action`` among the scored candidates.
        costs: (B, K) cost J of every scored candidate.
        forecast: the model's forecast of the scored candidates (for ``model.commit``).
    """

    action: torch.Tensor
    index: torch.Tensor
    costs: torch.Tensor
    forecast: Any


class FixedSetPlanner(MPCPlannerBase):
    """Scores every candidate of a fixed set and returns the cheapest (paper eq. (2)).

    One batched model call covers B envs x 28 candidates: the env's state is shared by all
    candidates of a row, so the candidate axis is expanded inside ``model.forecast`` rather
    than copying the recurrent state 28 times. Besides ``ACTION``, a call writes the chosen
    ``CANDIDATE_INDEX`` (B,) and every ``CANDIDATE_COST`` (B, 28) into the tensordict for
    logging; :meth:`plan` also returns the forecast.

    Args:
        env: the model env (its ``horizon_steps`` is the planning horizon H).
        candidates: the fixed set (validated: 28 actions in the +X hemisphere, within bounds).

    Example:
        >>> from tensordict import TensorDict
        >>> from hmpc.mpc.cost import HapticCost
        >>> from hmpc.modules import ForceMapEstimator, HapticModel, MeasurementPredictor
        >>> import yaml
        >>> recipe = yaml.safe_load(open("recipes/mpc.yaml"))
        >>> model = HapticModel(ForceMapEstimator(), MeasurementPredictor())
        >>> env = HapticModelEnv(model, HapticCost(), horizon_steps=20)
        >>> planner = FixedSetPlanner(env, CandidateSet.from_config(recipe["candidates"]))
        >>> with torch.no_grad():
        ...     td = planner(env.reset(TensorDict(batch_size=[2])))
        >>> td[ACTION].shape, td[CANDIDATE_INDEX].shape, td[CANDIDATE_COST].shape
        (torch.Size([2, 4]), torch.Size([2]), torch.Size([2, 28]))
    """

    def __init__(
        self, env: HapticModelEnv, candidates: CandidateSet, action_key: str = ACTION
    ) -> None:
        if not isinstance(env, HapticModelEnv):
            raise TypeError(f"FixedSetPlanner needs a HapticModelEnv, got {type(env).__name__}")
        super().__init__(env=env, action_key=action_key)
        validate_candidates(candidates.actions, candidates.names)
        self.names = candidates.names
        self.register_buffer("candidates", candidates.actions.to(env.device))

    def plan(self, tensordict: TensorDictBase) -> Plan:
        """Scores the whole set from ``tensordict``'s states (batch ``(B,)``) and picks argmin J."""
        batch = tensordict.batch_size
        actions = self.candidates.expand(*batch, *self.candidates.shape)
        costs, forecast = self.env.score(tensordict, actions)
        index = costs.argmin(dim=-1)
        return Plan(self.candidates[index], index, costs, forecast)

    def planning(self, tensordict: TensorDictBase) -> torch.Tensor:
        plan = self.plan(tensordict)
        tensordict.set(CANDIDATE_INDEX, plan.index)
        tensordict.set(CANDIDATE_COST, plan.costs)
        return plan.action


def plan_decision(planner: MPCPlannerBase, tensordict: TensorDictBase) -> Plan:
    """One decision with any planner on a :class:`HapticModelEnv`, as a :class:`Plan`.

    A sampling planner (CEM, MPPI) returns only an action: it is scored once more (K = 1) so
    that the controller can commit the predictor state of the action it executes.
    """
    if isinstance(planner, FixedSetPlanner):
        return planner.plan(tensordict)
    env = planner.env
    if not isinstance(env, HapticModelEnv):
        raise TypeError(f"planner must plan on a HapticModelEnv, got {type(env).__name__}")
    # A shallow copy: the planner writes its action (and whatever else) into it, not into ours.
    action = planner(tensordict.clone(recurse=False)).get(planner.out_keys[0])
    if action.shape != (*tensordict.batch_size, ACTION_DIM):
        raise ValueError(
            f"planner returned an action of shape {tuple(action.shape)}, "
            f"expected {(*tensordict.batch_size, ACTION_DIM)}"
        )
    costs, forecast = env.score(tensordict, action.unsqueeze(-2))
    index = torch.zeros(tensordict.batch_size, dtype=torch.long, device=action.device)
    return Plan(action, index, costs, forecast)


class ReturnAdvantage(nn.Module):
    """Advantage for torchrl's ``MPPIPlanner`` without a learned value: the undiscounted
    return-to-go minus the best candidate's, per env and time step.

    MPPI weights candidates by ``exp(temperature * advantage)``; subtracting the maximum
    leaves the normalised weights unchanged but keeps them <= 1, so large costs (J grows with
    the squared force) cannot underflow every weight to 0 (a 0 / 0 mean).

    Rollouts from the planner have batch ``(*B, K, T)``; the reward is ``(*B, K, T, 1)``.
    """

    def __init__(self, reward_key: tuple[str, str] = ("next", "reward")) -> None:
        super().__init__()
        self.reward_key = reward_key

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        reward = tensordict.get(self.reward_key)
        to_go = reward.flip(-2).cumsum(-2).flip(-2)
        tensordict.set("advantage", to_go - to_go.amax(dim=-3, keepdim=True))
        return tensordict


def chains_decisions(recipe: Mapping, planner: str | None = None) -> bool:
    """Whether the planner (``planner``, default the recipe's) rolls out several decisions
    (``planning_horizon > 1``), so that its :class:`HapticModelEnv` must advance the estimator
    at every step."""
    name = planner or recipe.get("planner")
    return name in ("cem", "mppi") and (recipe.get(name) or {}).get("planning_horizon", 1) > 1


def build_planner(
    recipe: Mapping,
    env: HapticModelEnv,
    candidates: CandidateSet | None = None,
    planner: str | None = None,
) -> MPCPlannerBase:
    """The planner named ``planner`` (default ``recipe["planner"]``) with its settings from
    the recipe.

    ``fixed_set`` needs ``candidates``; ``cem`` and ``mppi`` read the ``cem`` / ``mppi``
    section (``planning_horizon`` in decisions of ``horizon_steps`` each, ``optim_steps``,
    ``num_candidates``, ``top_k``, and for MPPI ``temperature``).
    """
    name = planner or recipe.get("planner")
    if name not in PLANNERS:
        raise ValueError(f"unknown planner {name!r}; expected one of {PLANNERS}")
    if name == "fixed_set":
        if candidates is None:
            raise ValueError("the fixed_set planner needs the candidate set")
        return FixedSetPlanner(env, candidates)
    settings = dict(recipe.get(name) or {})
    required = {"planning_horizon", "optim_steps", "num_candidates", "top_k"}
    if name == "mppi":
        required.add("temperature")
    if set(settings) != required:
        raise ValueError(
            f"the {name} section needs exactly {sorted(required)}, got {sorted(settings)}"
        )
    for key in required - {"temperature"}:
        if (
            isinstance(settings[key], bool)
            or not isinstance(settings[key], int)
            or settings[key] < 1
        ):
            raise ValueError(f"{name}.{key} must be an int >= 1, got {settings[key]!r}")
    if name == "mppi" and not 0 < settings["temperature"] < float("inf"):
        raise ValueError(f"mppi.temperature must be > 0, got {settings['temperature']!r}")
    if settings["top_k"] > settings["num_candidates"]:
        raise ValueError(f"{name}.top_k must be <= {name}.num_candidates")
    if name == "cem" and settings["top_k"] < 2:
        # CEM refits a standard deviation to the top k: one sample gives NaN.
        raise ValueError("cem.top_k must be >= 2")
    if settings["planning_horizon"] > 1 and not env.advance_estimator:
        raise ValueError(
            f"{name}.planning_horizon > 1 chains decisions: the env needs advance_estimator=True"
        )
    if name == "cem":
        return CEMPlanner(env, **settings)
    return MPPIPlanner(env, advantage_module=ReturnAdvantage(), **settings)
