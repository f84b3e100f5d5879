"""The shipped checkpoint pairs load, and their metrics are those of these very weights."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from hmpc.modules import load_haptic_model, read_checkpoint

ROOT = Path(__file__).parents[1]
PAIRS = ("checkpoints", "checkpoints/random_only")  # the demo's pair; before DAgger


@pytest.mark.parametrize("pair", PAIRS)
def test_shipped_pair_matches_its_metrics_and_collection(pair):
    folder = ROOT / pair
    model = load_haptic_model(folder / "estimator.pt", folder / "predictor.pt")
    assert model.predictor.horizon == 20
    metrics = json.loads((folder / "metrics" / "metrics.json").read_text())
    summary = json.loads((folder / "collect_summary.json").read_text())
    assert metrics["split"] == "test" and metrics["dataset_trials"] == summary["trials"]
    for kind in ("estimator", "predictor"):
        fingerprint = read_checkpoint(folder / f"{kind}.pt")["dataset_fingerprint"]
        trained_on = metrics["trained_on_trials"][kind]
        # Trained on the evaluated dataset, or on its first trials (a shorter collection).
        assert fingerprint.endswith(f":N={trained_on},T=600")
        if trained_on == metrics["dataset_trials"]:
            assert fingerprint == metrics["dataset_fingerprint"]
    for target in metrics["targets"].values():
        assert target["holds"] == (target["ratio"] <= target["threshold_ratio"])
    assert (folder / "metrics" / "report.md").read_text().count("**holds**") == sum(
        t["holds"] for t in metrics["targets"].values()
    )
