"""Training loops, recipes, dataset handling and held-out metrics (hmpc.train, hmpc.eval)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
import yaml
from synthetic_dressing import make_dataset
from tensordict import TensorDict
from torchrl.modules import set_recurrent_mode

from hmpc.config import UserError, load_recipe, parse_overrides
from hmpc.data.dataset import (
    HELD,
    TARGET_MEASUREMENTS,
    check_dataset,
    dataset_fingerprint,
    decision_steps,
    load_dataset,
    split_trials,
)
from hmpc.eval.metrics import RidgeRegression, checkpoint_splits, evaluate, run_predictor
from hmpc.keys import (
    ACTION,
    FORCE,
    FORCE_MAP,
    MEASUREMENT,
    PARTICIPANT,
    STEPS_PER_DECISION,
    VALID,
)
from hmpc.modules import DELTA_NORMALIZED, load_checkpoint, load_haptic_model, read_checkpoint
from hmpc.train import (
    _PredictorTask,
    default_config,
    resolve_config,
    train_estimator,
    train_from_recipe,
    train_predictor,
)

RECIPES = Path(__file__).resolve().parents[1] / "recipes"
QUIET = {"logger": "none", "progress": False}
TINY = {"hidden_size": 8, "num_layers": 1}


@pytest.fixture(scope="module")
def dataset() -> TensorDict:
    return make_dataset(n_trials=96, n_blocks=6)


# --- configuration and recipes -------------------------------------------------------------
@pytest.mark.parametrize(
    ("config", "match"),
    [
        ({"optim": {"lrr": 1.0}}, "unknown config key 'optim.lrr'"),
        ({"epochs": 3}, "unknown config key 'epochs'"),
        ({"optim": {"batch_size": "32"}}, "'optim.batch_size' must be int"),
        ({"train": {"resume": 1}}, "'train.resume' must be bool"),
        ({"model": 3}, "'model' must be a mapping"),
        ({"split": {"val_fraction": 0.0}}, "'split.val_fraction' has an invalid value"),
        ({"split": {"val_fraction": 0.5, "test_fraction": 0.5}}, "must be < 1"),
        ({"log": {"logger": "tensorboard"}}, "'log.logger' has an invalid value"),
        ({"init_from": 3}, "'init_from' must be a path or null"),
    ],
)
def test_bad_config_raises_naming_the_key(config, match):
    with pytest.raises(ValueError, match=match):
        resolve_config("estimator", config)


def test_predictor_channel_weights_are_checked():
    with pytest.raises(ValueError, match="unknown config key 'loss.channel_weights.forse'"):
        resolve_config("predictor", {"loss": {"channel_weights": {"forse": 2.0}}})
    with pytest.raises(ValueError, match="unknown config key 'loss'"):
        resolve_config("estimator", {"loss": {"channel_weights": {"force": 2.0}}})
    with pytest.raises(ValueError, match="'loss.channel_weights.force' has an invalid value"):
        resolve_config("predictor", {"loss": {"channel_weights": {"force": -1.0}}})
    zero = {name: 0.0 for name in ("position", "velocity", "yaw", "force", "torque")}
    with pytest.raises(ValueError, match="at least one weight > 0"):
        resolve_config("predictor", {"loss": {"channel_weights": zero}})


def test_config_merges_over_defaults():
    config = resolve_config("predictor", {"optim": {"lr": 1}, "train": {"max_epochs": 3}})
    assert config["optim"]["lr"] == 1.0 and isinstance(config["optim"]["lr"], float)
    assert config["train"]["max_epochs"] == 3
    assert config["optim"]["batch_size"] == default_config("predictor")["optim"]["batch_size"]
    assert (
        config["model"]["target_std_floor"]
        != default_config("estimator")["model"]["target_std_floor"]
    )
    with pytest.raises(ValueError, match="unknown model kind"):
        default_config("policy")


@pytest.mark.parametrize("kind", ["estimator", "predictor"])
def test_shipped_recipes_are_complete_and_valid(kind):
    recipe = load_recipe(RECIPES / f"train_{kind}.yaml")
    assert recipe.pop("kind") == kind
    assert {"dataset", "out_dir", "held_out_participants"} <= set(recipe)
    recipe.pop("dataset"), recipe.pop("out_dir"), recipe.pop("held_out_participants")
    assert resolve_config(kind, recipe) == recipe  # valid, and nothing left to defaults
    assert _key_paths(recipe) == _key_paths(default_config(kind))


def _key_paths(tree: dict, prefix: str = "") -> set[str]:
    paths = set()
    for key, value in tree.items():
        if isinstance(value, dict):
            paths |= _key_paths(value, f"{prefix}{key}.")
        else:
            paths.add(f"{prefix}{key}")
    return paths


def test_recipe_overrides_and_unknown_override(tmp_path):
    recipe = load_recipe(
        RECIPES / "train_estimator.yaml",
        {"train.max_epochs": 2, "optim": {"lr": 0.01}, "log.progress": False},
    )
    assert recipe["train"]["max_epochs"] == 2 and recipe["train"]["patience"] == 15
    assert recipe["optim"] == {**default_config("estimator")["optim"], "lr": 0.01}
    assert recipe["log"]["progress"] is False
    with pytest.raises(UserError, match="train_estimator.yaml: unknown key 'train.max_epoch'"):
        train_from_recipe(RECIPES / "train_estimator.yaml", {"train.max_epoch": 2})


def test_exponent_only_numbers_are_floats_in_recipes_and_overrides(tmp_path):
    """PyYAML (YAML 1.1) reads ``1e-4`` as a string; recipes and ``--set`` read it as a float."""
    path = tmp_path / "recipe.yaml"
    path.write_text(
        "kind: predictor\noptim:\n  lr: 1e-4\n  weight_decay: 0.0\nlog:\n  exp_name: run1e5\n"
    )
    recipe = load_recipe(path, parse_overrides(["optim.weight_decay=1E-6"]))
    assert recipe["optim"]["lr"] == 1e-4 and recipe["optim"]["weight_decay"] == 1e-6
    assert recipe["log"]["exp_name"] == "run1e5"
    assert isinstance(recipe["optim"]["lr"], float)


# --- datasets ------------------------------------------------------------------------------
def test_check_dataset_names_the_problem(dataset):
    check_dataset(dataset)
    with pytest.raises(ValueError, match="missing 'action'"):
        check_dataset(dataset.exclude(ACTION))
    with pytest.raises(ValueError, match="multiple of 20"):
        check_dataset(dataset.apply(lambda x: x[:, :30] if x.ndim == 3 else x))
    broken = dataset.clone()
    broken[MEASUREMENT][1, 5, 2] = float("nan")
    with pytest.raises(ValueError, match="valid trial 1 has NaN/inf in 'measurement'"):
        check_dataset(broken)
    assert torch.isnan(dataset[MEASUREMENT][0]).all() and not dataset[VALID][0]


def test_split_trials_is_disjoint_deterministic_and_skips_invalid(dataset):
    splits = split_trials(dataset, 0.1, 0.2, seed=0, by_participant=False)
    valid = dataset[VALID].nonzero().squeeze(1)
    joined = torch.cat(list(splits.values()))
    assert len(joined) == len(joined.unique()) == len(valid)
    assert torch.equal(joined.sort().values, valid)
    assert len(splits["test"]) == round(0.2 * len(valid)) and len(splits["val"]) >= 1
    again = split_trials(dataset, 0.1, 0.2, seed=0, by_participant=False)
    assert all(torch.equal(splits[k], again[k]) for k in splits)
    other = split_trials(dataset, 0.1, 0.2, seed=1, by_participant=False)
    assert not torch.equal(splits["test"], other["test"])


def test_split_by_participant_keeps_people_apart(dataset):
    splits = split_trials(dataset, 0.2, 0.2, seed=0, by_participant=True)
    people = {k: set(dataset[PARTICIPANT][v].tolist()) for k, v in splits.items()}
    assert people["train"].isdisjoint(people["val"]) and people["train"].isdisjoint(people["test"])
    assert people["val"].isdisjoint(people["test"]) and all(people.values())
    with pytest.raises(ValueError, match="needs a 'participant' entry"):
        split_trials(dataset.exclude(PARTICIPANT), 0.2, 0.2, seed=0, by_participant=True)


def test_split_by_anthropometry_holds_out_whole_body_types(dataset):
    # Three clearly different body types (short, medium, long arms), several trials each.
    n = dataset.batch_size[0]
    g = torch.Generator().manual_seed(0)
    kind = torch.arange(n) % 3
    arms = torch.stack([0.25 + 0.05 * kind, 0.30 + 0.04 * kind], -1)
    data = dataset.clone().set("anthropometry", arms + 1e-3 * torch.randn(n, 2, generator=g))
    splits = split_trials(data, 0.3, 0.3, seed=0, by_participant=False, anthropometry_groups=3)
    types = {k: set(kind[v].tolist()) for k, v in splits.items()}
    assert all(len(t) == 1 for t in types.values())  # each split is exactly one body type
    assert set.union(*types.values()) == {0, 1, 2}
    with pytest.raises(ValueError, match="needs an 'anthropometry' entry"):
        split_trials(dataset, 0.2, 0.2, seed=0, by_participant=False, anthropometry_groups=3)
    with pytest.raises(ValueError, match="exclude each other"):
        resolve_config("estimator", {"split": {"by_participant": True, "anthropometry_groups": 3}})


def test_decision_steps_layout(dataset):
    steps = decision_steps(dataset)
    t = dataset[MEASUREMENT].shape[1]
    assert steps.batch_size == (96, t // STEPS_PER_DECISION - 1)
    assert torch.equal(steps[MEASUREMENT][3, 2], dataset[MEASUREMENT][3, 40])
    assert torch.equal(steps[ACTION][3, 2], dataset[ACTION][3, 40])
    assert torch.equal(steps[TARGET_MEASUREMENTS][3, 2], dataset[MEASUREMENT][3, 41:61])
    assert steps[HELD].all()
    moved = dataset.clone()
    moved[ACTION][5, 23, 0] += 0.1  # as the exploration guard does mid-block
    held = decision_steps(moved)[HELD][..., 0]
    assert not held[5, 1] and held.sum() == held.numel() - 1


def test_predictor_loss_skips_blocks_the_guard_changed(dataset):
    # A block whose target the held action did not cause adds nothing to G's loss, however
    # wrong the model is on it.
    torch.manual_seed(0)
    steps = decision_steps(dataset[dataset[VALID]][:8])
    config = resolve_config("predictor", {})
    model = _PredictorTask.build(config, steps)
    base = _PredictorTask.loss(model, steps, config)
    wrong = steps.clone()
    wrong[TARGET_MEASUREMENTS][2, 1] += 100.0
    wrong[HELD][2, 1] = False
    masked = _PredictorTask.loss(model, wrong, config)
    assert masked < 2 * base
    wrong[HELD][2, 1] = True
    assert _PredictorTask.loss(model, wrong, config) > 10 * base


def test_underforecast_weight_charges_only_a_forecast_force_below_the_truth(dataset):
    torch.manual_seed(0)
    steps = decision_steps(dataset[dataset[VALID]][:8])
    plain = resolve_config("predictor", {})
    asym = resolve_config("predictor", {"loss": {"force_underforecast_weight": 4.0}})
    model = _PredictorTask.build(plain, steps)
    with torch.no_grad(), set_recurrent_mode(True):
        delta = model.delta_normalizer.denormalize(model(steps)[DELTA_NORMALIZED])
    forecast = steps[MEASUREMENT].unsqueeze(-2) + delta  # what this model predicts, absolute
    extra = {}
    for name, scale in (("truth_lower", 0.8), ("truth_higher", 1.2)):
        shifted = steps.clone()
        shifted[TARGET_MEASUREMENTS] = forecast.clone()
        shifted[TARGET_MEASUREMENTS][..., FORCE] *= scale  # the true |F| 20 % off the forecast
        with torch.no_grad():
            losses = [_PredictorTask.loss(model, shifted, c).item() for c in (asym, plain)]
        extra[name] = losses[0] - losses[1]
    assert extra["truth_lower"] == pytest.approx(0.0, abs=1e-6)  # forecast too high: no charge
    assert extra["truth_higher"] > 1e-3  # forecast too low: charged
    with pytest.raises(ValueError, match="'loss.force_underforecast_weight' has an invalid"):
        resolve_config("predictor", {"loss": {"force_underforecast_weight": -1.0}})


def test_training_reports_skipped_blocks_and_refuses_data_whose_actions_are_not_held(
    dataset, tmp_path
):
    config = {"model": TINY, "log": QUIET, "train": {"max_epochs": 1}}
    guarded = dataset.clone()
    valid = guarded[VALID].nonzero()[:, 0]
    guarded[ACTION][valid[:9], 25] += 0.01  # a guard-like takeover in 9 of ~500 blocks
    train_predictor(config, guarded, tmp_path / "guarded")
    record = json.loads((tmp_path / "guarded" / "log.jsonl").read_text().splitlines()[0])
    assert 0 < record["skipped_block_share"] < 0.05
    # Actions that change every step (a collection bug, not the guard) leave G almost nothing.
    jittered = dataset.clone()
    jittered[ACTION] += 1e-3 * torch.randn_like(jittered[ACTION])
    with pytest.raises(UserError, match=r"changed inside 100.0% of the decision blocks"):
        train_predictor(config, jittered, tmp_path / "jittered")
    allowed = {**config, "loss": {"max_skipped_blocks": 1.0}}
    path = train_predictor(allowed, jittered, tmp_path / "allowed")  # the user may lift it
    with pytest.raises(UserError, match="the test trials of the dataset: the action changed"):
        evaluate(None, path, jittered, tmp_path / "eval")  # and evaluate refuses such data


def test_load_dataset_from_memmap_chunks(dataset, tmp_path):
    dataset[:50].memmap(tmp_path / "chunk_000")
    extra = dataset[50:].clone()
    extra["diagnostic"] = torch.zeros(46, 120, 2)  # keys training does not read are ignored
    extra.memmap(tmp_path / "chunk_001")
    loaded = load_dataset(tmp_path)
    assert set(loaded.keys()) == {MEASUREMENT, FORCE_MAP, ACTION, VALID, PARTICIPANT}
    for key in loaded.keys():  # exact, NaN of the invalid trials included
        torch.testing.assert_close(loaded[key], dataset[key], rtol=0, atol=0, equal_nan=True)
    assert dataset_fingerprint(loaded) == dataset_fingerprint(dataset)
    changed = dataset.clone()
    changed[FORCE_MAP][4, 7, 1] += 1e-3
    assert dataset_fingerprint(changed) != dataset_fingerprint(dataset)
    dataset[:4].apply(lambda x: x[:, :40] if x.ndim == 3 else x).memmap(tmp_path / "chunk_002")
    with pytest.raises(ValueError, match="different trial lengths"):
        load_dataset(tmp_path)
    with pytest.raises(UserError, match="no chunk_"):
        load_dataset(tmp_path / "chunk_000")


def test_ridge_regression_recovers_a_linear_map():
    x = torch.randn(500, 13)
    w = torch.randn(13, 37)
    ridge = RidgeRegression.fit(x, x @ w + 0.5, penalty=1e-6)
    torch.testing.assert_close(ridge.predict(x), x @ w + 0.5, atol=1e-3, rtol=1e-3)


# --- learning end to end -------------------------------------------------------------------
@pytest.fixture(scope="module")
def trained(dataset, tmp_path_factory):
    out = tmp_path_factory.mktemp("fit")
    common = {
        "log": QUIET,
        "optim": {"lr": 3e-3, "batch_size": 16},
        "split": {"test_fraction": 0.2},
    }
    estimator = train_estimator({**common, "train": {"max_epochs": 60}}, dataset, out / "est")
    predictor = train_predictor({**common, "train": {"max_epochs": 80}}, dataset, out / "pred")
    return estimator, predictor, out


def test_fit_beats_baselines_on_held_out_trials(trained, dataset):
    estimator, predictor, out = trained
    results = evaluate(estimator, predictor, dataset, out / "eval", n_plot_trials=2)
    est, pred, composed = results["estimator"], results["predictor"], results["composed"]
    # Estimator F: far below the all-zero map and clearly better than ridge regression.
    assert est["model"]["total_force_mae_n"] < 0.2 * est["zero"]["total_force_mae_n"]
    assert est["model"]["total_force_mae_n"] < 0.9 * est["ridge"]["total_force_mae_n"]
    assert est["model"]["mean_taxel_mae_n"] < 0.3 * est["ridge"]["mean_taxel_mae_n"]
    assert est["model"]["contact_accuracy"] > 2 * est["ridge"]["contact_accuracy"]
    # Predictor G: well below persistence 0.2 s ahead, in force and in position.
    for group in ("force", "position", "velocity"):
        assert pred["model"][group]["0.2s"] < 0.6 * pred["persistence"][group]["0.2s"]
    assert results["predictor_skipped_block_share"] == 0.0  # synthetic actions are held
    rmse = composed["force_map_rmse_n"]
    assert rmse["model"] < 0.6 * rmse["persistence"] and rmse["model"] < rmse["constant_velocity"]
    # Targets are computed from the numbers above, not asserted to hold.
    for target in results["targets"].values():
        assert target["holds"] == (target["value"] <= 0.5 * target["baseline_value"])
    assert json.loads((out / "eval" / "metrics.json").read_text()) == results
    report = (out / "eval" / "report.md").read_text()
    assert report.count("hold") >= 2 and "| ridge |" in report
    plots = sorted(p.name for p in (out / "eval" / "plots").iterdir())
    assert len(plots) == 4 and all(p.endswith(".png") for p in plots)
    assert all((out / "eval" / "plots" / p).stat().st_size > 5_000 for p in plots)


def test_haptic_model_at_runtime_matches_training_layout(trained, dataset):
    """The controller's estimate/forecast/commit protocol sees what G was trained on."""
    estimator, predictor, _ = trained
    model = load_haptic_model(estimator, predictor)
    trials = dataset[torch.tensor([1, 2, 3])]
    expected = run_predictor(model.predictor, decision_steps(trials))
    state = model.initial_state(3)
    with torch.no_grad():
        for t in range(trials[MEASUREMENT].shape[1] - STEPS_PER_DECISION):
            _, state = model.estimate(trials[MEASUREMENT][:, t], state)
            if t % STEPS_PER_DECISION == 0:
                actions = torch.stack([trials[ACTION][:, t], -trials[ACTION][:, t]], 1)
                fc = model.forecast(trials[MEASUREMENT][:, t], state, actions, 20)
                j = t // STEPS_PER_DECISION
                torch.testing.assert_close(
                    fc.measurements[:, 0], expected[:, j], atol=1e-4, rtol=1e-4
                )
                state = model.commit(state, fc, torch.zeros(3, dtype=torch.long))


def test_checkpoints_carry_recipe_and_fingerprint(trained, dataset):
    estimator, predictor, _ = trained
    payload = read_checkpoint(estimator)
    assert payload["recipe"]["kind"] == "estimator"
    assert payload["recipe"]["split"]["test_fraction"] == 0.2
    assert payload["dataset_fingerprint"] == dataset_fingerprint(dataset)
    with pytest.raises(ValueError, match="not on this dataset"):
        evaluate(estimator, None, make_dataset(n_trials=20, seed=5), estimator.parent / "x")


def test_validation_split_report_scores_other_trials_than_the_test_report(trained, dataset):
    """Model selection reads the val trials; the test report stays untouched until the end."""
    _, predictor, out = trained
    splits = split_trials(dataset, **read_checkpoint(predictor)["recipe"]["split"])
    assert not set(splits["val"].tolist()) & set(splits["test"].tolist())
    val = evaluate(None, predictor, dataset, out / "val", n_plot_trials=1, split="val")
    test = evaluate(None, predictor, dataset, out / "test", n_plot_trials=1)
    assert (val["split"], test["split"]) == ("val", "test")
    assert val["n_test_trials"]["predictor"] == len(splits["val"])
    assert val["predictor"]["model"]["force"]["0.2s"] != test["predictor"]["model"]["force"]["0.2s"]
    assert (out / "val" / "report.md").read_text().startswith("# Validation metrics")
    with pytest.raises(ValueError, match="unknown split 'train'"):
        evaluate(None, predictor, dataset, out / "x", split="train")


def test_a_model_trained_on_the_first_trials_is_tested_on_the_ones_added_after(dataset, tmp_path):
    """A resumed collection grows the dataset; a checkpoint of its first trials stays scorable."""
    prefix, added = 80, dataset[80:][VALID].sum().item()
    config = {"model": TINY, "log": QUIET, "train": {"max_epochs": 1}}
    path = train_estimator(config, dataset[:prefix], tmp_path / "est")
    payload = read_checkpoint(path)
    own = split_trials(dataset[:prefix], **payload["recipe"]["split"])
    splits, n = checkpoint_splits(payload, dataset)
    assert n == prefix and torch.equal(splits["train"], own["train"])
    assert torch.equal(splits["test"][: len(own["test"])], own["test"])
    assert len(splits["test"]) == len(own["test"]) + added and splits["test"].max() >= prefix
    results = evaluate(path, None, dataset, tmp_path / "eval", n_plot_trials=1)
    assert results["trained_on_trials"]["estimator"] == prefix
    assert results["n_test_trials"]["estimator"] == len(splits["test"])
    assert (
        "trained on the first 80 of these 96 trials"
        in (tmp_path / "eval" / "report.md").read_text()
    )
    # A dataset whose first trials differ is not an extension.
    changed = dataset.clone()
    changed[MEASUREMENT][3, 5, 0] += 1e-3
    with pytest.raises(ValueError, match="nor on its first trials"):
        checkpoint_splits(payload, changed)


# --- resuming, logging, recipes ------------------------------------------------------------
def _weights(path: Path) -> dict:
    return torch.load(path, weights_only=True)["state_dict"]


def test_interrupted_run_resumes_to_the_same_result(dataset, tmp_path):
    config = {"model": TINY, "log": QUIET, "train": {"max_epochs": 4, "patience": 50}}
    straight = train_estimator(config, dataset, tmp_path / "straight")
    first = train_estimator({**config, "train": {"max_epochs": 2}}, dataset, tmp_path / "resumed")
    assert len((tmp_path / "resumed" / "log.jsonl").read_text().splitlines()) == 2
    resumed = train_estimator(config, dataset, tmp_path / "resumed")
    assert first == resumed
    log = [
        json.loads(line) for line in (tmp_path / "resumed" / "log.jsonl").read_text().splitlines()
    ]
    assert [r["epoch"] for r in log] == [1, 2, 3, 4]
    a, b = _weights(straight), _weights(resumed)
    assert all(torch.equal(a[k], b[k]) for k in a)
    # A finished run is not trained again; a changed recipe is refused.
    assert train_estimator(config, dataset, tmp_path / "resumed") == resumed
    assert len((tmp_path / "resumed" / "log.jsonl").read_text().splitlines()) == 4
    with pytest.raises(ValueError, match=r"recipe keys differ \['optim.lr'\]"):
        train_estimator({**config, "optim": {"lr": 0.1}}, dataset, tmp_path / "resumed")
    # train.resume=false starts over, with a fresh log.
    fresh = {**config, "train": {"max_epochs": 1, "resume": False}}
    train_estimator(fresh, dataset, tmp_path / "resumed")
    assert len((tmp_path / "resumed" / "log.jsonl").read_text().splitlines()) == 1


def _log(out: Path) -> list[dict]:
    return [json.loads(line) for line in (out / "log.jsonl").read_text().splitlines()]


def test_init_from_fine_tunes_the_checkpoint_and_refuses_another_architecture(dataset, tmp_path):
    two = {"hidden_size": 8, "num_layers": 2}  # dropout acts between LSTM layers
    config = {"model": two, "log": QUIET, "optim": {"lr": 1e-2}, "train": {"max_epochs": 30}}
    source = train_predictor(config, dataset, tmp_path / "source")
    best = min(r["val_loss"] for r in _log(tmp_path / "source"))
    # A step too small to move the weights: the warm start's first validation loss is the
    # checkpoint's, a fresh start's is not; the recipe's dropout replaces the checkpoint's.
    still = {**config, "optim": {"lr": 1e-12}, "train": {"max_epochs": 1}}
    model = {**two, "dropout": 0.2}
    warm = train_predictor(
        {**still, "model": model, "init_from": str(source)}, dataset, tmp_path / "warm"
    )
    train_predictor({**still, "model": model}, dataset, tmp_path / "cold")
    assert _log(tmp_path / "warm")[0]["val_loss"] == pytest.approx(best, rel=1e-5)
    assert _log(tmp_path / "cold")[0]["val_loss"] > 1.5 * best
    assert read_checkpoint(warm)["config"]["dropout"] == 0.2
    assert read_checkpoint(warm)["recipe"]["init_from"] == str(source)
    with pytest.raises(UserError, match="init_from: .* has hidden_size=8, .* hidden_size=16"):
        train_predictor(
            {**still, "model": {"hidden_size": 16, "num_layers": 2}, "init_from": str(source)},
            dataset,
            tmp_path / "wider",
        )
    with pytest.raises(UserError, match="holds a predictor checkpoint; this recipe trains the est"):
        train_estimator({**still, "init_from": str(source)}, dataset, tmp_path / "kind")


def test_early_stopping_stops_on_validation_loss(dataset, tmp_path):
    config = {
        "model": TINY,
        "log": QUIET,
        "optim": {"lr": 0.5},  # far too large: validation stops improving quickly
        "train": {"max_epochs": 40, "patience": 2},
    }
    train_predictor(config, dataset, tmp_path)
    log = [json.loads(line) for line in (tmp_path / "log.jsonl").read_text().splitlines()]
    assert len(log) < 40
    assert [r["improved"] for r in log[-2:]] == [False, False]
    best = min(r["val_loss"] for r in log)
    assert log[-1]["best_val_loss"] == best


def test_wandb_offline_logging_and_recipe_entry_point(dataset, tmp_path):
    dataset.memmap(tmp_path / "data" / "chunk_000")
    recipe = load_recipe(RECIPES / "train_predictor.yaml")
    recipe.update(dataset=str(tmp_path / "data"), out_dir=str(tmp_path / "out"))
    recipe["held_out_participants"] = None  # synthetic trials: no arms to check
    (tmp_path / "recipe.yaml").write_text(yaml.safe_dump(recipe))
    overrides = {"model": TINY, "train.max_epochs": 2, "log.progress": False}
    path = train_from_recipe(tmp_path / "recipe.yaml", overrides)
    assert path == tmp_path / "out" / "predictor.pt"
    assert type(load_checkpoint(path, kind="predictor")).__name__ == "MeasurementPredictor"
    runs = list((tmp_path / "out" / "wandb").glob("offline-run-*"))
    assert len(runs) == 1 and any(runs[0].rglob("*.wandb"))
    assert len((tmp_path / "out" / "log.jsonl").read_text().splitlines()) == 2
