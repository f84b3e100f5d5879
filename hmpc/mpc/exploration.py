"""Exploration around a controller's choices, for closed-loop data collection (DAgger-style).

:class:`Exploration` perturbs a decision: with probability ``epsilon`` a uniformly random
candidate replaces the controller's choice, and Gaussian noise of std ``action_noise`` m/s (0.1x
of it, in rad per step, on yaw) is added to the executed action. :class:`ExploringPlanner` is
the fixed-set planner with it (the learned MPC as a driver), :class:`ExploringOraclePolicy` the
oracle with it; both come from :class:`~hmpc.mpc.controllers.ControllerFactory` given an
exploration, and neither has a safety monitor (collection keeps the forces past the stop).

Example:
    >>> exploration = Exploration(epsilon=1.0, action_noise=0.0)
    >>> candidates = torch.eye(4)
    >>> index, action = exploration(torch.zeros(3, dtype=torch.long), candidates)
    >>> torch.equal(action, candidates[index])
    True
"""

from __future__ import annotations

import dataclasses

import torch
from tensordict import TensorDict, TensorDictBase

from hmpc import keys
from hmpc.config import UserError
from hmpc.envs import DressingEnv
from hmpc.mpc.candidates import CandidateSet
from hmpc.mpc.model_env import HapticModelEnv
from hmpc.mpc.oracle import OraclePlanner, OraclePolicy
from hmpc.mpc.planner import FixedSetPlanner, Plan


@dataclasses.dataclass(frozen=True)
class Exploration:
    """The share ``epsilon`` of decisions that take a random candidate and the ``action_noise``
    (m/s std) on every executed action, both drawn from ``generator``; :class:`UserError` unless
    ``0 <= epsilon <= 1`` and ``action_noise >= 0``."""

    epsilon: float
    action_noise: float
    generator: torch.Generator = dataclasses.field(default_factory=torch.Generator)

    def __post_init__(self) -> None:
        number = (int, float)
        if not (isinstance(self.epsilon, number) and 0.0 <= self.epsilon <= 1.0):
            raise UserError(f"collect.epsilon must lie in [0, 1], got {self.epsilon!r}")
        if not (isinstance(self.action_noise, number) and self.action_noise >= 0.0):
            raise UserError(f"collect.action_noise must be >= 0 m/s, got {self.action_noise!r}")
        object.__setattr__(self, "epsilon", float(self.epsilon))
        object.__setattr__(self, "action_noise", float(self.action_noise))

    def __call__(
        self, index: torch.Tensor, candidates: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The executed candidate (B,) and action (B, 4) for the controller's choice ``index``
        (B,) among ``candidates`` (K, 4)."""
        n, k = index.shape[0], len(candidates)
        explored = torch.rand(n, generator=self.generator) < self.epsilon
        other = torch.randint(k, (n,), generator=self.generator)
        noise = torch.randn(n, keys.ACTION_DIM, generator=self.generator) * torch.tensor(
            [1.0, 1.0, 1.0, 0.1]
        )
        index = torch.where(explored.to(index.device), other.to(index.device), index)
        return index, candidates[index] + self.action_noise * noise.to(candidates.device)


class ExploringPlanner(FixedSetPlanner):
    """The fixed-set planner with exploration.

    Each decision scores the whole set as :class:`FixedSetPlanner` does; then ``exploration``
    may replace the cheapest candidate (the plan's ``index`` is the executed candidate, so the
    controller commits that candidate's predictor state) and adds its noise to the action (the
    committed predictor state stays the candidate's: G never saw the noise). ``epsilon = 0`` and
    ``action_noise = 0`` plan exactly as :class:`FixedSetPlanner`.

    Example:
        >>> from hmpc.modules import ForceMapEstimator, HapticModel, MeasurementPredictor
        >>> from hmpc.mpc.cost import HapticCost
        >>> from hmpc.mpc.policy import mpc_recipe
        >>> recipe = mpc_recipe("recipes/mpc.yaml")
        >>> model = HapticModel(ForceMapEstimator(), MeasurementPredictor())
        >>> env = HapticModelEnv(model, HapticCost.from_config(recipe["cost"]))
        >>> candidates = CandidateSet.from_config(recipe["candidates"])
        >>> planner = ExploringPlanner(env, candidates, Exploration(1.0, 0.0))
        >>> with torch.no_grad():
        ...     plan = planner.plan(env.reset(TensorDict(batch_size=[3])))
        >>> torch.equal(plan.action, candidates.actions[plan.index])
        True
    """

    def __init__(
        self, env: HapticModelEnv, candidates: CandidateSet, exploration: Exploration
    ) -> None:
        super().__init__(env, candidates)
        self.exploration = exploration

    def plan(self, tensordict: TensorDictBase) -> Plan:
        plan = super().plan(tensordict)
        index, action = self.exploration(plan.index, self.candidates)
        return Plan(action, index, plan.costs, plan.forecast)


class ExploringOraclePolicy(OraclePolicy):
    """The oracle as collection driver: its choice at every decision (Algorithm 1's timing),
    explored by ``exploration``, and no safety monitor; it drives every env of ``env``.

    Example:
        >>> from hmpc.envs import DressingConfig
        >>> from hmpc.runtime.rollout import make_env
        >>> env = make_env(DressingConfig(scenario="full_arm"), batch_size=2)
        >>> planner = OraclePlanner.from_recipe("recipes/mpc.yaml", env.base_env.config, 2, 1)
        >>> policy = ExploringOraclePolicy(planner, env.base_env, Exploration(1.0, 0.0))
        >>> env = env.append_transform(policy.make_tensordict_primer())
        >>> env.rollout(2, policy)[keys.ACTION].shape
        torch.Size([2, 2, 4])
    """

    def __init__(self, planner: OraclePlanner, env: DressingEnv, exploration: Exploration) -> None:
        super().__init__(planner, None, env)
        self.exploration = exploration

    def decide(
        self, tensordict: TensorDictBase, state: TensorDict, x: torch.Tensor, due: torch.Tensor
    ) -> torch.Tensor:
        plan = self.plan_now()
        return self.exploration(plan.index, self.planner.candidates.to(plan.index.device))[1]


__all__ = ["Exploration", "ExploringOraclePolicy", "ExploringPlanner"]
