"""The oracle planner: the fixed candidate set scored on the true simulator.

It has the learned planner's job (pick one of the 28 candidates by J) but replaces F o G by the
simulator itself: each env's exact state is cloned once per candidate into a shadow
`DressingEnv`, every candidate is rolled out for the horizon without velocity noise, and J is
computed from the true force map at ``t + H``; candidates whose rollout ends the trial (10 N
stop, gripper-arm collision, divergence, reach) rank last. The recipe's clearance constraint
(`hmpc.mpc.clearance`) is added to J as for the learned controller: it reads the env's measured
clearance and normal, not the models, so that the oracle differs from the learned MPC only in
F o G. It is the upper bound for the learned model and the check of whether the cost and the
candidate set can dress the arm at all.
:class:`OraclePolicy` runs it with Algorithm 1's timing behind the same safety monitor; it plans
only for the envs whose choice can still matter (not ended, not halted by the monitor).

Its time is the shadow's physics: a decision simulates K x H env steps per env (28 x 20 at
0.2 s), and loading the clones (``DressingEnv.set_state``) costs about as much as one of those
steps per clone (``benchmarks/oracle_decision.py``, ``docs/horizon_effect.md``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from pathlib import Path

import torch
from tensordict import TensorDict, TensorDictBase

from hmpc import keys
from hmpc.envs import DressingConfig, DressingEnv
from hmpc.envs.dressing.anthropometry import Anthropometry
from hmpc.keys import GRIPPER_COLLISION, HELD_ACTION, OUT_OF_REACH, STOPPED
from hmpc.mpc.candidates import CandidateSet
from hmpc.mpc.clearance import ClearanceConstraint
from hmpc.mpc.cost import HapticCost
from hmpc.mpc.policy import DecisionPolicy, mpc_recipe
from hmpc.mpc.safety import SafetyMonitor

# Rollout outcomes that end a trial as a failure; a candidate that hits one is chosen only when
# every candidate does (the minimum-J candidate otherwise).
FAILURES = (keys.SAFETY_STOP, keys.SIM_ERROR, GRIPPER_COLLISION, OUT_OF_REACH)


@dataclasses.dataclass
class OraclePlan:
    """One oracle decision for B envs and the true rollouts of its K candidates."""

    action: torch.Tensor  # (B, 4)
    index: torch.Tensor  # (B,) chosen candidate
    costs: torch.Tensor  # (B, K) J of every candidate
    failed: torch.Tensor  # (B, K) its rollout hit a failure flag (FAILURES)
    force_map: torch.Tensor  # (B, K, 37) the true force map at t + H, which J scored
    measurements: torch.Tensor  # (B, K, H, 13) the true x_{t+1..t+H}, as Forecast.measurements


class OraclePlanner:
    """Scores K candidates for B envs with one shadow env of batch B * K.

    The shadow is built for ``batch_size`` envs; a state of another batch rebuilds it for that
    batch (B * K SAPIEN scenes, ~2 ms each): the planner scores any subset of the envs, and each
    env's plan does not depend on which others share the shadow.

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
        clearance: ClearanceConstraint | None = None,
    ):
        if horizon_steps < 1:
            raise ValueError(f"horizon_steps must be >= 1, got {horizon_steps}")
        self.candidates, self.cost, self.horizon = candidates.actions, cost, horizon_steps
        self.clearance = clearance
        self.k = len(self.candidates)
        self.batch_size = batch_size
        self.quiet = dataclasses.replace(config, velocity_noise=0.0)
        self.shadow = DressingEnv(self.quiet, batch_size=batch_size * self.k)

    @classmethod
    def from_recipe(
        cls,
        recipe: Mapping | str | Path,
        config: DressingConfig,
        batch_size: int,
        horizon_steps: int | None = None,
    ) -> OraclePlanner:
        """Candidates, cost J, clearance constraint and horizon (unless given) of
        ``recipes/mpc.yaml``, for ``batch_size`` envs of ``config``."""
        recipe = mpc_recipe(recipe)
        return cls(
            config,
            batch_size,
            CandidateSet.from_config(recipe["candidates"]),
            HapticCost.from_config(recipe["cost"]),
            horizon_steps or recipe["horizon_steps"],
            ClearanceConstraint.from_config(recipe["clearance"], recipe["replan_every"]),
        )

    def plan(self, env: DressingEnv) -> OraclePlan:
        """The minimum-J candidate for every env of ``env``, from its current state."""
        return self.plan_from_state(env.get_state(), list(env.participants))

    def plan_from_state(
        self, state: TensorDictBase, participants: list[Anthropometry]
    ) -> OraclePlan:
        """The same from a ``DressingEnv.get_state`` of batch ``(B,)`` and its participants."""
        B, K = state.batch_size[0], self.k
        if len(participants) != B:
            raise ValueError(
                f"the oracle got a state of batch {B} and {len(participants)} participants"
            )
        if self.shadow.batch_size[0] != B * K:
            self.shadow = DressingEnv(self.quiet, batch_size=B * K)
        clones = state.apply(lambda t: t.repeat_interleave(K, dim=0), batch_size=[B * K])
        self.shadow.set_state(clones, [p for p in participants for _ in range(K)])
        device = self.shadow.device
        candidates = self.candidates.to(device)
        actions = candidates.repeat(B, 1)  # (B*K, 4), candidate-minor
        td = TensorDict({keys.ACTION: actions}, batch_size=[B * K], device=device)
        failed = torch.zeros(B * K, dtype=torch.bool, device=device)
        measurements = []
        for _ in range(self.horizon):
            td = self.shadow.step(td)["next"]
            td[keys.ACTION] = actions
            measurements.append(td[keys.MEASUREMENT])
            for flag in FAILURES:
                failed |= td[flag][:, 0]
        force_map = td[keys.FORCE_MAP].reshape(B, K, keys.N_TAXELS)
        yaw = state["observation", keys.MEASUREMENT][:, keys.YAW]  # (B, 1): psi_t, as measured
        costs = self.cost(force_map, actions.reshape(B, K, keys.ACTION_DIM), self.horizon, yaw)
        if self.clearance is not None:
            obs = state["observation"]
            costs = costs + self.clearance(
                obs[keys.ARM_CLEARANCE], obs[keys.ARM_NORMAL], candidates.expand(B, K, -1)
            )
        # The simulator knows which candidates end the trial: they rank after all others.
        failed = failed.reshape(B, K)
        index = torch.where(failed & ~failed.all(-1, keepdim=True), torch.inf, costs).argmin(-1)
        path = torch.stack(measurements, 1).reshape(B, K, self.horizon, keys.MEAS_DIM)
        return OraclePlan(candidates[index], index, costs, failed, force_map, path)


class OraclePolicy(DecisionPolicy):
    """Algorithm 1's timing with the oracle, as a policy: at every decision, plan from the true
    state of the envs it drives (``rows`` of ``env``, the simulator it holds a handle on) and
    hold the action; the safety monitor has the last word, as for the learned policy.

    Example:
        >>> from hmpc.runtime.rollout import make_env
        >>> env = make_env(DressingConfig(scenario="full_arm"), batch_size=1)
        >>> oracle = OraclePolicy.from_recipe("recipes/mpc.yaml", env.base_env, horizon_steps=1)
        >>> env = env.append_transform(oracle.make_tensordict_primer())
        >>> env.rollout(2, oracle)[keys.ACTION].shape
        torch.Size([1, 2, 4])
    """

    def __init__(
        self,
        planner: OraclePlanner,
        safety: SafetyMonitor,
        env: DressingEnv,
        rows: slice | None = None,
        replan_every: int = keys.STEPS_PER_DECISION,
    ) -> None:
        super().__init__(safety, replan_every, planner=planner, sim=env, rows=rows or slice(None))

    @classmethod
    def from_recipe(
        cls,
        recipe: Mapping | str | Path,
        env: DressingEnv,
        rows: slice | None = None,
        horizon_steps: int | None = None,
    ) -> OraclePolicy:
        """Cost, candidates, horizon (unless given), timing and safety from ``recipes/mpc.yaml``;
        the oracle plans for ``rows`` (default: all) of ``env``."""
        recipe = mpc_recipe(recipe)
        batch = len(range(env.batch_size[0])[rows or slice(None)])
        planner = OraclePlanner.from_recipe(recipe, env.config, batch, horizon_steps)
        safety = SafetyMonitor.from_config(recipe["safety"])
        return cls(planner, safety, env, rows, recipe["replan_every"])

    def decide(
        self, tensordict: TensorDictBase, state: TensorDict, x: torch.Tensor, due: torch.Tensor
    ) -> torch.Tensor:
        # Envs whose trial has ended (``done``, where the rollout has it) or that the monitor
        # halted keep their held action: it is no longer the trial's, and their clones would
        # cost as much as a live env's.
        rows = due & ~state[STOPPED][:, 0]
        done = tensordict.get("done", None)
        if done is not None:
            rows &= ~done.reshape(rows.shape)
        action = state[HELD_ACTION].clone()
        if rows.any():
            action[rows] = self.plan_now(rows).action
        return action

    def plan_now(self, rows: torch.Tensor | None = None) -> OraclePlan:
        """The oracle's plan for the envs it drives (those of the (B,) mask ``rows`` among
        them), from their true state now."""
        state = self.sim.get_state()[self.rows]
        participants = list(self.sim.participants[self.rows])
        if rows is not None:
            state = state[rows]
            participants = [p for p, keep in zip(participants, rows.tolist(), strict=True) if keep]
        return self.planner.plan_from_state(state, participants)
