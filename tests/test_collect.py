"""Self-supervised collection: chunked storage, resume, exclusion of diverged trials."""

from __future__ import annotations

import copy
import json
import shutil
from pathlib import Path

import pytest
import torch
import yaml

from hmpc import keys
from hmpc.data.collect import RandomDecisionPolicy, collect, collect_chunk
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
