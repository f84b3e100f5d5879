"""The main job (``make demo``): the learned controller on the default arm, both scenarios.

For each scenario (``full_arm``, ``catch``) it runs a few trials per prediction horizon
(0.01 / 0.05 / 0.2 s) with the shipped checkpoint, plus the oracle (the same cost and candidates
scored on the true simulator: the learned model's upper bound) and the straight-line baseline,
all in one batched env per scenario; prints a success / peak-force table and writes path, force and
force-map plots and ``results.json`` to ``out_dir``.
"""

from __future__ import annotations

import copy
import json
import time
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import torch  # noqa: E402

from hmpc import keys  # noqa: E402
from hmpc.config import UserError  # noqa: E402
from hmpc.envs import DressingEnv  # noqa: E402
from hmpc.envs.dressing.env import GRIPPER_COLLISION  # noqa: E402
from hmpc.eval.rollout import (  # noqa: E402
    RowGroups,
    env_config,
    episode_summary,
    make_env,
    run_episodes,
)
from hmpc.mpc.oracle import OraclePolicy  # noqa: E402
from hmpc.mpc.policy import HapticMPCPolicy, load_model, mpc_recipe  # noqa: E402
from hmpc.mpc.scripted import StraightLinePolicy  # noqa: E402

DEMO_KEYS = {
    "mpc",
    "checkpoints",
    "scenarios",
    "horizons",
    "oracle",
    "trials",
    "max_steps",
    "out_dir",
    "seed",
    "env",
    "progress",
}


def _policies(
    recipe: dict[str, Any], model, trials: int, env: DressingEnv
) -> list[tuple[str, Any]]:
    """Rows of the table, each driving ``trials`` consecutive envs of ``env``."""
    mpc = mpc_recipe(recipe["mpc"])
    out = []
    for h in recipe["horizons"]:
        r = copy.deepcopy(mpc)
        r["horizon_steps"] = int(h)
        out.append((f"MPC {h * keys.CONTROL_DT:.2f} s", HapticMPCPolicy.from_recipe(r, model)))
    if recipe["oracle"]:
        rows = slice(len(out) * trials, (len(out) + 1) * trials)
        name = f"oracle {mpc['horizon_steps'] * keys.CONTROL_DT:.2f} s"
        oracle = OraclePolicy.from_recipe(mpc, env, rows)
        out.append((name, oracle))
    out.append(("straight line", StraightLinePolicy.from_recipe(mpc)))
    return out


def run_scenario(scenario: str, recipe: dict[str, Any], model) -> dict[str, Any]:
    trials = int(recipe["trials"])
    n_rows = len(recipe["horizons"]) + 1 + bool(recipe["oracle"])
    config = env_config({"scenario": scenario, **recipe.get("env", {})}, "demo.env")
    label = scenario if recipe.get("progress", True) else None
    env = make_env(config, batch_size=trials * n_rows, seed=int(recipe["seed"]))
    policies = _policies(recipe, model, trials, env.base_env)
    policy = RowGroups([p for _, p in policies], rows=trials)
    env.append_transform(policy.make_tensordict_primer())
    rollout = run_episodes(env, policy, int(recipe["max_steps"]), progress=label)
    flags = (keys.SUCCESS, keys.SAFETY_STOP, keys.SIM_ERROR, GRIPPER_COLLISION)
    final = episode_summary(rollout, flags)
    live = final["live"].T  # (T, B)
    nxt = rollout["next"]
    pos_t = torch.where(
        live[..., None], nxt[keys.MEASUREMENT][..., keys.POS].transpose(0, 1), torch.nan
    )
    force = torch.linalg.vector_norm(nxt[keys.MEASUREMENT][..., keys.FORCE], dim=-1).T
    force_t = torch.where(live, force, torch.nan)
    rows = []
    for i, (name, _) in enumerate(policies):
        sl = slice(i * trials, (i + 1) * trials)
        rows.append(
            {
                "controller": name,
                "success_rate": float(final[keys.SUCCESS][sl].float().mean()),
                "safety_stops": int(final[keys.SAFETY_STOP][sl].sum()),
                "sim_errors": int(final[keys.SIM_ERROR][sl].sum()),
                "gripper_collisions": int(final[GRIPPER_COLLISION][sl].sum()),
                "peak_force_N": float(torch.nan_to_num(force_t[:, sl], nan=0.0).amax(0).mean()),
                "duration_s": float(final["steps"][sl].float().mean() * keys.CONTROL_DT),
            }
        )
    return {
        "scenario": scenario,
        "rows": rows,
        "pos": pos_t,
        "force": force_t,
        "force_map": nxt[keys.FORCE_MAP].transpose(0, 1),
        "names": [n for n, _ in policies],
        "trials": trials,
        "arm": env.base_env.participants[0],
    }


def plot_scenario(res: dict[str, Any], out_dir: Path) -> list[str]:
    names, trials, arm = res["names"], res["trials"], res["arm"]
    colors = plt.cm.viridis(torch.linspace(0, 0.9, len(names)).numpy())
    fig, axes = plt.subplots(1, 3, figsize=(16, 4.5))
    for ax, (u, v, title) in zip(
        axes[:2], ((0, 1, "top-down (X-Y)"), (0, 2, "side (X-Z)")), strict=True
    ):
        for _, _, a, b, r in arm.capsules():
            ax.plot(
                [a[u], b[u]],
                [a[v], b[v]],
                color="tan",
                lw=r * 300,
                alpha=0.5,
                solid_capstyle="round",
            )
        for i, name in enumerate(names):
            for j in range(trials):
                p = res["pos"][:, i * trials + j]
                ax.plot(p[:, u], p[:, v], color=colors[i], label=name if j == 0 else None)
        ax.set_aspect("equal")
        ax.set_title(f"{res['scenario']}: gripper path, {title}")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]" if v == 1 else "z [m]")
    t = torch.arange(res["force"].shape[0]) * keys.CONTROL_DT
    for i, name in enumerate(names):
        for j in range(trials):
            axes[2].plot(
                t, res["force"][:, i * trials + j], color=colors[i], label=name if j == 0 else None
            )
    axes[2].axhline(10.0, color="red", ls="--", lw=1, label="10 N stop")
    axes[2].set_xlabel("time [s]")
    axes[2].set_ylabel("|F| at the gripper [N]")
    axes[2].legend(fontsize=8)
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    paths = [out_dir / f"{res['scenario']}_paths_force.png"]
    fig.savefig(paths[0], dpi=110)
    plt.close(fig)
    # Force map over time of the first trial of the learned MPC with the longest horizon.
    longest = [i for i, n in enumerate(names) if n.startswith("MPC")][-1]
    k = longest * trials
    fig, ax = plt.subplots(figsize=(10, 3.5))
    im = ax.imshow(
        res["force_map"][:, k].T,
        aspect="auto",
        origin="lower",
        cmap="magma",
        extent=(0, float(t[-1]) if len(t) else 1.0, -0.5, keys.N_TAXELS - 0.5),
    )
    for edge in (8.5, 24.5):
        ax.axhline(edge, color="white", lw=0.6)
    ax.set_yticks([4, 16.5, 30.5], ["fist", "forearm", "upper arm"])
    ax.set_xlabel("time [s]")
    ax.set_title(f"{res['scenario']}: force map, {names[longest]}, trial 0")
    fig.colorbar(im, ax=ax, label="N")
    fig.tight_layout()
    paths.append(out_dir / f"{res['scenario']}_force_map.png")
    fig.savefig(paths[1], dpi=110)
    plt.close(fig)
    return [str(p) for p in paths]


def run_demo(recipe: dict[str, Any]) -> dict[str, Any]:
    unknown = set(recipe) - DEMO_KEYS
    if unknown:
        raise UserError(f"unknown demo config key(s) {sorted(unknown)}")
    torch.set_num_threads(1)
    out_dir = Path(recipe["out_dir"])
    out_dir.mkdir(parents=True, exist_ok=True)
    model = load_model(recipe["checkpoints"])
    t0 = time.perf_counter()
    report: dict[str, Any] = {"scenarios": {}, "plots": []}
    for scenario in recipe["scenarios"]:
        res = run_scenario(scenario, recipe, model)
        report["scenarios"][scenario] = res["rows"]
        report["plots"] += plot_scenario(res, out_dir)
    report["wall_s"] = time.perf_counter() - t0
    (out_dir / "results.json").write_text(json.dumps(report, indent=1))
    print(format_table(report))
    print(f"plots and results.json in {out_dir}/ ({report['wall_s']:.0f} s)")
    return report


def format_table(report: dict[str, Any]) -> str:
    lines = [
        f"{'scenario':<10} {'controller':<15} {'success':>8} {'peak |F| N':>11} "
        f"{'10N stops':>9} {'collisions':>10} {'sim errors':>10} {'time s':>7}"
    ]
    for scenario, rows in report["scenarios"].items():
        for r in rows:
            lines.append(
                f"{scenario:<10} {r['controller']:<15} {r['success_rate']:>8.0%} "
                f"{r['peak_force_N']:>11.2f} {r['safety_stops']:>9d} "
                f"{r['gripper_collisions']:>10d} {r['sim_errors']:>10d} "
                f"{r['duration_s']:>7.2f}"
            )
    return "\n".join(lines)
