"""One recipe loader for every command: `decisions`, `check-scenarios` and `evaluate` read
recipes whose defaults are their former flags' defaults; flags set the keys of their names;
an unknown key is an error naming it; `train` reads its recipe over its defaults."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml

import hmpc.eval.decisions as decisions
import hmpc.eval.metrics as metrics
import hmpc.eval.scenario_check as scenario_check
from hmpc.cli import main
from hmpc.config import UserError, load_recipe
from hmpc.train import default_config, recipe_defaults

ROOT = Path(__file__).parents[1]
E, P = "checkpoints/estimator.pt", "checkpoints/predictor.pt"


@pytest.fixture(autouse=True)
def _in_repo(monkeypatch):
    monkeypatch.chdir(ROOT)


def _calls(monkeypatch, module, name: str, result) -> list[tuple]:
    """Replaces ``module.name`` by a recorder returning ``result``; the calls' arguments."""
    calls: list[tuple] = []

    def record(*args, **kwargs):
        calls.append((*args, *kwargs.values()))
        return result

    monkeypatch.setattr(module, name, record)
    return calls


def test_shipped_recipes_hold_the_former_flag_defaults():
    assert load_recipe("recipes/check_scenarios.yaml") == {
        "participants": "recipes/participants.yaml",
        "list": "evaluation",
        "scenarios": ["catch", "full_arm"],
        "count": None,
        "jitter_repeats": 0,
        "oracle": False,
        "horizons": [1, 20],
        "oracle_steps": 1500,
        "mpc": "recipes/mpc_paper.yaml",  # the paper's J, as issue 26 judges designs
        "out": "outputs/scenario_check.json",
    }
    assert load_recipe("recipes/decisions.yaml") == {
        "mpc": "recipes/mpc.yaml",
        "models": None,
        "driver": None,
        "horizon_steps": None,  # the MPC recipe's, as before
        "scenario": "full_arm",
        "trials": 8,
        "max_steps": 1500,
        "seed": 0,
        "out": "outputs/decisions.json",
    }
    assert load_recipe("recipes/evaluate.yaml") == {
        "estimator": None,
        "predictor": None,
        "dataset": None,
        "out": "outputs/metrics",
        "split": "test",
    }


def test_check_scenarios_keeps_its_command_line_and_set_is_the_simulator(monkeypatch, tmp_path):
    shares = {"as_in_the_paper": 1.0, "hooked_on_the_fist": 0.0}
    calls = _calls(
        monkeypatch, scenario_check, "check_scenarios", {"catch": shares, "full_arm": shares}
    )
    out = str(tmp_path / "check.json")
    argv = ["check-scenarios", "recipes/participants.yaml", "--list", "validation"]
    assert main([*argv, "--set", "garment.friction=0.5", "--out", out]) == 0
    assert calls[-1] == (
        "recipes/participants.yaml",
        "validation",
        None,  # no --oracle: no horizons
        ("catch", "full_arm"),
        None,
        1500,
        {"garment": {"friction": 0.5}},
        0,
        "recipes/mpc_paper.yaml",
    )
    assert json.loads(Path(out).read_text())["catch"] == shares
    args = ["--oracle", "--horizons", "5", "--count", "2", "--out", out, "--jitter-repeats", "1"]
    assert main(["check-scenarios", *args, "--oracle-steps", "60", "--scenarios", "catch"]) == 0
    assert calls[-1][:-1] == (
        "recipes/participants.yaml",
        "evaluation",
        [5],
        ("catch",),
        2,
        60,
        {},
        1,
    )
    assert main(["check-scenarios", "--mpc", "recipes/mpc.yaml", "--out", out]) == 0
    assert calls[-1][-1] == "recipes/mpc.yaml"
    mine = tmp_path / "mine.yaml"
    mine.write_text(yaml.safe_dump({**load_recipe("recipes/check_scenarios.yaml"), "list": "x"}))
    assert main(["check-scenarios", "--recipe", str(mine), "--out", out]) == 0
    assert calls[-1][1] == "x"


def test_decisions_reads_its_recipe_and_the_flags_set_its_keys(monkeypatch, tmp_path):
    calls = _calls(monkeypatch, decisions, "score_decisions", {"driver": "a"})
    out = tmp_path / "d.json"
    argv = ["decisions", "--model", f"a={E},{P}", "--driver", "a", "--out", str(out)]
    assert main([*argv, "--trials", "2", "--recipe", "recipes/mpc.yaml"]) == 0
    mpc, models, *rest = calls[-1]
    assert mpc == "recipes/mpc.yaml" and list(models) == ["a"]
    assert rest == ["a", "full_arm", 2, 1500, 0, None]  # driver .. seed, horizon_steps
    assert json.loads(out.read_text()) == {"driver": "a"}
    assert main([*argv, "--set", "horizon_steps=5", "--set", "scenario=catch"]) == 0
    assert calls[-1][3] == "catch" and calls[-1][-1] == 5
    recipe = tmp_path / "decisions.yaml"
    pairs = {"a": {"estimator": E, "predictor": P}, "b": {"estimator": E, "predictor": P}}
    fields = {**load_recipe("recipes/decisions.yaml"), "models": pairs, "driver": "b"}
    recipe.write_text(yaml.safe_dump({**fields, "out": str(out)}))
    assert main(["decisions", str(recipe)]) == 0  # no flag needed
    assert list(calls[-1][1]) == ["a", "b"] and calls[-1][2] == "b"


def test_evaluate_reads_its_recipe(monkeypatch, tmp_path):
    calls = _calls(monkeypatch, metrics, "evaluate", {"targets": {}})
    monkeypatch.setattr(metrics, "load_dataset", lambda dirs: ("loaded", dirs))
    assert main(["evaluate", "--estimator", E, "--dataset", "d1", "d2", "--split", "val"]) == 0
    assert calls[-1] == (E, None, ("loaded", ["d1", "d2"]), "outputs/metrics", "val")
    assert main(["evaluate", "--set", "predictor=P.pt", "--set", "dataset=d"]) == 0
    assert calls[-1] == (None, "P.pt", ("loaded", "d"), "outputs/metrics", "test")


@pytest.mark.parametrize(
    ("argv", "expected"),
    [
        (["decisions", "--set", "trails=3"], "recipes/decisions.yaml: unknown key 'trails'"),
        (["evaluate", "--set", "splt=val"], "recipes/evaluate.yaml: unknown key 'splt'"),
        (["evaluate", "--estimator", E], "evaluate: no dataset"),
        (["decisions", "--driver", "a"], "decisions: no models to score"),
        (["decisions", "--model", f"a={E},{P}"], "decisions: no driver"),
        (["check-scenarios", "--count", "0"], "count >= 1 or null"),
    ],
)
def test_recipe_mistakes_are_named(capsys, argv, expected):
    assert main(argv) == 2
    assert expected in capsys.readouterr().err


def test_an_unknown_key_of_a_check_scenarios_recipe_is_named(tmp_path, capsys):
    mine = tmp_path / "mine.yaml"
    mine.write_text(yaml.safe_dump({**load_recipe("recipes/check_scenarios.yaml"), "lsit": "x"}))
    assert main(["check-scenarios", "--recipe", str(mine)]) == 2
    assert "unknown check-scenarios key(s) ['lsit']" in capsys.readouterr().err


def test_train_reads_its_recipe_over_its_defaults(tmp_path):
    partial = tmp_path / "partial.yaml"
    partial.write_text(yaml.safe_dump({"kind": "predictor", "dataset": "d", "out_dir": "o"}))
    recipe = load_recipe(partial, {"train.max_epochs": 3}, recipe_defaults)
    assert recipe["train"]["max_epochs"] == 3  # a key the file leaves out can be set
    assert recipe["model"] == default_config("predictor")["model"]
    assert recipe["held_out_participants"] is None
    partial.write_text(yaml.safe_dump({"kind": "estimator", "optim": {"lr_typo": 1.0}}))
    with pytest.raises(UserError, match=r"partial.yaml: unknown key 'optim.lr_typo'"):
        load_recipe(partial, None, recipe_defaults)
    partial.write_text(yaml.safe_dump({"dataset": "d"}))
    with pytest.raises(UserError, match="missing 'kind'"):
        load_recipe(partial, None, recipe_defaults)


def test_the_paper_mpc_recipe_is_mpc_yaml_less_hmpcs_additions():
    """recipes/mpc_paper.yaml: d fixed in the torso frame, no clearance, no stop avoidance;
    every other key (weights, candidates, timing, safety) is recipes/mpc.yaml's."""
    paper, ours = load_recipe("recipes/mpc_paper.yaml"), load_recipe("recipes/mpc.yaml")
    assert paper["cost"] == {**ours["cost"], "direction_frame": "torso"}
    assert paper["clearance"] is None and paper["stop_avoidance"] is None
    same = set(ours) - {"cost", "clearance", "stop_avoidance"}
    assert {k: paper[k] for k in same} == {k: ours[k] for k in same}
    assert set(paper) == set(ours)


def test_set_may_add_simulator_keys_to_an_env_section_which_the_simulator_checks():
    """`env` holds DressingConfig overrides: --set may add keys there (DressingConfig names a
    wrong one); anywhere else a key the recipe lacks is an error that names it."""
    from hmpc.config import parse_overrides
    from hmpc.envs import DressingConfig

    recipe = load_recipe(
        "recipes/render.yaml",
        parse_overrides(["env.garment.friction=0.5", "env.participant={fingers: 2}"]),
    )
    assert recipe["env"] == {"garment": {"friction": 0.5}, "participant": {"fingers": 2}}
    assert DressingConfig.from_dict(recipe["env"]).garment.friction == 0.5
    typo = load_recipe("recipes/render.yaml", {"env.garment.fricton": 0.5})["env"]
    with pytest.raises((TypeError, ValueError), match="fricton"):
        DressingConfig.from_dict(typo)
    with pytest.raises(UserError, match="unknown key 'seeds.x'"):
        load_recipe("recipes/render.yaml", {"seeds.x": 1})
