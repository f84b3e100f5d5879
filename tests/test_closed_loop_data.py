"""Closed-loop data: MPC-driven collection with exploration, aggregation, model selection."""

from __future__ import annotations

import copy
import dataclasses
import json
from pathlib import Path

import pytest
import torch
import yaml
from synthetic_dressing import make_dataset
from tensordict import TensorDict

from hmpc import keys
from hmpc.config import UserError, load_recipe
from hmpc.data.collect import check_collect_config, collect, driver_policy
from hmpc.data.dataset import dataset_fingerprint, held_out_trials, load_dataset, split_trials
from hmpc.envs import DressingConfig, DressingEnv
from hmpc.envs.dressing.anthropometry import ANTHROPOMETRY_RANGES, Anthropometry
from hmpc.eval.select import select_models
from hmpc.mpc.candidates import CandidateSet
from hmpc.mpc.cost import HapticCost
from hmpc.mpc.exploration import Exploration, ExploringPlanner
from hmpc.mpc.model_env import HapticModelEnv
from hmpc.mpc.oracle import OraclePlanner
from hmpc.mpc.planner import FixedSetPlanner
from hmpc.mpc.policy import mpc_recipe
from hmpc.runtime.participants import load_participants
from hmpc.runtime.rollout import env_config
from hmpc.train import train_from_recipe

ROOT = Path(__file__).parents[1]


@pytest.fixture
def mpc_cfg(tmp_path: Path, monkeypatch) -> dict:
    monkeypatch.chdir(ROOT)
    return load_recipe(
        "recipes/collect_mpc.yaml",
        {
            "out_dir": str(tmp_path / "mpc_data"),
            "trials": 2,
            "trials_per_chunk": 2,
            "workers": 1,
            "steps": 60,
            "progress": False,
        },
    )


def _chunk(cfg: dict) -> TensorDict:
    return TensorDict.load_memmap(Path(cfg["out_dir"]) / "chunk_00000")


def _candidates() -> torch.Tensor:
    return CandidateSet.from_config(mpc_recipe("recipes/mpc.yaml")["candidates"]).actions


def test_greedy_mpc_collection_executes_the_controllers_choice(mpc_cfg):
    cfg = {**mpc_cfg, "epsilon": 0.0, "action_noise": 0.0}
    collect(cfg)
    data = load_dataset(cfg["out_dir"])  # the random collection's layout
    assert data[keys.ACTION].shape == (2, 60, keys.ACTION_DIM) and data[keys.VALID].all()
    chunk = _chunk(cfg)
    planned = chunk[keys.PLANNED_INDEX]
    assert torch.equal(chunk[keys.CANDIDATE_INDEX], planned)
    assert torch.equal(data[keys.ACTION], _candidates()[planned])
    meta = json.loads((Path(cfg["out_dir"]) / "chunk_00000" / "collection.json").read_text())
    assert meta["driver"] == "mpc"


def test_the_mpc_driver_is_the_evaluated_controller_with_its_constraints(mpc_cfg, tmp_path):
    # DAgger's data must come from the states the evaluated controller visits: the same
    # clearance constraint and stop avoidance as the evaluated controller, no safety monitor.
    sim = DressingEnv(DressingConfig(scenario="full_arm"), batch_size=1)
    driver = driver_policy(mpc_cfg, sim, torch.Generator())
    recipe = mpc_recipe(mpc_cfg["mpc"])
    assert driver.safety is None and driver.env.horizon_steps == mpc_cfg["horizon_steps"]
    assert driver.env.clearance.min_distance == recipe["clearance"]["min_distance"]
    assert driver.env.stop_avoidance.margin == recipe["stop_avoidance"]["margin"]
    off = tmp_path / "mpc_off.yaml"
    off.write_text(yaml.safe_dump({**recipe, "clearance": None, "stop_avoidance": None}))
    env = driver_policy({**mpc_cfg, "mpc": str(off)}, sim, torch.Generator()).env
    assert env.clearance is None and env.stop_avoidance is None


def test_record_from_stores_the_end_of_a_longer_trial(mpc_cfg):
    whole = {**mpc_cfg, "steps": 100}
    collect(whole)
    late = {**mpc_cfg, "record_from": 40, "out_dir": mpc_cfg["out_dir"] + "_late"}
    summary = collect(late)
    stored, full = load_dataset(late["out_dir"]), load_dataset(whole["out_dir"])
    assert stored[keys.MEASUREMENT].shape[1] == 60  # the recipe's steps, one dataset length
    for key in (keys.MEASUREMENT, keys.FORCE_MAP, keys.ACTION):
        assert torch.equal(stored[key], full[key][:, 40:])
    assert summary["simulated_s"] == pytest.approx(2 * 100 * keys.CONTROL_DT)
    with pytest.raises(UserError, match="record_from must be"):
        check_collect_config({**mpc_cfg, "record_from": 30})


def test_exploring_collection_takes_random_candidates_and_noise(mpc_cfg):
    cfg = {**mpc_cfg, "epsilon": 1.0, "action_noise": 0.0}
    collect(cfg)
    chunk = _chunk(cfg)
    executed, planned = chunk[keys.CANDIDATE_INDEX], chunk[keys.PLANNED_INDEX]
    assert torch.equal(chunk[keys.ACTION], _candidates()[executed])  # every action a candidate
    decisions = slice(0, None, keys.STEPS_PER_DECISION)
    assert (executed[:, decisions] != planned[:, decisions]).float().mean() > 0.5

    noisy = {**mpc_cfg, "epsilon": 0.0, "action_noise": 0.01, "out_dir": cfg["out_dir"] + "_n"}
    collect(noisy)
    chunk = _chunk(noisy)
    offset = chunk[keys.ACTION] - _candidates()[chunk[keys.PLANNED_INDEX]]
    assert 0.0 < offset[..., :3].abs().max() < 0.06  # Gaussian noise of 1 cm/s
    data = load_dataset(noisy["out_dir"])  # still held over each decision block
    blocks = data[keys.ACTION].reshape(2, 3, keys.STEPS_PER_DECISION, keys.ACTION_DIM)
    assert torch.equal(blocks, blocks[:, :, :1].expand_as(blocks))


def test_oracle_collection_executes_the_oracles_choice_from_the_full_arm_start(
    tmp_path, monkeypatch
):
    monkeypatch.chdir(ROOT)
    cfg = load_recipe(
        "recipes/collect_oracle.yaml",
        {
            "out_dir": str(tmp_path / "oracle_data"),
            "trials": 2,
            "trials_per_chunk": 2,
            "workers": 1,
            "steps": 40,
            "horizon_steps": 5,
            "epsilon": 0.0,
            "action_noise": 0.0,
            "progress": False,
        },
    )
    collect(cfg)
    data = load_dataset(cfg["out_dir"])  # the random collection's layout
    assert data[keys.ACTION].shape == (2, 40, keys.ACTION_DIM) and data[keys.VALID].all()
    # The first decision is the oracle's own, planned on the same start (same seed, same arms).
    env_cfg = env_config(
        {"scenario": "random", "randomize_participant": True, **cfg["env"]}, "collect.env"
    )
    env = DressingEnv(env_cfg, batch_size=2, seed=cfg["seed"])
    env.reset()
    recipe = mpc_recipe("recipes/mpc.yaml")
    oracle = OraclePlanner(
        dataclasses.replace(env_cfg, force_limit=recipe["safety"]["max_force"]),
        2,
        CandidateSet.from_config(recipe["candidates"]),
        HapticCost.from_config(recipe["cost"]),
        horizon_steps=5,
    )
    assert torch.equal(data[keys.ACTION][:, 0], oracle.plan(env).action)
    blocks = data[keys.ACTION].reshape(2, 2, keys.STEPS_PER_DECISION, keys.ACTION_DIM)
    assert torch.equal(blocks, blocks[:, :, :1].expand_as(blocks))  # held over each block
    assert (blocks[:, :, 0, None] == _candidates()).all(-1).any(-1).all()  # always a candidate
    explored = {**cfg, "epsilon": 1.0, "action_noise": 0.01, "out_dir": cfg["out_dir"] + "_e"}
    collect(explored)
    moved = load_dataset(explored["out_dir"])[keys.ACTION][:, 0]
    assert not (moved[:, None] == _candidates()).all(-1).any()  # noisy: off every candidate


def test_exploring_planner_without_exploration_is_the_fixed_set_planner(monkeypatch):
    monkeypatch.chdir(ROOT)
    from hmpc.modules import ForceMapEstimator, HapticModel, MeasurementPredictor

    torch.manual_seed(0)
    recipe = mpc_recipe("recipes/mpc.yaml")
    model = HapticModel(ForceMapEstimator(), MeasurementPredictor())
    env = HapticModelEnv(model, HapticCost.from_config(recipe["cost"]))
    candidates = CandidateSet.from_config(recipe["candidates"])
    td = env.reset(TensorDict(batch_size=[4]))
    td[keys.MEASUREMENT] = torch.randn(4, keys.MEAS_DIM)
    with torch.no_grad():
        greedy = FixedSetPlanner(env, candidates).plan(td.clone())
        same = ExploringPlanner(env, candidates, Exploration(0.0, 0.0)).plan(td.clone())
    assert torch.equal(same.index, greedy.index) and torch.equal(same.action, greedy.action)
    with pytest.raises(UserError, match="epsilon"):
        Exploration(1.5, 0.0)


def test_collection_refuses_fixed_arms_and_bad_keys(mpc_cfg):
    bad = copy.deepcopy(mpc_cfg)
    bad["env"]["randomize_participant"] = False
    with pytest.raises(UserError, match="randomize_participant"):
        check_collect_config(bad)
    with pytest.raises(UserError, match="candidate_fraction"):
        check_collect_config({**mpc_cfg, "candidate_fraction": 0.5})  # the random driver's
    # A DAgger round may start where the controller fails: the start is a recipe key.
    full_arm = load_recipe("recipes/collect_mpc.yaml", {"env.scenario": "full_arm"})
    assert check_collect_config(full_arm)["env"]["scenario"] == "full_arm"
    missing = {k: v for k, v in mpc_cfg.items() if k != "epsilon"}
    with pytest.raises(UserError, match="missing"):
        check_collect_config(missing)


def _write(dataset: TensorDict, path: Path, chunk: int = 2) -> Path:
    for i in range(0, dataset.batch_size[0], chunk):
        dataset[i : i + chunk].memmap(path / f"chunk_{i // chunk:05d}")
    return path


def _with_arms(dataset: TensorDict, seed: int) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    arms = [Anthropometry.sample(g) for _ in range(dataset.batch_size[0])]
    dataset[keys.ANTHROPOMETRY] = torch.tensor(
        [[getattr(a, k) for k in ANTHROPOMETRY_RANGES] for a in arms], dtype=torch.float32
    )
    dataset[keys.PARTICIPANT] = torch.arange(dataset.batch_size[0])
    return dataset


def test_aggregation_concatenates_and_keeps_participants_apart(tmp_path):
    a = _write(_with_arms(make_dataset(n_trials=8, n_blocks=2, seed=0), 0), tmp_path / "a")
    b = _write(_with_arms(make_dataset(n_trials=6, n_blocks=2, seed=1), 1), tmp_path / "b")
    first, both = load_dataset(a), load_dataset([a, b])
    assert both.batch_size == (14,)
    assert dataset_fingerprint(both[:8]) == dataset_fingerprint(first)  # the first keeps its ids
    assert torch.equal(
        both[8:][keys.FORCE_MAP].nan_to_num(), load_dataset(b)[keys.FORCE_MAP].nan_to_num()
    )
    assert both[keys.PARTICIPANT].unique().numel() == 14  # no id shared across collections
    splits = split_trials(both, 0.2, 0.2, seed=0, by_participant=True)
    owners = {k: set(both[keys.PARTICIPANT][v].tolist()) for k, v in splits.items()}
    assert owners["train"].isdisjoint(owners["val"] | owners["test"])
    assert sum(len(v) for v in splits.values()) == int(both[keys.VALID].sum())
    assert dataset_fingerprint(load_dataset([a])) == dataset_fingerprint(first)
    with pytest.raises(UserError, match="twice"):
        load_dataset([a, a])


def test_training_refuses_data_on_evaluation_arms(tmp_path, monkeypatch):
    monkeypatch.chdir(ROOT)
    data = _with_arms(make_dataset(n_trials=6, n_blocks=2, seed=0), 0)
    person = load_participants("recipes/participants.yaml", "evaluation")[3]
    data[keys.ANTHROPOMETRY][4] = torch.tensor([getattr(person, k) for k in ANTHROPOMETRY_RANGES])
    assert held_out_trials(data, [person]).tolist() == [4]
    path = _write(data, tmp_path / "leaky")
    recipe = yaml.safe_load((ROOT / "recipes" / "train_estimator.yaml").read_text())
    recipe.update(dataset=[str(path)], out_dir=str(tmp_path / "out"))
    (tmp_path / "r.yaml").write_text(yaml.safe_dump(recipe))
    with pytest.raises(UserError, match="trial 4 is on an arm of recipes/participants.yaml"):
        train_from_recipe(tmp_path / "r.yaml")


def test_select_ranks_pairs_by_closed_loop_on_validation_arms(tmp_path, monkeypatch):
    monkeypatch.chdir(ROOT)
    lists = yaml.safe_load((ROOT / "recipes" / "participants.yaml").read_text())
    people = tmp_path / "people.yaml"
    people.write_text(yaml.safe_dump({"validation": lists["validation"][:1]}))
    recipe = load_recipe(
        "recipes/select.yaml",
        {"participants": str(people), "max_steps": 40, "out_dir": str(tmp_path), "progress": False},
    )
    report = select_models(recipe)
    assert {r["model"] for r in report["ranking"]} == set(recipe["models"])
    keys_ = [(-r["success_rate"], r["mean_peak_force_N"]) for r in report["ranking"]]
    assert keys_ == sorted(keys_)
    for scenario in ("full_arm", "catch"):
        for row in report["scenarios"][scenario].values():
            assert len(row["success"]) == 1 and 0.0 <= row["peak_force_N"][0] < 20.0
    saved = json.loads((tmp_path / "selection.json").read_text())
    assert saved["ranking"] == report["ranking"]
    assert "| 1 |" in (tmp_path / "selection.md").read_text()
    with pytest.raises(UserError, match="evaluation"):
        select_models({**recipe, "list": "evaluation"})
