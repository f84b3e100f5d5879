"""User mistakes get one line on stderr naming the file or key, and exit status 2."""

from __future__ import annotations

from pathlib import Path

import pytest

from hmpc.cli import main

ROOT = Path(__file__).parents[1]
ESTIMATOR = ROOT / "checkpoints" / "estimator.pt"
PREDICTOR = ROOT / "checkpoints" / "predictor.pt"


@pytest.fixture(autouse=True)
def _in_repo(monkeypatch):
    monkeypatch.chdir(ROOT)


def _fails(capsys, argv: list[str], *expected: str) -> str:
    """Runs ``hmpc argv``; checks status 2 and a single stderr line holding ``expected``."""
    capsys.readouterr()
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    for text in expected:
        assert text in err, err
    return err


def _decisions(estimator: Path, predictor: Path) -> list[str]:
    return ["decisions", "--model", f"m={estimator},{predictor}", "--driver", "m"]


def test_truncated_checkpoint(tmp_path, capsys):
    broken = tmp_path / "truncated.pt"
    broken.write_bytes(ESTIMATOR.read_bytes()[: ESTIMATOR.stat().st_size // 2])
    _fails(capsys, _decisions(broken, PREDICTOR), str(broken), "truncated or corrupt")


def test_corrupt_checkpoint(tmp_path, capsys):
    broken = tmp_path / "noise.pt"
    broken.write_bytes(b"not a torch file at all" * 10)
    _fails(capsys, _decisions(broken, PREDICTOR), str(broken), "truncated or corrupt")


def test_wrong_kind_of_checkpoint(capsys):
    _fails(
        capsys,
        _decisions(PREDICTOR, PREDICTOR),
        str(PREDICTOR),
        "expected a estimator checkpoint, got a predictor checkpoint",
    )


def test_missing_checkpoint(tmp_path, capsys):
    missing = tmp_path / "missing.pt"
    _fails(capsys, _decisions(missing, PREDICTOR), str(missing), "not found")


def test_missing_dataset(tmp_path, capsys):
    argv = ["evaluate", "--estimator", str(ESTIMATOR), "--dataset", str(tmp_path / "nothing")]
    _fails(capsys, argv, str(tmp_path / "nothing"), "no chunk_*/")


def test_dataset_listed_twice(tmp_path, capsys):
    # Several --dataset dirs are read as one dataset, as trained on `dataset: [a, b]`.
    data = str(tmp_path / "data")
    argv = ["evaluate", "--estimator", str(ESTIMATOR), "--dataset", data, data]
    _fails(capsys, argv, data, "listed twice")


def test_partial_dataset(tmp_path, capsys):
    (tmp_path / "data" / "chunk_00000").mkdir(parents=True)  # a chunk that never finished
    argv = ["evaluate", "--estimator", str(ESTIMATOR), "--dataset", str(tmp_path / "data")]
    _fails(capsys, argv, "chunk_00000", "corrupt or partial")


def test_bad_recipe_value(capsys):
    argv = ["train", "recipes/train_estimator.yaml", "--set", "optim.lr=-1"]
    _fails(capsys, argv, "'optim.lr'", "invalid value -1")


def test_unknown_recipe_key(capsys):
    _fails(capsys, ["collect", "--set", "trails=3"], "recipes/collect.yaml", "unknown key 'trails'")


def test_missing_recipe_and_bad_override_syntax(capsys):
    _fails(capsys, ["demo", "recipes/nope.yaml"], "recipe not found: recipes/nope.yaml")
    _fails(capsys, ["demo", "--set", "trials"], "--set expects KEY=VALUE, got 'trials'")


def test_invalid_yaml_recipe(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("trials: [1, 2\nseed: 0\n")
    _fails(capsys, ["demo", str(bad)], str(bad), "not valid YAML")


def test_bad_env_value_in_a_recipe(capsys):
    _fails(capsys, ["collect", "--set", "env.max_steps=-5"], "collect.env", "max_steps")


def test_render_and_select_and_closed_loop_collection_mistakes(capsys):
    _fails(capsys, ["render", "--participant", "99"], "participant", "evaluation participants")
    _fails(capsys, ["render", "--scenario", "nope"], "render.env", "unknown scenario 'nope'")
    _fails(capsys, ["select", "--set", "list=evaluation"], "validation list")
    _fails(capsys, ["collect", "recipes/collect_mpc.yaml", "--set", "epsilon=2"], "epsilon")
