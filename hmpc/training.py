"""Training loops for the estimator F and the predictor G.

Dataset format
--------------
A dataset is a ``TensorDict`` with batch size ``(N,)``, one entry per trial::

    measurement  (N, T, 13) float32   hmpc.keys.MEASUREMENT, raw units
    force_map    (N, T, 37) float32   hmpc.keys.FORCE_MAP, newtons
    action       (N, T, 4)  float32   hmpc.keys.ACTION
    valid        (N,) bool            hmpc.keys.VALID: trials with False are never used
    participant  (N,) int64           hmpc.keys.PARTICIPANT, optional (splits by participant)
    anthropometry (N, D) float32      optional (splits by body type, ``anthropometry_groups``)

T is a multiple of 20 and the same for every trial. ``action[:, t]`` is applied after
``measurement[:, t]`` is observed (TorchRL convention: ``measurement[:, t + 1]`` is its result)
and is held over each block ``t in [20 j, 20 j + 20)``. Other keys are ignored. Invalid trials
may hold NaN; valid ones must be finite.

On disk (:func:`load_dataset`) a dataset is a directory of chunks ``chunk_*/`` (sorted by
name), each written with ``td.memmap(path)`` from such a TensorDict of batch ``(n,)``
(``valid``/``participant`` may also be ``(n, 1)``), read back with ``TensorDict.load_memmap``.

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
    >>> from hmpc.training import default_config
    >>> config = default_config("estimator")
    >>> config["model"]["hidden_size"], config["train"]["patience"]
    (50, 15)
"""

from __future__ import annotations

import copy
import hashlib
import json
import math
import os
import re
import time
from collections.abc import Mapping
from pathlib import Path

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.modules import set_recurrent_mode
from tqdm.auto import tqdm

from hmpc.keys import (
    ACTION,
    ACTION_DIM,
    ANTHROPOMETRY,
    CHANNEL_GROUPS,
    FORCE_MAP,
    IS_INIT,
    MEAS_DIM,
    MEASUREMENT,
    N_TAXELS,
    PARTICIPANT,
    STEPS_PER_DECISION,
    VALID,
)
from hmpc.modules import (
    DELTA_NORMALIZED,
    FORCE_MAP_NORMALIZED,
    ForceMapEstimator,
    MeasurementPredictor,
    Normalizer,
    checkpoint_payload,
    module_from_payload,
    save_checkpoint,
)
from hmpc.recipe_yaml import parse_yaml

__all__ = [
    "TARGET_FORCE_MAP",
    "TARGET_MEASUREMENTS",
    "check_dataset",
    "dataset_fingerprint",
    "decision_steps",
    "default_config",
    "estimator_sequences",
    "load_dataset",
    "load_recipe",
    "resolve_config",
    "split_trials",
    "train_estimator",
    "train_from_recipe",
    "train_predictor",
]

# Targets live under their own keys: the modules write FORCE_MAP/PREDICTED_MEASUREMENTS.
TARGET_FORCE_MAP = "target_force_map"  # (T, 37) in estimator sequences
TARGET_MEASUREMENTS = "target_measurements"  # (J, 20, 13) in decision-step data
_STATE_FORMAT = "hmpc.training.state/1"
_KINDS = ("estimator", "predictor")
# Keys a resumed run may change (stopping rule and logging); anything else must match.
_RESUMABLE = {"train.max_epochs", "train.patience", "train.resume", "log"}


# --- configuration -------------------------------------------------------------------------
def default_config(kind: str) -> dict:
    """Every training setting with its default; recipes override a subset."""
    _check_kind(kind)
    return {
        "seed": 0,  # weight init and mini-batch order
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
            {"loss": {"channel_weights": {name: 1.0 for name in CHANNEL_GROUPS}}}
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
            raise ValueError(f"unknown config key {name!r}")
        default = base[key]
        if isinstance(default, dict):
            if not isinstance(value, Mapping):
                raise ValueError(f"config key {name!r} must be a mapping, got {value!r}")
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
            raise ValueError(f"config key {name!r} must be {type(default).__name__}, got {value!r}")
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
    for group, weight in c.get("loss", {}).get("channel_weights", {}).items():
        checks[f"loss.channel_weights.{group}"] = 0 <= weight < float("inf")
    for name, ok in checks.items():
        if not ok:
            node = c
            for part in name.split("."):
                node = node[part]
            raise ValueError(f"config key {name!r} has an invalid value {node!r}")
    weights = c.get("loss", {}).get("channel_weights", {})
    if weights and not any(w > 0 for w in weights.values()):
        raise ValueError("loss.channel_weights needs at least one weight > 0")
    if c["split"]["by_participant"] and c["split"]["anthropometry_groups"]:
        raise ValueError("split.by_participant and split.anthropometry_groups exclude each other")
    if c["split"]["val_fraction"] + c["split"]["test_fraction"] >= 1:
        raise ValueError("split.val_fraction + split.test_fraction must be < 1")


def load_recipe(recipe_path: str | Path, overrides: Mapping | None = None) -> dict:
    """Read a YAML recipe and apply ``overrides`` (nested dicts or dotted keys)."""
    recipe = parse_yaml(Path(recipe_path).read_text()) or {}
    if not isinstance(recipe, dict):
        raise ValueError(f"recipe {recipe_path} must be a mapping")
    for key, value in (overrides or {}).items():
        *parents, leaf = key.split(".")
        node = recipe
        for part in parents:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ValueError(f"override {key!r}: {part!r} is not a mapping")
        if isinstance(value, Mapping) and isinstance(node.get(leaf), dict):
            node[leaf] = {**node[leaf], **value}
        else:
            node[leaf] = value
    return recipe


def train_from_recipe(recipe_path: str | Path, overrides: Mapping | None = None) -> Path:
    """Train what a recipe describes; returns the best checkpoint's path.

    The recipe holds ``kind`` (estimator | predictor), ``dataset`` (a chunk directory, see
    :func:`load_dataset`), ``out_dir`` (paths relative to the working directory) and any
    :func:`default_config` sections. Example overrides: ``{"train.max_epochs": 5}``.
    """
    recipe = load_recipe(recipe_path, overrides)
    for key in ("kind", "dataset", "out_dir"):
        if key not in recipe:
            raise ValueError(f"recipe {recipe_path} is missing {key!r}")
    kind, dataset, out_dir = recipe.pop("kind"), recipe.pop("dataset"), recipe.pop("out_dir")
    _check_kind(kind)
    train = train_estimator if kind == "estimator" else train_predictor
    return train(recipe, dataset, out_dir)


# --- data ----------------------------------------------------------------------------------
def load_dataset(path: str | Path) -> TensorDict:
    """Concatenate the memory-mapped chunks ``path/chunk_*/`` into one in-memory dataset."""
    path = Path(path)
    chunks = sorted(p for p in path.glob("chunk_*") if p.is_dir())
    if not chunks:
        raise FileNotFoundError(f"no chunk_*/ directories in {path}")
    parts = []
    for chunk in chunks:
        try:
            td = TensorDict.load_memmap(chunk)
        except Exception as err:  # tensordict raises KeyError/OSError/RuntimeError here
            raise ValueError(
                f"chunk {chunk} is corrupt or partial ({err!r}); delete it and "
                "rerun the collection to regenerate it"
            ) from err
        for key in (MEASUREMENT, FORCE_MAP, ACTION, VALID):
            if key not in td.keys():
                raise ValueError(f"{chunk} has no {key!r} entry")
        n = td.batch_size[0]
        trials = {key: td[key].clone() for key in (MEASUREMENT, FORCE_MAP, ACTION)}
        trials[VALID] = td[VALID].reshape(n).clone()
        if PARTICIPANT in td.keys():
            trials[PARTICIPANT] = td[PARTICIPANT].reshape(n).clone()
        if ANTHROPOMETRY in td.keys():
            trials[ANTHROPOMETRY] = td[ANTHROPOMETRY].clone()
        parts.append(TensorDict(trials, batch_size=[n]))
    lengths = {p[MEASUREMENT].shape[1] for p in parts}
    if len(lengths) != 1:
        raise ValueError(f"chunks in {path} have different trial lengths {sorted(lengths)}")
    for key in (PARTICIPANT, ANTHROPOMETRY):
        if len({key in p.keys() for p in parts}) != 1:
            raise ValueError(f"only some chunks in {path} have a {key!r} entry")
    dataset = torch.cat(parts, dim=0)
    check_dataset(dataset)
    return dataset


def check_dataset(dataset: TensorDictBase) -> None:
    """Raise ``ValueError`` naming the first problem with a trial dataset (see module doc)."""
    if not isinstance(dataset, TensorDictBase) or dataset.batch_dims != 1:
        raise ValueError("dataset must be a TensorDict with batch size (N,)")
    n = dataset.batch_size[0]
    for key in (MEASUREMENT, FORCE_MAP, ACTION, VALID):
        if key not in dataset.keys():
            raise ValueError(f"dataset is missing {key!r}")
    t = dataset[MEASUREMENT].shape[1] if dataset[MEASUREMENT].ndim == 3 else -1
    for key, dim in ((MEASUREMENT, MEAS_DIM), (FORCE_MAP, N_TAXELS), (ACTION, ACTION_DIM)):
        if tuple(dataset[key].shape) != (n, t, dim):
            raise ValueError(f"dataset[{key!r}] must be (N, T, {dim}), got {dataset[key].shape}")
    if t < STEPS_PER_DECISION or t % STEPS_PER_DECISION:
        raise ValueError(f"trial length T={t} must be a positive multiple of {STEPS_PER_DECISION}")
    if dataset[VALID].shape != (n,) or dataset[VALID].dtype != torch.bool:
        raise ValueError(f"dataset[{VALID!r}] must be a (N,) bool tensor")
    if PARTICIPANT in dataset.keys() and dataset[PARTICIPANT].shape != (n,):
        raise ValueError(f"dataset[{PARTICIPANT!r}] must have shape (N,)")
    valid = dataset[VALID]
    if not valid.any():
        raise ValueError("dataset has no valid trial")
    for key in (MEASUREMENT, FORCE_MAP, ACTION):
        finite = torch.isfinite(dataset[key][valid]).flatten(1).all(1)
        if not finite.all():
            bad = valid.nonzero().squeeze(1)[~finite][0].item()
            raise ValueError(f"valid trial {bad} has NaN/inf in {key!r}")


def dataset_fingerprint(dataset: TensorDictBase) -> str:
    """Content hash of the entries training reads, e.g. ``'blake2b:3f9c...:N=96,T=100'``."""
    digest = hashlib.blake2b(digest_size=16)
    for key in (MEASUREMENT, FORCE_MAP, ACTION, VALID, PARTICIPANT):
        if key not in dataset.keys():
            continue
        tensor = dataset[key].detach().cpu().contiguous()
        digest.update(f"{key}:{tensor.dtype}:{tuple(tensor.shape)}".encode())
        digest.update(tensor.view(-1).view(torch.uint8).numpy())
    n, t = dataset[MEASUREMENT].shape[:2]
    return f"blake2b:{digest.hexdigest()}:N={n},T={t}"


def fingerprint_size(fingerprint: str) -> tuple[int, int] | None:
    """(trials N, steps T) of a :func:`dataset_fingerprint`, or None if it is not one."""
    match = re.fullmatch(r"blake2b:[0-9a-f]+:N=(\d+),T=(\d+)", fingerprint)
    return (int(match.group(1)), int(match.group(2))) if match else None


def split_trials(
    dataset: TensorDictBase,
    val_fraction: float,
    test_fraction: float,
    seed: int,
    by_participant: bool,
    anthropometry_groups: int = 0,
) -> dict[str, torch.Tensor]:
    """Deterministic train/val/test split of the valid trials (sorted dataset indices).

    The units a split draws are trials by default. With ``by_participant`` they are the
    ``participant`` ids, so that every participant's trials land in one split only. With
    ``anthropometry_groups = k > 0`` they are k body types: the trials' anthropometry vectors
    clustered by k-means, so that held-out arms differ from every training arm (our collection
    draws a new arm per trial, which makes a plain participant split equal to the trial split).
    """
    valid = dataset[VALID].nonzero().squeeze(1)
    generator = torch.Generator().manual_seed(seed)
    if by_participant:
        if PARTICIPANT not in dataset.keys():
            raise ValueError(f"split.by_participant needs a {PARTICIPANT!r} entry in the dataset")
        owner = dataset[PARTICIPANT][valid].reshape(-1)
        what = "participants"
    elif anthropometry_groups:
        if ANTHROPOMETRY not in dataset.keys():
            raise ValueError(
                f"split.anthropometry_groups needs an {ANTHROPOMETRY!r} entry in the dataset"
            )
        owner = body_types(dataset[ANTHROPOMETRY][valid], anthropometry_groups, seed)
        what = "anthropometry groups"
    else:
        owner = torch.arange(len(valid))
        what = "valid trials"
    units = owner.unique()
    order = units[torch.randperm(len(units), generator=generator)]
    n_test = _split_size(test_fraction, len(units))
    n_val = _split_size(val_fraction, len(units))
    if n_test + n_val >= len(units):
        raise ValueError(f"{len(units)} {what} are too few for a train/val/test split")
    groups = {"test": order[:n_test], "val": order[n_test : n_test + n_val]}
    groups["train"] = order[n_test + n_val :]
    return {name: valid[torch.isin(owner, g)].sort().values for name, g in groups.items()}


def body_types(
    anthropometry: torch.Tensor, k: int, seed: int, iterations: int = 50
) -> torch.Tensor:
    """k-means cluster (N,) of each trial's anthropometry (N, D), features standardised.

    Deterministic for a seed (k-means++ initialisation from a seeded generator).

    Example:
        >>> arms = torch.cat([torch.zeros(5, 2), torch.ones(5, 2)]) + 0.01 * torch.randn(10, 2)
        >>> labels = body_types(arms, 2, seed=0)
        >>> len(labels[:5].unique()), len(labels[5:].unique()), bool(labels[0] != labels[5])
        (1, 1, True)
    """
    x = anthropometry.to(torch.float64)
    if x.ndim != 2 or len(x) < k:
        raise ValueError(f"need (N >= {k}, D) anthropometry vectors, got {tuple(x.shape)}")
    x = (x - x.mean(0)) / x.std(0).clamp_min(1e-12)
    generator = torch.Generator().manual_seed(seed)
    centres = x[torch.randint(len(x), (1,), generator=generator)]
    while len(centres) < k:
        d2 = torch.cdist(x, centres).amin(1).square()
        pick = torch.multinomial(d2 / d2.sum(), 1, generator=generator)
        centres = torch.cat([centres, x[pick]])
    for _ in range(iterations):
        labels = torch.cdist(x, centres).argmin(1)
        for j in range(k):
            if (labels == j).any():
                centres[j] = x[labels == j].mean(0)
    return torch.cdist(x, centres).argmin(1)


def _split_size(fraction: float, n: int) -> int:
    return 0 if fraction == 0 else max(1, round(fraction * n))


def estimator_sequences(dataset: TensorDictBase) -> TensorDict:
    """Whole trials ``(N, T)``: ``MEASUREMENT``, ``TARGET_FORCE_MAP``, ``IS_INIT`` (set at t=0)."""
    n, t = dataset[MEASUREMENT].shape[:2]
    is_init = torch.zeros(n, t, 1, dtype=torch.bool)
    is_init[:, 0] = True
    return TensorDict(
        {MEASUREMENT: dataset[MEASUREMENT], TARGET_FORCE_MAP: dataset[FORCE_MAP], IS_INIT: is_init},
        batch_size=[n, t],
    )


def decision_steps(dataset: TensorDictBase, horizon: int = STEPS_PER_DECISION) -> TensorDict:
    """Decision-step sequences ``(N, J)`` with J = T / horizon - 1 (see module doc).

    Entries: ``MEASUREMENT`` x_{20j}, ``ACTION`` a_{20j}, ``TARGET_MEASUREMENTS``
    x_{20j+1..20j+20} and ``IS_INIT``. Raises if a valid trial's action changes inside a block.
    """
    measurement, action = dataset[MEASUREMENT], dataset[ACTION]
    n, t = measurement.shape[:2]
    j = t // horizon - 1
    if t % horizon or j < 1:
        raise ValueError(f"trial length T={t} must be a multiple of {horizon} and >= {2 * horizon}")
    blocks = action.reshape(n, t // horizon, horizon, ACTION_DIM)
    held = (blocks == blocks[:, :, :1]).flatten(1).all(1) | ~dataset[VALID]
    if not held.all():
        bad = (~held).nonzero()[0].item()
        raise ValueError(
            f"trial {bad}: action is not held constant over {horizon}-step blocks "
            f"(expected action[t] constant for t in [{horizon}j, {horizon}j+{horizon}))"
        )
    is_init = torch.zeros(n, j, 1, dtype=torch.bool)
    is_init[:, 0] = True
    return TensorDict(
        {
            MEASUREMENT: measurement[:, : j * horizon : horizon],
            ACTION: action[:, : j * horizon : horizon],
            TARGET_MEASUREMENTS: measurement[:, 1 : 1 + j * horizon].reshape(
                n, j, horizon, MEAS_DIM
            ),
            IS_INIT: is_init,
        },
        batch_size=[n, j],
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
        return squared.mean() / weights.mean()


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


# --- the loop ------------------------------------------------------------------------------
_Task = type[_EstimatorTask] | type[_PredictorTask]


def _fit(
    task: _Task, config: Mapping, dataset: TensorDictBase | str | Path, out_dir: str | Path
) -> Path:
    config = resolve_config(task.kind, config)
    if not isinstance(dataset, TensorDictBase):
        dataset = load_dataset(dataset)
    check_dataset(dataset)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    best_path, state_path = out_dir / f"{task.kind}.pt", out_dir / "train_state.pt"
    fingerprint = dataset_fingerprint(dataset)
    recipe = {"kind": task.kind, **config}
    splits = split_trials(dataset, **config["split"])
    sequences = task.sequences(dataset)
    train, val = sequences[splits["train"]], sequences[splits["val"]]
    device = torch.device(config["device"])

    resume = None
    if config["train"]["resume"] and state_path.exists():
        resume = _load_train_state(state_path, task.kind, config, fingerprint)
    torch.manual_seed(config["seed"])
    if resume is None:
        module = task.build(config, train)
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
        raise ValueError(f"{path} is not an hmpc training state")
    if state["dataset_fingerprint"] != fingerprint:
        raise ValueError(
            f"cannot resume from {path}: it was trained on dataset {state['dataset_fingerprint']}, "
            f"this run has {fingerprint}; use a new out_dir or train.resume=false"
        )
    differ = _differing_keys(state["recipe"], {"kind": kind, **config})
    if differ:
        raise ValueError(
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
        raise ValueError(f"unknown model kind {kind!r}; expected one of {_KINDS}")
