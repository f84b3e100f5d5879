"""Does system identification pay off? Dressing on a garment the models never saw, closed loop.

``hmpc sysid-transfer recipes/sysid_transfer.yaml`` plays the paper's use of system
identification with a simulated "robot": a ``hidden`` garment, away from the defaults, that
only the recordings and the final evaluation see. In order, each stage on disk under
``out_dir`` and skipped (or resumed) by a rerun:

1. ``record``: scripted excitation trials on the hidden garment, with the robot's noise
   (``hmpc sysid-record``, the ``record`` recipe with ``env.garment`` = ``hidden``);
2. ``fit``: CMA-ES fits the garment to them (``hmpc sysid``, the ``fit`` recipe); its
   ``fit.json`` gives the ``fitted`` garment;
3. ``collect``: the fine-tuning data, the sets of ``collect`` in each of the ``fitted`` and the
   ``hidden`` garment (the same recipes and seeds, only the garment differs);
4. ``train``: the ``shipped`` pair fine-tuned (``init_from``) on each garment's data;
5. ``evaluate``: closed loop on the validation arms, in the hidden garment (``hmpc select``,
   the ``evaluate`` recipe, once per horizon of ``horizon_steps`` and seed of ``seeds``):
   (a) ``shipped``, (b) ``fitted`` (the models fine-tuned in the fitted simulator),
   (c) ``hidden`` (fine-tuned on the hidden simulator itself: the ceiling).

The report (``transfer.json``, ``transfer.md``, ``transfer.png``) has each model's success per
scenario and the targets: (b) within ``target_points`` of (c), and how far (a) falls;
``stages_wall_s`` holds each stage's wall time, summed over the runs that worked on it. The
evaluation participants are refused (``hmpc select`` reads the validation list only).
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from hmpc.config import UserError, check_keys, load_recipe, write_json
from hmpc.envs.dressing.garment import GarmentConfig
from hmpc.keys import CONTROL_DT
from hmpc.runtime.backend import in_processes
from hmpc.sysid.plots import plot_transfer

TRANSFER_KEYS = {
    "out_dir",
    "hidden",
    "shipped",
    "record",
    "fit",
    "collect",
    "train",
    "evaluate",
    "horizon_steps",
    "seeds",
    "workers",
    "target_points",
    "progress",
}
STEP_KEYS = {"recipe", "set"}  # a stage's recipe and its dotted overrides
KINDS = ("estimator", "predictor")
MODELS = ("shipped", "fitted", "hidden")  # (a), (b), (c)
LABELS = {  # the report's and the figure's names of the three pairs
    "shipped": "(a) shipped",
    "fitted": "(b) tuned in the fitted sim",
    "hidden": "(c) tuned in the hidden sim",
}
SIMULATORS = ("fitted", "hidden")  # the garments fine-tuning data is collected in


def _step(cfg: Mapping[str, Any], where: str) -> dict[str, Any]:
    if not isinstance(cfg, Mapping) or "recipe" not in cfg:
        raise UserError(f"sysid-transfer.{where} must be {{recipe: FILE, set: {{KEY: VALUE}}}}")
    check_keys(cfg, STEP_KEYS, f"sysid-transfer.{where}")
    overrides = cfg.get("set") or {}
    if not isinstance(overrides, Mapping):
        raise UserError(f"sysid-transfer.{where}.set must map dotted keys to values")
    return {"recipe": cfg["recipe"], "set": dict(overrides)}


def check_transfer_config(cfg: Mapping[str, Any]) -> dict[str, Any]:
    """The recipe with its stages checked; a mistake names its key before anything runs."""
    cfg = load_recipe(cfg)
    check_keys(cfg, TRANSFER_KEYS, "sysid-transfer")
    missing = TRANSFER_KEYS - set(cfg) - {"workers", "target_points", "progress"}
    if missing:
        raise UserError(f"sysid-transfer: missing key(s) {sorted(missing)}")
    if not isinstance(cfg["hidden"], Mapping):
        raise UserError("sysid-transfer.hidden must map GarmentConfig fields to values")
    try:
        GarmentConfig(**cfg["hidden"])
    except (TypeError, ValueError) as err:
        raise UserError(f"sysid-transfer.hidden: {err}") from None
    if set(cfg["shipped"]) != set(KINDS):
        raise UserError(f"sysid-transfer.shipped must name {list(KINDS)} checkpoints")
    for kind in KINDS:
        if not Path(cfg["shipped"][kind]).is_file():
            raise UserError(f"sysid-transfer.shipped.{kind}: {cfg['shipped'][kind]} not found")
    for stage in ("record", "fit", "evaluate"):
        cfg[stage] = _step(cfg[stage], stage)
    if not isinstance(cfg["collect"], Mapping) or not cfg["collect"]:
        raise UserError("sysid-transfer.collect must map data set names to {recipe, set}")
    cfg["collect"] = {n: _step(s, f"collect.{n}") for n, s in cfg["collect"].items()}
    if not isinstance(cfg["train"], Mapping) or set(cfg["train"]) != set(KINDS):
        raise UserError(f"sysid-transfer.train must have {list(KINDS)}")
    cfg["train"] = {k: _step(cfg["train"][k], f"train.{k}") for k in KINDS}
    for key in ("horizon_steps", "seeds"):
        values = cfg[key]
        if (
            not isinstance(values, list)
            or not values
            or not all(isinstance(v, int) for v in values)
        ):
            raise UserError(f"sysid-transfer.{key} must be a non-empty list of integers")
    cfg.setdefault("workers", 2)
    cfg.setdefault("target_points", 5.0)
    cfg.setdefault("progress", True)
    return cfg


# Keys a rerun may change: they add evaluation cells or change how the run is shown. Any other
# change would mix stages of two experiments under one out_dir (collection does not check).
RERUN_KEYS = ("horizon_steps", "seeds", "workers", "target_points", "progress")


def _check_same_experiment(cfg: Mapping[str, Any], out: Path) -> None:
    """Writes ``transfer_recipe.json``, or refuses a rerun whose recipe differs from it in
    anything but :data:`RERUN_KEYS`."""
    path = out / "transfer_recipe.json"
    fixed = {k: v for k, v in cfg.items() if k not in RERUN_KEYS}
    if path.exists():
        before = json.loads(path.read_text())
        differ = sorted(k for k in set(before) | set(fixed) if before.get(k) != fixed.get(k))
        if differ:
            raise UserError(
                f"sysid-transfer: {out} holds a run whose {differ} differ from this recipe's; "
                "use a new out_dir"
            )
    else:
        write_json(path, fixed)


class _Stages:
    """``stages.json``: each stage's wall time [s], summed over the runs that worked on it."""

    def __init__(self, out: Path):
        self.path = out / "stages.json"
        self.wall = json.loads(self.path.read_text()) if self.path.exists() else {}

    def run(self, name: str, fn, *args):
        start = time.perf_counter()
        result = fn(*args)
        self.wall[name] = self.wall.get(name, 0.0) + time.perf_counter() - start
        write_json(self.path, self.wall)
        return result


def _in_garment(recipe: dict[str, Any], garment: Mapping[str, Any]) -> dict[str, Any]:
    """``recipe`` with its ``env.garment`` replaced, not merged: a garment section the stage's
    own recipe has (``sysid_record.yaml``'s hidden one) must not leak into this one."""
    recipe.setdefault("env", {})["garment"] = dict(garment)
    return recipe


def _record(cfg: dict[str, Any], out: Path) -> Path:
    """The recordings on the hidden garment; kept when ``record.json`` says they are of it."""
    from hmpc.sysid.record import record

    where = out / "recordings"
    recorded = where / "fit" / "record.json"
    hidden = dataclasses.asdict(GarmentConfig(**cfg["hidden"]))
    if not (recorded.exists() and json.loads(recorded.read_text())["garment"] == hidden):
        step = cfg["record"]
        recipe = load_recipe(step["recipe"], {**step["set"], "out_dir": str(where)})
        record(_in_garment(recipe, cfg["hidden"]))
    return where


def _fit(cfg: dict[str, Any], recordings: Path, out: Path) -> dict[str, Any]:
    """The fitted garment's fields (``fit.json``'s ``fitted_env.garment``)."""
    from hmpc.sysid.fit import run_sysid

    fit_json = out / "fit" / "fit.json"
    if not fit_json.exists():
        step = cfg["fit"]
        recipe = load_recipe(
            step["recipe"],
            {
                **step["set"],
                "trials": str(recordings / "fit"),
                "heldout": str(recordings / "heldout"),
                "out_dir": str(out / "fit"),
                "progress": cfg["progress"],
            },
        )
        run_sysid(recipe)
    return json.loads(fit_json.read_text())["fitted_env"]["garment"]


def _collect(cfg: dict[str, Any], garments: dict[str, dict], out: Path) -> dict[str, list[str]]:
    """Each simulator's data sets (resumed chunk by chunk by ``hmpc collect``)."""
    from hmpc.data.collect import collect

    datasets: dict[str, list[str]] = {}
    for simulator in SIMULATORS:
        datasets[simulator] = []
        for name, step in cfg["collect"].items():
            where = out / "data" / simulator / name
            recipe = load_recipe(
                step["recipe"],
                {
                    **step["set"],
                    "out_dir": str(where),
                    "progress": cfg["progress"],
                },
            )
            collect(_in_garment(recipe, garments[simulator]))
            datasets[simulator].append(str(where))
    return datasets


TrainJob = tuple[str, str, str, dict[str, Any]]  # simulator, kind, recipe, overrides


def _train_job(job: TrainJob) -> tuple[str, str, str]:
    from hmpc.train import train_from_recipe

    simulator, kind, recipe, overrides = job
    return simulator, kind, str(train_from_recipe(recipe, overrides))


def _train(cfg: dict[str, Any], datasets: dict[str, list[str]], out: Path) -> dict[str, dict]:
    """The shipped pair fine-tuned on each simulator's data, ``workers`` trainings at a time
    (each one torch thread; a finished one returns at once on a rerun)."""
    jobs: list[TrainJob] = []
    for simulator in SIMULATORS:
        for kind in KINDS:
            step = cfg["train"][kind]
            overrides = {
                **step["set"],
                "dataset": datasets[simulator],
                "out_dir": str(out / "models" / simulator / kind),
                "init_from": cfg["shipped"][kind],
                "log.progress": False,  # parallel bars would interleave
            }
            jobs.append((simulator, kind, step["recipe"], overrides))
    models: dict[str, dict] = {simulator: {} for simulator in SIMULATORS}
    kept = "finished epochs are kept"
    for simulator, kind, path in in_processes(_train_job, jobs, int(cfg["workers"]), kept):
        if not Path(path).is_file():
            raise RuntimeError(f"sysid-transfer: training {simulator} {kind} left no {path}")
        models[simulator][kind] = path
    return {simulator: {kind: pair[kind] for kind in KINDS} for simulator, pair in models.items()}


Cell = tuple[int, int]  # (horizon steps, seed): one `hmpc select` run


def _evaluate_job(job: tuple[Cell, dict[str, Any]]) -> tuple[Cell, dict[str, Any]]:
    from hmpc.eval.select import select_models

    cell, recipe = job
    return cell, select_models(recipe)


def _evaluate(cfg: dict[str, Any], models: dict[str, dict], out: Path) -> dict[Cell, dict]:
    """``hmpc select`` of the three pairs in the hidden garment, once per horizon and seed (in
    ``workers`` processes); a run whose ``selection.json`` exists is read, not rerun."""
    step = cfg["evaluate"]
    jobs, reports = [], {}
    for horizon in cfg["horizon_steps"]:
        for seed in cfg["seeds"]:
            where = out / "evaluate" / f"h{horizon}_seed_{seed}"
            if (where / "selection.json").exists():
                reports[horizon, seed] = json.loads((where / "selection.json").read_text())
                continue
            overrides = {"horizon_steps": horizon, "seed": seed, "out_dir": str(where)}
            recipe = load_recipe(step["recipe"], {**step["set"], **overrides, "progress": False})
            recipe["models"] = {name: models[name] for name in MODELS}  # the recipe's replaced
            jobs.append(((horizon, seed), _in_garment(recipe, cfg["hidden"])))
    for cell, report in in_processes(_evaluate_job, jobs, int(cfg["workers"]), "finished runs"):
        reports[cell] = report
    return reports


def transfer_table(
    reports: Mapping[int, Mapping[str, Any]], target_points: float
) -> dict[str, Any]:
    """Per scenario and model, successes over every seed and arm, and the targets: (b) within
    ``target_points`` of (c), and the drop of (a) below (c)."""
    first = next(iter(reports.values()))
    scenarios = list(first["scenarios"])
    table: dict[str, Any] = {}
    for scenario in scenarios:
        row = {}
        for model in MODELS:
            success = [
                ok for r in reports.values() for ok in r["scenarios"][scenario][model]["success"]
            ]
            stops = sum(r["scenarios"][scenario][model]["safety_stops"] for r in reports.values())
            row[model] = {
                "successes": sum(success),
                "trials": len(success),
                "success_rate": sum(success) / len(success),
                "safety_stops": stops,
            }
        gap = 100 * (row["fitted"]["success_rate"] - row["hidden"]["success_rate"])
        fall = 100 * (row["shipped"]["success_rate"] - row["hidden"]["success_rate"])
        row["fitted_minus_hidden_points"] = gap
        row["shipped_minus_hidden_points"] = fall
        row["target_met"] = gap >= -target_points  # (b) above (c) is no failure
        table[scenario] = row
    return table


def format_transfer(report: Mapping[str, Any]) -> str:
    """``transfer.md``: the three rows per scenario, the targets and the wall times."""
    head = "| scenario, horizon | " + " | ".join(LABELS[m] for m in MODELS)
    head += " | (b) - (c) | (a) - (c) | target |"
    lines = [
        f"Closed loop in the hidden garment ({report['hidden']}), {report['participants']}, "
        f"seeds {report['seeds']}.",
        "",
        head,
        "|---|---:|---:|---:|---:|---:|---|",
    ]
    for scenario, row in report["table"].items():
        cells = [
            f"{row[m]['success_rate']:.1%} ({row[m]['successes']}/{row[m]['trials']})"
            for m in MODELS
        ]
        target = "met" if row["target_met"] else "not met"
        lines.append(
            f"| {scenario} | {' | '.join(cells)} | {row['fitted_minus_hidden_points']:+.1f} | "
            f"{row['shipped_minus_hidden_points']:+.1f} | {target} "
            f"(+-{report['target_points']:g} points) |"
        )
    lines += ["", "Fitted garment: " + json.dumps(report["fitted"]), "", "Wall time per stage [s]:"]
    lines += [f"- {name}: {wall:.0f}" for name, wall in report["stages_wall_s"].items()]
    return "\n".join(lines)


def run_transfer(cfg: Mapping[str, Any]) -> dict[str, Any]:
    """Runs (or resumes) the transfer experiment of ``cfg`` (module doc); writes and returns
    its report."""
    cfg = check_transfer_config(cfg)
    out = Path(cfg["out_dir"])
    out.mkdir(parents=True, exist_ok=True)
    _check_same_experiment(json.loads(json.dumps(cfg)), out)  # as JSON reads it back
    stages = _Stages(out)
    recordings = stages.run("record", _record, cfg, out)
    fitted = stages.run("fit", _fit, cfg, recordings, out)
    garments = {"fitted": fitted, "hidden": dict(cfg["hidden"])}
    datasets = stages.run("collect", _collect, cfg, garments, out)
    trained = stages.run("train", _train, cfg, datasets, out)
    models = {"shipped": dict(cfg["shipped"]), **trained}
    reports = stages.run("evaluate", _evaluate, cfg, models, out)
    first = next(iter(reports.values()))
    report = {
        "hidden": garments["hidden"],
        "fitted": fitted,
        "models": models,
        "datasets": datasets,
        "participants": first["participants"],
        "seeds": cfg["seeds"],
        "target_points": cfg["target_points"],
        "table": {},
        "stages_wall_s": stages.wall,
        "wall_s": sum(stages.wall.values()),
    }
    for horizon in cfg["horizon_steps"]:
        by_seed = {seed: reports[horizon, seed] for seed in cfg["seeds"]}
        for scenario, row in transfer_table(by_seed, cfg["target_points"]).items():
            report["table"][f"{scenario} {horizon * CONTROL_DT:.2f} s"] = row
    report["markdown"] = format_transfer(report)
    write_json(out / "transfer.json", report)
    plot_transfer(
        report["table"],
        {m: LABELS[m] for m in MODELS},
        out / "transfer.png",
        f"validation arms in the hidden garment, seeds {report['seeds']}",
    )
    (out / "transfer.md").write_text(report["markdown"] + "\n")
    return report


__all__ = ["check_transfer_config", "format_transfer", "run_transfer", "transfer_table"]
