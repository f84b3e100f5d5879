"""The one way the commands build a controller: a :class:`ControllerSpec` (kind x horizon) and
an MPC recipe, given to a :class:`ControllerFactory`.

The kinds, one vocabulary for Table I's rows, ``hmpc render``, ``hmpc select``, ``hmpc
decisions`` and the collection drivers:

- ``mpc``: Algorithm 1, F o G scored by the recipe's ``planner`` (the paper's fixed set);
- ``cem`` / ``mppi``: the same model env planned by torchrl's CEM / MPPI (the recipe's
  ``cem`` / ``mppi`` sections);
- ``oracle``: the candidates scored on clones of the true simulator (:mod:`hmpc.mpc.oracle`);
- ``straight_line``: the paper's baseline, one constant action (it has no horizon).

The horizon enters here only: the spec's ``horizon_steps`` (env steps of 10 ms), or the MPC
recipe's where the spec leaves it out. Every controller runs behind the recipe's safety monitor,
except those of a factory given an :class:`~hmpc.mpc.exploration.Exploration`: the collection
drivers (``mpc`` on the fixed set, ``oracle``), unguarded and exploring.

Example:
    >>> from hmpc.modules import ForceMapEstimator, HapticModel, MeasurementPredictor
    >>> model = HapticModel(ForceMapEstimator(), MeasurementPredictor())
    >>> make = ControllerFactory("recipes/mpc.yaml", model)
    >>> spec = ControllerSpec("cem", horizon_steps=5)
    >>> policy = make(spec)
    >>> spec.name, type(policy.planner).__name__, policy.env.horizon_steps
    ('CEM 0.05 s', 'CEMPlanner', 5)
    >>> ControllerSpec("ilqr")
    Traceback (most recent call last):
    ...
    hmpc.config.UserError: unknown controller kind 'ilqr'; expected one of ['mpc', 'oracle', \
'cem', 'mppi', 'straight_line']
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from pathlib import Path

from torch import nn

from hmpc.config import UserError
from hmpc.envs import DressingEnv
from hmpc.keys import CONTROL_DT
from hmpc.mpc.candidates import CandidateSet
from hmpc.mpc.exploration import Exploration, ExploringOraclePolicy, ExploringPlanner
from hmpc.mpc.oracle import OraclePlanner, OraclePolicy
from hmpc.mpc.policy import (
    DecisionPolicy,
    HapticMPCPolicy,
    load_model,
    model_env_from_recipe,
    mpc_recipe,
)
from hmpc.mpc.scripted import StraightLinePolicy

# Each kind's label (Table I's row names); the kinds with a horizon first, in table order.
LABELS = {"mpc": "MPC", "oracle": "oracle", "cem": "CEM", "mppi": "MPPI"}
PLANNING_KINDS = tuple(LABELS)
CONTROLLER_KINDS = (*PLANNING_KINDS, "straight_line")
# The kinds that plan on F o G, and their planner (None: the MPC recipe's ``planner``).
LEARNED_PLANNERS = {"mpc": None, "cem": "cem", "mppi": "mppi"}
EXPLORING_KINDS = ("mpc", "oracle")  # the collection drivers


@dataclasses.dataclass(frozen=True)
class ControllerSpec:
    """A controller: its ``kind`` (:data:`CONTROLLER_KINDS`) and, for a planner, its horizon in
    env steps (``None``: the MPC recipe's; the straight line has none, a horizon given to it is
    dropped), and the Table I ``row_set`` it belongs to (``None``: the table's own recipe; a
    named set's rows carry its name). An unknown kind or a bad horizon is a :class:`UserError`
    naming it.

    Example:
        >>> ControllerSpec("oracle", 20).name, ControllerSpec("straight_line", 20).horizon_steps
        ('oracle 0.20 s', None)
        >>> ControllerSpec("mpc", 5, row_set="paper").name
        'MPC 0.05 s (paper)'
    """

    kind: str
    horizon_steps: int | None = None
    row_set: str | None = None

    def __post_init__(self) -> None:
        if self.kind not in CONTROLLER_KINDS:
            raise UserError(
                f"unknown controller kind {self.kind!r}; expected one of {list(CONTROLLER_KINDS)}"
            )
        if self.kind not in PLANNING_KINDS:
            object.__setattr__(self, "horizon_steps", None)
        h = self.horizon_steps
        if h is not None and (isinstance(h, bool) or not isinstance(h, int) or h < 1):
            raise UserError(f"{self.kind}: horizon_steps must be an int >= 1 or null, got {h!r}")

    @property
    def learned(self) -> bool:
        """Whether it plans on F o G (it needs the model)."""
        return self.kind in LEARNED_PLANNERS

    @property
    def name(self) -> str:
        """Its row name: ``MPC 0.20 s``, ``straight line``, ``oracle 0.01 s (paper)``."""
        if self.kind not in PLANNING_KINDS:
            base = "straight line"
        elif self.horizon_steps is None:
            base = LABELS[self.kind]
        else:
            base = f"{LABELS[self.kind]} {self.horizon_steps * CONTROL_DT:.2f} s"
        return base if self.row_set is None else f"{base} ({self.row_set})"


class ControllerFactory:
    """Builds the controller of a :class:`ControllerSpec`: ``make(spec, env, rows)``.

    Args:
        mpc: ``recipes/mpc.yaml`` or its mapping: cost, candidates, planners, timing, safety.
        model: F o G for the learned kinds (default: the recipe's ``checkpoints``), shared by
            every controller the factory builds.
        exploration: build the collection drivers instead (``mpc`` on the fixed set and
            ``oracle``): no safety monitor, the choices explored; the oracle's shadow stops its
            candidates at the recipe's ``safety.max_force``.

    The call's ``env`` is the ``DressingEnv`` the oracle plans on and ``rows`` the envs of it
    the controller drives (default: all), as :func:`~hmpc.runtime.rollout.run_row_groups` asks.
    """

    def __init__(
        self,
        mpc: Mapping | str | Path,
        model: nn.Module | None = None,
        exploration: Exploration | None = None,
    ) -> None:
        self.mpc = mpc_recipe(mpc)
        self.model = model
        self.exploration = exploration

    def __call__(
        self, spec: ControllerSpec, env: DressingEnv | None = None, rows: slice | None = None
    ) -> DecisionPolicy:
        if self.exploration is not None and spec.kind not in EXPLORING_KINDS:
            raise UserError(
                f"controller {spec.kind!r} does not explore; collection drivers are "
                f"{list(EXPLORING_KINDS)}"
            )
        return self._builders[spec.kind](self, spec, env, rows)

    def _learned(self, spec: ControllerSpec, env: DressingEnv | None, rows: slice | None):
        model = self.model if self.model is not None else load_model(self.mpc.get("checkpoints"))
        planner = LEARNED_PLANNERS[spec.kind] or self.mpc["planner"]
        if self.exploration is None:
            return HapticMPCPolicy.from_recipe(self.mpc, model, spec.horizon_steps, planner)
        model_env = model_env_from_recipe(self.mpc, model, spec.horizon_steps, "fixed_set")
        candidates = CandidateSet.from_config(self.mpc["candidates"])
        explorer = ExploringPlanner(model_env, candidates, self.exploration)
        return HapticMPCPolicy(explorer, safety=None, replan_every=self.mpc["replan_every"])

    def _oracle(self, spec: ControllerSpec, env: DressingEnv | None, rows: slice | None):
        if env is None:
            raise ValueError("the oracle plans on the simulator it drives: pass env")
        if self.exploration is None:
            return OraclePolicy.from_recipe(self.mpc, env, rows, spec.horizon_steps)
        shadow = dataclasses.replace(env.config, force_limit=float(self.mpc["safety"]["max_force"]))
        planner = OraclePlanner.from_recipe(self.mpc, shadow, env.batch_size[0], spec.horizon_steps)
        return ExploringOraclePolicy(planner, env, self.exploration)

    def _straight_line(self, spec: ControllerSpec, env: DressingEnv | None, rows: slice | None):
        return StraightLinePolicy.from_recipe(self.mpc)

    _builders: dict[str, Callable[..., DecisionPolicy]] = {
        **dict.fromkeys(LEARNED_PLANNERS, _learned),
        "oracle": _oracle,
        "straight_line": _straight_line,
    }


__all__ = [
    "CONTROLLER_KINDS",
    "PLANNING_KINDS",
    "ControllerFactory",
    "ControllerSpec",
]
