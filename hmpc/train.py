"""Training loops for the estimator F and the predictor G.

The data it reads is described in :mod:`hmpc.data.dataset`.

Training data
-------------
F learns on whole trials (mini-batches of ``(B, T)`` sequences, LSTM in recurrent mode) to map
measurements to the force map at the same step. G learns on decision-step sequences: for each
trial, step j gives ``(x_{20j}, a_{20j})`` and the targets ``x_{20j+1..20j+20}``; the last block
has no full target and is dropped, so a trial gives ``T / 20 - 1`` decision steps. Losses are
mean squared errors in normalised units (force map per taxel; measurement change per step
ahead and channel), with normalisers fitted on the training split only.

Outputs in ``out_dir``: ``<kind>.pt`` (best validation checkpoint, see
:mod:`hmpc.modules.checkpoint`), ``train_state.pt`` (rewritten every epoch; a later run with
the same recipe resumes from it), ``log.jsonl`` (one record per epoch) and ``wandb/`` (offline).

Example:
    >>> from hmpc.train import default_config
    >>> config = default_config("estimator")
    >>> config["model"]["hidden_size"], config["train"]["patience"]
    (50, 15)
"""

from __future__ import annotations

import copy
import json
import math
import os
import time
from collections.abc import Mapping
from pathlib import Path

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.modules import set_recurrent_mode
from tqdm.auto import tqdm

from hmpc.config import UserError, load_recipe
from hmpc.data.dataset import (
    HELD,
    MAX_SKIPPED_SHARE,
    TARGET_MEASUREMENTS,
    check_dataset,
    check_skipped_share,
    dataset_fingerprint,
    decision_steps,
    held_out_trials,
    load_dataset,
    split_trials,
)
from hmpc.keys import (
    ACTION,
    ACTION_DIM,
    ANTHROPOMETRY,
    CHANNEL_GROUPS,
    FORCE,
    FORCE_MAP,
    IS_INIT,
    MEAS_DIM,
    MEASUREMENT,
    N_TAXELS,
)
from hmpc.modules import (
    DELTA_NORMALIZED,
    FORCE_MAP_NORMALIZED,
    ForceMapEstimator,
    MeasurementPredictor,
    Normalizer,
    checkpoint_payload,
    module_from_payload,
    read_checkpoint,
    save_checkpoint,
)
from hmpc.runtime.participants import load_participants

__all__ = [
    "TARGET_FORCE_MAP",
    "default_config",
    "estimator_sequences",
    "recipe_defaults",
    "resolve_config",
    "train_estimator",
    "train_from_recipe",
    "train_predictor",
]

# Targets live under their own keys: the modules write FORCE_MAP/PREDICTED_MEASUREMENTS.
TARGET_FORCE_MAP = "target_force_map"  # (T, 37) in estimator sequences
_STATE_FORMAT = "hmpc.training.state/1"
_KINDS = ("estimator", "predictor")
# Recipe keys that are not training settings (not stored in the checkpoint's recipe).
_RECIPE_PATHS = ("kind", "dataset", "out_dir", "held_out_participants")
# Keys a resumed run may change (stopping rule and logging); anything else must match.
_RESUMABLE = {"train.max_epochs", "train.patience", "train.resume", "log"}


# --- configuration -------------------------------------------------------------------------
def default_config(kind: str) -> dict:
    """Every training setting with its default; recipes override a subset."""
    _check_kind(kind)
    return {
        "seed": 0,  # weight init and mini-batch order
        # A checkpoint of the same kind and architecture to fine-tune (its weights and
        # normalisers, e.g. after a change of physics); None: fresh weights.
        "init_from": None,
        "device": "cpu",
        "model": {
            "hidden_size": 50,
            "num_layers": 3,
            "input_std_floor": 1.0e-3,  # measurement/action units
            # force map [N] for F, measurement change for G
            "target_std_floor": 5.0e-2 if kind == "estimator" else 1.0e-3,
            **({"dropout": 0.0} if kind == "predictor" else {}),  # between LSTM layers
        },
        "split": {
            "val_fraction": 0.1,
            "test_fraction": 0.1,
            "by_participant": False,
            "anthropometry_groups": 0,
            "seed": 0,
        },
        "optim": {"lr": 1.0e-3, "weight_decay": 0.0, "batch_size": 32, "grad_clip": 1.0},
        "train": {"max_epochs": 200, "patience": 15, "min_delta": 0.0, "resume": True},
        "log": {"logger": "wandb", "exp_name": kind, "progress": True},
        # Relative weight of each channel group in G's loss (normalised units): the planner
        # reads G's forces (through F), so the recipe may stress them.
        **(
            {
                "loss": {
                    "channel_weights": {name: 1.0 for name in CHANNEL_GROUPS},
                    # kappa: extra weight on forecasting the gripper's |F| too LOW (an expectile
                    # of the force's size); 0: the paper's plain MSE.
                    "force_underforecast_weight": 0.0,
                    # G skips blocks whose action changed mid-block; more than this share of
                    # them in the training data is refused (hmpc.data.dataset).
                    "max_skipped_blocks": MAX_SKIPPED_SHARE,
                }
            }
            if kind == "predictor"
            else {}
        ),
    }


def resolve_config(kind: str, config: Mapping | None = None) -> dict:
    """Merge ``config`` over :func:`default_config`; unknown keys and bad values raise."""
    resolved = default_config(kind)
    _merge(resolved, dict(config or {}), prefix="")
    _check_values(resolved)
    return resolved


def _merge(base: dict, update: Mapping, prefix: str) -> None:
    for key, value in update.items():
        name = f"{prefix}{key}"
        if key not in base:
            raise UserError(f"unknown config key {name!r}")
        default = base[key]
        if default is None:  # an optional path (init_from): a string or null
            if value is not None and not isinstance(value, str):
                raise UserError(f"config key {name!r} must be a path or null, got {value!r}")
            base[key] = value
            continue
        if isinstance(default, dict):
            if not isinstance(value, Mapping):
                raise UserError(f"config key {name!r} must be a mapping, got {value!r}")
            _merge(default, value, prefix=f"{name}.")
            continue
        if isinstance(default, bool):
            ok = isinstance(value, bool)
        elif isinstance(default, int):
            ok = isinstance(value, int) and not isinstance(value, bool)
        elif isinstance(default, float):
            ok = isinstance(value, (int, float)) and not isinstance(value, bool)
            value = float(value) if ok else value
        else:
            ok = isinstance(value, type(default))
        if not ok:
            raise UserError(f"config key {name!r} must be {type(default).__name__}, got {value!r}")
        base[key] = value


def _check_values(c: dict) -> None:
    checks = {
        "model.hidden_size": c["model"]["hidden_size"] >= 1,
        "model.num_layers": c["model"]["num_layers"] >= 1,
        "model.input_std_floor": c["model"]["input_std_floor"] > 0,
        "model.target_std_floor": c["model"]["target_std_floor"] > 0,
        "split.val_fraction": 0 < c["split"]["val_fraction"] < 1,
        "split.test_fraction": 0 <= c["split"]["test_fraction"] < 1,
        "split.anthropometry_groups": c["split"]["anthropometry_groups"] >= 0,
        "optim.lr": c["optim"]["lr"] > 0,
        "optim.weight_decay": c["optim"]["weight_decay"] >= 0,
        "optim.batch_size": c["optim"]["batch_size"] >= 1,
        "optim.grad_clip": c["optim"]["grad_clip"] > 0,
        "train.max_epochs": c["train"]["max_epochs"] >= 1,
        "train.patience": c["train"]["patience"] >= 1,
        "train.min_delta": c["train"]["min_delta"] >= 0,
        "log.logger": c["log"]["logger"] in ("wandb", "none"),
    }
    if "dropout" in c["model"]:  # the predictor's
        checks["model.dropout"] = 0 <= c["model"]["dropout"] < 1
    if "max_skipped_blocks" in c.get("loss", {}):
        checks["loss.max_skipped_blocks"] = 0 <= c["loss"]["max_skipped_blocks"] <= 1
    if "force_underforecast_weight" in c.get("loss", {}):
        kappa = c["loss"]["force_underforecast_weight"]
        checks["loss.force_underforecast_weight"] = 0 <= kappa < float("inf")
    for group, weight in c.get("loss", {}).get("channel_weights", {}).items():
        checks[f"loss.channel_weights.{group}"] = 0 <= weight < float("inf")
    for name, ok in checks.items():
        if not ok:
            node = c
            for part in name.split("."):
                node = node[part]
            raise UserError(f"config key {name!r} has an invalid value {node!r}")
    weights = c.get("loss", {}).get("channel_weights", {})
    if weights and not any(w > 0 for w in weights.values()):
        raise UserError("loss.channel_weights needs at least one weight > 0")
    if c["split"]["by_participant"] and c["split"]["anthropometry_groups"]:
        raise UserError("split.by_participant and split.anthropometry_groups exclude each other")
    if c["split"]["val_fraction"] + c["split"]["test_fraction"] >= 1:
        raise UserError("split.val_fraction + split.test_fraction must be < 1")


def recipe_defaults(recipe: Mapping) -> dict:
    """The complete training recipe of ``recipe``'s ``kind``: its paths (``kind``, ``dataset``,
    ``out_dir``, ``held_out_participants``; none set) and :func:`default_config`, the
    ``defaults`` of :func:`~hmpc.config.load_recipe` for ``hmpc train``."""
    if recipe.get("kind") is None:
        raise UserError(f"the training recipe is missing 'kind' (one of {list(_KINDS)})")
    return {
        **dict.fromkeys(_RECIPE_PATHS),
        "kind": recipe["kind"],
        **default_config(recipe["kind"]),
    }


def train_from_recipe(recipe: Mapping | str | Path, overrides: Mapping | None = None) -> Path:
    """Train what a recipe describes; returns the best checkpoint's path.

    The recipe holds ``kind`` (estimator | predictor), ``dataset`` (a chunk directory or a
    list of them, see :func:`~hmpc.data.dataset.load_dataset`), ``out_dir`` (paths relative to
    the working directory), optionally ``held_out_participants`` (a participants file: a
    dataset with a trial on one of its arms is refused) and any :func:`default_config`
    sections (the others keep their defaults, :func:`recipe_defaults`). ``overrides`` follow
    :func:`hmpc.config.apply_overrides`, e.g. ``{"train.max_epochs": 5}``.
    """
    config = load_recipe(recipe, overrides, recipe_defaults)
    paths = {key: config.pop(key) for key in _RECIPE_PATHS}
    for key in ("dataset", "out_dir"):
        if paths[key] is None:
            raise UserError(f"{recipe}: the recipe is missing {key!r}")
    _check_kind(paths["kind"])  # also a --set kind=...
    task = _TASKS[paths["kind"]]
    return _fit(task, config, paths["dataset"], paths["out_dir"], paths["held_out_participants"])


def _refuse_held_out(dataset: TensorDictBase, participants_path: str | Path) -> None:
    """:class:`UserError` if a trial of ``dataset`` is on an arm of the participants file."""
    if ANTHROPOMETRY not in dataset.keys():
        raise UserError(
            f"held_out_participants: the dataset has no {ANTHROPOMETRY!r} entry, so its arms "
            "cannot be checked (set held_out_participants: null to train anyway)"
        )
    arms = [
        a
        for which in load_recipe(participants_path)
        for a in load_participants(participants_path, which)
    ]
    held = held_out_trials(dataset, arms)
    if len(held):
        raise UserError(
            f"dataset trial {int(held[0])} is on an arm of {participants_path} ({len(held)} "
            "trials in all): those participants are held out from training"
        )


# --- data ----------------------------------------------------------------------------------
def estimator_sequences(dataset: TensorDictBase) -> TensorDict:
    """Whole trials ``(N, T)``: ``MEASUREMENT``, ``TARGET_FORCE_MAP``, ``IS_INIT`` (set at t=0)."""
    n, t = dataset[MEASUREMENT].shape[:2]
    is_init = torch.zeros(n, t, 1, dtype=torch.bool)
    is_init[:, 0] = True
    return TensorDict(
        {MEASUREMENT: dataset[MEASUREMENT], TARGET_FORCE_MAP: dataset[FORCE_MAP], IS_INIT: is_init},
        batch_size=[n, t],
    )


# --- the two tasks -------------------------------------------------------------------------
class _EstimatorTask:
    kind = "estimator"

    @staticmethod
    def sequences(dataset: TensorDictBase) -> TensorDict:
        return estimator_sequences(dataset)

    @staticmethod
    def build(config: dict, train: TensorDict) -> ForceMapEstimator:
        model = config["model"]
        return ForceMapEstimator(
            Normalizer.from_data(train[MEASUREMENT], (MEAS_DIM,), model["input_std_floor"]),
            Normalizer.from_data(train[TARGET_FORCE_MAP], (N_TAXELS,), model["target_std_floor"]),
            hidden_size=model["hidden_size"],
            num_layers=model["num_layers"],
        )

    @staticmethod
    def loss(module: ForceMapEstimator, batch: TensorDict, config: dict) -> torch.Tensor:
        with set_recurrent_mode(True):
            out = module(batch)
        target = module.force_map_normalizer.normalize(batch[TARGET_FORCE_MAP])
        return torch.nn.functional.mse_loss(out[FORCE_MAP_NORMALIZED], target)


class _PredictorTask:
    kind = "predictor"

    @staticmethod
    def sequences(dataset: TensorDictBase) -> TensorDict:
        return decision_steps(dataset)

    @staticmethod
    def build(config: dict, train: TensorDict) -> MeasurementPredictor:
        model = config["model"]
        delta = train[TARGET_MEASUREMENTS] - train[MEASUREMENT].unsqueeze(-2)
        horizon = delta.shape[-2]
        return MeasurementPredictor(
            Normalizer.from_data(train[MEASUREMENT], (MEAS_DIM,), model["input_std_floor"]),
            Normalizer.from_data(train[ACTION], (ACTION_DIM,), model["input_std_floor"]),
            Normalizer.from_data(delta, (horizon, MEAS_DIM), model["target_std_floor"]),
            hidden_size=model["hidden_size"],
            num_layers=model["num_layers"],
            dropout=model["dropout"],
            horizon=horizon,
        )

    @staticmethod
    def loss(module: MeasurementPredictor, batch: TensorDict, config: dict) -> torch.Tensor:
        with set_recurrent_mode(True):
            out = module(batch)
        delta = batch[TARGET_MEASUREMENTS] - batch[MEASUREMENT].unsqueeze(-2)
        target = module.delta_normalizer.normalize(delta)
        weights = torch.ones(MEAS_DIM, device=delta.device)
        for name, weight in config["loss"]["channel_weights"].items():
            weights[CHANNEL_GROUPS[name]] = weight
        squared = (out[DELTA_NORMALIZED] - target).square() * weights
        # Blocks in which the guard changed the action carry the LSTM's state on but no loss.
        held = batch[HELD].unsqueeze(-1).to(squared.dtype)  # (B, J, 1, 1)
        scored = held.sum().clamp_min(1.0) * squared.shape[-2] * squared.shape[-1]
        loss = (squared * held).sum() / scored / weights.mean()
        kappa = config["loss"]["force_underforecast_weight"]
        if kappa > 0:
            # The mean forecast of a rise that only some states lead to is too low (the elbow's
            # place differs per arm); this asymmetric term makes G forecast |F| on the high side.
            now = batch[MEASUREMENT][..., FORCE].unsqueeze(-2)
            forecast = module.delta_normalizer.denormalize(out[DELTA_NORMALIZED])[..., FORCE]
            short = (now + delta[..., FORCE]).norm(dim=-1) - (now + forecast).norm(dim=-1)
            unit = module.delta_normalizer.std[..., FORCE].mean(-1)  # (H,) N
            under = (short.clamp_min(0) / unit).square() * held[..., 0]
            loss = loss + kappa * under.sum() / (held.sum().clamp_min(1.0) * under.shape[-1])
        return loss


def train_estimator(
    config: Mapping, dataset: TensorDictBase | str | Path, out_dir: str | Path
) -> Path:
    """Fit F (see module doc); returns the path of the best checkpoint ``out_dir/estimator.pt``.

    Example:
        >>> path = train_estimator({"train": {"max_epochs": 50}}, "data/dressing",
        ...                        "outputs/train/estimator")  # doctest: +SKIP
    """
    return _fit(_EstimatorTask, config, dataset, out_dir)


def train_predictor(
    config: Mapping, dataset: TensorDictBase | str | Path, out_dir: str | Path
) -> Path:
    """Fit G (see module doc); returns the path of the best checkpoint ``out_dir/predictor.pt``."""
    return _fit(_PredictorTask, config, dataset, out_dir)


def _warm_start(module: torch.nn.Module, path: str) -> torch.nn.Module:
    """``module``'s architecture with the weights and normalisers of the checkpoint at ``path``.

    The normalisers come with the weights, so training starts from exactly the function the
    checkpoint computes; only the training settings (dropout included) are this recipe's.
    """
    payload = read_checkpoint(path)
    if payload["kind"] != module.kind:
        raise UserError(
            f"init_from: {path} holds a {payload['kind']} checkpoint; this recipe trains the "
            f"{module.kind}"
        )
    theirs = {k: v for k, v in payload["config"].items() if k != "dropout"}
    ours = {k: v for k, v in module.config.items() if k != "dropout"}
    if theirs != ours:
        differ = sorted(k for k in ours.keys() | theirs.keys() if ours.get(k) != theirs.get(k))
        raise UserError(
            f"init_from: {path} has {', '.join(f'{k}={theirs.get(k)}' for k in differ)}, this "
            f"recipe and data give {', '.join(f'{k}={ours.get(k)}' for k in differ)}"
        )
    return module_from_payload({**payload, "config": dict(module.config)}, module.kind)


# --- the loop ------------------------------------------------------------------------------
_Task = type[_EstimatorTask] | type[_PredictorTask]
_TASKS: dict[str, _Task] = {task.kind: task for task in (_EstimatorTask, _PredictorTask)}


def _fit(
    task: _Task,
    config: Mapping,
    dataset: TensorDictBase | str | Path,
    out_dir: str | Path,
    held_out_participants: str | Path | None = None,
) -> Path:
    config = resolve_config(task.kind, config)  # a bad setting is named before data is read
    if not isinstance(dataset, TensorDictBase):
        dataset = load_dataset(dataset)
    if held_out_participants is not None:
        _refuse_held_out(dataset, held_out_participants)
    check_dataset(dataset)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    best_path, state_path = out_dir / f"{task.kind}.pt", out_dir / "train_state.pt"
    fingerprint = dataset_fingerprint(dataset)
    recipe = {"kind": task.kind, **config}
    splits = split_trials(dataset, **config["split"])
    sequences = task.sequences(dataset)
    train, val = sequences[splits["train"]], sequences[splits["val"]]
    skipped = None
    if HELD in sequences.keys():
        used = torch.cat([splits["train"], splits["val"]])
        skipped = check_skipped_share(
            sequences[used], config["loss"]["max_skipped_blocks"], f"{task.kind} training data"
        )
    device = torch.device(config["device"])

    resume = None
    if config["train"]["resume"] and state_path.exists():
        resume = _load_train_state(state_path, task.kind, config, fingerprint)
    torch.manual_seed(config["seed"])
    if resume is None:
        module = task.build(config, train)
        if config["init_from"] is not None:
            module = _warm_start(module, config["init_from"])
    else:
        module = module_from_payload(resume["model"], task.kind)
    module = module.to(device)
    optimizer = torch.optim.Adam(
        module.parameters(), lr=config["optim"]["lr"], weight_decay=config["optim"]["weight_decay"]
    )
    generator = torch.Generator().manual_seed(config["seed"])
    epoch, best, bad_epochs = 0, math.inf, 0
    if resume is not None:
        optimizer.load_state_dict(resume["optimizer"])
        generator.set_state(resume["generator"])
        epoch, best, bad_epochs = resume["epoch"], resume["best_val_loss"], resume["bad_epochs"]
    max_epochs, patience = config["train"]["max_epochs"], config["train"]["patience"]
    if epoch >= max_epochs or bad_epochs >= patience:
        return best_path

    log = _RunLog(out_dir, config, recipe, fresh=resume is None)
    bar = tqdm(
        total=max_epochs,
        initial=epoch,
        desc=f"train {task.kind}",
        disable=not config["log"]["progress"],
    )
    try:
        while epoch < max_epochs and bad_epochs < patience:
            start = time.perf_counter()
            train_loss = _train_epoch(task, module, optimizer, train, config, generator, device)
            val_loss = _evaluate(task, module, val, config, device)
            if not (math.isfinite(train_loss) and math.isfinite(val_loss)):
                raise RuntimeError(
                    f"{task.kind} training diverged at epoch {epoch + 1}: "
                    f"train loss {train_loss}, val loss {val_loss}"
                )
            epoch += 1
            improved = val_loss < best - config["train"]["min_delta"]
            if improved:
                best, bad_epochs = val_loss, 0
                save_checkpoint(best_path, module, recipe=recipe, dataset_fingerprint=fingerprint)
            else:
                bad_epochs += 1
            _save_train_state(
                state_path,
                module,
                optimizer,
                generator,
                recipe,
                fingerprint,
                epoch,
                best,
                bad_epochs,
            )
            log.write(
                {
                    "epoch": epoch,
                    "train_loss": train_loss,
                    "val_loss": val_loss,
                    "best_val_loss": best,
                    "improved": improved,
                    "epoch_time_s": time.perf_counter() - start,
                    **({} if skipped is None else {"skipped_block_share": skipped}),
                }
            )
            bar.update(1)
            bar.set_postfix(train=f"{train_loss:.4f}", val=f"{val_loss:.4f}")
    finally:
        bar.close()
        log.close()
    return best_path


def _train_epoch(
    task: _Task,
    module: torch.nn.Module,
    optimizer: torch.optim.Optimizer,
    train: TensorDict,
    config: dict,
    generator: torch.Generator,
    device: torch.device,
) -> float:
    module.train()
    batch_size = config["optim"]["batch_size"]
    order = torch.randperm(train.batch_size[0], generator=generator)
    total, count = 0.0, 0
    batches = order.split(batch_size)
    for idx in tqdm(batches, leave=False, desc="batches", disable=not config["log"]["progress"]):
        batch = train[idx].to(device)
        loss = task.loss(module, batch, config)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(module.parameters(), config["optim"]["grad_clip"])
        optimizer.step()
        total += loss.item() * len(idx)
        count += len(idx)
    return total / count


@torch.no_grad()
def _evaluate(
    task: _Task, module: torch.nn.Module, data: TensorDict, config: dict, device: torch.device
) -> float:
    module.eval()
    total = 0.0
    for idx in torch.arange(data.batch_size[0]).split(config["optim"]["batch_size"]):
        total += task.loss(module, data[idx].to(device), config).item() * len(idx)
    return total / data.batch_size[0]


def _save_train_state(
    path: Path,
    module: torch.nn.Module,
    optimizer: torch.optim.Optimizer,
    generator: torch.Generator,
    recipe: dict,
    fingerprint: str,
    epoch: int,
    best: float,
    bad_epochs: int,
) -> None:
    state = {
        "format": _STATE_FORMAT,
        "recipe": recipe,
        "dataset_fingerprint": fingerprint,
        "epoch": epoch,
        "best_val_loss": best,
        "bad_epochs": bad_epochs,
        "model": checkpoint_payload(module, recipe, fingerprint),
        "optimizer": optimizer.state_dict(),
        "generator": generator.get_state(),
    }
    tmp = path.with_name(path.name + ".tmp")
    torch.save(state, tmp)
    os.replace(tmp, path)  # atomic: an interrupted run loses at most the epoch in progress


def _load_train_state(path: Path, kind: str, config: dict, fingerprint: str) -> dict:
    state = torch.load(path, map_location="cpu", weights_only=True)
    if state.get("format") != _STATE_FORMAT:
        raise UserError(f"{path} is not an hmpc training state")
    if state["dataset_fingerprint"] != fingerprint:
        raise UserError(
            f"cannot resume from {path}: it was trained on dataset {state['dataset_fingerprint']}, "
            f"this run has {fingerprint}; use a new out_dir or train.resume=false"
        )
    differ = _differing_keys(state["recipe"], {"kind": kind, **config})
    if differ:
        raise UserError(
            f"cannot resume from {path}: recipe keys differ {differ}; "
            "use a new out_dir or train.resume=false"
        )
    return state


def _differing_keys(old: dict, new: dict, prefix: str = "") -> list[str]:
    differ = []
    for key in sorted(set(old) | set(new)):
        name = f"{prefix}{key}"
        if name in _RESUMABLE:
            continue
        a, b = old.get(key), new.get(key)
        if isinstance(a, dict) and isinstance(b, dict):
            differ += _differing_keys(a, b, f"{name}.")
        elif a != b:
            differ.append(name)
    return differ


class _RunLog:
    """Per-epoch records to ``log.jsonl`` and, by default, an offline wandb run."""

    def __init__(self, out_dir: Path, config: dict, recipe: dict, fresh: bool) -> None:
        self.path = out_dir / "log.jsonl"
        if fresh:  # a new run does not continue an older run's records
            self.path.unlink(missing_ok=True)
        self.logger = None
        if config["log"]["logger"] == "wandb":
            from torchrl.record.loggers import WandbLogger

            self.logger = WandbLogger(
                config["log"]["exp_name"], offline=True, save_dir=str(out_dir), project="hmpc"
            )
            self.logger.log_hparams(copy.deepcopy(recipe))

    def write(self, record: dict) -> None:
        with self.path.open("a") as f:
            f.write(json.dumps(record) + "\n")
        if self.logger is not None:
            for name, value in record.items():
                if name != "epoch":
                    self.logger.log_scalar(name, float(value), step=record["epoch"])

    def close(self) -> None:
        if self.logger is not None:
            self.logger.experiment.finish()
            self.logger = None


def _check_kind(kind: str) -> None:
    if kind not in _KINDS:
        raise UserError(f"unknown model kind {kind!r}; expected one of {_KINDS}")
