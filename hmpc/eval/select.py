"""Model selection by closed-loop success on the validation participants (``hmpc select``).

Held-out RMSE ranks models by how well they predict; the controller needs them to dress. Each
candidate (estimator, predictor) pair drives the learned MPC (``recipes/mpc.yaml``, horizon
``horizon_steps``) on every participant of the ``validation`` list of
``recipes/participants.yaml``, in both scenarios, all pairs in one batched env per scenario
(:class:`~hmpc.runtime.rollout.RowGroups`). Pairs are ranked by their success rate over all those
trials, then by the mean peak gripper force (lower first). The ``evaluation`` list is refused:
it is read once, for the model chosen. Writes ``selection.json`` and ``selection.md`` to
``out_dir``.

    hmpc select [recipes/select.yaml] [--set max_steps=600]
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import torch

from hmpc import keys
from hmpc.config import UserError, check_keys
from hmpc.keys import GRIPPER_COLLISION, OUT_OF_REACH
from hmpc.mpc.controllers import ControllerFactory, ControllerSpec
from hmpc.mpc.policy import HapticMPCPolicy, load_model, mpc_recipe
from hmpc.runtime.participants import tuning_participants
from hmpc.runtime.rollout import env_config, run_row_groups

SELECT_KEYS = {
    "mpc",
    "models",
    "participants",
    "list",
    "scenarios",
    "horizon_steps",
    "max_steps",
    "seed",
    "out_dir",
    "env",
    "progress",
}


def closed_loop_rows(
    scenario: str, policies: dict[str, HapticMPCPolicy], arms: list, recipe: dict[str, Any]
) -> dict[str, dict[str, Any]]:
    """One trial per (pair, participant) on ``scenario``; per pair: each trial's success, peak
    gripper force and length (steps), and how many ended at a 10 N stop, collision, the
    workspace's edge or a divergence."""
    config = env_config({"scenario": scenario, **recipe.get("env", {})}, "select.env")
    rows = len(arms)
    label = f"select {scenario}" if recipe.get("progress", True) else None
    flags = (keys.SUCCESS, keys.SAFETY_STOP, keys.SIM_ERROR, GRIPPER_COLLISION, OUT_OF_REACH)
    _, _, final = run_row_groups(
        config,
        arms,
        list(policies.values()),
        lambda policy, env, envs: policy,
        int(recipe["max_steps"]),
        flags,
        seed=int(recipe["seed"]),
        progress=label,
    )
    peak = final["peak_force"]
    out = {}
    for i, name in enumerate(policies):
        sl = slice(i * rows, (i + 1) * rows)
        out[name] = {
            "success": final[keys.SUCCESS][sl].int().tolist(),
            "safety_stops": int(final[keys.SAFETY_STOP][sl].sum()),
            "gripper_collisions": int(final[GRIPPER_COLLISION][sl].sum()),
            "out_of_reach": int(final[OUT_OF_REACH][sl].sum()),
            "sim_errors": int(final[keys.SIM_ERROR][sl].sum()),
            "steps": final["steps"][sl].tolist(),
            "peak_force_N": [round(float(f), 3) for f in peak[sl]],
        }
    return out


def select_models(recipe: dict[str, Any]) -> dict[str, Any]:
    """Runs the selection of ``recipe`` (``recipes/select.yaml``); returns and writes the report
    (``ranking``: pairs best first, ``scenarios``: per-trial rows, ``markdown``)."""
    check_keys(recipe, SELECT_KEYS, "select config")
    arms = tuning_participants(recipe["participants"], recipe["list"], "select")
    models = recipe["models"]
    if not isinstance(models, dict) or len(models) < 1:
        raise UserError("select.models must map names to {estimator, predictor} checkpoints")
    torch.set_num_threads(1)
    spec = ControllerSpec("mpc", recipe["horizon_steps"])
    mpc = mpc_recipe(recipe["mpc"])
    policies = {
        name: ControllerFactory(mpc, load_model(paths))(spec) for name, paths in models.items()
    }
    scenarios = {s: closed_loop_rows(s, policies, arms, recipe) for s in recipe["scenarios"]}
    ranking = []
    for name in policies:
        success = [ok for s in scenarios.values() for ok in s[name]["success"]]
        peaks = [f for s in scenarios.values() for f in s[name]["peak_force_N"]]
        ranking.append(
            {
                "model": name,
                **models[name],
                "success_rate": sum(success) / len(success),
                "mean_peak_force_N": sum(peaks) / len(peaks),
                **{
                    f"{s}_success_rate": sum(rows[name]["success"]) / len(arms)
                    for s, rows in scenarios.items()
                },
            }
        )
    ranking.sort(key=lambda r: (-r["success_rate"], r["mean_peak_force_N"]))
    report = {
        "participants": f"{recipe['participants']}:{recipe['list']}",
        "horizon_s": next(iter(policies.values())).env.horizon_steps * keys.CONTROL_DT,
        "max_steps": int(recipe["max_steps"]),
        "ranking": ranking,
        "scenarios": scenarios,
    }
    report["markdown"] = format_ranking(report)
    out = Path(recipe["out_dir"])
    out.mkdir(parents=True, exist_ok=True)
    (out / "selection.json").write_text(json.dumps(report, indent=1))
    (out / "selection.md").write_text(report["markdown"] + "\n")
    return report


def format_ranking(report: dict[str, Any]) -> str:
    scenarios = list(report["scenarios"])
    head = ["rank", "model", "success", *(f"{s} success" for s in scenarios), "mean peak |F| N"]
    lines = [
        f"Closed-loop selection on {report['participants']}, horizon {report['horizon_s']:.2f} "
        f"s, at most {report['max_steps']} steps per trial.",
        "",
        "| " + " | ".join(head) + " |",
        "|" + "---|" * len(head),
    ]
    for i, r in enumerate(report["ranking"], 1):
        cells = [
            str(i),
            r["model"],
            f"{r['success_rate']:.0%}",
            *(f"{r[f'{s}_success_rate']:.0%}" for s in scenarios),
            f"{r['mean_peak_force_N']:.2f}",
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


__all__ = ["closed_loop_rows", "format_ranking", "select_models"]
