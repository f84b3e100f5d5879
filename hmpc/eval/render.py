"""Pictures of one trial in 3D: the arm, the sleeve, the gripper and the force on the arm.

:func:`record_trial` runs one batched rollout through the project's one rollout path
(:func:`~hmpc.runtime.rollout.run_episodes`) and keeps, for one env, what a picture needs: the
cloth vertices every step (a :class:`ClothRecorder` transform reads them from the simulator
after each step), the gripper pose from the measurement, the force map and the arm.
:func:`render_trajectory` draws it with matplotlib (Agg, headless): PNG key frames and an
animated GIF of the whole trial. The arm is drawn as its collision capsules, coloured by the
force map (each of the 37 taxels' force spread over the skin around it by a Gaussian);
the sleeve as its quads (from the mesh grid, :func:`cloth_quads`), the seam as a line; the
gripper as a box turned by its measured yaw. A side panel plots the forces over time.

    hmpc render --scenario full_arm --controller straight --out outputs/render

Example:
    >>> from hmpc.envs import DressingConfig
    >>> from hmpc.runtime.rollout import make_env
    >>> from hmpc.mpc.scripted import StraightLinePolicy
    >>> policy = StraightLinePolicy.from_recipe("recipes/mpc.yaml")
    >>> env = make_env(DressingConfig(scenario="full_arm"), policy, batch_size=1)
    >>> traj = record_trial(env, policy, max_steps=10)
    >>> traj.cloth.shape[0], traj.steps
    (11, 10)
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
from matplotlib.animation import PillowWriter  # noqa: E402
from matplotlib.colors import LinearSegmentedColormap, Normalize  # noqa: E402
from mpl_toolkits.mplot3d.art3d import Poly3DCollection  # noqa: E402
from tensordict import TensorDictBase  # noqa: E402
from tensordict.nn import TensorDictModuleBase  # noqa: E402
from torchrl.envs import EnvBase, Transform, TransformedEnv  # noqa: E402

from hmpc import keys  # noqa: E402
from hmpc.config import UserError, check_keys  # noqa: E402
from hmpc.envs import Anthropometry, DressingEnv  # noqa: E402
from hmpc.envs.dressing.scene import GRIPPER_HALF_SIZE  # noqa: E402
from hmpc.runtime.rollout import episode_summary, run_episodes  # noqa: E402

RENDER_KEYS = {
    "mpc",
    "checkpoints",
    "participants",
    "scenario",
    "controller",
    "horizon_steps",
    "participant",
    "max_steps",
    "seed",
    "out_dir",
    "keyframes",
    "gif",
    "every",
    "dpi",
    "env",
    "progress",
}
SKIN = LinearSegmentedColormap.from_list("skin_force", ["#e9cfb4", "#e8862a", "#b3001b", "#4a0010"])
TAXEL_SPREAD = 0.025  # m: std of the Gaussian that spreads a taxel's force over the skin
CLOTH_RGBA = (0.36, 0.55, 0.80, 0.4)
GRIPPER_RGBA = (0.25, 0.25, 0.28, 1.0)


# --- geometry -----------------------------------------------------------------------------
def cloth_quads(grid: torch.Tensor) -> torch.Tensor:
    """(F, 4) vertex ids of the mesh's quads, corners in order around each quad.

    ``grid`` (R, n_around) is :attr:`SleeveMesh.grid`: rows from the gown strip's edge to the
    cuff, columns around the tube (they wrap). Quad ``(r, j)`` joins rows r, r + 1 and columns
    j, j + 1: ``(R - 1) * n_around`` quads.

    Example:
        >>> cloth_quads(torch.arange(6).reshape(2, 3)).tolist()
        [[0, 1, 4, 3], [1, 2, 5, 4], [2, 0, 3, 5]]
    """
    if grid.ndim != 2 or grid.shape[0] < 2 or grid.shape[1] < 3:
        raise ValueError(f"grid must be (R >= 2, n_around >= 3), got {tuple(grid.shape)}")
    top, bottom = grid[:-1], grid[1:]
    quads = torch.stack([top, top.roll(-1, 1), bottom.roll(-1, 1), bottom], -1)
    return quads.reshape(-1, 4)


def capsule_polygons(
    a: torch.Tensor, b: torch.Tensor, radius: float, around: int = 16, cap_rings: int = 4
) -> np.ndarray:
    """(P, 4, 3) quads covering a capsule from ``a`` to ``b`` (a sphere when they coincide).

    Rows of latitude run from the pole beyond ``a`` to the pole beyond ``b``: ``cap_rings``
    on each hemisphere, the last of ``a``'s and the first of ``b``'s bounding the cylinder.
    """
    a, b = a.to(torch.float64), b.to(torch.float64)
    axis = b - a
    length = float(axis.norm())
    d = axis / length if length > 1e-9 else torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)
    helper = torch.tensor([1.0, 0.0, 0.0] if abs(float(d[0])) < 0.9 else [0.0, 1.0, 0.0])
    u = torch.linalg.cross(d, helper.to(torch.float64))
    u = u / u.norm()
    v = torch.linalg.cross(d, u)
    lat = torch.linspace(0.0, math.pi / 2, cap_rings + 1, dtype=torch.float64)
    rows = [(a, -torch.cos(t), torch.sin(t)) for t in lat]  # a's cap: pole to equator
    rows += [(b, torch.sin(t), torch.cos(t)) for t in lat]  # b's cap: equator to pole
    phi = torch.linspace(0.0, 2 * math.pi, around + 1, dtype=torch.float64)[:-1]
    ring = torch.cos(phi)[:, None] * u + torch.sin(phi)[:, None] * v  # (around, 3)
    pts = torch.stack([c + radius * (along * d + out * ring) for c, along, out in rows])
    quads = torch.stack([pts[:-1], pts[:-1].roll(-1, 1), pts[1:].roll(-1, 1), pts[1:]], 2)
    return quads.reshape(-1, 4, 3).numpy()


def gripper_polygons(position: np.ndarray, yaw: float) -> np.ndarray:
    """(6, 4, 3) faces of the gripper's box (``GRIPPER_HALF_SIZE``), turned by ``yaw`` about Z."""
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
    c, s = math.cos(yaw), math.sin(yaw)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    pts = position + (corners * np.asarray(GRIPPER_HALF_SIZE)) @ rot.T
    faces = [[0, 1, 3, 2], [4, 5, 7, 6], [0, 1, 5, 4], [2, 3, 7, 6], [0, 2, 6, 4], [1, 3, 7, 5]]
    return pts[np.array(faces)]


# --- recording -----------------------------------------------------------------------------
@dataclass
class Trajectory:
    """What one trial looks like, step by step (T + 1 frames: the reset, then every step)."""

    scenario: str
    controller: str
    arm: Anthropometry
    quads: torch.Tensor  # (F, 4) cloth quads (vertex ids)
    rim: torch.Tensor  # (n_around,) the seam's vertices in order
    cloth: torch.Tensor  # (T + 1, V, 3) cloth vertices
    gripper_position: torch.Tensor  # (T + 1, 3)
    gripper_yaw: torch.Tensor  # (T + 1,)
    gripper_force: torch.Tensor  # (T + 1,) |F| at the gripper [N], tared
    force_map: torch.Tensor  # (T + 1, 37) N per taxel
    taxels: torch.Tensor  # (37, 3)
    success: bool

    @property
    def steps(self) -> int:
        """Env steps of the trial (frames - 1)."""
        return self.cloth.shape[0] - 1


class ClothRecorder(Transform):
    """Keeps one env's cloth vertices after every reset and step of ``sim`` (in ``frames``)."""

    def __init__(self, sim: DressingEnv, env_index: int) -> None:
        super().__init__()
        self.sim, self.env_index = sim, env_index
        self.frames: list[torch.Tensor] = []

    def _record(self) -> None:
        self.frames.append(self.sim.cloth_positions()[self.env_index].cpu())

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase):
        self.frames = []
        self._record()
        return tensordict_reset

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase):
        self._record()
        return next_tensordict


def dressing_env(env: EnvBase) -> DressingEnv:
    """The ``DressingEnv`` under ``env``'s transforms."""
    base = env
    while isinstance(base, TransformedEnv):
        base = base.base_env
    if not isinstance(base, DressingEnv):
        raise TypeError(f"expected a DressingEnv under the transforms, got {type(base).__name__}")
    return base


def record_trial(
    env: EnvBase,
    policy: TensorDictModuleBase,
    max_steps: int,
    env_index: int = 0,
    controller: str = "",
    progress: str | None = None,
) -> Trajectory:
    """Runs one trial per env of ``env`` (``run_episodes``) and keeps env ``env_index``'s,
    up to the step that ended it."""
    sim = dressing_env(env)
    if not 0 <= env_index < sim.batch_size[0]:
        raise ValueError(f"env_index {env_index} is outside the batch of {sim.batch_size[0]}")
    recorder = ClothRecorder(sim, env_index)
    recorded = TransformedEnv(env, recorder, auto_unwrap=False)  # env itself is left as it is
    rollout = run_episodes(recorded, policy, max_steps, progress=progress)
    summary = episode_summary(rollout, [keys.SUCCESS])
    steps = int(summary["steps"][env_index])
    trial = rollout[env_index]
    meas = torch.cat([trial[:1][keys.MEASUREMENT], trial["next", keys.MEASUREMENT][:steps]])
    fmap = torch.cat([trial[:1][keys.FORCE_MAP], trial["next", keys.FORCE_MAP][:steps]])
    arm = sim.participants[env_index]
    return Trajectory(
        scenario=sim.config.scenario,
        controller=controller,
        arm=arm,
        quads=cloth_quads(sim.mesh.grid),
        rim=sim.mesh.rim.clone(),
        cloth=torch.stack(recorder.frames[: steps + 1]),
        gripper_position=meas[:, keys.POS].cpu(),
        gripper_yaw=meas[:, keys.YAW][:, 0].cpu(),
        gripper_force=torch.linalg.vector_norm(meas[:, keys.FORCE], dim=-1).cpu(),
        force_map=fmap.cpu(),
        taxels=arm.taxels().to(torch.float32),
        success=bool(summary[keys.SUCCESS][env_index]),
    )


# --- drawing -------------------------------------------------------------------------------
class _Scene:
    """One figure (3D view + force panel) updated frame by frame."""

    def __init__(self, traj: Trajectory, dpi: int) -> None:
        self.traj, self.dpi = traj, dpi
        caps = [capsule_polygons(a, b, r) for _, _, a, b, r in traj.arm.capsules()]
        self.arm_polys = np.concatenate(caps)
        centres = torch.as_tensor(self.arm_polys.mean(1), dtype=torch.float32)
        d2 = torch.cdist(centres, traj.taxels).square()
        self.spread = torch.exp(-d2 / (2 * TAXEL_SPREAD**2))  # (P, 37)
        peak = float((traj.force_map @ self.spread.T).amax()) if traj.steps else 0.0
        self.norm = Normalize(0.0, max(1.0, peak))
        self.quads = traj.quads.numpy()
        self.fig = plt.figure(figsize=(11, 5.2))
        self.ax = self.fig.add_axes((0.0, 0.1, 0.64, 0.84), projection="3d")
        self.side = self.fig.add_axes((0.70, 0.14, 0.28, 0.74))
        self.bar = self.fig.add_axes((0.16, 0.08, 0.32, 0.025))
        self._setup_3d()
        self._setup_side()

    def _setup_3d(self) -> None:
        ax, traj = self.ax, self.traj
        pts = np.concatenate([self.arm_polys.reshape(-1, 3), traj.cloth.reshape(-1, 3).numpy()], 0)
        low, high = pts.min(0) - 0.02, pts.max(0) + 0.02
        ax.set_xlim(low[0], high[0])
        ax.set_ylim(low[1], high[1])
        ax.set_zlim(low[2], high[2])
        ax.set_box_aspect(high - low, zoom=1.25)
        ax.view_init(elev=22, azim=-115)
        ax.set_xlabel("x [m]", labelpad=-4)
        ax.set_ylabel("y [m]", labelpad=-4)
        ax.set_zlabel("z [m]", labelpad=-4)
        ax.tick_params(labelsize=7, pad=-2)
        self.mesh = Poly3DCollection([], linewidths=0.15, edgecolors=(0.1, 0.1, 0.15, 0.35))
        ax.add_collection3d(self.mesh)
        (self.seam,) = ax.plot([], [], [], color="#12326b", lw=1.6)
        self.fig.colorbar(
            plt.cm.ScalarMappable(norm=self.norm, cmap=SKIN),
            cax=self.bar,
            orientation="horizontal",
            label="force on the arm [N] (taxels, spread over the skin)",
        )

    def _setup_side(self) -> None:
        ax, traj = self.side, self.traj
        t = np.arange(traj.steps + 1) * keys.CONTROL_DT
        ax.plot(t, traj.gripper_force.numpy(), color="k", lw=1.2, label="|F| at the gripper")
        for name, part in keys.TAXEL_GROUPS.items():
            ax.plot(t, traj.force_map[:, part].sum(-1).numpy(), lw=1.0, label=name)
        ax.axhline(10.0, color="red", ls="--", lw=0.8, label="10 N stop")
        ax.set_xlabel("time [s]")
        ax.set_ylabel("force [N]")
        ax.set_xlim(0.0, max(float(t[-1]), keys.CONTROL_DT))
        ax.legend(fontsize=7, loc="upper left")
        ax.grid(alpha=0.3)
        self.cursor = ax.axvline(0.0, color="0.4", lw=0.8)

    def draw(self, step: int) -> None:
        traj = self.traj
        cloth = traj.cloth[step].numpy()
        arm_force = (self.spread @ traj.force_map[step]).numpy()
        grip = gripper_polygons(traj.gripper_position[step].numpy(), float(traj.gripper_yaw[step]))
        polys = np.concatenate([self.arm_polys, cloth[self.quads], grip])
        colours = np.concatenate(
            [
                SKIN(self.norm(arm_force)),
                np.tile(CLOTH_RGBA, (len(self.quads), 1)),
                np.tile(GRIPPER_RGBA, (len(grip), 1)),
            ]
        )
        self.mesh.set_verts(polys)
        self.mesh.set_facecolor(colours)
        rim = cloth[traj.rim.numpy()]
        rim = np.concatenate([rim, rim[:1]])
        self.seam.set_data_3d(rim[:, 0], rim[:, 1], rim[:, 2])
        t = step * keys.CONTROL_DT
        self.cursor.set_xdata([t, t])
        outcome = ("dressed" if traj.success else "not dressed") if step == traj.steps else ""
        self.fig.suptitle(
            f"{traj.scenario} · {traj.controller} · t = {t:.2f} s · "
            f"|F| = {float(traj.gripper_force[step]):.1f} N   {outcome}",
            fontsize=11,
        )

    def save(self, path: Path, dpi: int | None = None) -> None:
        self.fig.savefig(path, dpi=dpi or self.dpi)

    def close(self) -> None:
        plt.close(self.fig)


def keyframe_steps(steps: int, keyframes: int | Sequence[int]) -> list[int]:
    """Steps to draw as PNGs: ``keyframes`` evenly spaced ones from the start to the last step
    (an int), or the given steps (negative ones count from the end: -1 is the last step)."""
    if isinstance(keyframes, int):
        if keyframes < 1:
            raise ValueError(f"keyframes must be >= 1, got {keyframes}")
        return sorted({round(i * steps / max(keyframes - 1, 1)) for i in range(keyframes)})
    bad = [s for s in keyframes if not -(steps + 1) <= int(s) <= steps]
    if bad:
        raise ValueError(f"key frames {bad} lie outside the trial's steps [0, {steps}]")
    return [int(s) % (steps + 1) for s in keyframes]


def render_trajectory(
    traj: Trajectory,
    out_dir: str | Path,
    keyframes: int | Sequence[int] = 4,
    gif: bool = True,
    every: int = 5,
    dpi: int = 100,
    name: str | None = None,
) -> list[Path]:
    """Writes PNG key frames and (``gif``) an animated GIF of every ``every``-th step, played
    in real time; returns their paths (PNGs first). ``name``: the file stem (default
    ``<scenario>_<controller>``)."""
    if every < 1:
        raise ValueError(f"every must be >= 1, got {every}")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    stem = name or f"{traj.scenario}_{traj.controller}".replace(" ", "_")
    scene = _Scene(traj, dpi)
    paths = []
    try:
        for step in keyframe_steps(traj.steps, keyframes):
            scene.draw(step)
            paths.append(out_dir / f"{stem}_t{step:04d}.png")
            scene.save(paths[-1])
        if gif:
            frames = sorted({*range(0, traj.steps + 1, every), traj.steps})
            fps = max(1, round(1.0 / (every * keys.CONTROL_DT)))
            paths.append(out_dir / f"{stem}.gif")
            writer = PillowWriter(fps=fps)
            with writer.saving(scene.fig, paths[-1], dpi=round(0.8 * dpi)):
                for step in frames:
                    scene.draw(step)
                    writer.grab_frame()
    finally:
        scene.close()
    return paths


# --- the command ---------------------------------------------------------------------------
def render_from_recipe(recipe: dict[str, Any]) -> list[Path]:
    """``hmpc render``: one trial of the ``controller`` kind (at ``horizon_steps``) on
    ``scenario`` (``recipes/render.yaml``)."""
    from hmpc.mpc.controllers import ControllerFactory, ControllerSpec
    from hmpc.mpc.policy import load_model, mpc_recipe
    from hmpc.runtime.participants import load_participants
    from hmpc.runtime.rollout import env_config, make_env

    check_keys(recipe, RENDER_KEYS, "render config")
    spec = ControllerSpec(recipe["controller"], recipe["horizon_steps"])
    torch.set_num_threads(1)
    mpc = mpc_recipe(recipe["mpc"])
    fields = {"scenario": recipe["scenario"], **recipe.get("env", {})}
    participant = recipe["participant"]
    if participant is not None:
        arms = load_participants(recipe["participants"], "evaluation")
        if not (isinstance(participant, int) and 0 <= participant < len(arms)):
            raise UserError(
                f"render: participant must be an index into the {len(arms)} evaluation "
                f"participants of {recipe['participants']}, got {participant!r}"
            )
        fields["participant"] = {k: getattr(arms[participant], k) for k in arms[0].as_dict()}
    config = env_config(fields, "render.env")
    env = make_env(config, batch_size=1, seed=int(recipe["seed"]))
    model = load_model(recipe["checkpoints"]) if spec.learned else None
    policy = ControllerFactory(mpc, model)(spec, env.base_env)
    env.append_transform(policy.make_tensordict_primer())
    progress = recipe["scenario"] if recipe.get("progress", True) else None
    steps = int(recipe["max_steps"])
    traj = record_trial(env, policy, steps, controller=spec.name, progress=progress)
    stem = f"{traj.scenario}_{spec.kind}" + (f"_p{participant}" if participant is not None else "")
    return render_trajectory(
        traj,
        recipe["out_dir"],
        keyframes=recipe["keyframes"],
        gif=bool(recipe["gif"]),
        every=int(recipe["every"]),
        dpi=int(recipe["dpi"]),
        name=stem,
    )


__all__ = [
    "ClothRecorder",
    "Trajectory",
    "capsule_polygons",
    "cloth_quads",
    "record_trial",
    "render_from_recipe",
    "render_trajectory",
]
