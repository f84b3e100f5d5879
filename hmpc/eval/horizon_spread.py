"""The horizon effect, measured: how far apart F o G and the simulator put the 28 candidates.

At 0.01 s the learned MPC dresses about half of the ``full_arm`` trials while the oracle (the
same J on the true simulator) dresses none; the paper explains its own 0.01 s failure by
nearly identical predicted force maps. This module measures, in states of real closed-loop
trials, how much the candidates' forces differ after H = 1, 5 and 20 env steps, forecast and
true:

- **states**: the shipped learned MPC (the region's ``driver_horizon_steps``) drives one trial
  per arm of a participant list on the region's scenario; the region keeps the first decision
  at which the gripper's X passes its ``joint``'s X plus each of its ``offsets`` (the fist on
  ``catch``, the elbow on ``full_arm``), and the first at which the gripper's |F| reaches each
  of its ``forces`` past the first offset;
- **forecast**: the planner of the learned MPC at horizon H
  (:meth:`~hmpc.mpc.planner.FixedSetPlanner.plan`, the controller's own path) from the driver's
  recurrent state at that decision;
- **truth**: the oracle's clones of the simulator (:class:`~hmpc.mpc.oracle.OraclePlanner`),
  every candidate held for H steps.

Per state and H: the cost's force term ``w1 (sum |f|)^2`` and the gripper's ``|F|`` at
``t + H`` for every candidate, forecast and true; their spread over the candidates (max - min,
std), Spearman's rank correlation of the forecast and the true ordering (force term and J), and
each one's pick. Whether F reads the forecast velocity as a cue to a future force is tested by
running F again over G's forecast with the velocity channels held at x_t's (``forecast_frozen``)
and over the clones' true measurements (``f_on_true``, and that with the velocity held,
``f_on_true_frozen``), and by how much of each force term the candidate's velocity explains
(R^2 of a linear fit over the 28 candidates).

``hmpc horizon-spread`` reads ``recipes/horizon_spread.yaml`` and writes ``horizon_spread.json``,
``horizon_spread.png`` and ``horizon_spread.md`` to ``out_dir`` (``docs/horizon_effect.md``).
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import matplotlib
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from hmpc import keys
from hmpc.config import UserError, check_keys
from hmpc.envs import DressingConfig, DressingEnv
from hmpc.envs.dressing.anthropometry import Anthropometry
from hmpc.mpc.candidates import CandidateSet
from hmpc.mpc.controllers import ControllerFactory, ControllerSpec
from hmpc.mpc.oracle import OraclePlanner
from hmpc.mpc.planner import FixedSetPlanner
from hmpc.mpc.policy import HapticMPCPolicy, load_model, mpc_recipe
from hmpc.runtime.participants import tuning_participants
from hmpc.runtime.rollout import env_config, make_env, run_episodes

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

HORIZON_SPREAD_KEYS = {
    "mpc",
    "checkpoints",
    "participants",
    "list",
    "count",
    "horizons",
    "regions",
    "max_steps",
    "seed",
    "env",
    "out_dir",
}
REGION_KEYS = {"scenario", "joint", "driver_horizon_steps", "offsets", "forces"}
JOINTS = ("fist", "elbow")
# The force terms compared: F o G, F o G with x_t's velocity, F on the clones' measurements
# (with x_t's velocity), and the simulator's own force map.
FORCE_TERMS = ("forecast", "forecast_frozen", "f_on_true", "f_on_true_frozen", "true")


@dataclass
class Captured:
    """The states of one region, as the simulator and the driver had them at its decisions.

    Attributes:
        sim: (N,) ``DressingEnv.get_state`` rows, for the oracle's clones.
        participants: the arm of each state (as simulated).
        views: (N,) what the driver's planner scored from (measurement, model state, arm).
        driver_costs: (N, K) the driver's J of every candidate at that decision.
        arm, criterion, step: the arm's index in the list, the threshold it passed (``x +0.04
            m``, ``|F| >= 5 N``) and the env step of each state.
    """

    sim: TensorDictBase
    participants: list[Anthropometry]
    views: TensorDictBase
    driver_costs: torch.Tensor
    arm: list[int]
    criterion: list[str]
    step: list[int]


class _StateRecorder(TensorDictModuleBase):
    """The driver's policy; at the first of its decisions at which an env passes a threshold
    (its gripper X past ``joint``'s X + an offset, or its |F| at a force once past the first
    offset) it keeps that env's simulator state and planning view."""

    def __init__(
        self,
        driver: HapticMPCPolicy,
        sim: DressingEnv,
        joint: str,
        offsets: Sequence[float],
        forces: Sequence[float],
    ) -> None:
        super().__init__()
        self.driver, self.sim, self.joint = driver, sim, joint
        self.offsets = torch.tensor([float(o) for o in offsets])
        self.forces = torch.tensor([float(f) for f in forces])
        self.labels = [f"x {o:+.2f} m" for o in offsets] + [f"|F| >= {f:g} N" for f in forces]
        self.in_keys, self.out_keys = driver.in_keys, driver.out_keys
        self.taken = torch.zeros(sim.batch_size[0], len(self.labels), dtype=torch.bool)
        self.records: list[dict[str, Any]] = []

    @torch.no_grad()
    def forward(self, td: TensorDictBase) -> TensorDictBase:
        out = self.driver(td)  # writes under "next": the root keeps the state it planned from
        decided = out[keys.DECIDED][:, 0] & ~td[keys.IS_INIT][:, 0]
        done = td.get("done", None)
        if done is not None:
            decided &= ~done[:, 0]
        x = td[keys.MEASUREMENT]
        joint_x = torch.tensor([float(p.joints()[self.joint][0]) for p in self.sim.participants])
        past = x[:, :1] >= joint_x[:, None] + self.offsets  # (B, offsets)
        force = torch.linalg.vector_norm(x[:, keys.FORCE], dim=-1, keepdim=True)
        loaded = (force >= self.forces) & past[:, :1]  # (B, forces)
        new = torch.cat([past, loaded], -1) & ~self.taken & decided[:, None]
        if new.any():
            self.taken |= new
            # The driver's F state after x_t and its G state before the commit: what it scored.
            _, model_state = self.driver.model.estimate(x, td[keys.MODEL_STATE])
            view = self.driver.planning_view(td, x, model_state)
            sim = self.sim.get_state()
            for b, j in new.nonzero().tolist():
                self.records.append(
                    {
                        "sim": sim[b],
                        "participant": self.sim.participants[b],
                        "view": view[b],
                        "driver_costs": out["next", keys.CANDIDATE_COST][b],
                        "arm": b,
                        "order": j,
                        "criterion": self.labels[j],
                        "step": int(td[keys.POLICY_STEP][b]),
                    }
                )
        return out


def capture_states(
    config: DressingConfig,
    arms: Sequence[Anthropometry],
    driver: HapticMPCPolicy,
    joint: str,
    offsets: Sequence[float],
    forces: Sequence[float] = (),
    max_steps: int = 1500,
    seed: int = 0,
) -> Captured:
    """One trial per arm driven by ``driver``; the states of its first decision past each
    ``joint`` X + offset and at each |F| of ``forces`` past the first offset (those the trial
    reached within ``max_steps``), by arm and threshold."""
    if joint not in JOINTS:
        raise UserError(f"unknown joint {joint!r}; expected one of {JOINTS}")
    if not offsets:
        raise UserError("capture_states needs at least one offset")
    env = make_env(config, driver, len(arms), seed=seed)
    env.base_env.set_participants(list(arms))
    recorder = _StateRecorder(driver, env.base_env, joint, offsets, forces)
    run_episodes(env, recorder, max_steps)
    records = sorted(recorder.records, key=lambda r: (r["arm"], r["order"]))
    if not records:
        raise UserError(
            f"no trial of {config.scenario} passed the {joint}'s X + {list(offsets)} m within "
            f"{max_steps} steps"
        )
    return Captured(
        sim=torch.stack([r["sim"] for r in records]),
        participants=[r["participant"] for r in records],
        views=torch.stack([r["view"] for r in records]),
        driver_costs=torch.stack([r["driver_costs"] for r in records]),
        arm=[r["arm"] for r in records],
        criterion=[r["criterion"] for r in records],
        step=[r["step"] for r in records],
    )


def _with_velocity(measurements: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """(N, K, H, 13) measurements whose velocity channels are those of x_t (N, 13)."""
    out = measurements.clone()
    out[..., keys.VEL] = x[:, None, None, keys.VEL]
    return out


@torch.no_grad()
def spread_at(
    captured: Captured, make: ControllerFactory, config: DressingConfig, horizon_steps: int
) -> dict[str, Any]:
    """Every candidate's forecast and true outcome at ``horizon_steps`` from each state.

    Returns (N, K) tensors: ``force_term`` (one per :data:`FORCE_TERMS`), ``gripper_force``
    (|F| at t + H), ``peak_gripper_force`` (over the hold) and ``force_map_sum`` (each
    ``forecast`` and ``true``), ``cost`` (the forecast J of the MPC's planner, the true J of the
    oracle), ``stop_avoidance`` (its part of the forecast J), ``progress_and_yaw`` (the rest of
    J) and ``failed`` (the true rollout ended the trial); the (N,) ``pick`` of each
    (``forecast``: the MPC's), and ``stop_limit_N``, the |F| from which stop avoidance costs.
    """
    policy = make(ControllerSpec("mpc", horizon_steps))
    if not isinstance(policy.planner, FixedSetPlanner):
        raise UserError("horizon-spread scores the fixed candidate set: the MPC recipe's planner")
    n = len(captured.participants)
    plan = policy.planner.plan(captured.views)
    truth = OraclePlanner.from_recipe(make.mpc, config, n, horizon_steps).plan_from_state(
        captured.sim, captured.participants
    )
    cost, model = policy.env.cost, policy.model
    x, state = captured.views[keys.MEASUREMENT], captured.views[keys.MODEL_STATE]
    forecast = plan.forecast.measurements  # (N, K, H, 13)
    force_maps = {
        "forecast": plan.forecast.force_map,
        "forecast_frozen": model.estimate_ahead(_with_velocity(forecast, x), state),
        "f_on_true": model.estimate_ahead(truth.measurements, state),
        "f_on_true_frozen": model.estimate_ahead(_with_velocity(truth.measurements, x), state),
        "true": truth.force_map,
    }
    yaw = x[:, keys.YAW]
    still = torch.zeros(keys.ACTION_DIM)  # J of a force map alone: its force term
    actions = policy.planner.candidates.expand(n, -1, -1)
    no_force = torch.zeros(*actions.shape[:2], keys.N_TAXELS)
    gripper = lambda m: torch.linalg.vector_norm(m[..., keys.FORCE], dim=-1)  # noqa: E731
    avoid = policy.env.stop_avoidance
    return {
        "force_term": {k: cost(f, still, horizon_steps, yaw) for k, f in force_maps.items()},
        "gripper_force": {
            "forecast": gripper(forecast)[..., -1],
            "true": gripper(truth.measurements)[..., -1],
        },
        "peak_gripper_force": {
            "forecast": gripper(forecast).amax(-1),
            "true": gripper(truth.measurements).amax(-1),
        },
        "stop_avoidance": torch.zeros_like(plan.costs) if avoid is None else avoid(forecast),
        "stop_limit_N": None if avoid is None else avoid.max_force - avoid.margin,
        "force_map_sum": {k: force_maps[k].abs().sum(-1) for k in ("forecast", "true")},
        "progress_and_yaw": cost(no_force, actions, horizon_steps, yaw),
        "cost": {"forecast": plan.costs, "true": truth.costs},
        "failed": truth.failed,
        "pick": {"forecast": plan.index, "true": truth.index},
    }


def rank_correlation(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Spearman's rank correlation along the last dim (ties share their mean rank); NaN where
    either side is constant.

    Example:
        >>> rank_correlation(torch.tensor([1.0, 2.0, 3.0]), torch.tensor([10.0, 30.0, 20.0]))
        tensor(0.5000)
        >>> rank_correlation(torch.tensor([[1.0, 1.0, 2.0]]), torch.tensor([[3.0, 2.0, 1.0]]))
        tensor([-0.8660])
    """

    def ranks(v: torch.Tensor) -> torch.Tensor:
        below = (v[..., None, :] < v[..., :, None]).sum(-1)
        tied = (v[..., None, :] == v[..., :, None]).sum(-1)
        r = below + (tied + 1) / 2
        return r - r.mean(-1, keepdim=True)

    ra, rb = ranks(a), ranks(b)
    scale = ra.square().sum(-1).sqrt() * rb.square().sum(-1).sqrt()
    return (ra * rb).sum(-1) / scale


def velocity_r2(values: torch.Tensor, velocity: torch.Tensor) -> torch.Tensor:
    """R^2 of a linear fit of ``values`` (N, K) on the candidates' velocities (K, 3): how much
    of the spread over the candidates their velocity explains (NaN where ``values`` is flat).

    Example:
        >>> v = torch.tensor([[0.1, 0.0, 0.0], [0.0, 0.1, 0.0], [0.0, 0.0, 0.1], [0.1, 0.1, 0.0],
        ...                   [0.0, 0.1, 0.1]])
        >>> velocity_r2(torch.stack([10 * v[:, 0] + 2, torch.ones(5)]), v)  # vx; flat
        tensor([1., nan])
    """
    design = torch.cat([torch.ones(len(velocity), 1), velocity], -1).double()
    y = values.double().T  # (K, N)
    fit = design @ torch.linalg.lstsq(design, y).solution
    residual = (y - fit).square().sum(0)
    total = (y - y.mean(0)).square().sum(0)
    return torch.where(total > 0, 1 - residual / total, torch.nan).float()


def _median(values: torch.Tensor) -> float | None:
    values = values[torch.isfinite(values)]
    return round(float(values.median()), 4) if len(values) else None


def _mean(values: torch.Tensor) -> float | None:
    values = values[torch.isfinite(values)]
    return round(float(values.mean()), 4) if len(values) else None


def summarize(spread: dict[str, Any], names: Sequence[str], velocity: torch.Tensor) -> dict:
    """The statistics of one region at one horizon, over its states: medians of the spreads
    (max - min and std over the candidates), mean rank correlations, velocity R^2, and how often
    the forecast and the true pick agree."""

    def spreads(values: torch.Tensor) -> dict[str, float | None]:
        return {
            "max_min": _median(values.amax(-1) - values.amin(-1)),
            "std": _median(values.std(-1)),
        }

    terms, true = spread["force_term"], spread["force_term"]["true"]
    picks = {k: [names[i] for i in v.tolist()] for k, v in spread["pick"].items()}
    cost_true = spread["cost"]["true"]
    chosen = spread["pick"]["forecast"][:, None]
    fails = spread["failed"].gather(-1, chosen)[:, 0]
    regret = (
        cost_true.gather(-1, chosen)[:, 0]
        - cost_true.gather(-1, spread["pick"]["true"][:, None])[:, 0]
    )
    limit, peak = spread["stop_limit_N"], spread["peak_gripper_force"]
    unavoided = (spread["cost"]["forecast"] - spread["stop_avoidance"]).argmin(-1)
    grip = spread["gripper_force"]
    return {
        "states": len(true),
        "force_term_spread": {k: spreads(v) for k, v in terms.items()},
        "gripper_force_spread": {k: spreads(v) for k, v in spread["gripper_force"].items()},
        "force_map_sum_spread": {k: spreads(v) for k, v in spread["force_map_sum"].items()},
        "progress_and_yaw_spread": spreads(spread["progress_and_yaw"]),
        "rank_correlation": {
            "force_term": _mean(rank_correlation(terms["forecast"], true)),
            "f_on_true_force_term": _mean(rank_correlation(terms["f_on_true"], true)),
            "cost": _mean(rank_correlation(spread["cost"]["forecast"], cost_true)),
        },
        "velocity_r2": {k: _median(velocity_r2(v, velocity)) for k, v in terms.items()},
        "same_pick": sum(a == b for a, b in zip(*picks.values(), strict=True)) / len(true),
        "forecast_pick_fails": int(fails.sum()),
        "forecast_pick_true_regret": _median(torch.where(fails, torch.nan, regret)),
        "picks": {k: _direction_counts(v) for k, v in picks.items()},
        "gripper_force_bias_N": _median(grip["forecast"] - grip["true"]),
        "stop_avoidance": {
            "limit_N": limit,
            "forecast_over": round(float((spread["stop_avoidance"] > 0).float().mean()), 4),
            "true_over": None
            if limit is None
            else round(float((peak["true"] > limit).float().mean()), 4),
            "true_failed": round(float(spread["failed"].float().mean()), 4),
            "picks_it_changed": round(
                float((unavoided != spread["pick"]["forecast"]).float().mean()), 4
            ),
        },
    }


def _direction_counts(names: Sequence[str]) -> dict[str, int]:
    """How often each direction (the candidate's name before its yaw step) was picked."""
    counts: dict[str, int] = {}
    for name in names:
        direction = name.split("/")[0]
        counts[direction] = counts.get(direction, 0) + 1
    return dict(sorted(counts.items(), key=lambda item: -item[1]))


def _state_rows(
    region: str, scenario: str, captured: Captured, spreads: Mapping[int, dict], names
) -> list[dict]:
    """One JSON row per state: where it was taken and every candidate's numbers per horizon."""
    rows = []
    x = captured.views[keys.MEASUREMENT]
    for i in range(len(captured.participants)):
        per_h = {}
        for h, s in spreads.items():
            rounded = lambda t, i=i: [round(float(v), 4) for v in t[i]]  # noqa: E731
            per_h[str(h)] = {
                "force_term": {k: rounded(v) for k, v in s["force_term"].items()},
                "gripper_force": {k: rounded(v) for k, v in s["gripper_force"].items()},
                "cost": {k: rounded(v) for k, v in s["cost"].items()},
                "failed": s["failed"][i].int().tolist(),
                "pick": {k: names[int(v[i])] for k, v in s["pick"].items()},
            }
        rows.append(
            {
                "region": region,
                "scenario": scenario,
                "arm": captured.arm[i],
                "criterion": captured.criterion[i],
                "step": captured.step[i],
                "gripper_position": [round(float(v), 4) for v in x[i, keys.POS]],
                "gripper_yaw_rad": round(float(x[i, keys.YAW]), 4),
                "gripper_force_N": round(float(x[i, keys.FORCE].norm()), 4),
                "horizons": per_h,
            }
        )
    return rows


def check_horizon_spread_recipe(recipe: dict[str, Any]) -> dict[str, Any]:
    """The recipe with its checks done: unknown keys, bad horizons or regions."""
    check_keys(recipe, HORIZON_SPREAD_KEYS, "horizon-spread")
    horizons = recipe["horizons"]
    if not horizons or any(
        isinstance(h, bool) or not isinstance(h, int) or h < 1 for h in horizons
    ):
        raise UserError(f"horizon-spread.horizons must be ints >= 1, got {horizons!r}")
    regions = recipe["regions"]
    if not isinstance(regions, Mapping) or not regions:
        raise UserError("horizon-spread.regions must map names to {scenario, joint, offsets}")
    for name, region in regions.items():
        if not isinstance(region, Mapping) or set(region) != REGION_KEYS:
            raise UserError(f"horizon-spread.regions.{name} needs exactly {sorted(REGION_KEYS)}")
        if region["joint"] not in JOINTS or not region["offsets"]:
            raise UserError(
                f"horizon-spread.regions.{name}: joint one of {JOINTS} and at least one offset"
            )
        h = region["driver_horizon_steps"]
        if isinstance(h, bool) or not isinstance(h, int) or h < 1:
            raise UserError(f"horizon-spread.regions.{name}.driver_horizon_steps: an int >= 1")
    return recipe


def horizon_spread_from_recipe(recipe: dict[str, Any]) -> dict[str, Any]:
    """``hmpc horizon-spread``: the states of every region, every candidate's forecast and true
    outcome at every horizon; writes the JSON, the plot and the markdown to ``out_dir``."""
    recipe = check_horizon_spread_recipe(recipe)
    torch.set_num_threads(1)
    torch.manual_seed(int(recipe["seed"]))
    arms = tuning_participants(recipe["participants"], recipe["list"], "horizon-spread")
    mpc = mpc_recipe(recipe["mpc"])
    make = ControllerFactory(mpc, load_model(recipe["checkpoints"]))
    if recipe["count"] is not None:
        arms = arms[: int(recipe["count"])]
    candidates = CandidateSet.from_config(mpc["candidates"])
    names, velocity = list(candidates.names), candidates.actions[:, :3]
    report: dict[str, Any] = {
        "participants": f"{recipe['participants']}:{recipe['list']} (first {len(arms)})",
        "horizons": list(recipe["horizons"]),
        "candidates": names,
        "regions": {},
        "states": [],
    }
    for region, spec in recipe["regions"].items():
        config = env_config({"scenario": spec["scenario"], **recipe["env"]}, "horizon-spread.env")
        driver = ControllerSpec("mpc", spec["driver_horizon_steps"])
        captured = capture_states(
            config,
            arms,
            make(driver),
            spec["joint"],
            spec["offsets"],
            spec["forces"] or (),
            int(recipe["max_steps"]),
            int(recipe["seed"]),
        )
        spreads = {h: spread_at(captured, make, config, h) for h in recipe["horizons"]}
        report["regions"][region] = {
            "scenario": spec["scenario"],
            "driver": driver.name,
            "joint": spec["joint"],
            "offsets_m": list(spec["offsets"]),
            "forces_N": list(spec["forces"] or ()),
            "horizons": {str(h): summarize(s, names, velocity) for h, s in spreads.items()},
        }
        report["states"] += _state_rows(region, spec["scenario"], captured, spreads, names)
    out = Path(recipe["out_dir"])
    out.mkdir(parents=True, exist_ok=True)
    (out / "horizon_spread.json").write_text(json.dumps(report, indent=1))
    plot_spread(report, out / "horizon_spread.png")
    report["markdown"] = format_spread(report)
    (out / "horizon_spread.md").write_text(report["markdown"] + "\n")
    return report


_LABELS = {
    "forecast": "F o G (the MPC's forecast)",
    "forecast_frozen": "F o G, velocity held at x_t's",
    "f_on_true": "F on the true measurements",
    "f_on_true_frozen": "F on the true measurements, velocity held",
    "true": "simulator (the oracle's clones)",
}


def plot_spread(report: dict[str, Any], path: Path) -> None:
    """Per region: the force term's spread over the candidates against H (median over the
    states), and the forecast against the true force term of every candidate at each H."""
    regions, horizons = list(report["regions"]), report["horizons"]
    cols = 1 + len(horizons)
    size = (4.2 * cols, 3.8 * len(regions))
    fig, axes = plt.subplots(len(regions), cols, figsize=size, squeeze=False)
    for row, region in zip(axes, regions, strict=True):
        summary = report["regions"][region]["horizons"]
        for term in FORCE_TERMS:
            values = [summary[str(h)]["force_term_spread"][term]["max_min"] for h in horizons]
            row[0].plot(horizons, values, "o-", label=_LABELS[term])
        rest = [summary[str(h)]["progress_and_yaw_spread"]["max_min"] for h in horizons]
        row[0].plot(horizons, rest, "k--", label="progress + yaw terms of J")
        row[0].set(xscale="log", yscale="log", xlabel="H [env steps]", title=region)
        row[0].set_ylabel("force term w1 (sum|f|)^2: max - min over 28")
        states = [s for s in report["states"] if s["region"] == region]
        for ax, h in zip(row[1:], horizons, strict=True):
            forecast = [v for s in states for v in s["horizons"][str(h)]["force_term"]["forecast"]]
            true = [v for s in states for v in s["horizons"][str(h)]["force_term"]["true"]]
            ax.scatter(true, forecast, s=6, alpha=0.6)
            top = max(forecast + true + [1e-3])
            ax.plot([0, top], [0, top], "k:", lw=1)
            ax.set(xlabel="true force term", ylabel="forecast force term", title=f"H = {h}")
    axes[0, 0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def format_spread(report: dict[str, Any]) -> str:
    """The markdown summary: per region and H, the spreads, rank correlations and picks."""
    head = [
        "H",
        *(f"spread {term}" for term in FORCE_TERMS),
        "spread progress + yaw",
        "spread \\|F\\| forecast / true",
        "rho force term",
        "rho J",
        "velocity R2 forecast / true",
        "same pick",
        "MPC picks",
        "oracle picks",
    ]
    lines = [
        f"States of {report['participants']}, driven by the shipped pair. Spreads: median over "
        "the states of max - min over the 28 candidates (force term w1 (sum |f|)^2; |F| in N); "
        "rho: mean Spearman correlation, forecast against true.",
    ]
    for region, r in report["regions"].items():
        forces = f", \\|F\\| reaching {r['forces_N']} N" if r["forces_N"] else ""
        lines += [
            "",
            f"**{region}** ({r['scenario']}, driven by the {r['driver']}; gripper X at the "
            f"{r['joint']}'s X + {r['offsets_m']} m{forces})",
            "",
            "| " + " | ".join(head) + " |",
            "|" + "---|" * len(head),
        ]
        for h, s in r["horizons"].items():
            grip = s["gripper_force_spread"]
            cells = [
                h,
                *(_fmt(s["force_term_spread"][term]["max_min"]) for term in FORCE_TERMS),
                _fmt(s["progress_and_yaw_spread"]["max_min"]),
                f"{_fmt(grip['forecast']['max_min'])} / {_fmt(grip['true']['max_min'])}",
                _fmt(s["rank_correlation"]["force_term"]),
                _fmt(s["rank_correlation"]["cost"]),
                f"{_fmt(s['velocity_r2']['forecast'])} / {_fmt(s['velocity_r2']['true'])}",
                f"{s['same_pick']:.0%} of {s['states']}",
                _picks(s["picks"]["forecast"]),
                _picks(s["picks"]["true"]),
            ]
            lines.append("| " + " | ".join(cells) + " |")
        lines += ["", "| " + " | ".join(_STOP_HEAD) + " |", "|" + "---|" * len(_STOP_HEAD)]
        for h, s in r["horizons"].items():
            stop = s["stop_avoidance"]
            cells = [
                h,
                _fmt(s["gripper_force_bias_N"]),
                f"{_fmt(stop['forecast_over'])} / {_fmt(stop['true_over'])}",
                _fmt(stop["true_failed"]),
                _fmt(stop["picks_it_changed"]),
                _fmt(s["forecast_pick_true_regret"]),
                str(s["forecast_pick_fails"]),
            ]
            lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


_STOP_HEAD = (
    "H",
    "\\|F\\| at t + H, forecast - true (median)",
    "candidates over the stop avoidance's limit: forecast / true",
    "candidates whose true rollout ends the trial",
    "MPC picks stop avoidance changed",
    "true J regret of the MPC's pick (median)",
    "MPC picks that end the trial",
)


def _fmt(value: float | None) -> str:
    return "-" if value is None else f"{value:.3g}"


def _picks(counts: Mapping[str, int]) -> str:
    return ", ".join(f"{name} {n}" for name, n in counts.items())


__all__ = [
    "Captured",
    "capture_states",
    "format_spread",
    "horizon_spread_from_recipe",
    "plot_spread",
    "rank_correlation",
    "spread_at",
    "summarize",
    "velocity_r2",
]
