"""Table I of the paper in simulation: controllers x participants x scenarios x trials.

Every cell of the paper's protocol is a batch of envs: for each scenario, each row of the table
(learned MPC at a horizon, the oracle, CEM, MPPI, the straight line) drives ``trials`` envs per
participant, all rows side by side in one batched env (:class:`~hmpc.runtime.rollout.RowGroups`).
``batch_size`` caps the envs simulated together: the (row, trial) grid is then cut into chunks,
each run (``workers`` processes at a time, or Ray tasks: ``backend``,
:mod:`hmpc.runtime.backend`), saved to ``out_dir/chunks/`` and skipped by a rerun (the unit of
resumption, whichever backend made the chunk). Trials
differ by the env's velocity noise and a per-trial jitter of the participant's fist
(``pose_jitter``; the start pose stays that of the listed arm).

Row sets: the recipe's own ``mpc`` and ``rows`` are the table's set (``hmpc``); ``row_sets``
adds sets beside it, each its own MPC recipe and rows (``recipes/table1.yaml``: ``paper``, the
paper's J exactly, ``recipes/mpc_paper.yaml``), whose row names carry the set's name
(``MPC 0.20 s (paper)``). Every row set's rows share the table's trials, arms and seeds.

Outputs (:mod:`hmpc.eval.table1_report`): ``table1.md`` (success beside the paper's, forces,
stops, spread across participants, what each set adds to the paper's controller, the issue's
targets per set), ``results.json`` (one row per trial) and the paths and force plots per set.

    hmpc table1 recipes/table1.yaml [--set trials=2]
"""

from __future__ import annotations

import functools
import hashlib
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from tqdm.auto import tqdm

from hmpc import keys
from hmpc.config import UserError, check_keys, load_recipe
from hmpc.envs import dressing
from hmpc.envs.dressing.anthropometry import Anthropometry
from hmpc.keys import GRIPPER_COLLISION, OUT_OF_REACH
from hmpc.mpc.controllers import CONTROLLER_KINDS, PLANNING_KINDS, ControllerFactory, ControllerSpec
from hmpc.mpc.policy import load_model, mpc_recipe
from hmpc.runtime.backend import Backend, worker_threads
from hmpc.runtime.participants import load_participants
from hmpc.runtime.rollout import env_config, run_row_groups

TABLE1_KEYS = {
    "mpc",
    "checkpoints",
    "participants",
    "scenarios",
    "trials",
    "pose_jitter",
    "rows",
    "max_steps",
    "batch_size",
    "workers",
    "backend",
    "ray",
    "seed",
    "out_dir",
    "progress",
    "env",
    "render",
    "row_sets",
}
# Absent: the process backend (hmpc.runtime.backend); no row set beside the table's own.
OPTIONAL_KEYS = {"backend", "ray", "row_sets"}
RENDER_KEYS = {"recipe", "controller", "horizon_steps", "participant"}
ROW_SET_KEYS = {"mpc", "rows"}
MAIN_SET = "hmpc"  # the name of the rows of the recipe's own ``mpc`` and ``rows``
PARTICIPANT_KEYS = {"file", "list", "count"}
# Row kinds with horizons (env steps), and their labels in the table.
SCENARIOS = ("full_arm", "catch")
FLAGS = (keys.SUCCESS, keys.SAFETY_STOP, keys.SIM_ERROR, GRIPPER_COLLISION, OUT_OF_REACH)
CHUNK_DIR = "chunks"


def _positive_int(value: Any, where: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise UserError(f"{where} must be an int >= 1, got {value!r}")
    return value


def table_rows(
    rows: dict[str, Any], row_set: str | None = None, where: str = "table1.rows"
) -> list[ControllerSpec]:
    """The rows (controllers) named by a ``rows`` section, in table order, of ``row_set``
    (``[]`` for a section that names none).

    Example:
        >>> [r.name for r in table_rows({"mpc": [1, 20], "oracle": [20], "straight_line": True})]
        ['MPC 0.01 s', 'MPC 0.20 s', 'oracle 0.20 s', 'straight line']
        >>> [r.name for r in table_rows({"oracle": [5]}, "paper")]
        ['oracle 0.05 s (paper)']
    """
    if not isinstance(rows, dict):
        raise UserError(f"{where} must be a mapping of {sorted(CONTROLLER_KINDS)}, got {rows!r}")
    unknown = set(rows) - set(CONTROLLER_KINDS)
    if unknown:
        raise UserError(
            f"{where}: unknown row kind(s) {sorted(unknown)}; use {sorted(CONTROLLER_KINDS)}"
        )
    out = []
    for kind in PLANNING_KINDS:
        horizons = rows.get(kind) or []
        if not isinstance(horizons, list):
            raise UserError(f"{where}.{kind} must be a list of horizons, got {horizons!r}")
        if len(set(horizons)) != len(horizons):
            raise UserError(f"{where}.{kind} lists a horizon twice: {horizons}")
        for h in horizons:
            steps = _positive_int(h, f"{where}.{kind} horizon (env steps)")
            out.append(ControllerSpec(kind, steps, row_set))
    if not isinstance(rows.get("straight_line", False), bool):
        raise UserError(f"{where}.straight_line must be true or false")
    if rows.get("straight_line", False):
        out.append(ControllerSpec("straight_line", row_set=row_set))
    return out


def row_sets(recipe: dict[str, Any]) -> dict[str | None, dict[str, Any]]:
    """The table's row sets, each ``{"mpc": recipe, "rows": section}``: the recipe's own
    (key ``None``, named :data:`MAIN_SET` in the table) and those of ``row_sets``.

    Example:
        >>> sets = row_sets({"mpc": "recipes/mpc.yaml", "rows": {"mpc": [20]},
        ...                  "row_sets": {"paper": {"mpc": "recipes/mpc_paper.yaml",
        ...                                         "rows": {"oracle": [20]}}}})
        >>> [(name, s["mpc"]) for name, s in sets.items()]
        [(None, 'recipes/mpc.yaml'), ('paper', 'recipes/mpc_paper.yaml')]
    """
    extra = recipe.get("row_sets") or {}
    if not isinstance(extra, dict):
        raise UserError(f"table1.row_sets must map set names to {{mpc, rows}}, got {extra!r}")
    sets: dict[str | None, dict[str, Any]] = {None: {"mpc": recipe["mpc"], "rows": recipe["rows"]}}
    for name, spec in extra.items():
        if not isinstance(name, str) or not name.isidentifier() or name == MAIN_SET:
            raise UserError(
                f"table1.row_sets: a set's name must be a word other than {MAIN_SET!r} (the "
                f"table's own rows), got {name!r}"
            )
        if not isinstance(spec, dict) or set(spec) != ROW_SET_KEYS:
            raise UserError(
                f"table1.row_sets.{name} needs exactly {sorted(ROW_SET_KEYS)}, got {spec!r}"
            )
        sets[name] = spec
    return sets


def all_rows(recipe: dict[str, Any]) -> list[ControllerSpec]:
    """Every row of the table: the recipe's own ``rows``, then each row set's, in order (a
    set may be empty, e.g. the table's own when only a row set is run; the table may not)."""
    out = [
        spec
        for name, s in row_sets(recipe).items()
        for spec in table_rows(
            s["rows"], name, "table1.rows" if name is None else f"table1.row_sets.{name}.rows"
        )
    ]
    if not out:
        raise UserError("table1.rows and table1.row_sets name no controller")
    return out


class RowSetFactory:
    """Builds each row's controller from its set's MPC recipe (one
    :class:`~hmpc.mpc.controllers.ControllerFactory` per set, one shared model):
    ``make(spec, env, rows)``, as :func:`~hmpc.runtime.rollout.run_row_groups` asks."""

    def __init__(self, recipe: dict[str, Any], model: Any) -> None:
        self.factories = {
            name: ControllerFactory(mpc_recipe(s["mpc"]), model)
            for name, s in row_sets(recipe).items()
        }

    def __call__(self, spec: ControllerSpec, env: Any = None, rows: Any = None):
        return self.factories[spec.row_set](spec, env, rows)


def check_table1_recipe(recipe: dict[str, Any]) -> dict[str, Any]:
    """The recipe with its checks done (unknown or missing keys, bad values: ``UserError``)."""
    check_keys(recipe, TABLE1_KEYS, "table1")
    missing = TABLE1_KEYS - OPTIONAL_KEYS - set(recipe)
    if missing:
        raise UserError(f"table1 recipe is missing {sorted(missing)}")
    all_rows(recipe)
    for key in ("trials", "max_steps", "batch_size"):
        _positive_int(recipe[key], f"table1.{key}")
    Backend.from_recipe(recipe, "table1")  # workers, backend, ray
    scenarios = recipe["scenarios"]
    if not scenarios or any(s not in SCENARIOS for s in scenarios):
        raise UserError(
            f"table1.scenarios must be a non-empty list of {SCENARIOS}, got {scenarios}"
        )
    jitter = recipe["pose_jitter"]
    if isinstance(jitter, bool) or not isinstance(jitter, (int, float)) or not 0 <= jitter < 0.05:
        raise UserError(f"table1.pose_jitter must be a length in [0, 0.05) m, got {jitter!r}")
    env = recipe["env"] or {}
    for key in ("scenario", "pose_jitter", "randomize_participant", "participant"):
        if key in env:
            raise UserError(
                f"table1.env.{key} is set by table1 itself (scenarios, pose_jitter, "
                "participants); remove it from env"
            )
    part = recipe["participants"]
    if not isinstance(part, dict) or set(part) != PARTICIPANT_KEYS:
        raise UserError(
            f"table1.participants needs exactly {sorted(PARTICIPANT_KEYS)}, got {part!r}"
        )
    if part["count"] is not None:
        _positive_int(part["count"], "table1.participants.count")
    render = recipe["render"]
    if render is not None and (not isinstance(render, dict) or set(render) != RENDER_KEYS):
        raise UserError(f"table1.render needs {sorted(RENDER_KEYS)} or null, got {render!r}")
    return recipe


def render_trials(recipe: dict[str, Any]) -> list[Path]:
    """Pictures of one trial per scenario (``hmpc render`` with the recipe's ``render``
    section, the table's checkpoints and time limit) in ``out_dir/render``."""
    from hmpc.eval.render import render_from_recipe

    spec = recipe["render"]
    paths = []
    for scenario in recipe["scenarios"]:
        overrides = {
            "scenario": scenario,
            "controller": spec["controller"],
            "horizon_steps": spec["horizon_steps"],
            "participant": spec["participant"],
            "checkpoints": recipe["checkpoints"],
            "max_steps": recipe["max_steps"],
            "out_dir": str(Path(recipe["out_dir"]) / "render"),
            "progress": recipe["progress"],
        }
        paths += render_from_recipe(load_recipe(spec["recipe"], overrides))
    return paths


def participants_of(recipe: dict[str, Any]) -> list[Anthropometry]:
    """The recipe's participant list (the first ``count`` arms if ``count`` is set)."""
    part = recipe["participants"]
    arms = load_participants(part["file"], part["list"])
    if part["count"] is not None:
        if part["count"] > len(arms):
            raise UserError(
                f"table1.participants.count is {part['count']}, but {part['file']}:"
                f"{part['list']} has {len(arms)} arms"
            )
        arms = arms[: part["count"]]
    return arms


def chunk_layout(n_rows: int, n_slots: int, batch_size: int) -> list[tuple[range, range]]:
    """Cuts the (row, trial slot) grid into chunks of at most ``batch_size`` envs, each a block
    of rows x slots (every row of a chunk drives the same slots).

    Example:
        >>> [(list(r), list(s)) for r, s in chunk_layout(3, 4, 6)]
        [([0, 1, 2], [0, 1]), ([0, 1, 2], [2, 3])]
        >>> [(list(r), list(s)) for r, s in chunk_layout(3, 2, 2)]
        [([0, 1], [0]), ([0, 1], [1]), ([2], [0]), ([2], [1])]
    """
    rows_per = min(n_rows, batch_size)
    slots_per = batch_size // rows_per
    return [
        (range(r, min(r + rows_per, n_rows)), range(s, min(s + slots_per, n_slots)))
        for r in range(0, n_rows, rows_per)
        for s in range(0, n_slots, slots_per)
    ]


def _file_digest(path: str) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16]


def simulator_digest() -> str:
    """A digest of the simulator's source (the ``hmpc.envs.dressing`` package: physics, garment,
    scenarios): trials simulated by other physics or other starts are not the same trials."""
    root = Path(dressing.__file__).parent
    digest = hashlib.sha256()
    for path in sorted([*root.glob("*.py"), *root.glob("*.c")]):
        digest.update(path.name.encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


def _fingerprint(
    recipe: dict[str, Any], mpcs: dict[str | None, dict[str, Any]], arms: list[Anthropometry]
) -> dict:
    """What a chunk's numbers depend on (``mpcs``: each row set's MPC recipe, loaded): a chunk
    saved under another fingerprint is stale."""
    fields = ("trials", "pose_jitter", "max_steps", "batch_size", "seed", "env")
    return {
        **{k: recipe[k] for k in fields},
        "row_sets": [
            {"name": name, "rows": s["rows"], "mpc": mpcs[name]}
            for name, s in row_sets(recipe).items()
        ],
        "checkpoints": {k: _file_digest(v) for k, v in recipe["checkpoints"].items()},
        "participants": [a.as_dict() for a in arms],
        "simulator": simulator_digest(),
    }


def run_chunk(
    scenario: str,
    seed: int,
    rows: list[ControllerSpec],
    slots: list[tuple[int, int]],
    arms: list[Anthropometry],
    recipe: dict[str, Any],
    make: RowSetFactory | ControllerFactory,
    progress: str | None = None,
) -> dict[str, Any]:
    """One batched env: every row of ``rows`` (its controller built by ``make``) drives one
    env per (participant, trial) slot.

    Returns the per-trial rows and, per trial, the gripper path ``pos`` (n, T, 3) and ``force``
    |F| (n, T), NaN after the step that ended the trial.
    """
    m = len(slots)
    config = env_config(
        {"scenario": scenario, "pose_jitter": float(recipe["pose_jitter"]), **recipe["env"]},
        "table1.env",
    )
    env, rollout, final = run_row_groups(
        config,
        [arms[p] for p, _ in slots],
        rows,
        make,
        int(recipe["max_steps"]),
        FLAGS,
        seed=seed,
        progress=progress,
    )
    live = final["live"]  # (B, T)
    nxt = rollout["next"]
    meas = nxt[keys.MEASUREMENT]
    pos = torch.where(live[..., None], meas[..., keys.POS], torch.nan)
    force = torch.where(live, torch.linalg.vector_norm(meas[..., keys.FORCE], dim=-1), torch.nan)
    peak = final["peak_force"]
    ended = nxt["terminated"][..., 0].any(-1)
    trials = []
    for b in range(m * len(rows)):
        row, (p, t) = rows[b // m], slots[b % m]
        nominal = torch.tensor(arms[p].fist_center)
        offset = torch.tensor(env.base_env.participants[b].fist_center) - nominal
        trials.append(
            {
                "scenario": scenario,
                "controller": row.name,
                "kind": row.kind,
                "row_set": row.row_set or MAIN_SET,
                "horizon_s": None
                if row.horizon_steps is None
                else row.horizon_steps * keys.CONTROL_DT,
                "participant": p,
                "trial": t,
                "success": bool(final[keys.SUCCESS][b]),
                "peak_force_N": float(peak[b]),
                "safety_stop": bool(final[keys.SAFETY_STOP][b]),
                "sim_error": bool(final[keys.SIM_ERROR][b]),
                "gripper_collision": bool(final[GRIPPER_COLLISION][b]),
                "out_of_reach": bool(final[OUT_OF_REACH][b]),
                "timed_out": not bool(ended[b]),
                "duration_s": float(final["steps"][b]) * keys.CONTROL_DT,
                "final_position": [
                    round(float(v), 4) for v in meas[b, final["steps"][b] - 1, keys.POS]
                ],
                "fist_offset_m": [round(float(v), 4) for v in offset],
            }
        )
    return {"trials": trials, "pos": pos.float(), "force": force.float()}


def _save(path: Path, data: dict[str, Any]) -> None:
    tmp = path.with_name(f".tmp_{path.name}")
    torch.save(data, tmp)
    os.replace(tmp, path)


@dataclass(frozen=True)
class ChunkJob:
    """One chunk to simulate: its file, scenario, seed and block of (row, slot) indices."""

    path: Path
    spec: dict[str, Any]
    seed: int
    row_ids: range
    slot_ids: range


def simulate_chunk(job: ChunkJob, recipe: dict[str, Any], progress: bool) -> float:
    """Simulates one chunk and saves it to ``job.path`` (atomically); returns its wall time.

    Everything is built from the recipe, so that a worker process needs nothing else.
    """
    torch.set_num_threads(worker_threads(recipe))
    torch.manual_seed(job.seed)  # CEM and MPPI sample from torch's global generator
    c0 = time.perf_counter()
    rows, arms = all_rows(recipe), participants_of(recipe)
    slots = [(p, t) for p in range(len(arms)) for t in range(int(recipe["trials"]))]
    scenario = job.spec["scenario"]
    chunk = run_chunk(
        scenario,
        job.seed,
        [rows[r] for r in job.row_ids],
        [slots[s] for s in job.slot_ids],
        arms,
        recipe,
        RowSetFactory(recipe, load_model(recipe["checkpoints"])),
        progress=f"{scenario} chunk {job.spec['chunk']}" if progress else None,
    )
    chunk.update(spec=job.spec, wall_s=time.perf_counter() - c0)
    _save(job.path, chunk)
    return chunk["wall_s"]


def run_table1(recipe: dict[str, Any]) -> dict[str, Any]:
    """Runs (or resumes) every chunk of the recipe and writes the report; returns it."""
    from hmpc.eval.table1_report import additions_to_the_paper, write_report

    recipe = check_table1_recipe(recipe)
    t0 = time.perf_counter()
    rows = all_rows(recipe)
    # Each set's MPC recipe, loaded once: a missing or malformed one fails here, not in a worker.
    mpcs = {name: mpc_recipe(s["mpc"]) for name, s in row_sets(recipe).items()}
    arms = participants_of(recipe)
    load_model(recipe["checkpoints"])  # a missing or corrupt checkpoint fails here, not in a worker
    chunk_dir = Path(recipe["out_dir"]) / CHUNK_DIR
    chunk_dir.mkdir(parents=True, exist_ok=True)
    fingerprint = _fingerprint(recipe, mpcs, arms)
    layout = chunk_layout(len(rows), len(arms) * int(recipe["trials"]), int(recipe["batch_size"]))
    jobs = [
        ChunkJob(
            chunk_dir / f"{scenario}_{i:04d}.pt",
            {"scenario": scenario, "chunk": i, **fingerprint},
            int(recipe["seed"]) + SCENARIOS.index(scenario) * len(layout) + i,
            row_ids,
            slot_ids,
        )
        for scenario in recipe["scenarios"]
        for i, (row_ids, slot_ids) in enumerate(layout)
    ]
    for job in jobs:
        if job.path.exists() and torch.load(job.path, weights_only=False)["spec"] != job.spec:
            raise UserError(
                f"{job.path} was made by another recipe (or checkpoints, or simulator); remove "
                f"{chunk_dir} or choose another out_dir"
            )
    todo = [job for job in jobs if not job.path.exists()]
    backend = Backend.from_recipe(recipe, "table1")
    bar = tqdm(
        total=len(jobs),
        initial=len(jobs) - len(todo),
        desc="table1 chunks",
        disable=not recipe["progress"],
    )
    # Step bars only in this process: those of several workers would interleave.
    progress = recipe["progress"] and backend.in_this_process(len(todo))
    simulate = functools.partial(simulate_chunk, recipe=recipe, progress=progress)
    kept = f"the chunks done are kept in {chunk_dir}"
    for _ in backend.run(simulate, todo, kept, fresh_process=True):
        bar.update(1)
    bar.close()
    done = [torch.load(job.path, weights_only=False) for job in jobs]
    wall = time.perf_counter() - t0
    out_dir = Path(recipe["out_dir"])
    additions = {name or MAIN_SET: additions_to_the_paper(mpc) for name, mpc in mpcs.items()}
    report = write_report(
        done, rows, arms, recipe, out_dir, wall_s=wall, chunks_run=len(todo), additions=additions
    )
    print(f"table1: {len(todo)} of {len(jobs)} chunks simulated, {len(jobs) - len(todo)} resumed")
    print(f"table1.md, results.json and plots in {out_dir}/ (wall {report['wall_s']:.0f} s)")
    if recipe["render"] is not None:
        print(f"pictures: {', '.join(str(p) for p in render_trials(recipe))}")
    return report


__all__ = [
    "MAIN_SET",
    "RowSetFactory",
    "all_rows",
    "check_table1_recipe",
    "chunk_layout",
    "row_sets",
    "run_table1",
    "table_rows",
]
