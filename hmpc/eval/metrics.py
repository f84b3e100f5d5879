"""Held-out metrics for F, G and F o G: a JSON file, a markdown report and plots.

The held-out trials are the ``test`` split that each checkpoint's own recipe defines
(:func:`hmpc.train.split_trials`), recomputed on the same dataset (checked through the
dataset fingerprint). F o G is scored on trials held out from both models. ``split="val"``
scores the validation trials instead: compare candidate models there, so that the test split
is read once, for the model chosen.

- Estimator F: per-taxel MAE [N], MAE of the total arm force ||f||_1 [N], argmax-taxel
  accuracy on steps whose true total force exceeds 1 N. Baselines: the all-zero map and
  ridge regression from the current measurement (closed form, fitted on F's training split,
  clamped at 0 like F).
- Predictor G: RMSE per channel group (hmpc.keys.CHANNEL_GROUPS) 0.01, 0.05 and 0.2 s ahead,
  teacher-forced at every decision step. Baselines: persistence (x_{t+k} = x_t) and constant
  velocity (every channel extrapolated from its last 10 ms change; x_{t-1} = x_t at t = 0).
- F o G: force-map RMSE 0.2 s ahead through :class:`~hmpc.modules.HapticModel` exactly as the
  controller runs it (estimate every step, forecast + commit the executed action every
  decision). Baselines: persistence (F's estimate at t) and F over constant-velocity
  measurements; "F on true measurements" bounds what a perfect G would give.

Targets (reported, never assumed): F's total-force MAE <= 0.5 x ridge; G's force RMSE at
0.2 s <= 0.5 x persistence.

``hmpc evaluate`` reads ``recipes/evaluate.yaml`` (:func:`evaluate_from_recipe`).

Example:
    >>> from hmpc.eval.metrics import evaluate
    >>> results = evaluate("outputs/train/estimator/estimator.pt",
    ...                    "outputs/train/predictor/predictor.pt",
    ...                    "data/dressing", "outputs/eval")  # doctest: +SKIP
    >>> results["targets"]["estimator_total_force_mae"]["holds"]  # doctest: +SKIP
"""

from __future__ import annotations

import json
from pathlib import Path

import torch
from matplotlib.figure import Figure
from tensordict import TensorDict, TensorDictBase
from torchrl.modules import set_recurrent_mode

from hmpc.config import UserError, check_keys
from hmpc.data.dataset import (
    HELD,
    MAX_SKIPPED_SHARE,
    TARGET_MEASUREMENTS,
    check_skipped_share,
    dataset_fingerprint,
    decision_steps,
    fingerprint_size,
    held_blocks,
    load_dataset,
    split_trials,
)
from hmpc.keys import (
    ACTION,
    CHANNEL_GROUPS,
    CONTROL_DT,
    FORCE,
    FORCE_MAP,
    IS_INIT,
    MEASUREMENT,
    PREDICTED_MEASUREMENTS,
    VALID,
)
from hmpc.modules import (
    ForceMapEstimator,
    HapticModel,
    MeasurementPredictor,
    module_from_payload,
    read_checkpoint,
)

__all__ = [
    "HORIZONS_S",
    "RidgeRegression",
    "checkpoint_splits",
    "composed_metrics",
    "estimator_metrics",
    "evaluate",
    "evaluate_from_recipe",
    "predictor_metrics",
    "run_estimator",
    "run_predictor",
]

HORIZONS_S = (0.01, 0.05, 0.2)
CONTACT_THRESHOLD_N = 1.0
TARGET_RATIO = 0.5
EVAL_SPLITS = ("test", "val")
EVALUATE_KEYS = {"estimator", "predictor", "dataset", "out", "split"}


class RidgeRegression:
    """Closed-form ridge regression ``y = [x_std, 1] W`` (inputs standardised, bias unpenalised).

    Example:
        >>> import torch
        >>> x = torch.randn(200, 3)
        >>> ridge = RidgeRegression.fit(x, 2 * x[:, :1] + 1, penalty=1e-6)
        >>> bool(torch.allclose(ridge.predict(x), 2 * x[:, :1] + 1, atol=1e-4))
        True
    """

    def __init__(self, mean: torch.Tensor, std: torch.Tensor, weight: torch.Tensor) -> None:
        self.mean, self.std, self.weight = mean, std, weight

    @classmethod
    def fit(cls, x: torch.Tensor, y: torch.Tensor, penalty: float = 1.0) -> RidgeRegression:
        x, y = x.reshape(-1, x.shape[-1]).double(), y.reshape(-1, y.shape[-1]).double()
        mean, std = x.mean(0), x.std(0, correction=0).clamp_min(1e-8)
        design = torch.cat([(x - mean) / std, torch.ones(len(x), 1, dtype=x.dtype)], 1)
        reg = penalty * torch.eye(design.shape[1], dtype=x.dtype)
        reg[-1, -1] = 0.0
        weight = torch.linalg.solve(design.T @ design + reg, design.T @ y)
        return cls(mean, std, weight)

    def predict(self, x: torch.Tensor) -> torch.Tensor:
        flat = (x.reshape(-1, x.shape[-1]).double() - self.mean) / self.std
        design = torch.cat([flat, torch.ones(len(flat), 1, dtype=flat.dtype)], 1)
        return (design @ self.weight).to(x.dtype).reshape(*x.shape[:-1], -1)


# --- running the models --------------------------------------------------------------------
@torch.no_grad()
def run_estimator(
    estimator: ForceMapEstimator, measurement: torch.Tensor, batch_size: int = 256
) -> torch.Tensor:
    """F over whole trials (N, T, 13) in sequence mode -> force maps (N, T, 37)."""
    estimator.eval()
    outputs = []
    for chunk in measurement.split(batch_size):
        n, t = chunk.shape[:2]
        is_init = torch.zeros(n, t, 1, dtype=torch.bool)
        is_init[:, 0] = True
        td = TensorDict({MEASUREMENT: chunk, IS_INIT: is_init}, batch_size=[n, t])
        with set_recurrent_mode(True):
            outputs.append(estimator(td)[FORCE_MAP])
    return torch.cat(outputs)


@torch.no_grad()
def run_predictor(
    predictor: MeasurementPredictor, steps: TensorDict, batch_size: int = 256
) -> torch.Tensor:
    """G teacher-forced over decision steps (N, J) -> predicted measurements (N, J, 20, 13)."""
    predictor.eval()
    outputs = []
    for idx in torch.arange(steps.batch_size[0]).split(batch_size):
        with set_recurrent_mode(True):
            td = predictor(steps[idx].select(MEASUREMENT, ACTION, IS_INIT))
        outputs.append(td[PREDICTED_MEASUREMENTS])
    return torch.cat(outputs)


# --- metrics -------------------------------------------------------------------------------
def force_map_scores(pred: torch.Tensor, true: torch.Tensor) -> dict:
    """MAE per taxel, total-force MAE and argmax-taxel accuracy when ||f||_1 > 1 N."""
    pred, true = pred.reshape(-1, pred.shape[-1]), true.reshape(-1, true.shape[-1])
    per_taxel = (pred - true).abs().mean(0)
    total_true = true.sum(-1)
    contact = total_true > CONTACT_THRESHOLD_N
    hits = pred[contact].argmax(-1) == true[contact].argmax(-1)
    return {
        "per_taxel_mae_n": per_taxel.tolist(),
        "mean_taxel_mae_n": per_taxel.mean().item(),
        "total_force_mae_n": (pred.sum(-1) - total_true).abs().mean().item(),
        "contact_accuracy": hits.float().mean().item() if contact.any() else None,
        "n_contact_steps": int(contact.sum()),
    }


def estimator_metrics(
    estimator: ForceMapEstimator, train: TensorDictBase, test: TensorDictBase
) -> tuple[dict, torch.Tensor]:
    """Scores of F and its baselines on ``test`` trials; also returns F's maps (N, T, 37)."""
    pred = run_estimator(estimator, test[MEASUREMENT])
    ridge = RidgeRegression.fit(train[MEASUREMENT], train[FORCE_MAP])
    truth = test[FORCE_MAP]
    methods = {
        "model": pred,
        "ridge": ridge.predict(test[MEASUREMENT]).clamp_min(0.0),
        "zero": torch.zeros_like(truth),
    }
    return {name: force_map_scores(p, truth) for name, p in methods.items()}, pred


def _group_rmse(err: torch.Tensor) -> dict:
    """err (..., H, 13) -> {group: {horizon: rmse}} at HORIZONS_S."""
    out = {}
    for group, channels in CHANNEL_GROUPS.items():
        out[group] = {}
        for seconds in HORIZONS_S:
            k = round(seconds / CONTROL_DT) - 1
            out[group][f"{seconds:g}s"] = err[..., k, channels].pow(2).mean().sqrt().item()
    return out


def constant_velocity(x_t: torch.Tensor, x_prev: torch.Tensor, horizon: int) -> torch.Tensor:
    """x_t + k (x_t - x_prev) for k = 1..horizon: (..., 13) -> (..., horizon, 13)."""
    k = torch.arange(1, horizon + 1, dtype=x_t.dtype).unsqueeze(-1)
    return x_t.unsqueeze(-2) + k * (x_t - x_prev).unsqueeze(-2)


def predictor_metrics(
    predictor: MeasurementPredictor, test: TensorDictBase, steps: TensorDictBase | None = None
) -> tuple[dict, torch.Tensor]:
    """RMSE per channel group and horizon for G and baselines; also G's output (N, J, 20, 13).
    ``steps``: ``decision_steps(test, predictor.horizon)`` where the caller has it already."""
    if steps is None:
        steps = decision_steps(test, predictor.horizon)
    pred = run_predictor(predictor, steps)
    truth = steps[TARGET_MEASUREMENTS]
    x_t = steps[MEASUREMENT]
    x_prev = _previous(test[MEASUREMENT], predictor.horizon, x_t.shape[1])
    methods = {
        "model": pred,
        "persistence": x_t.unsqueeze(-2).expand_as(truth),
        "constant_velocity": constant_velocity(x_t, x_prev, predictor.horizon),
    }
    held = steps[HELD][..., 0]  # blocks the guard changed are not the action's result
    return {name: _group_rmse((p - truth)[held]) for name, p in methods.items()}, pred


def _previous(measurement: torch.Tensor, stride: int, n_steps: int) -> torch.Tensor:
    """x_{t-1} at decision steps t = 0, stride, ... (x_0 itself at t = 0)."""
    prev = measurement[:, stride - 1 : n_steps * stride - 1 : stride]
    return torch.cat([measurement[:, :1], prev], dim=1)[:, :n_steps]


@torch.no_grad()
def composed_metrics(
    model: HapticModel, test: TensorDictBase, horizon_steps: int = 20, batch_size: int = 256
) -> dict:
    """Force-map RMSE ``horizon_steps`` ahead of F o G and baselines, run as the controller does."""
    model.eval()
    errors: dict[str, list[torch.Tensor]] = {
        "model": [],
        "persistence": [],
        "constant_velocity": [],
        "estimator_on_true_measurements": [],
    }
    decision = model.predictor.horizon
    for idx in torch.arange(test.batch_size[0]).split(batch_size):
        x, a, truth = test[MEASUREMENT][idx], test[ACTION][idx], test[FORCE_MAP][idx]
        n, steps = x.shape[:2]
        held = held_blocks(a, decision)  # score only blocks the exploration guard left alone
        state = model.initial_state(n)
        for t in range(steps):
            force_map, state = model.estimate(x[:, t], state)
            if t % decision or t + horizon_steps >= steps:
                continue
            fc = model.forecast(x[:, t], state, a[:, t].unsqueeze(1), horizon_steps)
            prev = x[:, max(t - 1, 0)]
            cv = constant_velocity(x[:, t], prev, horizon_steps).unsqueeze(1)
            ahead = x[:, t + 1 : t + 1 + horizon_steps].unsqueeze(1)
            target = truth[:, t + horizon_steps]
            scored = held[:, t // decision]
            errors["model"].append((fc.force_map[:, 0] - target)[scored])
            errors["persistence"].append((force_map - target)[scored])
            errors["constant_velocity"].append(
                (model.estimate_ahead(cv, state)[:, 0] - target)[scored]
            )
            errors["estimator_on_true_measurements"].append(
                (model.estimate_ahead(ahead, state)[:, 0] - target)[scored]
            )
            state = model.commit(state, fc, torch.zeros(n, dtype=torch.long))
    return {
        "horizon_s": horizon_steps * CONTROL_DT,
        "force_map_rmse_n": {
            name: torch.cat(e).pow(2).mean().sqrt().item() for name, e in errors.items()
        },
    }


# --- the report ----------------------------------------------------------------------------
def checkpoint_splits(
    payload: dict, dataset: TensorDictBase, fingerprint: str | None = None
) -> tuple[dict[str, torch.Tensor], int]:
    """The train / val / test trials of ``dataset`` as the checkpoint ``payload`` saw them.

    A checkpoint trained on this very dataset gets its recipe's split. One trained on the
    first N trials of it (a collection resumed to more trials reproduces the first N exactly,
    same seeds) gets its recipe's split of those N, and every valid trial after them joins its
    test split: it never saw them. Any other dataset is an error (its held-out trials are
    unknown). Returns the splits (dataset indices) and N.
    """
    trained_on = payload["dataset_fingerprint"]
    fingerprint = fingerprint or dataset_fingerprint(dataset)
    n = dataset.batch_size[0]
    if trained_on != fingerprint:
        size = fingerprint_size(trained_on)
        if not (
            size is not None
            and size[0] < n
            and size[1] == dataset[MEASUREMENT].shape[1]
            and dataset_fingerprint(dataset[: size[0]]) == trained_on
        ):
            raise UserError(
                f"{payload['kind']} checkpoint was trained on {trained_on}, not on this dataset "
                f"({fingerprint}) nor on its first trials: its held-out split is unknown"
            )
        n = size[0]
    splits = split_trials(dataset[:n], **payload["recipe"]["split"])
    later = n + dataset[VALID][n:].nonzero().squeeze(1)
    splits["test"] = torch.cat([splits["test"], later])
    return splits, n


def evaluate(
    estimator_path: str | Path | None,
    predictor_path: str | Path | None,
    dataset: TensorDictBase | str | Path,
    out_dir: str | Path,
    n_plot_trials: int = 3,
    split: str = "test",
) -> dict:
    """Score checkpoints on their held-out trials; write ``metrics.json``, ``report.md``, plots.

    Either path may be ``None`` (F o G needs both). ``split`` is ``"test"`` (the held-out
    report) or ``"val"`` (model selection). Returns the metrics dict.
    """
    if estimator_path is None and predictor_path is None:
        raise UserError("evaluate needs an estimator and/or a predictor checkpoint")
    if split not in EVAL_SPLITS:
        raise UserError(f"unknown split {split!r}; expected one of {EVAL_SPLITS}")
    if not isinstance(dataset, TensorDictBase):
        dataset = load_dataset(dataset)
    fingerprint = dataset_fingerprint(dataset)
    out_dir = Path(out_dir)
    (out_dir / "plots").mkdir(parents=True, exist_ok=True)
    results: dict = {
        "dataset_fingerprint": fingerprint,
        "split": split,
        "dataset_trials": dataset.batch_size[0],
        "trained_on_trials": {},
        "n_test_trials": {},
        "targets": {},
    }
    plots: list[str] = []
    models, tests = {}, {}
    for kind, path in (("estimator", estimator_path), ("predictor", predictor_path)):
        if path is None:
            continue
        payload = read_checkpoint(path)
        splits, results["trained_on_trials"][kind] = checkpoint_splits(
            payload, dataset, fingerprint
        )
        if len(splits[split]) == 0:
            raise UserError(
                f"{kind} recipe has split.{split}_fraction = 0: no {split} trials to score"
            )
        try:
            models[kind] = module_from_payload(payload, kind).eval()
        except ValueError as err:  # the wrong kind of model, or a mismatched one
            raise UserError(f"{path}: {err}") from None
        tests[kind] = splits
        results["n_test_trials"][kind] = len(splits[split])

    if "estimator" in models:
        splits = tests["estimator"]
        test = dataset[splits[split]]
        scores, maps = estimator_metrics(models["estimator"], dataset[splits["train"]], test)
        results["estimator"] = scores
        results["targets"]["estimator_total_force_mae"] = _target(
            scores["model"]["total_force_mae_n"], scores["ridge"]["total_force_mae_n"], "ridge"
        )
        plots += _plot_force_maps(test[FORCE_MAP], maps, splits[split], out_dir, n_plot_trials)
    if "predictor" in models:
        splits = tests["predictor"]
        test = dataset[splits[split]]
        steps = decision_steps(test, models["predictor"].horizon)
        skipped = check_skipped_share(
            steps, MAX_SKIPPED_SHARE, f"the {split} trials of the dataset"
        )
        scores, pred = predictor_metrics(models["predictor"], test, steps)
        results["predictor"] = scores
        results["predictor_skipped_block_share"] = skipped
        results["targets"]["predictor_force_rmse_0.2s"] = _target(
            scores["model"]["force"]["0.2s"], scores["persistence"]["force"]["0.2s"], "persistence"
        )
        plots += _plot_gripper_force(test[MEASUREMENT], pred, splits[split], out_dir, n_plot_trials)
    if len(models) == 2:
        both = tests["estimator"][split][
            torch.isin(tests["estimator"][split], tests["predictor"][split])
        ]
        results["n_test_trials"]["composed"] = len(both)
        if len(both):
            model = HapticModel(models["estimator"], models["predictor"])
            results["composed"] = composed_metrics(model, dataset[both])

    (out_dir / "metrics.json").write_text(json.dumps(results, indent=2))
    (out_dir / "report.md").write_text(_markdown(results, plots))
    return results


def evaluate_from_recipe(recipe: dict) -> dict:
    """``hmpc evaluate``: :func:`evaluate` of the recipe's checkpoints (``estimator``,
    ``predictor``; either may be null) on ``dataset`` (a collection directory or a list, as
    trained on), written to ``out``; ``split`` is ``test`` or ``val``."""
    check_keys(recipe, EVALUATE_KEYS, "evaluate")
    if recipe["dataset"] is None:
        raise UserError("evaluate: no dataset: give --dataset DIR [DIR ...] or set dataset")
    return evaluate(
        recipe["estimator"],
        recipe["predictor"],
        load_dataset(recipe["dataset"]),
        recipe["out"],
        split=recipe["split"],
    )


def _target(value: float, baseline: float, name: str) -> dict:
    return {
        "value": value,
        "baseline": name,
        "baseline_value": baseline,
        "ratio": value / baseline if baseline > 0 else None,
        "threshold_ratio": TARGET_RATIO,
        "holds": bool(value <= TARGET_RATIO * baseline),
    }


def _plot_force_maps(truth, pred, trial_ids, out_dir: Path, n: int) -> list[str]:
    names = []
    for i in range(min(n, len(truth))):
        fig = Figure(figsize=(8, 5), constrained_layout=True)
        axes = fig.subplots(2, 1, sharex=True)
        vmax = max(truth[i].max().item(), pred[i].max().item(), 1e-6)
        seconds = truth.shape[1] * CONTROL_DT
        for ax, data, title in ((axes[0], truth[i], "true"), (axes[1], pred[i], "estimated (F)")):
            image = ax.imshow(
                data.T.numpy(),
                aspect="auto",
                origin="lower",
                vmin=0,
                vmax=vmax,
                extent=(0, seconds, -0.5, data.shape[1] - 0.5),
                cmap="magma",
            )
            ax.set_ylabel("taxel")
            ax.set_title(f"trial {int(trial_ids[i])}: {title} force map [N]")
        axes[1].set_xlabel("time [s]")
        fig.colorbar(image, ax=axes, label="N")
        name = f"plots/force_map_trial_{int(trial_ids[i])}.png"
        fig.savefig(out_dir / name, dpi=80)
        names.append(name)
    return names


def _plot_gripper_force(measurement, pred, trial_ids, out_dir: Path, n: int) -> list[str]:
    names = []
    horizon = pred.shape[2]
    for i in range(min(n, len(measurement))):
        fig = Figure(figsize=(8, 3), constrained_layout=True)
        ax = fig.subplots()
        steps = measurement.shape[1]
        time = torch.arange(steps) * CONTROL_DT
        ax.plot(time.numpy(), measurement[i, :, FORCE].norm(dim=-1).numpy(), "k", label="true")
        for j in range(pred.shape[1]):
            seg = torch.arange(j * horizon + 1, (j + 1) * horizon + 1) * CONTROL_DT
            ax.plot(
                seg.numpy(),
                pred[i, j, :, FORCE].norm(dim=-1).numpy(),
                color="C1",
                lw=1,
                label="predicted (G, 0.01-0.2 s ahead)" if j == 0 else None,
            )
        ax.set_xlabel("time [s]")
        ax.set_ylabel("|f| gripper [N]")
        ax.set_title(f"trial {int(trial_ids[i])}: gripper force")
        ax.legend(loc="upper left")
        name = f"plots/gripper_force_trial_{int(trial_ids[i])}.png"
        fig.savefig(out_dir / name, dpi=80)
        names.append(name)
    return names


def _fmt(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.4g}"


def _markdown(results: dict, plots: list[str]) -> str:
    title = "Held-out model metrics" if results["split"] == "test" else "Validation metrics"
    lines = [f"# {title}", "", f"Dataset: `{results['dataset_fingerprint']}`  "]
    n_total = results["dataset_trials"]
    for kind, n in results["trained_on_trials"].items():
        if n < n_total:
            lines.append(
                f"{kind} was trained on the first {n} of these {n_total} trials; the "
                f"{n_total - n} after them are among its test trials.  "
            )
    lines.append(
        f"{results['split']} trials: "
        + ", ".join(f"{k} {v}" for k, v in results["n_test_trials"].items())
        + "\n"
    )
    if results["targets"]:
        lines += ["## Targets", ""]
        for name, t in results["targets"].items():
            verdict = "holds" if t["holds"] else "does NOT hold"
            lines.append(
                f"- `{name}`: {_fmt(t['value'])} vs {t['baseline']} {_fmt(t['baseline_value'])} "
                f"(ratio {_fmt(t['ratio'])}, target <= {t['threshold_ratio']}): **{verdict}**"
            )
        lines.append("")
    if "estimator" in results:
        lines += [
            "## Estimator F",
            "",
            "| method | mean taxel MAE [N] | total force MAE [N] | contact accuracy (>1 N) |",
            "|---|---|---|---|",
        ]
        for name, s in results["estimator"].items():
            lines.append(
                f"| {name} | {_fmt(s['mean_taxel_mae_n'])} | {_fmt(s['total_force_mae_n'])} "
                f"| {_fmt(s['contact_accuracy'])} |"
            )
        lines.append("")
    if "predictor" in results:
        horizons = [f"{s:g}s" for s in HORIZONS_S]
        lines += [
            "## Predictor G (RMSE, teacher-forced per decision step)",
            "",
            "| method | group | " + " | ".join(horizons) + " |",
            "|---|---|" + "---|" * len(horizons),
        ]
        for name, groups in results["predictor"].items():
            for group, values in groups.items():
                cells = " | ".join(_fmt(values[h]) for h in horizons)
                lines.append(f"| {name} | {group} | {cells} |")
        share = results["predictor_skipped_block_share"]
        lines += ["", f"Skipped: {share:.1%} of the blocks (the action changed mid-block).", ""]
    if "composed" in results:
        composed = results["composed"]
        lines += [
            f"## F o G force map, {composed['horizon_s']:g} s ahead",
            "",
            "| method | RMSE [N] |",
            "|---|---|",
        ]
        for name, value in composed["force_map_rmse_n"].items():
            lines.append(f"| {name} | {_fmt(value)} |")
        lines.append("")
    if plots:
        lines += ["## Plots", ""] + [f"![{p}]({p})" for p in plots] + [""]
    return "\n".join(lines)
