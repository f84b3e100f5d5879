"""Replays the same gripper paths in our simulator and in MuJoCo's flex; |F| against travel.

Paths, all on the catch start (`hmpc.envs.dressing.scenarios.Catch`) of one arm:

- ``straight``: the paper's straight line, 0.1 m/s along +X, until the elbow's X;
- ``duck``: the same with a scripted descent, forward-down (0.0707, 0, -0.0707) m/s from
  ``DUCK_FROM`` to ``DUCK_TO`` s, then forward again: the opening passes under the fist before
  the seam hooks it;
- ``oracle``: the oracle's path at 0.2 s (`hmpc.mpc.oracle.OraclePolicy`, the paper's J on our
  simulator) recorded in our simulator: it pulls until the seam hooks, then lowers the opening
  and drags it along the fist.

Both engines then follow each path (positions and yaw at 100 Hz) from our settled hanging shape:
ours until its trial ends (the 10 N stop, the elbow's X); MuJoCo, after settling in place and
taring as our env does, for as long as ours drove, then on to 10 N or the path's end. Per path
and engine: where |F| first passes 1 N and 10 N (travel along the path, and the gripper's X from
the fist's centre), whether the seam hooked (10 N with the fist carrying more than the forearm
and upper arm, before the elbow's X), the drag after ducking under (mean |F| from the moment
the gripper is within 1 cm of its lowest height to the end), and the stretch edges' strain.

    python -m hmpc.reference.compare --out outputs/reference [--paths straight duck oracle]
        [--participant 0] [--set garment.opening_radius=0.09 ...] [--engines ours mujoco]
        [--path-from outputs/reference/comparison.json] [--timestep 1e-3] [--pyramidal]

``--set`` takes `DressingConfig` keys, as a recipe's ``env:``; ``--path-from`` replays the paths
of an earlier run (with other solver settings the oracle would plan another path), e.g. for a
convergence check of one engine (``--engines ours --set solver.substeps=320``).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from hmpc import keys
from hmpc.config import UserError, nest_overrides, parse_overrides
from hmpc.envs import DressingConfig, DressingEnv
from hmpc.envs.dressing.anthropometry import Anthropometry
from hmpc.envs.dressing.env import settled_sleeve
from hmpc.envs.dressing.sensing import rim_piercing
from hmpc.eval.scenario_check import scenario_config
from hmpc.runtime.participants import load_participants

SPEED = 0.1  # m/s, the paper's straight line
DUCK_FROM, DUCK_TO = 1.0, 2.2  # s: the scripted descent
DUCK_VELOCITY = (0.0707, 0.0, -0.0707)  # m/s, the candidates' forward_down at 0.1 m/s
ORACLE_STEPS = 600  # 6 s: the oracle has ducked under and drags on the fist by ~5 s
SETTLE_STEPS = 50  # MuJoCo's settling in place from our settled shape (0.5 s)
TARE_STEPS = 10  # the tare: MuJoCo's mean gripper force over the last settling steps
DUCKED_WITHIN = 0.01  # m above the path's lowest height: the ducked part
PARTS = ("fist", "forearm", "upper_arm")
ENGINES = ("ours", "mujoco")
PATHS = ("straight", "duck", "oracle")


@dataclass
class Trace:
    """One engine's run along a path, one row per 10 ms step (after the start)."""

    engine: str
    position: list[list[float]] = field(default_factory=list)  # gripper (3,) per step
    force: list[list[float]] = field(default_factory=list)  # tared F (3,) [N]
    part_force: list[list[float]] = field(default_factory=list)  # fist, forearm, upper arm [N]
    arm_in_sleeve: list[bool] = field(default_factory=list)
    strain: list[list[float]] = field(default_factory=list)  # p99, max of the stretch edges
    untared_at_rest: list[float] = field(default_factory=list)  # (3,) before the trial [N]
    rim_drop: float = 0.0  # m the settled rim hangs below the gripper at the start
    wall_s: float = 0.0


@dataclass
class GripperPath:
    """Gripper positions (T + 1, 3) and yaw (T + 1,) at 100 Hz, from the start."""

    name: str
    position: np.ndarray
    yaw: np.ndarray


def path_actions(name: str, steps: int) -> torch.Tensor:
    """(steps, 4) env actions of a scripted path (module doc)."""
    actions = torch.zeros(steps, keys.ACTION_DIM)
    actions[:, 0] = SPEED
    if name == "duck":
        t = torch.arange(steps) * keys.CONTROL_DT
        down = (t >= DUCK_FROM - 1e-9) & (t < DUCK_TO - 1e-9)
        actions[down, :3] = torch.tensor(DUCK_VELOCITY)
    return actions


def scripted_path(config: DressingConfig, arm: Anthropometry, name: str) -> GripperPath:
    """A scripted path (``straight``, ``duck``) from the catch start until the elbow's X."""
    env = DressingEnv(config, batch_size=1)
    env.set_participants([arm])
    start = env.reset()[keys.MEASUREMENT][0, keys.POS].double()
    elbow_x = float(arm.joints()["elbow"][0])
    steps = int(np.ceil((elbow_x - float(start[0])) / (SPEED * keys.CONTROL_DT))) + 200
    actions = path_actions(name, steps).double()
    position = torch.cat([start[None], start + torch.cumsum(actions[:, :3], 0) * keys.CONTROL_DT])
    end = int(torch.nonzero(position[:, 0] >= elbow_x)[0]) + 1  # the catch ends there
    return GripperPath(name, position[:end].numpy(), np.zeros(end))


def oracle_path(config: DressingConfig, arm: Anthropometry, steps: int) -> GripperPath:
    """The oracle at 0.2 s on our simulator from the catch start, ``steps`` long at most."""
    from hmpc.mpc.oracle import OraclePolicy
    from hmpc.runtime.rollout import make_env, run_episodes

    env = make_env(replace(config, max_steps=steps), batch_size=1)
    env.base_env.set_participants([arm])
    policy = OraclePolicy.from_recipe("recipes/mpc.yaml", env.base_env, horizon_steps=20)
    env.append_transform(policy.make_tensordict_primer())
    rollout = run_episodes(env, policy, max_steps=steps)
    meas = torch.cat([rollout[keys.MEASUREMENT][0, :1], rollout["next", keys.MEASUREMENT][0]])
    return GripperPath("oracle", meas[:, keys.POS].double().numpy(), meas[:, 6].double().numpy())


def replay_ours(config: DressingConfig, arm: Anthropometry, path: GripperPath) -> Trace:
    """Our simulator along ``path`` (velocity and yaw step from each position to the next,
    no velocity noise), until the trial ends (the 10 N stop, the elbow's X) or the path does."""
    started = time.perf_counter()
    env = DressingEnv(replace(config, max_steps=len(path.position)), batch_size=1)
    env.set_participants([arm])
    env.set_start_positions(torch.from_numpy(path.position[:1]))
    td = env.reset()
    trace = Trace("ours", untared_at_rest=td[keys.UNTARED_WRENCH][0, :3].tolist())
    trace.rim_drop = float(env.rim_drop[0])
    velocity = np.diff(path.position, axis=0) / keys.CONTROL_DT
    turn = np.diff(path.yaw)
    for v, dyaw in zip(velocity, turn, strict=True):
        td[keys.ACTION] = torch.tensor([[*v, dyaw]], dtype=torch.float32)
        nxt = env.step(td)["next"]
        meas = nxt[keys.MEASUREMENT][0]
        trace.position.append(meas[keys.POS].tolist())
        trace.force.append(meas[keys.FORCE].tolist())
        trace.part_force.append(nxt[keys.PART_FORCE][0].tolist())
        trace.arm_in_sleeve.append(bool(nxt[keys.ARM_IN_SLEEVE][0, 0]))
        trace.strain.append(env.edge_strain_p99_max()[0].tolist())
        if bool(nxt["done"][0, 0]):
            break
        td = nxt
    trace.wall_s = time.perf_counter() - started
    return trace


def replay_mujoco(
    config: DressingConfig,
    arm: Anthropometry,
    path: GripperPath,
    driven_steps: int,
    settings: Any = None,
) -> Trace:
    """MuJoCo along ``path`` from our settled shape: settles in place, tares, replays.

    It follows the ``driven_steps`` our simulator drove even where its own |F| passes the 10 N
    stop (`summarize` says where it would have stopped), so that both engines' forces are
    compared on the same path; past them (a scripted path that our stop cut short) it stops at
    10 N. Beyond ``3 x`` the force limit a replay ends: a snag that hard is no longer a
    comparison of the path."""
    from hmpc.reference.mujoco_cloth import MujocoSleeve, ReferenceSettings

    started = time.perf_counter()
    settings = settings or ReferenceSettings()
    limit = config.force_limit
    sleeve = MujocoSleeve(config.garment, arm, settings, config.solver)
    shape, _ = settled_sleeve(config.garment, config.solver, config.settle_steps, "cpu")
    start, yaw0 = path.position[0], float(path.yaw[0])
    sleeve.reset(shape.double().numpy() + start, start, yaw0)
    rest = [sleeve.step(start, yaw0, damping=settings.settle_damping) for _ in range(SETTLE_STEPS)]
    tare = np.mean([r.gripper_force for r in rest[-TARE_STEPS:]], 0)
    trace = Trace("mujoco", untared_at_rest=tare.tolist())
    mesh = sleeve.mesh
    rim, edges = mesh.rim.numpy(), mesh.stretch_edges.numpy()
    edge_rest = mesh.stretch_rest.numpy()
    trace.rim_drop = float(start[2] - sleeve.positions()[rim, 2].min())
    centerline = arm.centerline()[None].double()
    passed = False
    for t, (p, yaw) in enumerate(zip(path.position[1:], path.yaw[1:], strict=True)):
        out = sleeve.step(p, float(yaw))
        force = out.gripper_force - tare
        x = sleeve.positions()
        trace.position.append(p.tolist())
        trace.force.append(force.tolist())
        trace.part_force.append([out.part_force[k] for k in PARTS])
        ring = torch.from_numpy(x[rim])[None]
        trace.arm_in_sleeve.append(bool(rim_piercing(ring, centerline)[0][0]))
        strain = np.linalg.norm(x[edges[:, 0]] - x[edges[:, 1]], axis=-1) / edge_rest - 1
        trace.strain.append([float(np.quantile(strain, 0.99)), float(strain.max())])
        magnitude = float(np.linalg.norm(force))
        passed |= magnitude > limit
        if (passed and t >= driven_steps - 1) or magnitude > 3 * limit:
            break
    trace.wall_s = time.perf_counter() - started
    return trace


def summarize(trace: Trace, path: GripperPath, arm: Anthropometry) -> dict[str, Any]:
    """The numbers the comparison is about (module doc), from one engine's trace."""
    pos = np.asarray(trace.position)
    force = np.linalg.norm(np.asarray(trace.force), axis=-1)
    parts = np.asarray(trace.part_force)
    steps = np.diff(np.concatenate([path.position[:1], pos]), axis=0)
    travel = np.cumsum(np.linalg.norm(steps, axis=-1))
    fist_x, elbow_x = float(arm.fist_center[0]), float(arm.joints()["elbow"][0])

    def first(threshold: float) -> dict[str, float] | None:
        hit = np.nonzero(force > threshold)[0]
        if not len(hit):
            return None
        i = int(hit[0])
        return {
            "t_s": round((i + 1) * 0.01, 2),
            "travel_m": round(float(travel[i]), 4),
            "x_from_fist_m": round(float(pos[i, 0]) - fist_x, 4),
        }

    at_1n, at_10n = first(1.0), first(10.0)
    # the stop: the first step above 10 N (where our env ends the trial), else the last step
    stop = int(round(at_10n["t_s"] / 0.01)) - 1 if at_10n else len(force) - 1
    at_stop = parts[stop]
    hooked = at_10n is not None and at_stop[0] > at_stop[1:].sum() and pos[stop, 0] < elbow_x
    lowest = path.position[:, 2].min()
    ducked = pos[:, 2] <= lowest + DUCKED_WITHIN
    duck = None
    if path.position[0, 2] - lowest > 2 * DUCKED_WITHIN and ducked.any():
        part = slice(int(np.nonzero(ducked)[0][0]), None)
        duck = {
            "from_t_s": round((part.start + 1) * 0.01, 2),
            "to_t_s": round(len(force) * 0.01, 2),
            "mean_force_N": round(float(force[part].mean()), 3),
            "max_force_N": round(float(force[part].max()), 3),
            "mean_fist_force_N": round(float(parts[part, 0].mean()), 3),
        }
    return {
        "untared_at_rest_N": [round(v, 4) for v in trace.untared_at_rest],
        "rim_drop_m": round(trace.rim_drop, 4),
        "steps": len(force),
        "passed_10N": at_10n is not None,
        "hooked_on_the_fist": bool(hooked),
        "first_above_1N": at_1n,
        "first_above_10N": at_10n,
        "rise_1_to_10N_m": (
            round(at_10n["travel_m"] - at_1n["travel_m"], 4) if at_1n and at_10n else None
        ),
        "peak_force_N": round(float(force.max()), 3),
        "x_from_fist_at_stop_m": round(float(pos[stop, 0]) - fist_x, 4),
        "part_force_at_stop_N": dict(
            zip(PARTS, (round(float(v), 3) for v in at_stop), strict=True)
        ),
        "arm_in_sleeve_at_stop": bool(trace.arm_in_sleeve[stop]),
        "strain_p99_max_to_stop": [
            round(float(v), 4) for v in np.asarray(trace.strain)[: stop + 1].max(0)
        ],
        "ducked": duck,
        "wall_s": round(trace.wall_s, 1),
    }


def plot(
    results: dict[str, dict[str, Any]], arm: Anthropometry, out: Path, title: str = ""
) -> None:
    """|F| (top) and the fist's contact force (bottom) against travel, one column per path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(results)
    fig, axes = plt.subplots(
        2, len(names), figsize=(5.2 * len(names), 6.4), squeeze=False, sharex="col"
    )
    style = {"ours": ("tab:blue", "ours (XPBD)"), "mujoco": ("tab:red", "MuJoCo flex")}
    fist_x, elbow_x = float(arm.fist_center[0]), float(arm.joints()["elbow"][0])
    for col, name in enumerate(names):
        path = np.asarray(results[name]["path"])
        travel_of_path = np.concatenate(
            [[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=-1))]
        )
        for engine, trace in results[name]["traces"].items():
            colour, label = style[engine]
            force = np.linalg.norm(np.asarray(trace["force"]), axis=-1)
            fist = np.asarray(trace["part_force"])[:, 0]
            travel = travel_of_path[1 : len(force) + 1]
            axes[0, col].plot(travel, force, color=colour, label=label)
            axes[1, col].plot(travel, fist, color=colour, label=label)
        for row in range(2):
            ax = axes[row, col]
            for x, text in ((fist_x, "fist X"), (elbow_x, "elbow X")):
                reach = np.nonzero(path[:, 0] >= x)[0]
                if len(reach):
                    ax.axvline(travel_of_path[reach[0]], color="0.6", ls=":", lw=1)
                    if row == 0:
                        ax.text(travel_of_path[reach[0]], 0.3, text, fontsize=7, color="0.4")
            duck = next(iter(results[name]["summary"].values()))["ducked"]
            if duck:
                i = int(round(duck["from_t_s"] / 0.01)) - 1
                ax.axvspan(travel_of_path[i + 1], travel_of_path[-1], color="0.92", zorder=0)
            ax.grid(alpha=0.3)
        axes[0, col].axhline(10.0, color="k", lw=0.8, ls="--")
        axes[0, col].set_title(name)
        # up to 10 N and a little more: a replay past its own 10 N shows how far past it goes
        peak = max(max(r["peak_force_N"] for r in results[name]["summary"].values()), 10.0)
        axes[0, col].set_ylim(0, min(1.1 * peak, 30.0))
        axes[1, col].set_xlabel("gripper travel along the path [m]")
    axes[0, 0].set_ylabel("|F| at the gripper, tared [N]")
    axes[1, 0].set_ylabel("contact force on the fist [N]")
    axes[0, 0].legend(loc="upper left", fontsize=8)
    if title:
        fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)


def load_paths(file: str | Path) -> dict[str, GripperPath]:
    """The paths of an earlier comparison's ``comparison.json``, to replay them again (e.g.
    with another solver setting: the oracle would plan another path on other physics)."""
    try:
        paths = json.loads(Path(file).read_text())["paths"]
        return {
            name: GripperPath(name, np.asarray(r["path"]), np.asarray(r["yaw"]))
            for name, r in paths.items()
        }
    except (OSError, ValueError, KeyError) as err:
        raise UserError(f"--path-from {file}: not a comparison.json ({err})") from None


def compare(
    config: DressingConfig,
    arm: Anthropometry,
    paths: Sequence[str] = PATHS,
    settings: Any = None,
    recorded: dict[str, GripperPath] | None = None,
    engines: Sequence[str] = ENGINES,
    log: Callable[[str], None] = print,
) -> dict[str, dict[str, Any]]:
    """The ``engines`` along each path (``recorded`` ones, else made here): ``{path: {"path",
    "yaw", "traces", "summary"}}``. Without ours, MuJoCo follows the whole path."""
    results: dict[str, dict[str, Any]] = {}
    for name in paths:
        if recorded and name in recorded:
            path = recorded[name]
        elif name == "oracle":
            path = oracle_path(config, arm, ORACLE_STEPS)
        else:
            path = scripted_path(config, arm, name)
        traces = []
        if "ours" in engines:
            traces.append(replay_ours(config, arm, path))
        if "mujoco" in engines:
            driven = len(traces[0].force) if traces else len(path.position) - 1
            traces.append(replay_mujoco(config, arm, path, driven, settings))
        for t in traces:
            log(f"{name}: {t.engine} {len(t.force)} steps in {t.wall_s:.0f} s")
        results[name] = {
            "path": path.position.tolist(),
            "yaw": path.yaw.tolist(),
            "traces": {t.engine: asdict(t) for t in traces},
            "summary": {t.engine: summarize(t, path, arm) for t in traces},
        }
    return results


def main(argv: list[str] | None = None) -> int:
    """The command line (module doc); writes ``comparison.json`` and ``comparison.png``."""
    from hmpc.reference.mujoco_cloth import ReferenceSettings

    parser = argparse.ArgumentParser(prog="python -m hmpc.reference.compare", description=__doc__)
    parser.add_argument("--out", default="outputs/reference")
    parser.add_argument("--paths", nargs="+", default=list(PATHS), choices=PATHS)
    parser.add_argument("--participants", default="recipes/participants.yaml")
    parser.add_argument("--list", default="validation")
    parser.add_argument("--participant", type=int, default=0, help="index into the list")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument("--timestep", type=float, default=ReferenceSettings.timestep)
    parser.add_argument("--iterations", type=int, default=ReferenceSettings.iterations)
    parser.add_argument("--thickness", type=float, default=ReferenceSettings.thickness)
    parser.add_argument("--pyramidal", action="store_true", help="MuJoCo's pyramidal cone")
    parser.add_argument("--path-from", help="replay the paths of this comparison.json")
    parser.add_argument("--engines", nargs="+", default=list(ENGINES), choices=ENGINES)
    args = parser.parse_args(argv)
    try:
        recorded = load_paths(args.path_from) if args.path_from else None
        env = nest_overrides(parse_overrides(args.set))
        config = scenario_config("catch", env, velocity_noise=0.0)
        arms = load_participants(args.participants, args.list)
        if not 0 <= args.participant < len(arms):
            raise UserError(f"--participant must lie in [0, {len(arms)})")
        # A `participant` override (e.g. the fist's ridge) applies to the listed arm, as in
        # `hmpc check-scenarios` (the config's own was checked above).
        arm = replace(arms[args.participant], **env.get("participant", {}))
    except UserError as err:
        print(f"compare: error: {err}", file=sys.stderr)
        return 2
    settings = ReferenceSettings(
        timestep=args.timestep,
        iterations=args.iterations,
        thickness=args.thickness,
        elliptic=not args.pyramidal,
    )
    results = compare(config, arm, args.paths, settings, recorded, args.engines)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    meta = {
        "participant": f"{args.list}[{args.participant}]",
        "arm": arm.as_dict(),
        "garment": asdict(config.garment),
        "overrides": args.set,
        "path_from": args.path_from,
        "mujoco": asdict(settings),
    }
    (out / "comparison.json").write_text(json.dumps({"meta": meta, "paths": results}))
    (out / "summary.json").write_text(
        json.dumps({"meta": meta, **{k: v["summary"] for k, v in results.items()}}, indent=1)
    )
    plot(results, arm, out / "comparison.png", f"catch start, {meta['participant']}")
    for name, r in results.items():
        print(name, json.dumps(r["summary"], indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
