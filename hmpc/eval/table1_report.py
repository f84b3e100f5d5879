"""The report of a Table I run: per-cell summary, the paper's numbers, the targets and plots.

:func:`summarize` turns per-trial rows (:func:`hmpc.eval.table1.run_chunk`) into one row per
scenario and controller; :func:`check_targets` tests the issue's targets on it;
:func:`format_markdown` writes ``table1.md``; the plots are the paper's path figures (the
end-effector's path seen from above and from the side, mean +- one std across participants)
and its force-over-time figure; :func:`write_report` writes them all and ``results.json``.

Example:
    >>> trials = [
    ...     {"scenario": "catch", "controller": "MPC 0.20 s", "kind": "mpc", "row_set": "hmpc",
    ...      "horizon_s": 0.2, "participant": p, "trial": 0, "success": p == 0,
    ...      "peak_force_N": 4.0 + p, "safety_stop": p != 0, "sim_error": False,
    ...      "gripper_collision": False, "out_of_reach": False, "timed_out": False,
    ...      "duration_s": 3.0}
    ...     for p in range(2)
    ... ]
    >>> row = summarize(trials)[0]
    >>> row["success_rate"], row["paper_success"], row["peak_force_max_N"], row["safety_stops"]
    (0.5, 0.975, 5.0, 1)
    >>> [(t["target"], t["met"]) for t in check_targets([row]) if t["met"] is not None]
    [('catch: MPC 0.20 s success >= 95%', False)]
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

from hmpc import keys  # noqa: E402
from hmpc.eval.table1 import MAIN_SET  # noqa: E402

# Paper Table I: task success over 80 trials (10 participants x 8) per scenario and horizon.
PAPER_TABLE1 = {
    ("full_arm", 0.01): 0.0125,
    ("full_arm", 0.05): 0.975,
    ("full_arm", 0.2): 0.9875,
    ("catch", 0.01): 0.0625,
    ("catch", 0.05): 0.2625,
    ("catch", 0.2): 0.975,
}
# Issue 12's targets for the learned MPC: (scenario, horizon s, at most, at least).
SUCCESS_TARGETS = (
    ("full_arm", 0.01, 0.10, None),
    ("full_arm", 0.2, None, 0.95),
    ("catch", 0.01, 0.30, None),
    ("catch", 0.2, None, 0.95),
)
ORACLE_GAP = 0.05  # the learned MPC within 5 points of the oracle at the same horizon, either
# side: a learned row far above the oracle's is not the oracle's behaviour either
HORIZONS_S = (0.01, 0.05, 0.2)
SCENARIO_TITLES = {"full_arm": "full arm dressing", "catch": "circumvent a catch"}
# The paper's controller (Sec. IV-V), against which additions_to_the_paper reads a recipe.
PAPER_COST = {"w_force": 0.5, "w_progress": 20.0, "w_yaw": 0.5, "direction": [1.0, 0.0, 0.0]}
PAPER_MAX_FORCE = 10.0


def additions_to_the_paper(mpc: dict[str, Any]) -> list[str]:
    """What an MPC recipe has that the paper's controller (eq. 1, the fixed set, the 10 N
    monitor) does not: ``[]`` for ``recipes/mpc_paper.yaml``.

    Example:
        >>> from hmpc.mpc.policy import mpc_recipe
        >>> additions_to_the_paper(mpc_recipe("recipes/mpc_paper.yaml"))
        []
        >>> additions_to_the_paper(mpc_recipe("recipes/mpc.yaml"))  # doctest: +NORMALIZE_WHITESPACE
        ["progress direction d turned by the gripper's yaw", 'clearance constraint (3 cm)',
         'stop avoidance (forecast |F| above 9 N ranks last)']
    """
    out = []
    cost = mpc["cost"]
    if cost.get("direction_frame", "torso") != "torso":
        out.append(f"progress direction d turned by the {cost['direction_frame']}'s yaw")
    changed = {k: cost.get(k) for k, v in PAPER_COST.items() if cost.get(k) != v}
    if changed:
        out.append(f"cost {changed} (paper: {PAPER_COST})")
    if mpc.get("clearance"):
        out.append(f"clearance constraint ({100 * mpc['clearance']['min_distance']:.0f} cm)")
    if mpc.get("stop_avoidance"):
        at = mpc["safety"]["max_force"] - mpc["stop_avoidance"]["margin"]
        out.append(f"stop avoidance (forecast |F| above {at:.0f} N ranks last)")
    if mpc["safety"]["max_force"] != PAPER_MAX_FORCE:
        out.append(f"safety stop at {mpc['safety']['max_force']} N (paper: 10 N)")
    return out


def _key(scenario: str, horizon_s: float | None) -> tuple[str, float] | None:
    return None if horizon_s is None else (scenario, round(horizon_s, 4))


def summarize(trials: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per (scenario, controller), in the order they first appear."""
    cells: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for t in trials:
        cells.setdefault((t["scenario"], t["controller"]), []).append(t)
    out = []
    for (scenario, controller), rows in cells.items():
        per_participant: dict[int, list[bool]] = {}
        for r in rows:
            per_participant.setdefault(r["participant"], []).append(r["success"])
        rates = torch.tensor([sum(v) / len(v) for _, v in sorted(per_participant.items())])
        peaks = torch.tensor([r["peak_force_N"] for r in rows])
        h = rows[0]["horizon_s"]
        key = _key(scenario, h) if rows[0]["kind"] == "mpc" else None
        out.append(
            {
                "scenario": scenario,
                "controller": controller,
                "kind": rows[0]["kind"],
                "row_set": rows[0]["row_set"],
                "horizon_s": h,
                "trials": len(rows),
                "participants": len(rates),
                "success_rate": sum(r["success"] for r in rows) / len(rows),
                "paper_success": PAPER_TABLE1.get(key) if key else None,
                "participant_success": rates.tolist(),
                "participant_success_std": float(rates.std(unbiased=False)),
                "participant_success_min": float(rates.min()),
                "participant_success_max": float(rates.max()),
                "peak_force_mean_N": float(peaks.mean()),
                "peak_force_max_N": float(peaks.max()),
                "safety_stops": sum(r["safety_stop"] for r in rows),
                "sim_errors": sum(r["sim_error"] for r in rows),
                "gripper_collisions": sum(r["gripper_collision"] for r in rows),
                "out_of_reach": sum(r["out_of_reach"] for r in rows),
                "timed_out": sum(r["timed_out"] for r in rows),
                "duration_mean_s": sum(r["duration_s"] for r in rows) / len(rows),
            }
        )
    return out


def _find(
    summary: Sequence[dict], scenario: str, kind: str, horizon_s: float, row_set: str
) -> dict | None:
    for row in summary:
        if (
            row["scenario"] == scenario
            and row["kind"] == kind
            and row["row_set"] == row_set
            and row["horizon_s"] is not None
            and abs(row["horizon_s"] - horizon_s) < 1e-9
        ):
            return row
    return None


def check_targets(summary: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Issue 12's targets, for every row set in the summary (the table's own first): ``met``
    True / False, or None where the rows were not run."""
    sets = [MAIN_SET, *dict.fromkeys(r["row_set"] for r in summary if r["row_set"] != MAIN_SET)]
    out = []
    for row_set in sets:
        tag = "" if row_set == MAIN_SET else f" ({row_set})"
        for scenario, h, at_most, at_least in SUCCESS_TARGETS:
            row = _find(summary, scenario, "mpc", h, row_set)
            bound = f"<= {at_most:.0%}" if at_most is not None else f">= {at_least:.0%}"
            target = {"target": f"{scenario}: MPC {h:.2f} s{tag} success {bound}", "value": None}
            if row is not None:
                v = row["success_rate"]
                ok = (at_most is None or v <= at_most) and (at_least is None or v >= at_least)
                target.update(value=v, met=ok)
            else:
                target["met"] = None
            out.append(target)
        for scenario in SCENARIO_TITLES:
            for h in HORIZONS_S:
                target = {
                    "target": f"{scenario}: MPC {h:.2f} s{tag} within {100 * ORACLE_GAP:.0f} "
                    f"points of the oracle {h:.2f} s{tag}",
                    "value": None,
                    "met": None,
                }
                learned, oracle = (
                    _find(summary, scenario, "mpc", h, row_set),
                    _find(summary, scenario, "oracle", h, row_set),
                )
                if learned is not None and oracle is not None:
                    gap = learned["success_rate"] - oracle["success_rate"]
                    target.update(value=gap, met=abs(gap) <= ORACLE_GAP + 1e-9)
                out.append(target)
    return out


def _pct(x: float | None, digits: int = 1) -> str:
    return "–" if x is None else f"{100 * x:.{digits}f} %"


def format_markdown(
    summary: Sequence[dict[str, Any]],
    targets: Sequence[dict[str, Any]],
    header: Sequence[str],
    additions: dict[str, list[str]] | None = None,
) -> str:
    """``table1.md``: the table, the paper's numbers beside it, what each row set adds to the
    paper's controller (``additions``, by set name), and the targets."""
    lines = ["# Table I in simulation", "", *header, ""]
    for name, added in (additions or {}).items():
        what = "; ".join(added) if added else "none: the paper's controller exactly"
        lines.append(f"- row set `{name}`, additions to the paper's J and monitor: {what}")
    if additions:
        lines.append("")
    lines += [
        "| scenario | set | controller | success | paper | per participant: min–max (std) | "
        "peak \\|F\\| mean / max [N] | 10 N stops | sim errors | collisions | time outs | "
        "mean duration [s] | trials |",
        "|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in summary:
        spread = (
            f"{_pct(r['participant_success_min'])}–{_pct(r['participant_success_max'])} "
            f"({_pct(r['participant_success_std'])})"
        )
        lines.append(
            f"| {r['scenario']} | {r['row_set']} | {r['controller']} | {_pct(r['success_rate'])} | "
            f"{_pct(r['paper_success'], 2)} | {spread} | {r['peak_force_mean_N']:.2f} / "
            f"{r['peak_force_max_N']:.2f} | {r['safety_stops']} | {r['sim_errors']} | "
            f"{r['gripper_collisions']} | {r['timed_out']} | {r['duration_mean_s']:.2f} | "
            f"{r['trials']} |"
        )
    lines += ["", "## Targets (issue 12)", ""]
    for t in targets:
        if t["met"] is None:
            lines.append(f"- {t['target']}: not measured (row not run)")
            continue
        value = f"{100 * t['value']:+.1f} points" if "oracle" in t["target"] else _pct(t["value"])
        lines.append(f"- {t['target']}: {value}: {'met' if t['met'] else 'NOT met'}")
    return "\n".join(lines) + "\n"


# --- plots ---------------------------------------------------------------------------------
def _pad(x: torch.Tensor, steps: int) -> torch.Tensor:
    """(n, T, ...) padded with NaN (or cut) to ``steps`` along T."""
    if x.shape[1] >= steps:
        return x[:, :steps]
    pad = torch.full((x.shape[0], steps - x.shape[1], *x.shape[2:]), torch.nan)
    return torch.cat([x, pad], 1)


def series(chunks: Sequence[dict[str, Any]], scenario: str, controller: str, steps: int):
    """Participants (n,), path (n, T, 3) held at its end, |F| (n, T) (NaN once ended), and
    the longest trial's length, for every trial of one cell."""
    parts, pos, force = [], [], []
    for chunk in chunks:
        idx = [
            i
            for i, t in enumerate(chunk["trials"])
            if t["scenario"] == scenario and t["controller"] == controller
        ]
        if idx:
            parts += [chunk["trials"][i]["participant"] for i in idx]
            pos.append(_pad(chunk["pos"][idx], steps))
            force.append(_pad(chunk["force"][idx], steps))
    pos_t, force_t = torch.cat(pos), torch.cat(force)
    length = (~pos_t[..., 0].isnan()).sum(1)
    held = torch.arange(steps).clamp(max=length[:, None] - 1)  # (n, T): hold the last pose
    pos_t = pos_t.gather(1, held[..., None].expand(-1, -1, 3))
    return torch.tensor(parts), pos_t, force_t, int(length.max())


def across_participants(participants: torch.Tensor, x: torch.Tensor):
    """Mean and std over participants of each participant's mean over its trials (NaN-aware)."""
    per = torch.stack([x[participants == p].nanmean(0) for p in participants.unique()])
    mean = per.nanmean(0)
    count = (~per.isnan()).sum(0)
    var = ((per - mean) ** 2).nan_to_num(0.0).sum(0) / count.clamp(min=1)
    return mean, var.sqrt()


def _band(u: np.ndarray, v: np.ndarray, su: np.ndarray, sv: np.ndarray) -> np.ndarray:
    """A polygon one std wide on each side of the path (u, v), across its direction."""
    du, dv = np.gradient(u), np.gradient(v)
    norm = np.hypot(du, dv)
    nu = np.where(norm > 1e-9, -dv / np.maximum(norm, 1e-12), 0.0)
    nv = np.where(norm > 1e-9, du / np.maximum(norm, 1e-12), 1.0)
    w = np.hypot(nu * su, nv * sv)
    upper = np.stack([u + w * nu, v + w * nv], -1)
    lower = np.stack([u - w * nu, v - w * nv], -1)
    return np.concatenate([upper, lower[::-1]])


# Colour by horizon (the paper's figures: one path per horizon), line style by controller kind.
HORIZON_COLORS = {1: "tab:red", 5: "tab:orange", 20: "tab:blue"}
KIND_STYLES = {"mpc": "-", "oracle": "--", "cem": "-.", "mppi": ":", "straight_line": "-"}


def _style(row) -> dict[str, Any]:
    """Line colour and style of a row (a ControllerSpec): by horizon, and by kind."""
    if row.horizon_steps is None:
        color = "0.45"
    else:
        color = HORIZON_COLORS.get(
            row.horizon_steps, plt.cm.viridis(min(row.horizon_steps, 50) / 50)
        )
    return {"color": color, "ls": KIND_STYLES[row.kind], "label": row.name}


def plot_paths(chunks, scenario, rows, arm, steps, path: Path) -> None:
    """The end-effector's path from above (X-Y) and from the side (X-Z) per row (a
    ControllerSpec): the mean over participants, shaded one std (the paper's path figures:
    top-down for full-arm dressing, side view for the catch)."""
    fig, axes = plt.subplots(1, 2, figsize=(13, 4.8))
    for ax, (u, v, view) in zip(
        axes, ((0, 1, "top-down (X-Y)"), (0, 2, "side (X-Z)")), strict=True
    ):
        for _, _, a, b, r in arm.capsules():
            ax.plot(
                [a[u], b[u]],
                [a[v], b[v]],
                color="tan",
                lw=r * 300,
                alpha=0.4,
                solid_capstyle="round",
            )
        for row in rows:
            parts, pos, _, length = series(chunks, scenario, row.name, steps)
            mean, std = (t[:length].numpy() for t in across_participants(parts, pos))
            band = _band(mean[:, u], mean[:, v], std[:, u], std[:, v])
            style = _style(row)
            ax.fill(band[:, 0], band[:, 1], color=style["color"], alpha=0.15, lw=0)
            ax.plot(mean[:, u], mean[:, v], **style)
        ax.set_aspect("equal")
        ax.set_title(f"{SCENARIO_TITLES[scenario]}: end-effector path, {view}")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]" if v == 1 else "z [m]")
    axes[1].legend(fontsize=8)
    fig.suptitle(
        "mean over participants (each: mean of its trials), shaded: one std; colour: horizon, "
        "line: controller",
        fontsize=9,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_forces(chunks, scenario, rows, steps, path: Path) -> None:
    """|F| at the end effector over time per row, mean +- std over participants while their
    trials run (paper: force over time)."""
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for row in rows:
        parts, _, force, length = series(chunks, scenario, row.name, steps)
        mean, std = (t[:length].numpy() for t in across_participants(parts, force))
        t = np.arange(length) * keys.CONTROL_DT
        style = _style(row)
        ax.fill_between(t, mean - std, mean + std, color=style["color"], alpha=0.15, lw=0)
        ax.plot(t, mean, **style)
    ax.axhline(10.0, color="red", ls="--", lw=1, label="10 N stop")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("|F| at the end effector [N]")
    ax.set_title(f"{SCENARIO_TITLES[scenario]}: mean over participants, shaded: one std")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_report(
    chunks: Sequence[dict[str, Any]],
    rows: Sequence,
    arms: Sequence,
    recipe: dict[str, Any],
    out_dir: Path,
    wall_s: float,
    chunks_run: int,
    additions: dict[str, list[str]] | None = None,
) -> dict[str, Any]:
    """Writes ``table1.md``, ``results.json`` and the plots (per scenario and row set: the
    table's own rows in ``paths_<scenario>.png``, a set's in ``paths_<scenario>_<set>.png``) to
    ``out_dir``; returns the report. ``additions``: what each row set adds to the paper's
    controller (:func:`additions_to_the_paper`), by set name."""
    trials = [t for chunk in chunks for t in chunk["trials"]]
    summary = summarize(trials)
    targets = check_targets(summary)
    steps = int(recipe["max_steps"])
    by_set: dict[str | None, list] = {}
    for row in rows:
        by_set.setdefault(row.row_set, []).append(row)
    plots = []
    for scenario in recipe["scenarios"]:
        for row_set, set_rows in by_set.items():
            suffix = "" if row_set is None else f"_{row_set}"
            paths, force = (
                out_dir / f"paths_{scenario}{suffix}.png",
                out_dir / f"force_{scenario}{suffix}.png",
            )
            plot_paths(chunks, scenario, set_rows, arms[0], steps, paths)
            plot_forces(chunks, scenario, set_rows, steps, force)
            plots += [str(paths), str(force)]
    part = recipe["participants"]
    chunk_wall = sum(c["wall_s"] for c in chunks)
    header = [
        f"{len(arms)} participants ({part['file']}: {part['list']}), {recipe['trials']} trials "
        f"per participant and cell, fist jitter +-{recipe['pose_jitter']} m per axis, "
        f"{recipe['max_steps'] * keys.CONTROL_DT:.1f} s per trial at most; checkpoints "
        f"{recipe['checkpoints']['estimator']}, {recipe['checkpoints']['predictor']}.",
        f"Wall time: {wall_s:.0f} s this run ({chunks_run} of {len(chunks)} chunks simulated); "
        f"{chunk_wall:.0f} s of chunk simulation in all.",
        "Paper: Table I (PR2, 10 participants, 8 trials per horizon and scenario).",
    ]
    (out_dir / "table1.md").write_text(format_markdown(summary, targets, header, additions))
    report = {
        "wall_s": wall_s,
        "chunks_run": chunks_run,
        "chunks": len(chunks),
        "chunk_wall_s": chunk_wall,
        "summary": summary,
        "targets": targets,
        "trials": trials,
        "plots": plots,
        "recipe": recipe,
    }
    (out_dir / "results.json").write_text(json.dumps(report, indent=1))
    print(format_markdown(summary, targets, header[:1], additions))
    return report
