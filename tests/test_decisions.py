"""Decision regret against the oracle, on the driver's trajectory."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from hmpc.cli import main
from hmpc.eval.decisions import score_decisions
from hmpc.modules import ForceMapEstimator, HapticModel, MeasurementPredictor

RECIPE = Path(__file__).parents[1] / "recipes" / "mpc.yaml"


def _model(seed: int) -> HapticModel:
    torch.manual_seed(seed)
    return HapticModel(ForceMapEstimator(), MeasurementPredictor()).eval()


def test_regret_is_scored_on_the_drivers_states_for_every_model():
    a = _model(0)
    # "a_again" follows a's trajectory in shadow: it must make exactly the driver's choices.
    models = {"a": a, "a_again": a, "b": _model(1)}
    report = score_decisions(RECIPE, models, driver="a", trials=2, max_steps=60)
    assert report["a_again"] == report["a"]
    assert report["driver"] == "a" and 0.0 <= report["driver_success"] <= 1.0
    for name in models:
        rows = report[name]
        # 60 steps at one decision per 20: 3 decisions in each of 2 trials, all in contact-free
        # or light-contact bins at the start of a trial.
        assert rows["all"]["decisions"] == 6
        assert sum(r["decisions"] for k, r in rows.items() if k != "all") == 6
        for r in rows.values():
            # The oracle's best candidate is the minimum true J: no choice beats it.
            assert r["mean_regret"] is None or r["mean_regret"] >= -1e-4
            assert 0.0 <= r["oracle_agreement"] <= 1.0
            assert 0 <= r["chose_failing"] <= r["decisions"]
    with pytest.raises(ValueError, match="driver 'c' is not one of the models"):
        score_decisions(RECIPE, models, driver="c", trials=1, max_steps=1)
    with pytest.raises(ValueError, match="trials and max_steps must be >= 1, got 0 and 5"):
        score_decisions(RECIPE, models, driver="a", trials=0, max_steps=5)


def test_decisions_command_scores_the_shipped_pair_and_rejects_a_bad_model_flag(
    tmp_path, monkeypatch, capsys
):
    pair = "shipped=checkpoints/estimator.pt,checkpoints/predictor.pt"
    monkeypatch.chdir(Path(__file__).parents[1])
    out = tmp_path / "decisions.json"
    args = ["decisions", "--model", pair, "--driver", "shipped", "--trials", "1"]
    assert main([*args, "--max-steps", "20", "--out", str(out)]) == 0
    report = json.loads(out.read_text())
    assert report["driver"] == "shipped" and report["shipped"]["all"]["decisions"] == 1
    capsys.readouterr()
    assert main(["decisions", "--model", "shipped", "--driver", "shipped"]) == 2
    assert "--model expects NAME=ESTIMATOR.pt,PREDICTOR.pt" in capsys.readouterr().err
    assert main(["decisions", "--model", pair, "--model", pair, "--driver", "shipped"]) == 2
    assert "--model 'shipped' is given twice" in capsys.readouterr().err
