"""Self-supervised collection: chunked storage, resume, exclusion of diverged trials."""

from __future__ import annotations

import copy
import json
import shutil
from pathlib import Path

import pytest
import torch
import yaml
from tensordict import TensorDict

from hmpc import keys
from hmpc.data.collect import (
    EDGE_STRAIN,
    RandomDecisionPolicy,
    collect,
    collect_chunk,
    strain_histograms,
)
from hmpc.data.dataset import load_dataset

RECIPE = Path(__file__).parents[1] / "recipes" / "collect.yaml"


@pytest.fixture
def cfg(tmp_path: Path) -> dict:
    c = yaml.safe_load(RECIPE.read_text())
    c.update(
        out_dir=str(tmp_path / "data"),
        trials=3,
        trials_per_chunk=2,
        workers=1,
        steps=40,
        progress=False,
    )
    return c


def test_collect_resume_reproduces_the_uninterrupted_dataset(cfg):
    summary = collect(cfg)
    assert summary["trials"] == 3
    assert set(summary["excluded"]) == {
        keys.SIM_ERROR,
        keys.SAFETY_STOP,
        "gripper_collision",
        "out_of_reach",
    }
    full = load_dataset(cfg["out_dir"])
    assert full[keys.MEASUREMENT].shape == (3, 40, keys.MEAS_DIM)
    # Interrupt: chunk 1 never finished (only its temporary folder exists), then rerun.
    out = Path(cfg["out_dir"])
    shutil.rmtree(out / "chunk_00001")
    (out / ".tmp_chunk_00001").mkdir()
    collect(cfg)
    again = load_dataset(cfg["out_dir"])
    for k in (keys.MEASUREMENT, keys.FORCE_MAP, keys.ACTION, keys.VALID):
        assert torch.equal(full[k], again[k])
    meta = json.loads((out / "chunk_00000" / "collection.json").read_text())
    assert meta["seed"] == cfg["seed"] and "torch" in meta["versions"]
    assert len(meta["participants"]) == 2


def test_actions_are_held_for_a_decision_and_stay_forward(cfg):
    cfg["guard"] = None  # the guard's retreats are tested in test_guard.py
    data = load_dataset_after(cfg)
    a = data[keys.ACTION]
    blocks = a.reshape(3, 2, keys.STEPS_PER_DECISION, keys.ACTION_DIM)
    assert torch.equal(blocks, blocks[:, :, :1].expand_as(blocks))
    assert (a[..., 0] >= 0).all()


def load_dataset_after(cfg: dict):
    collect(cfg)
    return load_dataset(cfg["out_dir"])


def test_diverged_trials_are_excluded_and_counted(cfg):
    bad = copy.deepcopy(cfg)
    # Any cloth motion above 1 mm/s now counts as divergence: every trial is a sim error.
    bad["env"]["solver"] = {"max_speed": 0.001}
    meta = collect_chunk(0, bad)
    assert meta["excluded"][keys.SIM_ERROR] == 2
    with pytest.raises(ValueError, match="no valid trial"):
        load_dataset(bad["out_dir"])


def test_corrupt_chunk_is_a_clear_error(cfg):
    collect(cfg)
    (Path(cfg["out_dir"]) / "chunk_00000" / "meta.json").unlink()
    with pytest.raises(ValueError, match="corrupt or partial"):
        load_dataset(cfg["out_dir"])


def test_unknown_collect_key_raises(cfg):
    cfg["trails"] = 5
    with pytest.raises(ValueError, match="trails"):
        collect(cfg)


def test_random_policy_covers_the_candidates():
    cands = torch.tensor([[0.1, 0.0, 0.0, 0.0], [0.0, 0.1, 0.0, 0.02]])
    cfg = {
        "candidate_fraction": 1.0,
        "perturbation": 0.0,
        "uniform_low": [0, 0, 0, 0],
        "uniform_high": [0, 0, 0, 0],
    }
    policy = RandomDecisionPolicy(cands, cfg, generator=torch.Generator().manual_seed(0))
    a = policy.draw(200)
    assert ((a == cands[0]).all(-1) | (a == cands[1]).all(-1)).all()
    assert (a == cands[1]).all(-1).any() and (a == cands[0]).all(-1).any()


def test_strain_is_summarised_over_the_steps_before_the_force_limit(cfg):
    # Trial 0 passes 10 N at step 3, trial 1 is excluded at step 5 (a sim error, say).
    force = torch.zeros(2, 8, keys.MEAS_DIM)
    force[0, 3:, keys.FORCE.start] = 12.0
    strain = torch.full((2, 8, 2), 0.5)  # after the limit or the exclusion: never counted
    strain[0, :3] = torch.tensor([0.0105, 0.0205])
    strain[1, :5] = torch.tensor([0.0305, 0.0405])
    rollout = TensorDict(
        {"next": {keys.MEASUREMENT: force, EDGE_STRAIN: strain}}, batch_size=[2, 8]
    )
    h = strain_histograms(rollout, torch.tensor([8, 5]), force=10.0)
    assert h["steps"] == 3 + 5
    p99 = torch.tensor(h["p99_histogram"])
    assert p99[10] == 3 and p99[30] == 5 and p99.sum() == 8
    assert h["max_largest"] == pytest.approx(0.0405)
    # The collection's summary merges the chunks' histograms.
    summary = collect(cfg)["edge_strain"]
    assert summary["up_to_force_N"] == cfg["strain_up_to_force"]
    assert 0 < summary["steps"] <= cfg["trials"] * cfg["steps"]
    assert 0 <= summary["step_p99"]["p50"] <= summary["step_max"]["p99.9"]
    assert summary["step_p99"]["max"] <= summary["step_max"]["max"]
