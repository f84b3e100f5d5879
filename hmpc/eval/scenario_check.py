"""Do the scenarios behave as in the paper? Straight +X pulls over fixed participants.

The paper's straight line (0.1 m/s along the forearm) is caught in both evaluation scenarios:

- ``catch``: the bottom seam catches on the fist, and the 10 N stop fires before the gripper
  passes the fist's X + 5 cm;
- ``full_arm``: the opening passes the fist and the forearm and is caught at the elbow: the 10 N
  stop fires within 15 cm of the elbow's X, with the forearm and upper arm carrying most of the
  load.

One batched env runs every participant at once. Also reported per participant: the gripper
travel from the garment's first touch of the arm to |F| = 1 N (the slack a catch takes up before
it loads; a 0.2 s horizon sees 2 cm ahead) and while |F| rises from 1 N to 10 N, and the edge
strain (p99 and max over the edges, the largest of each over every step up to the stop).

With ``--oracle``, the oracle (candidates scored on the true simulator, :mod:`hmpc.mpc.oracle`,
by default with the paper's J exactly: ``recipes/mpc_paper.yaml``) runs each scenario for every
participant at each horizon: a catch that the straight line cannot avoid should be avoidable
with 0.2 s of foresight (paper: 97.5 %) and hardly with 0.01 s (6.25 %). Each oracle row says
which way the gripper went from its start (lowest and highest dz, widest |dy|, widest |yaw|).

    hmpc check-scenarios [recipes/participants.yaml] [--list evaluation] [--out FILE]
                         [--scenarios catch full_arm] [--count N] [--jitter-repeats N]
                         [--oracle] [--horizons 1 20] [--oracle-steps 1500] [--mpc RECIPE]
                         [--recipe recipes/check_scenarios.yaml]
                         [--set garment.grasp_pad_stiffness=100 ...]

``--set`` overrides the simulator (`hmpc.envs.DressingConfig` keys, as a recipe's ``env:``
section; ``participant.*`` keys apply to every listed arm), so that one command checks a
candidate garment, grasp or fist; ``--jitter-repeats N`` adds N straight pulls per participant
with Table I's fist jitter (+-1 cm per axis).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch

from hmpc import keys
from hmpc.config import UserError, check_keys, write_json
from hmpc.envs import DressingConfig, DressingEnv
from hmpc.envs.dressing.anthropometry import Anthropometry
from hmpc.keys import GRIPPER_COLLISION, OUT_OF_REACH, REACHED_ELBOW_X
from hmpc.mpc.controllers import ControllerFactory, ControllerSpec
from hmpc.runtime.participants import load_participants
from hmpc.runtime.rollout import run_row_groups

SPEED = 0.1  # m/s, the paper's straight line
CATCH_MARGIN = 0.05  # m past the fist's X by which the catch must have stopped the gripper
ELBOW_WINDOW = 0.15  # m around the elbow's X where the full-arm stop must fire
JITTER = 0.01  # m, Table I's fist jitter per axis
TOUCH = 0.1  # N on the arm's taxels: the garment touches the arm


def scenario_config(
    scenario: str, env: Mapping[str, Any] | None = None, **fields
) -> DressingConfig:
    """``DressingConfig`` of ``scenario`` with a recipe's ``env:`` overrides and ``fields``; an
    unknown key is a :class:`UserError` naming it."""
    try:
        return DressingConfig.from_dict({**(env or {}), "scenario": scenario, **fields})
    except (TypeError, ValueError) as err:
        raise UserError(f"check-scenarios: {err}") from None


def straight_pulls(
    scenario: str,
    participants: list[Anthropometry],
    max_steps: int = 900,
    env: Mapping[str, Any] | None = None,
    jitter: float = 0.0,
    seed: int = 0,
) -> list[dict[str, Any]]:
    """Pulls along +X from ``scenario``'s start for every participant (of the simulator ``env``
    overrides, the fist moved by +-``jitter`` per axis at the reset); one row each."""
    cfg = scenario_config(scenario, env, velocity_noise=0.0, pose_jitter=jitter)
    sim = DressingEnv(cfg, batch_size=len(participants), seed=seed)
    sim.set_participants(participants)
    td = sim.reset()
    B = len(participants)
    action = torch.zeros(B, keys.ACTION_DIM)
    action[:, 0] = SPEED
    start_x = td[keys.MEASUREMENT][:, 0].clone()
    start_z = td[keys.MEASUREMENT][:, 2].clone()
    done = torch.zeros(B, dtype=torch.bool)
    travel_1n = torch.full((B,), float("nan"))
    travel_touch = torch.full((B,), float("nan"))  # the garment first presses on the arm
    final: dict[str, torch.Tensor] = {}
    strain = torch.zeros(B, 2)
    for _ in range(max_steps):
        td[keys.ACTION] = action
        nxt = sim.step(td)["next"]
        meas = nxt[keys.MEASUREMENT]
        force = torch.linalg.vector_norm(meas[:, keys.FORCE], dim=-1)
        travel = meas[:, 0] - start_x
        live = ~done
        travel_1n = torch.where(live & travel_1n.isnan() & (force > 1.0), travel, travel_1n)
        touch = nxt[keys.PART_FORCE].sum(-1) > TOUCH
        travel_touch = torch.where(live & travel_touch.isnan() & touch, travel, travel_touch)
        now_strain = sim.edge_strain_p99_max()
        strain = torch.where(live[:, None], torch.maximum(strain, now_strain), strain)
        now = {
            "x": meas[:, 0],
            "force": force,
            "travel": travel,
            "fist": nxt[keys.PART_FORCE][:, 0],
            "arm": nxt[keys.PART_FORCE][:, 1:].sum(-1),
            "stop": nxt[keys.SAFETY_STOP][:, 0],
            "sim_error": nxt[keys.SIM_ERROR][:, 0],
        }
        # Each env keeps its readings from the step it finished on.
        final = {k: torch.where(live, value, final.get(k, value)) for k, value in now.items()}
        done = done | nxt["done"][:, 0]
        if done.all():
            break
        td = nxt
    rows = []
    for b, arm in enumerate(sim.participants):  # as the trials had them (jittered fists)
        fist_x, elbow_x = float(arm.fist_center[0]), float(arm.joints()["elbow"][0])
        x, stop = float(final["x"][b]), bool(final["stop"][b])
        hooked = stop and final["fist"][b] > final["arm"][b]
        if scenario == "catch":
            ok = hooked and x < fist_x + CATCH_MARGIN
        else:
            ok = stop and abs(x - elbow_x) < ELBOW_WINDOW and final["arm"][b] > final["fist"][b]
        rows.append(
            {
                "participant": b,
                "stopped_at_10N": stop,
                "sim_error": bool(final["sim_error"][b]),
                "gripper_x_at_stop": round(x, 4),
                "gripper_z_at_start": round(float(start_z[b]), 4),
                "fist_jitter_cm": [
                    round(100 * (a - listed), 2)
                    for a, listed in zip(arm.fist_center, participants[b].fist_center, strict=True)
                ],
                "past_fist_x": round(x - fist_x, 4),
                "from_elbow_x": round(x - elbow_x, 4),
                "rise_1_to_10N_cm": round(100 * float(final["travel"][b] - travel_1n[b]), 2),
                "touch_to_1N_cm": round(100 * float(travel_1n[b] - travel_touch[b]), 2),
                "strain_p99_up_to_stop": round(float(strain[b, 0]), 4),
                "strain_max_up_to_stop": round(float(strain[b, 1]), 4),
                "fist_force": round(float(final["fist"][b]), 3),
                "arm_force": round(float(final["arm"][b]), 3),
                "hooked_on_the_fist": bool(hooked),
                "as_in_the_paper": bool(ok),
            }
        )
    return rows


def oracle_trials(
    scenario: str,
    participants: list[Anthropometry],
    horizons: list[int],
    mpc: str | Path = "recipes/mpc.yaml",
    max_steps: int = 1500,
    progress: bool = True,
    env: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """The oracle at each horizon (env steps) on every participant, all in one batched env
    (of the simulator ``env`` overrides); per horizon the success share and each participant's
    outcome and peak |F|."""
    n = len(participants)
    endings = (keys.SIM_ERROR, GRIPPER_COLLISION, OUT_OF_REACH)  # what else ends a trial
    flags = (keys.SUCCESS, keys.SAFETY_STOP, keys.ARM_IN_SLEEVE, REACHED_ELBOW_X, *endings)
    _, rollout, final = run_row_groups(
        scenario_config(scenario, env),
        participants,
        [ControllerSpec("oracle", h) for h in horizons],
        ControllerFactory(mpc),
        max_steps,
        flags,
        seed=0,
        progress=f"oracle {scenario}" if progress else None,
    )
    peak = final["peak_force"]
    # Which way the oracle went round a catch: down (the paper's robot), sideways, up, or by
    # turning the opening.
    position = rollout["next", keys.MEASUREMENT][..., keys.POS].double()
    moved = position - rollout[keys.MEASUREMENT][..., :1, keys.POS].double()
    moved = torch.where(final["live"][..., None], moved, torch.nan)
    lowest = moved[..., 2].nan_to_num(torch.inf).amin(-1)
    highest = moved[..., 2].nan_to_num(-torch.inf).amax(-1)
    sideways = moved[..., 1].abs().nan_to_num(0.0).amax(-1)
    yaw = rollout["next", keys.MEASUREMENT][..., keys.YAW][..., 0].double()
    turned = torch.where(final["live"], yaw.abs(), 0.0).amax(-1)
    out: dict[str, Any] = {}
    for i, h in enumerate(horizons):
        rows = slice(i * n, (i + 1) * n)
        success = final[keys.SUCCESS][rows].reshape(-1)
        out[f"{h * keys.CONTROL_DT:.2f} s"] = {
            "success": float(success.float().mean()),
            "safety_stops": int(final[keys.SAFETY_STOP][rows].sum()),
            "per_participant": [
                {
                    "participant": b,
                    "success": bool(final[keys.SUCCESS][i * n + b]),
                    "peak_force_N": round(float(peak[i * n + b]), 2),
                    "stopped_at_10N": bool(final[keys.SAFETY_STOP][i * n + b]),
                    "reached_elbow_x": bool(final[REACHED_ELBOW_X][i * n + b]),
                    "arm_in_sleeve": bool(final[keys.ARM_IN_SLEEVE][i * n + b]),
                    **{e: bool(final[e][i * n + b]) for e in endings},
                    "seconds": round(float(final["steps"][i * n + b]) * keys.CONTROL_DT, 2),
                    "lowest_dz_cm": round(100 * float(lowest[i * n + b]), 1),
                    "highest_dz_cm": round(100 * float(highest[i * n + b]), 1),
                    "widest_dy_cm": round(100 * float(sideways[i * n + b]), 1),
                    "widest_yaw_rad": round(float(turned[i * n + b]), 2),
                }
                for b in range(n)
            ],
        }
    return out


def check_scenarios(
    path: str | Path,
    which: str = "evaluation",
    oracle_horizons: list[int] | None = None,
    scenarios: tuple[str, ...] = ("catch", "full_arm"),
    count: int | None = None,
    oracle_steps: int = 1500,
    env: Mapping[str, Any] | None = None,
    jitter_repeats: int = 0,
    mpc: str | Path = "recipes/mpc_paper.yaml",
) -> dict[str, Any]:
    """The scenarios over one participant list (its first ``count``), on the simulator with
    the ``env`` overrides: the straight pulls' rows and the share that behaves (with
    ``jitter_repeats``, that many more pulls per participant with the fist jittered); with
    ``oracle_horizons``, the oracle's trials (at most ``oracle_steps`` steps) at each of them,
    planning with the MPC recipe ``mpc`` (by default the paper's J)."""
    # A `participant` override (e.g. the fist's fingers) applies to every listed arm.
    arm_overrides = (env or {}).get("participant", {})
    try:
        participants = [
            dataclasses.replace(arm, **arm_overrides)
            for arm in load_participants(path, which)[:count]
        ]
    except (TypeError, ValueError) as err:
        raise UserError(f"check-scenarios: participant: {err}") from None
    report: dict[str, Any] = {
        "participants": f"{path}:{which}",
        "speed": SPEED,
        "env": env or {},
        "oracle_mpc": str(mpc) if oracle_horizons else None,
    }
    for scenario in scenarios:
        rows = straight_pulls(scenario, participants, env=env)
        report[scenario] = {**_shares(rows), "rows": rows}
        if jitter_repeats:
            jittered = straight_pulls(
                scenario, participants * jitter_repeats, env=env, jitter=JITTER, seed=1
            )
            report[scenario]["jittered"] = {**_shares(jittered), "rows": jittered}
        if oracle_horizons:
            report[scenario]["oracle"] = oracle_trials(
                scenario, participants, oracle_horizons, mpc, oracle_steps, env=env
            )
    report["criteria"] = {
        "catch": f"10 N stop before the gripper passes the fist's X + {CATCH_MARGIN} m, "
        "fist carrying more than forearm + upper arm",
        "full_arm": f"10 N stop within {ELBOW_WINDOW} m of the elbow's X, forearm + upper arm "
        "carrying more than the fist",
    }
    return report


CHECK_SCENARIOS_KEYS = {
    "participants", "list", "out", "scenarios", "count", "oracle", "horizons", "oracle_steps",
    "jitter_repeats", "mpc",
}  # fmt: skip


def check_scenarios_from_recipe(
    recipe: Mapping[str, Any], env: Mapping[str, Any] | None = None
) -> dict[str, Any]:
    """``hmpc check-scenarios``: :func:`check_scenarios` of a ``recipes/check_scenarios.yaml``
    recipe on the simulator with the ``env`` overrides, written to its ``out``; returns the
    report. An unknown key or a bad value is a :class:`UserError` naming it."""
    check_keys(recipe, CHECK_SCENARIOS_KEYS, "check-scenarios")
    count, scenarios = recipe["count"], recipe["scenarios"]
    if not set(scenarios) <= {"catch", "full_arm"} or (count is not None and count < 1):
        raise UserError("check-scenarios: scenarios of catch, full_arm; count >= 1 or null")
    if recipe["jitter_repeats"] < 0:
        raise UserError("check-scenarios: jitter_repeats must be >= 0")
    report = check_scenarios(
        recipe["participants"],
        recipe["list"],
        recipe["horizons"] if recipe["oracle"] else None,
        tuple(scenarios),
        count,
        recipe["oracle_steps"],
        env,
        recipe["jitter_repeats"],
        recipe["mpc"],
    )
    write_json(recipe["out"], report)
    return report


def _shares(rows: list[dict[str, Any]]) -> dict[str, float]:
    n = len(rows)
    return {
        "as_in_the_paper": sum(r["as_in_the_paper"] for r in rows) / n,
        "hooked_on_the_fist": sum(r["hooked_on_the_fist"] for r in rows) / n,
    }


__all__ = [
    "check_scenarios",
    "check_scenarios_from_recipe",
    "oracle_trials",
    "scenario_config",
    "straight_pulls",
]
