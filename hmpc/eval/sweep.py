"""Sweeps of Table I (e.g. over horizons) as wandb runs, from a file in wandb's sweep format.

The file is a wandb sweep configuration (``method: grid``, ``parameters``: each ``values`` or
``value``); ``wandb.sweep`` takes it as it is. hmpc reads its parameters as follows:

- ``recipe`` (a ``value``): the base Table I recipe every run starts from;
- ``horizon_steps``: the horizon of every horizon row of the base recipe that is not empty
  (``rows.mpc``, and ``rows.oracle`` / ``cem`` / ``mppi`` where the base runs them);
- ``scenario``: the run's one scenario;
- any other name: a dotted key of the base recipe (``trials``, ``rows.oracle``, ``out_dir``...);
  an unknown one is an error that names it.

A sweep over the catch's design (issue 26) has a ``recipes/check_scenarios.yaml`` recipe as
its base instead: each point is ``hmpc check-scenarios``, its parameters the recipe's keys
(``list``, ``count``, ``oracle``, ``horizons``...) and ``env.KEY`` simulator overrides (the
keys of ``--set``: ``env.garment.grasp_half_width``, ``env.start_offset``...); each run's summary
holds the straight pulls' and the oracle's shares per scenario, and ``summary.md`` beside the
reports the table of every point (``recipes/sweep_catch_design.yaml``).

``hmpc sweep FILE`` expands the grid itself and runs each point as one wandb run (offline unless
``WANDB_MODE`` says otherwise; run folders under the base recipe's ``out_dir``/wandb), grouped
under the sweep's ``name``: its config, a table of the trials, the summary (success and peak
force of each row; the first learned-MPC row's also as ``success_rate``...) and the plots.
``--agent`` hands the same file to ``wandb.sweep`` + ``wandb.agent``, which needs a wandb
server and a login.

    hmpc sweep recipes/sweep_horizons.yaml [--set parameters.trials.value=1] [--agent]
"""

from __future__ import annotations

import copy
import itertools
import os
from pathlib import Path
from typing import Any

from hmpc.config import UserError, apply_overrides, load_recipe, nest_overrides

# wandb's top-level sweep keys (https://docs.wandb.ai/models/sweeps/sweep-config-keys).
WANDB_SWEEP_KEYS = {
    "name",
    "description",
    "method",
    "metric",
    "parameters",
    "program",
    "command",
    "project",
    "entity",
    "early_terminate",
    "run_cap",
}
SUMMARY_FIELDS = ("success_rate", "peak_force_mean_N", "peak_force_max_N", "safety_stops")


def load_sweep(path: str | Path, overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    """The sweep file with its checks done (a grid of ``value`` / ``values`` parameters)."""
    sweep = load_recipe(path, overrides)
    unknown = set(sweep) - WANDB_SWEEP_KEYS
    if unknown:
        raise UserError(f"{path}: {sorted(unknown)} are not wandb sweep keys")
    if sweep.get("method") != "grid":
        raise UserError(
            f"{path}: hmpc runs grid sweeps (method: grid), got {sweep.get('method')!r}"
        )
    if not sweep.get("name"):
        raise UserError(f"{path}: the sweep needs a name (the runs' wandb group)")
    params = sweep.get("parameters")
    if not isinstance(params, dict) or "recipe" not in params:
        raise UserError(f"{path}: parameters must include recipe: {{value: BASE_RECIPE}}")
    for name, p in params.items():
        ok = isinstance(p, dict) and (
            set(p) == {"value"} or (set(p) == {"values"} and isinstance(p["values"], list))
        )
        if not ok or (set(p) == {"values"} and not p["values"]):
            raise UserError(f"{path}: parameters.{name} must be {{value: x}} or {{values: [...]}}")
    return sweep


def grid(sweep: dict[str, Any]) -> list[dict[str, Any]]:
    """Every point of the grid, as ``{parameter: value}``, in the file's order.

    Example:
        >>> grid({"parameters": {"recipe": {"value": "r.yaml"}, "h": {"values": [1, 5]}}})
        [{'recipe': 'r.yaml', 'h': 1}, {'recipe': 'r.yaml', 'h': 5}]
    """
    names = list(sweep["parameters"])
    choices = [p["values"] if "values" in p else [p["value"]] for p in sweep["parameters"].values()]
    return [dict(zip(names, point, strict=True)) for point in itertools.product(*choices)]


def run_name(sweep: dict[str, Any], point: dict[str, Any]) -> str:
    """The run's name: the swept parameters' values, e.g. ``horizon_steps=20-scenario=catch``."""
    swept = [n for n, p in sweep["parameters"].items() if "values" in p]
    return "-".join(f"{n}={point[n]}" for n in swept) or sweep["name"]


def table1_recipe(point: dict[str, Any], name: str) -> tuple[dict[str, Any], Path]:
    """The Table I recipe of one grid point (its ``out_dir``: the base's, then ``name``) and
    the base's ``out_dir``, where the wandb runs go."""
    from hmpc.mpc.controllers import PLANNING_KINDS

    recipe = load_recipe(point["recipe"])
    plain = {k: v for k, v in point.items() if k not in ("recipe", "horizon_steps", "scenario")}
    recipe = apply_overrides(recipe, plain, f"sweep point {name}")
    if "horizon_steps" in point:
        for kind in PLANNING_KINDS:
            if recipe["rows"].get(kind):
                recipe["rows"][kind] = [point["horizon_steps"]]
    if "scenario" in point:
        recipe["scenarios"] = [point["scenario"]]
    root = Path(recipe["out_dir"])
    recipe["out_dir"] = str(root / name)
    return recipe, root


def is_check_scenarios(recipe: dict[str, Any]) -> bool:
    """Whether a base recipe is ``hmpc check-scenarios``' (else it is Table I's)."""
    from hmpc.eval.scenario_check import CHECK_SCENARIOS_KEYS

    return set(recipe) <= CHECK_SCENARIOS_KEYS


def check_scenarios_point(
    point: dict[str, Any], name: str
) -> tuple[dict[str, Any], dict[str, Any], Path]:
    """The check-scenarios recipe of one grid point (its ``out``: ``NAME.json`` in the folder
    named after the base's ``out``), its simulator overrides (the ``env.`` parameters) and
    that folder, where the wandb runs and ``summary.md`` go."""
    recipe = load_recipe(point["recipe"])
    plain = {k: v for k, v in point.items() if k != "recipe" and not k.startswith("env.")}
    recipe = apply_overrides(recipe, plain, f"sweep point {name}")  # names an unknown key
    env = nest_overrides({k[len("env.") :]: v for k, v in point.items() if k.startswith("env.")})
    root = Path(recipe["out"]).with_suffix("")
    recipe["out"] = str(root / f"{name}.json")
    return recipe, env, root


def check_scenarios_summary(report: dict[str, Any]) -> dict[str, float]:
    """The shares a design is judged by (issue 26), flat: per scenario, the straight pulls'
    (and jittered pulls') as-in-the-paper and hooked shares and each oracle horizon's success,
    10 N stops and arm-in-sleeve share."""
    out: dict[str, float] = {}
    for scenario in ("catch", "full_arm"):
        if scenario not in report:
            continue
        row = report[scenario]
        for prefix, shares in ((scenario, row), (f"{scenario}/jittered", row.get("jittered"))):
            if shares:
                for field in ("as_in_the_paper", "hooked_on_the_fist"):
                    out[f"{prefix}/{field}"] = shares[field]
        for horizon, oracle in row.get("oracle", {}).items():
            trials = oracle["per_participant"]
            key = f"{scenario}/oracle {horizon}"
            out[f"{key}/success"] = oracle["success"]
            out[f"{key}/safety_stops"] = oracle["safety_stops"] / len(trials)
            out[f"{key}/arm_in_sleeve"] = sum(t["arm_in_sleeve"] for t in trials) / len(trials)
    return out


def write_design_table(path: Path, names: list[str], summaries: list[dict[str, float]]) -> Path:
    """``summary.md``: one row per grid point, one column per share of
    :func:`check_scenarios_summary` (in %)."""
    columns = list(dict.fromkeys(k for s in summaries for k in s))
    lines = [
        "| point | " + " | ".join(columns) + " |",
        "|---|" + "---:|" * len(columns),
    ]
    for name, summary in zip(names, summaries, strict=True):
        cells = [f"{100 * summary[c]:.0f}" if c in summary else "-" for c in columns]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    path.mkdir(parents=True, exist_ok=True)
    (path / "summary.md").write_text("\n".join(lines) + "\n")
    return path / "summary.md"


def log_run(run, report: dict[str, Any]) -> None:
    """The trials as a ``wandb.Table``, the plots as images and the summary, into ``run``."""
    import wandb

    trials = report["trials"]
    columns = list(trials[0])
    data = [[v if not isinstance(v, list) else str(v) for v in t.values()] for t in trials]
    images = {f"plots/{Path(p).stem}": wandb.Image(p) for p in report["plots"]}
    run.log({"trials": wandb.Table(columns=columns, data=data), **images})
    summary: dict[str, Any] = {"wall_s": report["wall_s"]}
    for row in report["summary"]:
        for field in SUMMARY_FIELDS:
            summary[f"{row['scenario']}/{row['controller']}/{field}"] = row[field]
    learned = next((r for r in report["summary"] if r["kind"] == "mpc"), report["summary"][0])
    summary.update({field: learned[field] for field in SUMMARY_FIELDS})
    run.summary.update(summary)


def plan_point(point: dict[str, Any], name: str) -> tuple[dict, dict[str, Any] | None, Path]:
    """One grid point's recipe (Table I's, or check-scenarios' for a design sweep), its
    simulator overrides (a design's ``env.`` parameters; None for Table I) and the folder its
    wandb run goes to; a bad key is a :class:`UserError` naming it."""
    if is_check_scenarios(load_recipe(point["recipe"])):
        return check_scenarios_point(point, name)
    recipe, root = table1_recipe(point, name)
    return recipe, None, root


def evaluate_point(
    point: dict[str, Any], recipe: dict[str, Any], env: dict[str, Any] | None
) -> tuple[dict[str, Any], dict[str, Any]]:
    """Runs one planned grid point (:func:`plan_point`); returns its report and its run's
    config."""
    if env is not None:
        from hmpc.eval.scenario_check import check_scenarios_from_recipe

        report = check_scenarios_from_recipe(copy.deepcopy(recipe), env)
        return report, {**point, "check_scenarios": recipe}
    from hmpc.eval.table1 import run_table1

    return run_table1(copy.deepcopy(recipe)), {**point, "table1": recipe}


def log_point(run, config: dict[str, Any], report: dict[str, Any]) -> None:
    """A Table I report as :func:`log_run` logs it; a design's as its summary shares."""
    if "table1" in config:
        log_run(run, report)
    else:
        run.summary.update(check_scenarios_summary(report))


def run_point(
    sweep: dict[str, Any], point: dict[str, Any], plan: tuple, mode: str
) -> dict[str, Any]:
    """One planned grid point, then one wandb run (``mode``: offline / online) logging it."""
    import wandb

    recipe, env, root = plan
    report, config = evaluate_point(point, recipe, env)
    root.mkdir(parents=True, exist_ok=True)
    run = wandb.init(
        project=sweep.get("project", "hmpc"),
        group=sweep["name"],
        name=run_name(sweep, point),
        config=config,
        dir=str(root),
        mode=mode,
        reinit="finish_previous",
    )
    log_point(run, config, report)
    run.finish()
    return report


def run_sweep(path: str | Path, overrides: dict[str, Any] | None = None, agent: bool = False):
    """Every grid point of the sweep file as a wandb run; returns their reports."""
    sweep = load_sweep(path, overrides)
    if agent:
        return _run_agent(sweep)
    mode = os.environ.get("WANDB_MODE", "offline")
    points = grid(sweep)
    # Every point planned first: a bad key fails before the first simulation.
    plans = [plan_point(point, run_name(sweep, point)) for point in points]
    reports = [run_point(sweep, p, plan, mode) for p, plan in zip(points, plans, strict=True)]
    _, env, root = plans[0]
    if env is not None:  # a design sweep: one table of every point
        table = write_design_table(
            root,
            [run_name(sweep, p) for p in points],
            [check_scenarios_summary(r) for r in reports],
        )
        print(f"sweep: {len(points)} designs, table {table}")
    # run.finish() returns before wandb-core has closed the run files (its stream shuts down a
    # few ms later); teardown waits for the service, so every run-*.wandb is complete on return.
    import wandb

    wandb.teardown()
    return reports


def _run_agent(sweep: dict[str, Any]) -> list[dict[str, Any]]:
    """``wandb.sweep`` + ``wandb.agent`` on a wandb server (a login is needed)."""
    import wandb

    if os.environ.get("WANDB_MODE", "online") in ("offline", "disabled", "dryrun"):
        raise UserError(
            f"--agent needs a wandb server, but WANDB_MODE={os.environ['WANDB_MODE']}; "
            "unset it (and `wandb login`), or run without --agent (offline runs)"
        )
    try:
        logged_in = wandb.login(prompt=False, verify=True)
    except Exception as err:  # wandb raises its own errors for bad keys, hosts and timeouts
        raise UserError(f"--agent: no wandb login ({err}); run `wandb login` first") from None
    if not logged_in:
        raise UserError("--agent: no wandb login; run `wandb login` first")
    sweep_id = wandb.sweep(sweep, project=sweep.get("project", "hmpc"))
    reports = []

    def one_run() -> None:
        with wandb.init(group=sweep["name"]) as run:
            point = dict(run.config)
            recipe, env, _ = plan_point(point, run.name or run.id)
            report, config = evaluate_point(point, recipe, env)
            log_point(run, config, report)
            reports.append(report)

    wandb.agent(sweep_id, function=one_run, count=len(grid(sweep)))
    return reports


__all__ = [
    "check_scenarios_point",
    "check_scenarios_summary",
    "grid",
    "load_sweep",
    "run_sweep",
    "table1_recipe",
]
