"""The oracle planner: the fixed candidate set scored on the true simulator.

It has the learned planner's job (pick one of the 28 candidates by J) but replaces F o G by the
simulator itself: each env's exact state is cloned once per candidate into a shadow
`DressingEnv`, every candidate is rolled out for the horizon without velocity noise, and J is
computed from the true force map at ``t + H``. It is the upper bound for the learned model and
the check of whether the cost and the candidate set can dress the arm at all.
"""

from __future__ import annotations

import dataclasses

import torch
from tensordict import TensorDict

from hmpc import keys
from hmpc.candidates import CandidateSet
from hmpc.cost import HapticCost
from hmpc.envs import DressingConfig, DressingEnv


@dataclasses.dataclass
class OraclePlan:
    action: torch.Tensor  # (B, 4)
    index: torch.Tensor  # (B,) chosen candidate
    costs: torch.Tensor  # (B, K)


class OraclePlanner:
    """Scores K candidates for B envs with one shadow env of batch B * K.

    Example:
        >>> import yaml
        >>> recipe = yaml.safe_load(open("recipes/mpc.yaml"))
        >>> env = DressingEnv(DressingConfig(scenario="full_arm"), batch_size=1)
        >>> _ = env.reset()
        >>> oracle = OraclePlanner(env.config, 1, CandidateSet.from_config(recipe["candidates"]),
        ...                        HapticCost.from_config(recipe["cost"]), horizon_steps=5)
        >>> oracle.plan(env).action.shape
        torch.Size([1, 4])
    """

    def __init__(
        self,
        config: DressingConfig,
        batch_size: int,
        candidates: CandidateSet,
        cost: HapticCost,
        horizon_steps: int = keys.STEPS_PER_DECISION,
    ):
        if horizon_steps < 1:
            raise ValueError(f"horizon_steps must be >= 1, got {horizon_steps}")
        self.candidates, self.cost, self.horizon = candidates.actions, cost, horizon_steps
        self.k = len(self.candidates)
        quiet = dataclasses.replace(config, velocity_noise=0.0)
        self.shadow = DressingEnv(quiet, batch_size=batch_size * self.k)

    def plan(self, env: DressingEnv) -> OraclePlan:
        """The minimum-J candidate for every env of ``env``, from its current state."""
        B, K = env.batch_size[0], self.k
        state = env.get_state()
        clones = state.apply(lambda t: t.repeat_interleave(K, dim=0), batch_size=[B * K])
        self.shadow.set_state(clones, [p for p in env.participants for _ in range(K)])
        actions = self.candidates.to(env.device).repeat(B, 1)  # (B*K, 4), candidate-minor
        td = TensorDict({keys.ACTION: actions}, batch_size=[B * K], device=env.device)
        for _ in range(self.horizon):
            td = self.shadow.step(td)["next"]
            td[keys.ACTION] = actions
        force_map = td[keys.FORCE_MAP].reshape(B, K, keys.N_TAXELS)
        costs = self.cost(force_map, actions.reshape(B, K, keys.ACTION_DIM), self.horizon)
        index = costs.argmin(-1)
        return OraclePlan(self.candidates.to(env.device)[index], index, costs)
