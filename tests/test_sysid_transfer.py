"""The transfer experiment of ``hmpc sysid-transfer`` (issue 30, item 4): its recipe checks,
its table and targets, and the whole pipeline on a tiny budget (slow)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from hmpc.config import UserError, load_recipe
from hmpc.sysid.transfer import check_transfer_config, transfer_table

ROOT = Path(__file__).resolve().parents[1]


def test_the_shipped_recipe_is_valid(monkeypatch):
    monkeypatch.chdir(ROOT)
    cfg = check_transfer_config(load_recipe("recipes/sysid_transfer.yaml"))
    assert {"random", "mpc_full_arm", "mpc_catch"} <= set(cfg["collect"])
    assert cfg["horizon_steps"] == [20, 5]


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"hidden": {"frictoin": 0.4}}, "hidden: .*frictoin"),
        ({"hidden": {"friction": 3.0}}, r"hidden: .*friction must lie in \[0, 2\]"),
        ({"seeds": []}, "seeds must be a non-empty list"),
        ({"horizon_steps": 20}, "horizon_steps must be a non-empty list"),
        ({"collect": {"random": {"recipe": "recipes/collect.yaml", "sett": {}}}}, "sett"),
        ({"train": {"estimator": {"recipe": "recipes/train_estimator.yaml"}}}, "predictor"),
        ({"shipped": {"estimator": "nowhere.pt", "predictor": "nowhere.pt"}}, "nowhere.pt"),
        ({"evaluate": "recipes/select.yaml"}, r"evaluate must be \{recipe"),
        ({"sedes": [0]}, "unknown sysid-transfer key"),
    ],
)
def test_a_bad_recipe_names_its_key(monkeypatch, change, message):
    monkeypatch.chdir(ROOT)
    recipe = load_recipe("recipes/sysid_transfer.yaml") | change
    with pytest.raises(UserError, match=message):
        check_transfer_config(recipe)


def _report(successes: dict[str, list[int]]) -> dict:
    """A select report with one scenario whose trials succeed as given per model."""
    rows = {m: {"success": s, "safety_stops": len(s) - sum(s)} for m, s in successes.items()}
    return {"scenarios": {"full_arm": rows}}


def test_the_table_pools_seeds_and_checks_b_against_c():
    reports = {
        0: _report({"shipped": [1, 0, 0, 0], "fitted": [1, 1, 1, 0], "hidden": [1, 1, 1, 1]}),
        1: _report({"shipped": [0, 0, 0, 0], "fitted": [1, 1, 1, 1], "hidden": [1, 1, 1, 1]}),
    }
    row = transfer_table(reports, 5.0)["full_arm"]
    assert row["shipped"]["successes"] == 1 and row["shipped"]["trials"] == 8
    assert row["fitted_minus_hidden_points"] == pytest.approx(-12.5)
    assert row["shipped_minus_hidden_points"] == pytest.approx(-87.5)
    assert not row["target_met"]
    assert transfer_table(reports, 12.5)["full_arm"]["target_met"]
    better = {0: _report({"shipped": [0], "fitted": [1], "hidden": [0]})}
    assert transfer_table(better, 5.0)["full_arm"]["target_met"]  # (b) above the ceiling


@pytest.mark.slow
def test_the_pipeline_runs_end_to_end_and_resumes(tmp_path, monkeypatch):
    """Every stage on a tiny budget: recordings of the hidden garment, a fit, data in both
    simulators, fine-tuned pairs, and the three pairs dressing in the hidden garment."""
    monkeypatch.chdir(ROOT)
    recipe = load_recipe("recipes/sysid_transfer.yaml")
    recipe["out_dir"] = str(tmp_path / "transfer")
    recipe["progress"] = False
    recipe["fit"]["set"] |= {
        "generations": 1,
        "population": 4,
        "profile.points": 0,
        "loss_copies": 2,
        "chaos_ensemble": 2,
        "wandb.mode": "disabled",
    }
    tiny = {"steps": 60, "workers": 1, "guard": None}
    recipe["collect"] = {
        "random": {
            "recipe": "recipes/collect.yaml",
            "set": {**tiny, "trials": 10, "trials_per_chunk": 10},
        },
        "mpc_full_arm": {
            "recipe": "recipes/collect_mpc.yaml",
            "set": {**tiny, "trials": 2, "trials_per_chunk": 2, "env.scenario": "full_arm"},
        },
    }
    for kind in ("estimator", "predictor"):
        recipe["train"][kind]["set"] |= {"train.max_epochs": 1, "log.logger": "none"}
    recipe["evaluate"]["set"] |= {"max_steps": 40}
    recipe["seeds"], recipe["horizon_steps"] = [0], [20]

    from hmpc.sysid.transfer import run_transfer

    report = run_transfer(recipe)
    out = tmp_path / "transfer"
    hidden = json.loads((out / "recordings" / "fit" / "record.json").read_text())["garment"]
    assert hidden["friction"] == recipe["hidden"]["friction"]
    assert hidden["damping"] == 1.0  # sysid_record.yaml's own hidden garment does not leak in
    assert set(report["fitted"]) == set(load_recipe("recipes/sysid.yaml")["parameters"])
    for simulator in ("fitted", "hidden"):
        for name in ("random", "mpc_full_arm"):
            summary = json.loads((out / "data" / simulator / name / "summary.json").read_text())
            assert summary["trials"] == (10 if name == "random" else 2)
        for kind in ("estimator", "predictor"):
            assert Path(report["models"][simulator][kind]).is_file()
    table = report["table"]
    assert set(table) == {"full_arm 0.20 s", "catch 0.20 s"}
    assert table["full_arm 0.20 s"]["shipped"]["trials"] == 10  # the validation arms, one seed
    assert "(b) tuned in the fitted sim" in (out / "transfer.md").read_text()
    assert (out / "transfer.png").stat().st_size > 0
    assert set(report["stages_wall_s"]) == {"record", "fit", "collect", "train", "evaluate"}
    # A rerun reads every stage from disk: the same table, nothing recomputed.
    kept = [
        out / "recordings" / "fit" / "record.json",
        out / "fit" / "fit.json",
        out / "models" / "fitted" / "predictor" / "predictor.pt",
        out / "evaluate" / "h20_seed_0" / "selection.json",
    ]
    written = [path.stat().st_mtime_ns for path in kept]
    again = run_transfer(recipe)
    assert again["table"] == table
    assert [path.stat().st_mtime_ns for path in kept] == written
    # Another experiment in the same out_dir is refused, naming what differs.
    recipe["hidden"] = {**recipe["hidden"], "friction": 0.5}
    with pytest.raises(UserError, match=r"\['hidden'\] differ"):
        run_transfer(recipe)
