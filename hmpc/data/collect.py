"""Data collection: trials at 5 Hz decisions, driven by random actions or by the MPC itself.

Three drivers (``driver:`` in the recipe), one dataset layout:

- ``random`` (``recipes/collect.yaml``, paper Sec. III): self-supervised, no reward and no goal.
  Each trial starts at a random pose in front of a random participant's fist and a new random
  action is drawn every 0.2 s. Half the draws are one of the planner's 28 candidates
  (perturbed), half are uniform over a box around them, so the data covers the candidates and
  the velocities and yaw changes around them.
- ``mpc`` (``recipes/collect_mpc.yaml``): closed-loop data for DAgger-style aggregation. The
  learned controller (F, G from ``checkpoints``; the fixed set, cost, clearance constraint and
  stop avoidance of ``recipes/mpc.yaml``; horizon ``horizon_steps``) chooses every action, so
  the data covers the states the evaluated controller visits; with probability ``epsilon`` a
  decision takes a uniformly random candidate instead of the cheapest, and Gaussian noise
  (``action_noise`` m/s, 0.1x of it on yaw) is added to the executed action
  (:class:`~hmpc.mpc.exploration.Exploration`). Its chunks also hold ``candidate_index`` (the
  executed candidate) and ``planned_index`` (the controller's own choice), per step.
- ``oracle`` (``recipes/collect_oracle.yaml``): the same exploration around the oracle's choices
  (:class:`~hmpc.mpc.oracle.OraclePlanner`: the candidates scored on clones of the true
  simulator, 28x the simulation per decision), so the data show what the controller that
  dresses does where the learned one fails, e.g. the opening turned around the elbow, which
  random or learned-MPC trials reach rarely. Its shadow stops candidates at the MPC recipe's
  ``safety.max_force``, as in evaluation.

No driver has the safety monitor: collection keeps the forces past the controller's stop
(up to the env's ``force_limit``). Both draw a new random arm per trial; an arm of
``held_out_participants`` (``recipes/participants.yaml``: the evaluation and validation
people) is refused, so those people are never training data.

Storage: ``out_dir/chunk_00000/ ...`` — one memory-mapped TensorDict per chunk of trials, in
the format `hmpc.train.load_dataset` reads, plus ``collection.json`` per chunk. A chunk is
written to a temporary folder and renamed when complete, so an interrupted job loses at most
the chunks in flight; rerunning the same command skips finished chunks and, because chunk
``i`` is seeded with ``seed + i``, produces the same dataset as an uninterrupted run. Chunks
run on the recipe's ``backend`` (:mod:`hmpc.runtime.backend`: ``workers`` processes here, or
Ray tasks on this machine or a cluster), the same chunk files on either. A trial
that diverged (``sim_error``), drove the gripper into the arm, left the workspace or hit the
collection force limit is marked invalid and counted by reason; it is never part of the clean
data. The recipe's ``guard`` (:class:`hmpc.data.guard.ExplorationGuard`; ``null``: none) keeps
the exploring driver from wasting trials that way: it backs off a snag above its force and
steers the gripper away from the arm and the workspace's faces. Train on several collections at
once with ``dataset: [dir1, dir2]`` (:func:`hmpc.data.dataset.load_dataset`).

``record_from`` (optional, default 0) drives each trial that many steps before the stored
``steps`` begin: every dataset has one trial length (6 s), and a controller that gets past
the elbow does so after ~6 s, so its states there are only in the data this way. The stored
part then starts mid-trial (the models begin it from a fresh recurrent state, as at any other
trial start); a trial that failed before it is invalid all the same.

``strain_up_to_force`` (optional; null or absent: off) checks the physics while collecting:
``summary.json``'s ``edge_strain`` gives the quantiles and the largest of each step's p99 and
max edge strain over every trial's steps before its gripper |F| first passes that force (the
controller's 10 N stop in the recipes), so that a solver change shows up in the data it makes.

Per trial: ``measurement`` (T, 13), ``force_map`` (T, 37), ``action`` (T, 4), ``progress``,
``arm_in_sleeve``, ``part_force``, ``valid``, ``participant`` (chunk-unique id) and
``anthropometry`` (8 lengths, `ANTHROPOMETRY_RANGES` order).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import os
import platform
import shutil
import subprocess
import time
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictSequential
from torchrl.data import Composite, Unbounded
from torchrl.envs import Transform
from tqdm.auto import tqdm

from hmpc import keys
from hmpc.config import UserError, load_recipe
from hmpc.data.dataset import held_out_trials
from hmpc.data.guard import GUARDED, ExplorationGuard
from hmpc.envs import DressingEnv
from hmpc.envs.dressing.anthropometry import ANTHROPOMETRY_RANGES, Anthropometry
from hmpc.keys import GRIPPER_COLLISION, OUT_OF_REACH
from hmpc.mpc.candidates import CandidateSet
from hmpc.mpc.controllers import ControllerFactory, ControllerSpec
from hmpc.mpc.exploration import Exploration
from hmpc.mpc.policy import DecisionPolicy, load_model, mpc_recipe
from hmpc.runtime.backend import Backend, worker_threads
from hmpc.runtime.participants import load_participants
from hmpc.runtime.rollout import env_config, make_env, run_episodes

DRIVERS = ("random", "mpc", "oracle")
# Keys every recipe has (driver: random when absent), then each driver's own.
COMMON_KEYS = {
    "out_dir",
    "trials",
    "trials_per_chunk",
    "workers",
    "backend",
    "ray",
    "steps",
    "seed",
    "device",
    "guard",
    "env",
    "progress",
    "driver",
    "held_out_participants",
    "record_from",
    "strain_up_to_force",
}
DRIVER_KEYS = {
    "random": {"candidate_fraction", "perturbation", "uniform_low", "uniform_high", "candidates"},
    "mpc": {"mpc", "checkpoints", "horizon_steps", "epsilon", "action_noise"},
    "oracle": {"mpc", "horizon_steps", "epsilon", "action_noise"},
}
OPTIONAL_KEYS = {
    "progress",
    "driver",
    "held_out_participants",
    "record_from",
    "strain_up_to_force",
    "backend",  # absent: process (hmpc.runtime.backend)
    "ray",
}
EXCLUSION_REASONS = (keys.SIM_ERROR, keys.SAFETY_STOP, GRIPPER_COLLISION, OUT_OF_REACH)
# Observation entries stored per step, next to the action.
RECORDED = (keys.MEASUREMENT, keys.FORCE_MAP, keys.PROGRESS, keys.ARM_IN_SLEEVE, keys.PART_FORCE)
EDGE_STRAIN = "edge_strain"  # (2,) per step: p99 and max of the cloth's edge strain; not stored
# The summary's strain histograms: 0.1 % bins from 0 to 50 %, the last one open.
STRAIN_BIN, STRAIN_BINS = 0.001, 500


class RandomDecisionPolicy(DecisionPolicy):
    """Draws a new random action every ``hold`` steps and repeats it in between (no monitor:
    collection keeps the forces past the controller's stop).

    Example:
        >>> candidates = torch.tensor([[0.1, 0.0, 0.0, 0.0]])
        >>> cfg = {"candidate_fraction": 1.0, "perturbation": 0.0,
        ...        "uniform_low": [0.0] * 4, "uniform_high": [0.0] * 4}
        >>> policy = RandomDecisionPolicy(candidates, cfg, torch.Generator().manual_seed(0))
        >>> policy.draw(2).tolist()
        [[0.10000000149011612, 0.0, 0.0, 0.0], [0.10000000149011612, 0.0, 0.0, 0.0]]
    """

    def __init__(
        self,
        candidates: torch.Tensor,
        cfg: dict[str, Any],
        generator: torch.Generator,
        hold: int = keys.STEPS_PER_DECISION,
    ):
        super().__init__(None, hold)
        self.candidates, self.cfg, self.g = candidates, cfg, generator
        self.low = torch.tensor(cfg["uniform_low"])
        self.high = torch.tensor(cfg["uniform_high"])

    def draw(self, n: int) -> torch.Tensor:
        """n new random actions (B, 4)."""
        pick = torch.randint(len(self.candidates), (n,), generator=self.g)
        cand = self.candidates[pick] + self.cfg["perturbation"] * torch.randn(
            n, keys.ACTION_DIM, generator=self.g
        ) * torch.tensor([1.0, 1.0, 1.0, 0.1])
        uni = self.low + (self.high - self.low) * torch.rand(n, keys.ACTION_DIM, generator=self.g)
        use_cand = torch.rand(n, 1, generator=self.g) < self.cfg["candidate_fraction"]
        a = torch.where(use_cand, cand, uni)
        a[:, 0] = a[:, 0].clamp_min(0.0)  # the +X hemisphere, like the planner's set
        return a

    def decide(
        self, tensordict: TensorDictBase, state: TensorDict, x: torch.Tensor, due: torch.Tensor
    ) -> torch.Tensor:
        return self.draw(x.shape[0])


def _decision_recipe(cfg: dict[str, Any], driver: str) -> dict[str, Any]:
    """``cfg['mpc']``, checked for what a driver that explores the fixed set needs."""
    recipe = mpc_recipe(cfg["mpc"])
    if recipe["planner"] != "fixed_set":
        raise UserError(
            f"collect: driver {driver} explores the fixed candidate set; {cfg['mpc']} has "
            f"planner {recipe['planner']!r}, not 'fixed_set'"
        )
    if recipe["replan_every"] != keys.STEPS_PER_DECISION:
        raise UserError(
            f"collect: the dataset holds each action for {keys.STEPS_PER_DECISION} steps; "
            f"{cfg['mpc']} replans every {recipe['replan_every']}"
        )
    return recipe


def driver_policy(
    cfg: dict[str, Any], env: DressingEnv, generator: torch.Generator
) -> DecisionPolicy:
    """The recipe's driver for the envs of ``env``: random actions, or the controller of
    ``cfg['mpc']`` (the learned MPC with its clearance constraint and stop avoidance, as in
    evaluation, or the oracle) at ``cfg['horizon_steps']``, explored and without a safety
    monitor (:class:`~hmpc.mpc.controllers.ControllerFactory`)."""
    driver = cfg.get("driver", "random")
    if driver == "random":
        candidates = CandidateSet.from_config(cfg["candidates"]).actions
        return RandomDecisionPolicy(candidates, cfg, generator)
    recipe = _decision_recipe(cfg, driver)
    spec = ControllerSpec(driver, cfg["horizon_steps"])
    model = load_model(cfg["checkpoints"]) if spec.learned else None
    exploration = Exploration(cfg["epsilon"], cfg["action_noise"], generator)
    return ControllerFactory(recipe, model, exploration)(spec, env)


def held_out_participants(cfg: dict[str, Any]) -> list[Anthropometry]:
    """Every participant of every list in ``cfg['held_out_participants']`` (none if unset)."""
    path = cfg.get("held_out_participants")
    if path is None:
        return []
    return [arm for which in load_recipe(path) for arm in load_participants(path, which)]


class FixedLengthTrials(Transform):
    """Collection trials run a fixed number of steps whatever happens: ``done`` is cleared, so
    ``env.rollout`` neither stops nor resets; the flags that would have ended a trial stay in
    the data (and mark it invalid)."""

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        for key in ("done", "terminated", "truncated"):
            next_tensordict.set(key, torch.zeros_like(next_tensordict.get(key)))
        return next_tensordict


class EdgeStrainReadout(Transform):
    """Writes the cloth's edge strain after every step: ``edge_strain`` = (p99, max) over the
    edges of each env (``DressingEnv.edge_strain_p99_max``), a physics check, not training data."""

    def __init__(self, sim: DressingEnv) -> None:
        super().__init__(in_keys=[], out_keys=[EDGE_STRAIN])
        self.sim = sim

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        next_tensordict.set(EDGE_STRAIN, self.sim.edge_strain_p99_max())
        return next_tensordict

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        observation_spec[EDGE_STRAIN] = Unbounded(
            shape=(*observation_spec.shape, 2), device=observation_spec.device
        )
        return observation_spec


def strain_histograms(rollout: TensorDictBase, first_end: torch.Tensor, force: float):
    """Histograms (``STRAIN_BIN`` bins) of the per-step p99 and max edge strain over each
    trial's steps before its gripper |F| first exceeds ``force`` and before ``first_end`` (the
    step that excluded it, if any), with the largest values exactly."""
    measured = rollout["next", keys.MEASUREMENT][..., keys.FORCE]
    over = torch.linalg.vector_norm(measured, dim=-1) > force
    end = torch.minimum(_first_step(over), first_end)  # (n,)
    steps = torch.arange(over.shape[1]).expand_as(over)
    strain = rollout["next", EDGE_STRAIN][steps < end[:, None]]  # (m, 2)
    bins = (strain / STRAIN_BIN).long().clamp(0, STRAIN_BINS - 1)
    out = {"up_to_force_N": force, "steps": int(strain.shape[0])}
    for column, name in enumerate(("p99", "max")):
        out[f"{name}_histogram"] = torch.bincount(bins[:, column], minlength=STRAIN_BINS).tolist()
        out[f"{name}_largest"] = float(strain[:, column].max()) if len(strain) else 0.0
    return out


def collect_chunk(index: int, cfg: dict[str, Any]) -> dict[str, Any]:
    """Simulates chunk ``index`` (seed ``cfg['seed'] + index``) and writes it atomically."""
    cfg = load_recipe(cfg)
    torch.set_num_threads(worker_threads(cfg))
    out = Path(cfg["out_dir"])
    final, tmp = out / f"chunk_{index:05d}", out / f".tmp_chunk_{index:05d}"
    seed = int(cfg["seed"]) + index
    n = min(cfg["trials_per_chunk"], cfg["trials"] - index * cfg["trials_per_chunk"])
    env_cfg = env_config(
        {"scenario": "random", "randomize_participant": True, **cfg.get("env", {})}, "collect.env"
    )
    generator = torch.Generator().manual_seed(seed)
    driver = cfg.get("driver", "random")
    env = make_env(env_cfg, None, n, seed=seed, device=cfg["device"])  # the oracle plans on it
    policy = driver_policy(cfg, env.base_env, generator)
    env.append_transform(policy.make_tensordict_primer())
    env.append_transform(FixedLengthTrials())
    force = cfg.get("strain_up_to_force")
    if force is not None:
        env.append_transform(EdgeStrainReadout(env.base_env))
    actor = policy
    if cfg["guard"] is not None:
        actor = TensorDictSequential(policy, _guard(cfg["guard"], env_cfg))
    start = cfg.get("record_from", 0)
    total = start + cfg["steps"]
    t0 = time.perf_counter()
    rollout = run_episodes(env, actor, total, until_done=False).cpu()
    wall = time.perf_counter() - t0
    # What ended each trial first (index into EXCLUSION_REASONS; -1: nothing), the unrecorded
    # start included: the env keeps stepping a finished trial, and only the first reason counts.
    first = torch.stack(
        [_first_step(rollout["next", r][..., 0]) for r in EXCLUSION_REASONS], -1
    )  # (n, reasons)
    reached = first.amin(-1)
    reason = torch.where(reached < total, first.argmin(-1), -1)
    strain = None if force is None else strain_histograms(rollout, reached, float(force))
    stored = rollout[:, start:]
    data = TensorDict({k: stored[k].clone() for k in (*RECORDED, keys.ACTION)}, batch_size=[n])
    if driver == "mpc":
        data[keys.CANDIDATE_INDEX] = stored["next", keys.CANDIDATE_INDEX].clone()
        data[keys.PLANNED_INDEX] = stored["next", keys.CANDIDATE_COST].argmin(-1)
    data[keys.VALID] = reason < 0
    data[keys.PARTICIPANT] = torch.arange(n) + index * cfg["trials_per_chunk"]
    participants = env.base_env.participants
    data[keys.ANTHROPOMETRY] = torch.tensor(
        [[getattr(p, name) for name in ANTHROPOMETRY_RANGES] for p in participants],
        dtype=torch.float32,
    )
    held = held_out_trials(data, held_out_participants(cfg))
    if len(held):
        raise UserError(
            f"collect chunk {index}: trial {int(held[0])} is on an arm of "
            f"{cfg['held_out_participants']} (held out from training); draw random arms"
        )
    if tmp.exists():
        shutil.rmtree(tmp)
    data.memmap(tmp)
    meta = {
        "chunk": index,
        "driver": driver,
        "seed": seed,
        "trials": n,
        "steps": cfg["steps"],
        "record_from": start,
        "wall_s": wall,
        "excluded": {r: int((reason == i).sum()) for i, r in enumerate(EXCLUSION_REASONS)},
        "guarded_step_share": float(rollout[GUARDED].float().mean()) if GUARDED in rollout else 0.0,
        **({} if strain is None else {"edge_strain": strain}),
        "env": dataclasses.asdict(env_cfg),
        "participants": [dataclasses.asdict(p) for p in participants],
        **provenance(),
    }
    (tmp / "collection.json").write_text(json.dumps(meta, indent=1))
    os.replace(tmp, final)
    return meta


def _guard(fields: dict[str, Any], env_cfg) -> ExplorationGuard:
    """The recipe's ``guard`` section, within the env's workspace box."""
    try:
        return ExplorationGuard(
            **fields, workspace_low=env_cfg.workspace_low, workspace_high=env_cfg.workspace_high
        )
    except (TypeError, ValueError) as err:
        raise UserError(f"collect.guard: {err}") from None


def _first_step(flag: torch.Tensor) -> torch.Tensor:
    """(n,) first step at which a (n, T) flag is set; T where it never is."""
    steps = flag.shape[-1]
    index = torch.arange(steps).expand_as(flag)
    return torch.where(flag, index, steps).amin(-1)


def provenance() -> dict[str, Any]:
    import tensordict
    import torchrl

    try:
        rev = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            cwd=Path(__file__).parent,
            check=False,
        ).stdout.strip()
    except OSError:
        rev = ""
    return {
        "versions": {
            "torch": torch.__version__,
            "torchrl": torchrl.__version__,
            "tensordict": tensordict.__version__,
            "python": platform.python_version(),
        },
        "git_revision": rev or "unknown",
    }


def check_collect_config(cfg: dict[str, Any]) -> dict[str, Any]:
    """The collection recipe with its references resolved; :class:`UserError` on a mistake."""
    cfg = load_recipe(cfg)
    driver = cfg.get("driver", "random")
    if driver not in DRIVERS:
        raise UserError(f"collect.driver must be one of {DRIVERS}, got {driver!r}")
    allowed = COMMON_KEYS | DRIVER_KEYS[driver]
    unknown = set(cfg) - allowed
    if unknown:
        raise UserError(
            f"unknown collect config key(s) {sorted(unknown)} for driver {driver!r}; "
            f"expected some of {sorted(allowed)}"
        )
    missing = allowed - OPTIONAL_KEYS - set(cfg)
    if missing:
        raise UserError(f"collect recipe (driver {driver!r}) is missing {sorted(missing)}")
    Backend.from_recipe(cfg, "collect")  # workers, backend, ray
    for k in ("trials", "trials_per_chunk", "steps"):
        if not isinstance(cfg[k], int) or cfg[k] < 1:
            raise UserError(f"collect.{k} must be an int >= 1, got {cfg[k]!r}")
    if cfg["steps"] % keys.STEPS_PER_DECISION:
        raise UserError(f"collect.steps must be a multiple of {keys.STEPS_PER_DECISION}")
    start = cfg.get("record_from", 0)
    if not (isinstance(start, int) and start >= 0 and start % keys.STEPS_PER_DECISION == 0):
        raise UserError(
            f"collect.record_from must be an int >= 0 and a multiple of "
            f"{keys.STEPS_PER_DECISION} (whole decisions), got {start!r}"
        )
    force = cfg.get("strain_up_to_force")
    if force is not None and not (isinstance(force, (int, float)) and force > 0):
        raise UserError(f"collect.strain_up_to_force must be a force > 0 N or null, got {force!r}")
    env_cfg = env_config({"scenario": "random", **cfg.get("env", {})}, "collect.env")  # early
    if cfg["guard"] is not None:
        _guard(cfg["guard"], env_cfg)
    if cfg.get("env", {}).get("randomize_participant", True) is not True:
        raise UserError("collect.env.randomize_participant must stay true: every trial a new arm")
    if driver in ("mpc", "oracle"):
        if not (isinstance(cfg["horizon_steps"], int) and cfg["horizon_steps"] >= 1):
            raise UserError(f"collect.horizon_steps must be an int >= 1: {cfg['horizon_steps']!r}")
        Exploration(cfg["epsilon"], cfg["action_noise"])  # its values checked
    held_out_participants(cfg)  # the file reads
    return cfg


def collect(cfg: dict[str, Any]) -> dict[str, Any]:
    """Runs (or resumes) a collection; returns and writes the summary (``summary.json``)."""
    cfg = check_collect_config(cfg)
    out = Path(cfg["out_dir"])
    out.mkdir(parents=True, exist_ok=True)
    n_chunks = math.ceil(cfg["trials"] / cfg["trials_per_chunk"])
    todo = [i for i in range(n_chunks) if not (out / f"chunk_{i:05d}" / "collection.json").exists()]
    t0 = time.perf_counter()
    bar = tqdm(
        total=cfg["trials"],
        unit="trial",
        disable=not cfg.get("progress", True),
        desc="collect",
        initial=(n_chunks - len(todo)) * cfg["trials_per_chunk"],
    )
    chunk = functools.partial(collect_chunk, cfg=cfg)
    kept = f"the chunks done are kept in {out}"
    for meta in Backend.from_recipe(cfg, "collect").run(chunk, todo, kept):
        bar.update(meta["trials"])
    bar.close()
    summary = summarize(out, time.perf_counter() - t0)
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    return summary


def summarize(out: Path, wall: float) -> dict[str, Any]:
    from hmpc.data.dataset import load_dataset

    data = load_dataset(out)
    metas = [json.loads(p.read_text()) for p in sorted(out.glob("chunk_*/collection.json"))]
    valid = data[keys.VALID].reshape(-1)
    force = torch.linalg.vector_norm(data[keys.MEASUREMENT][valid][..., keys.FORCE], dim=-1)
    total_map = data[keys.FORCE_MAP][valid].sum(-1)
    excluded = {r: sum(m["excluded"][r] for m in metas) for r in EXCLUSION_REASONS}
    return {
        "trials": int(valid.numel()),
        "valid_trials": int(valid.sum()),
        "steps": int(valid.sum()) * int(data[keys.MEASUREMENT].shape[1]),
        "excluded": excluded,
        "gripper_force_N": _stats(force),
        "arm_force_N": _stats(total_map),
        "simulated_s": keys.CONTROL_DT
        * sum(m["trials"] * (m.get("record_from", 0) + m["steps"]) for m in metas),
        "wall_s_this_run": wall,
        "chunk_wall_s_total": sum(m["wall_s"] for m in metas),
        **_strain_summary([m["edge_strain"] for m in metas if "edge_strain" in m]),
    }


def _strain_summary(chunks: list[dict[str, Any]]) -> dict[str, Any]:
    """The chunks' strain histograms merged: quantiles (to the bin) and the largest value."""
    if not chunks:
        return {}
    out: dict[str, Any] = {"up_to_force_N": chunks[0]["up_to_force_N"]}
    out["steps"] = sum(c["steps"] for c in chunks)
    if out["steps"] == 0:  # every trial ended before its first step counted
        return {"edge_strain": out}
    upper = (torch.arange(STRAIN_BINS) + 1) * STRAIN_BIN  # each bin's upper edge
    for name in ("p99", "max"):
        counts = torch.tensor([c[f"{name}_histogram"] for c in chunks]).sum(0)
        cumulative = counts.cumsum(0) / counts.sum()
        out[f"step_{name}"] = {
            **{
                f"p{q:g}": round(float(upper[int((cumulative < q / 100).sum())]), 4)
                for q in (50, 99, 99.9)
            },
            "max": max(c[f"{name}_largest"] for c in chunks),
        }
    return {"edge_strain": out}


def _stats(x: torch.Tensor) -> dict[str, float]:
    if x.numel() == 0:
        return {}
    flat = x.reshape(-1).float()
    return {
        "mean": float(flat.mean()),
        "p50": float(flat.median()),
        "p99": float(flat.quantile(0.99)) if flat.numel() < 2**24 else float("nan"),
        "max": float(flat.max()),
    }
