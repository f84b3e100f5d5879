"""Chunk backends: worker processes and Ray tasks run the same chunks to the same bytes."""

from __future__ import annotations

import json
import os
import shutil
import sys
from pathlib import Path

import pytest
import torch
import worker_fns
import yaml

from hmpc.cli import main
from hmpc.config import UserError, load_recipe
from hmpc.data.collect import collect
from hmpc.eval.table1 import run_table1
from hmpc.runtime.backend import RAY_EXTRA, Backend, in_processes

ROOT = Path(__file__).parents[1]
# Fields that hold wall times: the only ones that may differ between two runs of a chunk; and
# the checkout's commit, which moves when someone commits between the two runs of a test.
WALL = {"wall_s", "wall_s_this_run", "chunk_wall_s_total", "git_revision"}


@pytest.fixture(autouse=True)
def _in_repo(monkeypatch):
    monkeypatch.chdir(ROOT)  # the recipes' relative paths


def _collect_cfg(out: Path, **overrides) -> dict:
    cfg = yaml.safe_load((ROOT / "recipes" / "collect.yaml").read_text())
    cfg.update(out_dir=str(out), trials=3, trials_per_chunk=2, workers=1, steps=40, progress=False)
    cfg.update(overrides)
    return cfg


def _without_wall(d: dict) -> dict:
    return {k: v for k, v in d.items() if k not in WALL}


def assert_same_collection(a: Path, b: Path) -> None:
    """Every chunk file byte for byte (``collection.json`` up to its wall time), and
    ``summary.json`` up to its wall times."""
    files = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file())
    assert files == sorted(p.relative_to(b) for p in b.rglob("*") if p.is_file())
    for rel in files:
        if rel.name in ("collection.json", "summary.json"):
            one, two = (json.loads((root / rel).read_text()) for root in (a, b))
            assert _without_wall(one) == _without_wall(two), rel
        else:
            assert (a / rel).read_bytes() == (b / rel).read_bytes(), rel


def test_process_workers_return_every_result_and_a_dead_worker_is_an_error_not_a_hang():
    assert sorted(in_processes(worker_fns.square, [1, 2, 3], 2, "nothing")) == [1, 4, 9]
    with pytest.raises(RuntimeError, match="worker process died.*the chunks are kept"):
        list(in_processes(worker_fns.die_on_two, [1, 2, 3], 2, "the chunks are kept"))


def test_fresh_process_gives_every_job_its_own_worker():
    # Table I: a long run's state in a worker (memory, threads) must not carry over to the next
    # chunk. Collection keeps its workers (imports cost ~5 s per process).
    assert len(set(in_processes(worker_fns.pid, [0, 1, 2], 1, "nothing", True))) == 3
    assert len(set(in_processes(worker_fns.pid, [0, 1, 2], 1, "nothing", False))) == 1


def test_a_failing_worker_job_raises_and_the_jobs_not_started_are_cancelled(tmp_path):
    jobs = [(i, str(tmp_path)) for i in range(6)]
    with pytest.raises(ValueError, match="job 0 failed"):
        list(in_processes(worker_fns.fail_or_touch, jobs, 1, "nothing", True))
    # One worker holds at most two queued jobs when job 0's error arrives; the rest never run.
    assert not (tmp_path / "5.done").exists()


@pytest.mark.parametrize(
    ("section", "message"),
    [
        ({"backend": "dask"}, "backend must be one of"),
        ({"ray": {"adress": "auto"}}, "ray takes"),
        ({"ray": {"num_cpus_per_worker": 0}}, "num_cpus_per_worker"),
        ({"ray": {"threads_per_worker": 1.5}}, "threads_per_worker"),
        ({"ray": {"num_gpus_per_worker": -1}}, "num_gpus_per_worker"),
        ({"workers": 0}, "workers"),
    ],
)
def test_backend_mistakes_are_user_errors(section, message):
    with pytest.raises(UserError, match=message):
        Backend.from_recipe({"workers": 2, **section}, "collect")


@pytest.mark.parametrize("command", ["collect", "table1"])
def test_backend_ray_without_ray_is_one_line_naming_the_extra(command, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError
    assert main([command, "--set", "backend=ray", "--set", "out_dir=/nonexistent/x"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and RAY_EXTRA in err


def test_recipes_default_to_the_process_backend():
    for name in ("collect", "collect_mpc", "collect_oracle", "table1", "demo"):
        recipe = load_recipe(f"recipes/{name}.yaml")
        backend = Backend.from_recipe(recipe, name)
        assert backend.kind == "process" and backend.threads == 1, name
        assert backend.address is None, name
    # A recipe written before the keys runs on the process backend.
    assert Backend.from_recipe({"workers": 2}) == Backend("process", workers=2)


@pytest.fixture(scope="module")
def ray():
    """A local Ray of 2 CPUs shared by this module's tests (``Backend.run`` joins a running
    Ray and leaves it running), so that each test does not pay Ray's start (~8 s here)."""
    ray = pytest.importorskip("ray")
    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False)
    ray.cloudpickle.register_pickle_by_value(worker_fns)  # tests/ is not on the workers' path
    yield ray
    ray.shutdown()


@pytest.fixture(scope="module")
def process_collection(tmp_path_factory) -> Path:
    """A tiny collection on the process backend (in this process): the reference."""
    out = tmp_path_factory.mktemp("process") / "data"
    collect(_collect_cfg(out))
    return out


def test_ray_collection_is_the_process_collection(
    tmp_path, process_collection, capsys, monkeypatch
):
    ray = pytest.importorskip("ray")
    assert not ray.is_initialized()  # this test starts and stops its own local Ray
    monkeypatch.setenv("RAY_ADDRESS", "127.0.0.1:1")  # address null: never a cluster's
    collect(_collect_cfg(tmp_path, workers=2, backend="ray"))
    assert "ray backend: a local Ray started here (2 CPUs" in capsys.readouterr().err
    assert not ray.is_initialized()
    assert_same_collection(process_collection, tmp_path)


def test_a_local_ray_runs_its_workers_at_our_niceness_not_rays_15():
    ray = pytest.importorskip("ray")
    assert not ray.is_initialized()  # the backend starts (and stops) this local Ray
    assert list(Backend("ray", workers=1).run(os.nice, [0], "nothing")) == [os.nice(0)]
    assert "RAY_worker_niceness" not in os.environ  # set only while Ray starts


def test_a_collection_killed_mid_way_resumes_on_ray_to_the_same_dataset(
    tmp_path, process_collection, ray
):
    out = tmp_path / "data"
    shutil.copytree(process_collection, out)
    # Killed mid-way: chunk 1 never finished (only its temporary folder exists).
    shutil.rmtree(out / "chunk_00001")
    (out / ".tmp_chunk_00001").mkdir()
    (out / "summary.json").unlink()
    collect(_collect_cfg(out, workers=2, backend="ray"))
    assert_same_collection(process_collection, out)


def test_ray_table1_chunks_are_the_process_chunks(tmp_path, ray, capsys):
    overrides = {
        "participants.count": 1,
        "trials": 1,
        "max_steps": 25,
        "scenarios": ["catch"],
        "rows": {"mpc": [5], "oracle": [], "cem": [], "mppi": [], "straight_line": True},
        "row_sets": None,  # the hmpc rows only
        "batch_size": 1,
        "progress": False,
        "render": None,
    }
    runs = {}
    for kind, workers in (("process", 1), ("ray", 2)):
        out = tmp_path / kind
        more = {"out_dir": str(out), "workers": workers, "backend": kind}
        report = run_table1(load_recipe("recipes/table1.yaml", {**overrides, **more}))
        assert report["chunks_run"] == 2
        runs[kind] = out
    for path in sorted((runs["process"] / "chunks").glob("*.pt")):
        one = torch.load(path, weights_only=False)
        two = torch.load(runs["ray"] / "chunks" / path.name, weights_only=False)
        assert _without_wall(one).keys() == _without_wall(two).keys()
        assert one["trials"] == two["trials"] and one["spec"] == two["spec"]
        for key in ("pos", "force"):  # NaN after each trial's end
            torch.testing.assert_close(one[key], two[key], rtol=0, atol=0, equal_nan=True)
    assert "ray backend: the Ray already running in this process" in capsys.readouterr().err
    one, two = (json.loads((runs[k] / "results.json").read_text()) for k in runs)
    for key in ("summary", "targets", "trials"):  # not the wall times, paths or backend
        assert one[key] == two[key], key


def test_ray_jobs_raise_their_own_errors_and_a_dead_worker_is_an_error(ray):
    backend = Backend("ray", workers=2)
    assert sorted(backend.run(worker_fns.square, [1, 2, 3], "nothing")) == [1, 4, 9]
    with pytest.raises(ValueError, match="job 0 failed"):
        list(backend.run(worker_fns.fail_or_touch, [(0, "/nonexistent")], "nothing"))
    with pytest.raises(RuntimeError, match="Ray worker died.*the chunks are kept"):
        list(backend.run(worker_fns.die_on_two, [1, 2, 3], "the chunks are kept"))
    gpus = ray.cluster_resources().get("GPU", 0)
    too_many = Backend("ray", workers=2, num_gpus_per_worker=gpus + 1)
    with pytest.raises(UserError, match=f"num_gpus_per_worker is {gpus + 1:g}, but the Ray"):
        list(too_many.run(worker_fns.square, [1], "nothing"))
