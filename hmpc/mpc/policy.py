"""Algorithm 1 (deep haptic MPC) as a TorchRL policy, and a 100 Hz robot-loop wrapper.

:class:`HapticMPCPolicy` reads ``measurement`` and writes ``action``: every 10 ms it feeds the
measurement to the estimator F; every ``replan_every`` (20) steps it asks its planner for a new
action, commits the predictor state of that action and holds it until the next decision. A
:class:`SafetyMonitor`, which looks at measurements only, has the last word: once the
end-effector force exceeds 10 N or the gripper leaves the workspace box, the action is zero for
good (latched).

Its recurrent state (F and G's ``h, c``) and its hold state (held action, step clock, safety
latch) travel in the tensordict, as for torchrl's ``LSTMModule``: read at the root, written
under ``("next", key)``; ``is_init`` (torchrl's ``InitTracker``) starts a new trial per env,
and :meth:`DecisionPolicy.make_tensordict_primer` declares the state to the env. Then
``env.rollout(n, policy)``, ``Collector(env, policy, ...)`` and a ``ParallelEnv`` run it
unchanged (see :func:`hmpc.envs.make_env`).

Usage from a robot loop (B = 1; ``robot`` stands for your driver), through
:class:`StepController`, a thin wrapper that keeps the state between calls::

    controller = HapticMPCController.from_recipe("recipes/mpc.yaml")  # loads F and G
    controller.reset()
    while True:
        x = robot.read_measurement()        # (13,): pos, vel, yaw, tared F/T, torso frame
        c, n = robot.arm_clearance()        # (1,) m and (3,): gripper to skin, skin normal
        action = controller.step(x, arm_clearance=c, arm_normal=n)  # (4,): vx, vy, vz, d_yaw
        if controller.stopped.any():        # the monitor tripped: action is zero, latched
            robot.halt()
            break
        robot.send_velocity(action)
        robot.sleep_until_next_tick()       # 100 Hz
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import nn
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs import TensorDictPrimer
from torchrl.modules.planners import MPCPlannerBase

from hmpc.config import UserError, load_recipe
from hmpc.keys import (
    ACTION,
    ACTION_DIM,
    CANDIDATE_COST,
    CANDIDATE_INDEX,
    DECIDED,
    ESTIMATED_FORCE_MAP,
    HELD_ACTION,
    IS_INIT,
    MEAS_DIM,
    MEASUREMENT,
    MODEL_STATE,
    POLICY_STEP,
    STEPS_PER_DECISION,
    STOP_CAUSE,
    STOPPED,
)
from hmpc.mpc.candidates import CandidateSet
from hmpc.mpc.clearance import ClearanceConstraint
from hmpc.mpc.cost import HapticCost
from hmpc.mpc.model_env import HapticModelEnv
from hmpc.mpc.planner import FixedSetPlanner, build_planner, chains_decisions, plan_decision
from hmpc.mpc.safety import SafetyMonitor
from hmpc.mpc.stop_avoidance import StopAvoidance

_RECIPE_SECTIONS = (
    "planner", "horizon_steps", "replan_every", "cost", "candidates", "clearance",
    "stop_avoidance", "safety",
)  # fmt: skip


def mpc_recipe(recipe: Mapping | str | Path) -> dict:
    """The MPC recipe (``recipes/mpc.yaml`` or a mapping), checked for its sections."""
    where = str(recipe) if isinstance(recipe, (str, Path)) else "MPC recipe"
    recipe = load_recipe(recipe)
    missing = [key for key in _RECIPE_SECTIONS if key not in recipe]
    if missing:
        raise UserError(f"{where}: MPC recipe is missing {missing}")
    return recipe


def load_model(checkpoints: Mapping | None) -> nn.Module:
    """The trained ``HapticModel`` from the recipe's ``checkpoints`` (estimator, predictor)."""
    paths = dict(checkpoints or {})
    if not paths.get("estimator") or not paths.get("predictor"):
        raise UserError(
            "the MPC recipe names no model checkpoints: set checkpoints.estimator and "
            "checkpoints.predictor, or pass model="
        )
    for kind in ("estimator", "predictor"):
        if not Path(paths[kind]).is_file():
            raise UserError(f"{kind} checkpoint not found: {paths[kind]}")
    # Imported here: the controller itself only needs the model's API, not its implementation.
    from hmpc.modules import load_haptic_model

    return load_haptic_model(paths["estimator"], paths["predictor"])


def check_replan_every(replan_every: int) -> int:
    """``tau_p``, env steps between decisions: an int >= 1, or ``ValueError``."""
    if isinstance(replan_every, bool) or not isinstance(replan_every, int) or replan_every < 1:
        raise ValueError(f"replan_every must be an int >= 1, got {replan_every!r}")
    return replan_every


def model_env_from_recipe(
    recipe: Mapping,
    model: nn.Module,
    horizon_steps: int | None = None,
    planner: str | None = None,
) -> HapticModelEnv:
    """The model env the planners score on: ``model`` (F o G) with the recipe's cost J,
    clearance constraint and stop avoidance, for ``planner`` (default the recipe's); the
    recipe's ``horizon_steps`` unless given. Every learned controller
    (:class:`~hmpc.mpc.controllers.ControllerFactory`: evaluation, DAgger collection) uses it."""
    return HapticModelEnv(
        model,
        HapticCost.from_config(recipe["cost"]),
        recipe["horizon_steps"] if horizon_steps is None else horizon_steps,
        advance_estimator=chains_decisions(recipe, planner),
        clearance=ClearanceConstraint.from_config(
            recipe["clearance"], check_replan_every(recipe["replan_every"])
        ),
        stop_avoidance=StopAvoidance.from_config(
            recipe["stop_avoidance"], recipe["safety"]["max_force"]
        ),
    )


class DecisionPolicy(TensorDictModuleBase):
    """Algorithm 1's timing for any decision rule, as a TorchRL policy.

    Every step: reset the state of envs whose ``is_init`` is set, check the measurement with the
    safety monitor, :meth:`observe` it (e.g. the estimator), and where the env's step clock is
    a multiple of ``replan_every`` :meth:`decide` a new action; hold it otherwise. The monitor
    gates the action last. Subclasses implement :meth:`decide` (and may extend
    :meth:`observe` and :meth:`state_spec`).

    Reads ``measurement``, ``is_init`` and the state keys (:meth:`state_spec`) at the root;
    writes ``action``, ``decided`` and the advanced state under ``("next", key)``. Envs whose
    measurement is not finite are halted (``StopCause.INVALID``); the models never see it.

    Args:
        safety: the monitor; ``None`` for policies that run unguarded (data collection).
        replan_every: ``tau_p``, env steps between decisions.
        **parts: attributes a subclass's :meth:`state_spec` needs (e.g. its planner).

    Its :meth:`make_tensordict_primer` is the whole state it needs from the env: torchrl's
    collectors (``auto_register_policy_transforms``) take that one primer and do not walk into
    the submodules, whose ``LSTMModule`` primers (F and G's ``h, c`` at the root) would declare
    entries the policy keeps under ``model_state`` instead.
    """

    _owns_tensordict_primers = True  # torchrl: this module's primer covers its children's state

    def __init__(
        self, safety: SafetyMonitor | None, replan_every: int = STEPS_PER_DECISION, **parts
    ) -> None:
        super().__init__()
        for name, part in parts.items():
            setattr(self, name, part)
        self.safety = safety
        self.replan_every = check_replan_every(replan_every)
        self.state_keys = list(self.state_spec().keys())
        self.in_keys = [MEASUREMENT, IS_INIT, *self.state_keys]
        self.out_keys = [ACTION, DECIDED, *(("next", key) for key in self.state_keys)]

    # --- the state it carries ----------------------------------------------------------------
    def state_spec(self) -> Composite:
        """Specs of the state entries of one env (no batch dims)."""
        return Composite(
            {
                HELD_ACTION: Unbounded(shape=(ACTION_DIM,), dtype=torch.float32),
                POLICY_STEP: Unbounded(shape=(1,), dtype=torch.int64),
                STOPPED: Bounded(low=0, high=1, shape=(1,), dtype=torch.bool),
                STOP_CAUSE: Unbounded(shape=(1,), dtype=torch.int64),
            }
        )

    def initial_state(self, batch_size: int) -> TensorDict:
        """The state of ``batch_size`` new trials."""
        return self.state_spec().expand(batch_size).zero()

    def make_tensordict_primer(self) -> TensorDictPrimer:
        """The transform that declares (and zeroes at reset) this policy's state in an env."""
        return TensorDictPrimer(self.state_spec(), expand_specs=True)

    # --- one step ----------------------------------------------------------------------------
    def observe(self, tensordict: TensorDictBase, state: TensorDict, x: torch.Tensor) -> None:
        """Per-step work before the decision (updates ``state`` in place); none by default."""

    def decide(
        self, tensordict: TensorDictBase, state: TensorDict, x: torch.Tensor, due: torch.Tensor
    ) -> torch.Tensor:
        """The new (B, 4) action; rows outside ``due`` (B,) are discarded."""
        raise NotImplementedError

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        if tensordict.batch_dims == 1:
            return self._step(tensordict)
        # Several batch dims (e.g. a ParallelEnv of batched envs): one flat batch of envs.
        flat = self._step(tensordict.reshape(-1))
        for key in self.out_keys:
            value = flat.get(key)
            tensordict.set(key, value.reshape(*tensordict.batch_size, *value.shape[1:]))
        return tensordict

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        batch = tensordict.batch_size[0]
        fresh = tensordict.get(IS_INIT).reshape(batch)
        state = tensordict.select(*self.state_keys).clone(recurse=False)
        if fresh.any():
            state = state.where(~fresh, self.initial_state(batch).to(state.device))
        x = tensordict.get(MEASUREMENT)
        finite = torch.isfinite(x).all(-1, keepdim=True)
        stopped, cause = state[STOPPED], state[STOP_CAUSE]
        if self.safety is not None:
            stopped, cause = self.safety.check(x, stopped, cause)
        x = torch.where(finite, x, torch.zeros_like(x))  # halted anyway; the models never see it
        self.observe(tensordict, state, x)
        due = state[POLICY_STEP].reshape(batch) % self.replan_every == 0
        held = state[HELD_ACTION]
        if due.any():
            action = self.decide(tensordict, state, x, due)
            if not torch.isfinite(action[due]).all():
                raise ValueError("the decision rule returned a non-finite action")
            held = torch.where(due[:, None], action.to(held), held)
        state.update(
            {
                HELD_ACTION: held,
                POLICY_STEP: state[POLICY_STEP] + 1,
                STOPPED: stopped,
                STOP_CAUSE: cause,
            }
        )
        action = held if self.safety is None else self.safety.gate(held, stopped)
        tensordict.set(ACTION, action)
        tensordict.set(DECIDED, due[:, None])
        for key in self.state_keys:
            tensordict.set(("next", key), state[key])
        return tensordict


def _spec_of(td: TensorDictBase) -> Composite:
    """Unbatched specs of a (1,)-batched tensordict's entries (e.g. a model's initial state)."""
    out = Composite()
    for key, value in td.items():
        if isinstance(value, TensorDictBase):
            out[key] = _spec_of(value)
        else:
            out[key] = Unbounded(shape=value.shape[1:], dtype=value.dtype)
    return out


class HapticMPCPolicy(DecisionPolicy):
    """Algorithm 1: estimate every step, replan every ``replan_every`` steps, safety last.

    Besides the hold state it carries ``model_state`` (F and G's recurrent states, batch
    ``(B,)``) and the latest decision's ``candidate_index`` and ``candidate_cost`` (J of every
    scored candidate); every step it writes F's ``estimated_force_map``.

    Args:
        planner: a planner on a :class:`~hmpc.mpc.model_env.HapticModelEnv` (``FixedSetPlanner``,
            or torchrl's ``CEMPlanner`` / ``MPPIPlanner``); the env's model is F o G.
        safety: the monitor.
        replan_every: ``tau_p``, env steps between decisions.

    Example:
        >>> from hmpc.envs import DressingConfig
        >>> from hmpc.runtime.rollout import make_env
        >>> from hmpc.modules import ForceMapEstimator, HapticModel, MeasurementPredictor
        >>> model = HapticModel(ForceMapEstimator(), MeasurementPredictor())
        >>> policy = HapticMPCPolicy.from_recipe("recipes/mpc.yaml", model=model)
        >>> env = make_env(DressingConfig(scenario="catch"), policy, batch_size=2)
        >>> rollout = env.rollout(3, policy)
        >>> rollout[ACTION].shape, rollout[DECIDED][:, :, 0].tolist()
        (torch.Size([2, 3, 4]), [[True, False, False], [True, False, False]])
    """

    def __init__(
        self,
        planner: MPCPlannerBase,
        safety: SafetyMonitor,
        replan_every: int = STEPS_PER_DECISION,
    ) -> None:
        if not isinstance(planner.env, HapticModelEnv):
            raise TypeError(f"planner must plan on a HapticModelEnv, got {type(planner.env)}")
        super().__init__(safety, replan_every, planner=planner)
        self.out_keys = [*self.out_keys, ESTIMATED_FORCE_MAP]
        if planner.env.clearance is not None:  # the arm's pose, from the env's observation
            self.in_keys = [*self.in_keys, *planner.env.clearance.in_keys]

    @classmethod
    def from_recipe(
        cls,
        recipe: Mapping | str | Path,
        model: nn.Module | None = None,
        horizon_steps: int | None = None,
        planner: str | None = None,
    ) -> HapticMPCPolicy:
        """Cost, candidates, planner, timing, clearance, stop avoidance and safety from
        ``recipes/mpc.yaml``; ``horizon_steps`` and ``planner`` default to the recipe's (the
        commands name them by a :class:`~hmpc.mpc.controllers.ControllerSpec`).

        ``model`` defaults to the recipe's checkpoints (``FileNotFoundError`` if missing).
        """
        recipe = mpc_recipe(recipe)
        if model is None:
            model = load_model(recipe.get("checkpoints"))
        env = model_env_from_recipe(recipe, model, horizon_steps, planner)
        chosen = build_planner(recipe, env, CandidateSet.from_config(recipe["candidates"]), planner)
        safety = SafetyMonitor.from_config(recipe["safety"], env.device)
        return cls(chosen, safety, recipe["replan_every"])

    @property
    def env(self) -> HapticModelEnv:
        return self.planner.env

    @property
    def model(self) -> nn.Module:
        return self.planner.env.model

    def state_spec(self) -> Composite:
        spec = super().state_spec()
        scored = len(self.planner.candidates) if isinstance(self.planner, FixedSetPlanner) else 1
        spec[MODEL_STATE] = _spec_of(self.model.initial_state(1))
        spec[CANDIDATE_INDEX] = Unbounded(shape=(), dtype=torch.int64)
        spec[CANDIDATE_COST] = Unbounded(shape=(scored,), dtype=torch.float32)
        return spec

    def initial_state(self, batch_size: int) -> TensorDict:
        state = super().initial_state(batch_size)
        state[MODEL_STATE] = self.model.initial_state(batch_size)
        return state

    def observe(self, tensordict: TensorDictBase, state: TensorDict, x: torch.Tensor) -> None:
        force_map, state[MODEL_STATE] = self.model.estimate(x, state[MODEL_STATE])
        tensordict.set(ESTIMATED_FORCE_MAP, force_map)

    def planning_view(
        self, tensordict: TensorDictBase, x: torch.Tensor, model_state: TensorDict
    ) -> TensorDict:
        """What the planner scores from: the measurement ``x``, the model state and, with a
        clearance constraint, the arm entries of the env's ``tensordict``."""
        view = TensorDict(
            {MEASUREMENT: x.clone(), MODEL_STATE: model_state},
            batch_size=[x.shape[0]],
            device=x.device,
        )
        if self.env.clearance is not None:
            view.update(tensordict.select(*self.env.clearance.in_keys, strict=False))
        return view

    def decide(
        self, tensordict: TensorDictBase, state: TensorDict, x: torch.Tensor, due: torch.Tensor
    ) -> torch.Tensor:
        plan = plan_decision(self.planner, self.planning_view(tensordict, x, state[MODEL_STATE]))
        committed = self.model.commit(state[MODEL_STATE], plan.forecast, plan.index)
        state[MODEL_STATE] = committed.where(due, state[MODEL_STATE])
        state[CANDIDATE_INDEX] = torch.where(due, plan.index, state[CANDIDATE_INDEX])
        state[CANDIDATE_COST] = torch.where(due[:, None], plan.costs, state[CANDIDATE_COST])
        # Clamped to the action box (vx >= 0 included) whatever the planner returns.
        return self.env.action_spec.project(plan.action.detach().clone())


class StepController:
    """Drives a :class:`DecisionPolicy` one 10 ms tick at a time (a robot loop), keeping its
    state between calls: ``step(measurement) -> action``.

    Example:
        >>> from hmpc.mpc.scripted import StraightLinePolicy
        >>> safety = SafetyMonitor(10.0, [-1.0] * 3, [1.0] * 3)
        >>> controller = StepController(StraightLinePolicy(safety))
        >>> controller.step(torch.zeros(13)).tolist()
        [0.10000000149011612, 0.0, 0.0, 0.0]
        >>> x = torch.zeros(13)
        >>> x[7] = 11.0  # 11 N: the monitor halts, latched until reset()
        >>> controller.step(x).tolist(), controller.step(torch.zeros(13)).tolist()
        ([0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0])
    """

    def __init__(self, policy: DecisionPolicy, batch_size: int = 1) -> None:
        self.policy = policy
        self.reset(batch_size)

    def reset(self, batch_size: int | None = None) -> None:
        """Starts new trials: fresh state, step 0, safety latch cleared."""
        n = self.batch_size if batch_size is None else int(batch_size)
        if n < 1:
            raise ValueError(f"batch_size must be >= 1, got {n}")
        self.batch_size = n
        self._td = self.policy.initial_state(n)
        self._td[IS_INIT] = torch.ones(n, 1, dtype=torch.bool)
        self._t = 0
        self._decisions = 0
        self._last: TensorDictBase | None = None

    @property
    def t(self) -> int:
        """Env steps taken since :meth:`reset`."""
        return self._t

    @property
    def decisions(self) -> int:
        """Steps at which the policy decided, since :meth:`reset`."""
        return self._decisions

    @property
    def stopped(self) -> torch.Tensor:
        """(B,) bool: the safety monitor halted these envs (their action is zero)."""
        return self._td[STOPPED][:, 0].clone()

    @property
    def cause(self) -> torch.Tensor:
        """(B,) int64 :class:`StopCause` of each env's first trip."""
        return self._td[STOP_CAUSE][:, 0].clone()

    @property
    def last(self) -> TensorDictBase | None:
        """Everything the policy read and wrote at the latest step (a tensordict)."""
        return self._last

    def step(self, measurement: torch.Tensor, **observation: torch.Tensor) -> torch.Tensor:
        """One 10 ms tick: measurement (B, 13) (or (13,) when B = 1) -> action (B, 4) / (4,).

        ``observation``: further entries the policy reads besides the measurement, batched the
        same way, e.g. ``arm_clearance=`` (B, 1) and ``arm_normal=`` (B, 3) for the MPC's
        clearance constraint. A non-finite measurement halts its env, then raises
        ``ValueError``: a broken sensor must not be mistaken for a quiet one.
        """
        x = torch.as_tensor(measurement, dtype=torch.float32)
        single = x.shape == (MEAS_DIM,) and self.batch_size == 1
        if not single and x.shape != (self.batch_size, MEAS_DIM):
            raise ValueError(
                f"measurement must have shape ({self.batch_size}, {MEAS_DIM})"
                + (f" or ({MEAS_DIM},)" if self.batch_size == 1 else "")
                + f", got {tuple(x.shape)}"
            )
        td = self._td.clone(recurse=False).set(MEASUREMENT, x.reshape(self.batch_size, MEAS_DIM))
        for key, value in observation.items():
            value = torch.as_tensor(value, dtype=torch.float32)
            td.set(key, value.reshape(self.batch_size, -1) if single else value)
        missing = [k for k in self.policy.in_keys if k not in td.keys()]
        if missing:
            raise ValueError(f"the policy also reads {missing}: pass them to step(...) by name")
        out = self.policy(td)
        self._last = out
        self._td = out.get("next").select(*self.policy.state_keys)
        self._td[IS_INIT] = torch.zeros(self.batch_size, 1, dtype=torch.bool)
        self._t += 1
        self._decisions += int(out[DECIDED].any())
        if not torch.isfinite(x).all():
            rows = (~torch.isfinite(x.reshape(self.batch_size, -1)).all(-1)).nonzero().flatten()
            raise ValueError(f"measurement contains NaN or inf (envs {rows.tolist()}); halted them")
        action = out[ACTION]
        return action[0] if single else action


class HapticMPCController(StepController):
    """The robot-loop API of :class:`HapticMPCPolicy`: ``step(measurement) -> action``.

    Example:
        >>> from hmpc.modules import ForceMapEstimator, HapticModel, MeasurementPredictor
        >>> model = HapticModel(ForceMapEstimator(), MeasurementPredictor())
        >>> controller = HapticMPCController.from_recipe("recipes/mpc.yaml", model=model)
        >>> arm = {"arm_clearance": torch.tensor([0.1]), "arm_normal": torch.tensor([0.0, 0, 1])}
        >>> actions = [controller.step(torch.zeros(13), **arm) for _ in range(40)]
        >>> actions[0].shape, controller.decisions, bool(controller.stopped.any())
        (torch.Size([4]), 2, False)
    """

    policy: HapticMPCPolicy

    @classmethod
    def from_recipe(
        cls, recipe: Mapping | str | Path, model: nn.Module | None = None, batch_size: int = 1
    ) -> HapticMPCController:
        """The policy of :meth:`HapticMPCPolicy.from_recipe` for ``batch_size`` envs."""
        return cls(HapticMPCPolicy.from_recipe(recipe, model), batch_size)

    @property
    def planner(self) -> MPCPlannerBase:
        return self.policy.planner

    @property
    def env(self) -> HapticModelEnv:
        return self.policy.env

    @property
    def state(self) -> TensorDict:
        """The model's recurrent state after the latest step (batch ``(B,)``)."""
        return self._td[MODEL_STATE]
