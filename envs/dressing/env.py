"""`DressingEnv`: the SAPIEN + cloth dressing simulator as a batched TorchRL environment.

One env step is 10 ms (one 100 Hz measurement). The action is the gripper's linear velocity in
the torso frame and its yaw change for this step; a controller holds one action for 20 steps.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs import EnvBase

from hmpc import keys
from hmpc.envs.dressing.anthropometry import Anthropometry
from hmpc.envs.dressing.cloth import ClothSolver, Colliders, SolverConfig
from hmpc.envs.dressing.garment import MATERIAL_FIELDS, GarmentConfig
from hmpc.envs.dressing.scenarios import (
    TrialFlags,
    check_scenario,
    get_scenario,
    seam_passed_elbow,
)
from hmpc.envs.dressing.scene import DressingScene
from hmpc.envs.dressing.sensing import force_map, rim_piercing
from hmpc.keys import (
    ACTION_HIGH,
    ACTION_LOW,
    COMPLETE,
    GRIPPER_COLLISION,
    OUT_OF_REACH,
    REACHED_ELBOW_X,
)

GRIPPER_CLEARANCE = 0.02  # m: the gripper's half height; closer to the skin is a collision
# m: a pinned (held) seam vertex closer to the skin than this is the hold driven into the arm, a
# gripper collision too: the held arc moves rigidly with the gripper and never collides, so the
# arm would feel none of its push (with eleven pinned vertices it spans 21 cm of the armhole).
HOLD_CLEARANCE = 0.0


@dataclass(frozen=True)
class DressingConfig:
    """Everything a user may change about the simulated trial (recipes build this from YAML)."""

    scenario: str = "full_arm"
    garment: GarmentConfig = field(default_factory=GarmentConfig)
    solver: SolverConfig = field(default_factory=SolverConfig)
    participant: Anthropometry = field(default_factory=Anthropometry)
    randomize_participant: bool = False  # draw a new arm at each reset
    # m: each reset moves the fist by a uniform draw in +-pose_jitter per axis (without
    # randomize_participant: around the listed arm, whose start pose is kept)
    pose_jitter: float = 0.0
    velocity_noise: float = 0.0008  # m/s, uniform per component per step (PR2 compliance)
    force_limit: float = 10.0  # N, safety stop on the tared gripper force
    max_steps: int = 1500  # truncation (15 s)
    workspace_low: tuple[float, float, float] = (-0.6, -0.45, -0.35)
    workspace_high: tuple[float, float, float] = (0.75, 0.8, 0.6)
    settle_steps: int = 150  # 1.5 s of damped hanging before the tare
    # m, torso frame: added to the scenario's start position, e.g. (0, 0, -0.03) aims the
    # catch's bottom seam 3 cm below the fist's centre instead of at it (docs/catch_design.md)
    start_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    # Per-env material at each reset: GarmentConfig field -> (low, high), drawn uniformly
    # (fields in garment.MATERIAL_FIELDS); empty: every env wears `garment`.
    randomize_garment: dict[str, tuple[float, float]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        check_scenario(self.scenario)
        for name, bounds in self.randomize_garment.items():
            if name not in MATERIAL_FIELDS:
                raise ValueError(
                    f"DressingConfig.randomize_garment: unknown field {name!r}; "
                    f"expected one of {MATERIAL_FIELDS}"
                )
            if len(bounds) != 2 or not bounds[0] <= bounds[1]:
                raise ValueError(
                    f"DressingConfig.randomize_garment.{name} must be [low, high], got {bounds}"
                )
        if not (self.force_limit > 0 and self.max_steps > 0 and self.velocity_noise >= 0):
            raise ValueError(
                "DressingConfig: force_limit and max_steps must be > 0, velocity_noise >= 0"
            )
        if any(lo >= hi for lo, hi in zip(self.workspace_low, self.workspace_high, strict=True)):
            raise ValueError("DressingConfig.workspace_low must be below workspace_high")
        offset = self.start_offset
        if len(offset) != 3 or not all(math.isfinite(v) and abs(v) <= 0.1 for v in offset):
            raise ValueError(
                f"DressingConfig.start_offset must be 3 lengths within +-0.1 m, got {offset}"
            )

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> DressingConfig:
        """Builds a config from nested dicts; an unknown key raises, naming it."""
        nested = {"garment": GarmentConfig, "solver": SolverConfig, "participant": Anthropometry}
        kwargs: dict[str, Any] = {}
        for name, value in d.items():
            if name in nested:
                kwargs[name] = _dataclass_from_dict(nested[name], value, f"env.{name}")
            elif name in {f.name for f in dataclasses.fields(cls)}:
                kwargs[name] = tuple(value) if isinstance(value, list) else value
            else:
                raise ValueError(f"unknown env config key {name!r}")
        return cls(**kwargs)


def _dataclass_from_dict(cls: type, d: dict[str, Any], where: str) -> Any:
    names = {f.name for f in dataclasses.fields(cls)}
    for k in d:
        if k not in names:
            raise ValueError(f"unknown config key {where}.{k!r}; expected one of {sorted(names)}")
    return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})


@functools.lru_cache(maxsize=8)
def settled_sleeve(
    garment: GarmentConfig, solver_cfg: SolverConfig, steps: int, device: str
) -> tuple[torch.Tensor, torch.Tensor]:
    """Hangs one sleeve from a still gripper at the origin, far from any arm.

    Returns the rest shape (V, 3) in the gripper frame and the wrench (6,) it exerts at rest.
    Every reset starts from this shape, translated to the start pose, and the wrench is the tare
    (the paper zeroes the F/T sensor with the gown hanging). Cached: it depends only on configs.
    """
    # Damping only speeds the settling up; at rest it changes neither shape nor force.
    solver = ClothSolver([dataclasses.replace(garment, damping=10.0)], solver_cfg, device=device)
    mesh = solver.mesh
    x = mesh.rest_positions.to(device, torch.float32)[:, None].clone()
    v = torch.zeros_like(x)
    far = torch.full((1, 1, 3), 100.0, device=device)
    colliders = Colliders(far, far, torch.full((1, 1), 0.01, device=device))
    target = x[mesh.grasp].clone()
    origin = torch.zeros(1, 3, device=device)
    wrench = []
    for _ in range(steps):
        out = solver.step(x, v, target, target, origin, origin, colliders, keys.CONTROL_DT)
        wrench.append(torch.cat([out.gripper_force, out.gripper_torque], -1)[0])
    return x[:, 0].clone(), torch.stack(wrench[-10:]).mean(0)


def _yaw_matrix(yaw: torch.Tensor) -> torch.Tensor:
    c, s = torch.cos(yaw), torch.sin(yaw)
    z, o = torch.zeros_like(yaw), torch.ones_like(yaw)
    return torch.stack([c, -s, z, s, c, z, z, z, o], -1).reshape(*yaw.shape, 3, 3)


class DressingEnv(EnvBase):
    """A robot pulls a hospital-gown sleeve onto a person's arm; B trials run in one batch.

    Observations (all ``(B, ...)``): ``measurement`` (13) and ``force_map`` (37), the contract
    for models and planners (`hmpc.keys`), plus ground-truth diagnostics that are never model
    input: untared wrench, force per body part, progress, seam position, arm-in-sleeve and the
    status flags ``sim_error``, ``safety_stop``, ``success``.

    Actions are clipped to the spec bounds (|v| <= 0.25 m/s per axis, |d_yaw| <= 0.02 rad/step);
    a wrong shape or a NaN/inf action raises ``ValueError``. The reward is the progress the
    opening made along the arm in this step (m); hmpc itself does not use it.

    Example:
        >>> env = DressingEnv(DressingConfig(scenario="full_arm"), batch_size=2)
        >>> td = env.reset()
        >>> td = env.rand_step(td)
        >>> td["next", "measurement"].shape
        torch.Size([2, 13])
    """

    def __init__(
        self,
        config: DressingConfig | None = None,
        batch_size: int | Sequence[int] | torch.Size = 1,
        device: torch.device | str = "cpu",
        seed: int | None = None,
    ):
        size = torch.Size([batch_size] if isinstance(batch_size, int) else batch_size)
        if len(size) != 1 or size[0] < 1:
            raise ValueError(f"batch_size must be one dimension >= 1, got {tuple(size)}")
        batch_size = size[0]
        super().__init__(device=device, batch_size=size)
        self.config = config or DressingConfig()
        self.scenario = get_scenario(self.config.scenario)
        self.garments = [self.config.garment] * batch_size
        self.solver = ClothSolver(self.garments, self.config.solver, device=self.device)
        self.mesh = self.solver.mesh
        self.dt = keys.CONTROL_DT
        self._generator = torch.Generator().manual_seed(0 if seed is None else seed)
        B, V, dev = batch_size, self.mesh.n_vertices, self.device
        self.participants = [self.config.participant] * B
        self._listed = list(self.participants)  # set_participants' arms, before any jitter
        self.scenes = [DressingScene(self.config.participant) for _ in range(B)]
        self._grasp_local = self.mesh.rest_positions[self.mesh.grasp].to(dev, torch.float32)
        self._rim = self.mesh.rim.to(dev)
        self._held = self.mesh.grasp[: self.mesh.n_pinned].to(dev)
        self._x = torch.zeros(V, B, 3, device=dev)
        self._v = torch.zeros_like(self._x)
        self._pos = torch.zeros(B, 3, device=dev)
        self._yaw = torch.zeros(B, device=dev)
        self._steps = torch.zeros(B, dtype=torch.long, device=dev)
        self._passed = torch.zeros(B, dtype=torch.bool, device=dev)
        self._make_specs()
        self._obs = self._empty_observation()
        self._rest_shape = torch.zeros(B, V, 3, device=dev)
        self._tare = torch.zeros(B, 6, device=dev)
        self.rim_drop = torch.zeros(B, device=dev)
        self.start_positions: torch.Tensor | None = None  # (B, 3): see set_start_positions
        self._settle(torch.ones(B, dtype=torch.bool))
        self._load_arms(torch.ones(B, dtype=torch.bool))
        if seed is not None:
            self.set_seed(seed)

    # --- specs -----------------------------------------------------------------------------
    def _make_specs(self) -> None:
        B, dev = self.batch_size, self.device

        def vec(n: int) -> Unbounded:
            return Unbounded(shape=(*B, n), dtype=torch.float32, device=dev)

        def flag() -> Bounded:
            return Bounded(low=0, high=1, shape=(*B, 1), dtype=torch.bool, device=dev)

        self.observation_spec = Composite(
            {
                keys.MEASUREMENT: vec(keys.MEAS_DIM),
                keys.FORCE_MAP: vec(keys.N_TAXELS),
                keys.UNTARED_WRENCH: vec(6),
                keys.PART_FORCE: vec(3),
                keys.PROGRESS: vec(1),
                keys.SEAM_POSITION: vec(3),
                keys.ARM_CLEARANCE: vec(1),
                keys.ARM_NORMAL: vec(3),
                keys.HELD_CLEARANCE: vec(1),
                keys.HELD_NORMAL: vec(3),
                keys.ARM_IN_SLEEVE: flag(),
                keys.SIM_ERROR: flag(),
                keys.SAFETY_STOP: flag(),
                keys.SUCCESS: flag(),
                OUT_OF_REACH: flag(),
                GRIPPER_COLLISION: flag(),
                COMPLETE: flag(),
                REACHED_ELBOW_X: flag(),
            },
            shape=B,
            device=dev,
        )
        self.action_spec = Bounded(
            low=torch.tensor(ACTION_LOW, device=dev).expand(*B, 4),
            high=torch.tensor(ACTION_HIGH, device=dev).expand(*B, 4),
            shape=(*B, keys.ACTION_DIM),
            dtype=torch.float32,
            device=dev,
        )
        self.reward_spec = Unbounded(shape=(*B, 1), dtype=torch.float32, device=dev)
        self.done_spec = Composite(
            {"done": flag(), "terminated": flag(), "truncated": flag()}, shape=B, device=dev
        )

    def _empty_observation(self) -> TensorDictBase:
        """All observation entries zero / False: the state of a freshly reset env."""
        return self.observation_spec.zero()

    # --- scene building and reset randomisation --------------------------------------------
    def _settle(self, mask: torch.Tensor) -> None:
        """Each masked env's hanging rest shape, tare and rim drop, for its own garment."""
        for b in torch.nonzero(mask).flatten().tolist():
            shape, tare = settled_sleeve(
                self.garments[b], self.config.solver, self.config.settle_steps, str(self.device)
            )
            self._rest_shape[b], self._tare[b] = shape, tare
            self.rim_drop[b] = -shape[self.mesh.rim, 2].min()

    def set_garments(self, garments: list[GarmentConfig]) -> None:
        """Gives env b the garment ``garments[b]`` (material and opening, one topology).

        Call it before a reset: the solver's materials change at once, and each env starts its
        next trial from its own garment's rest shape, with its own tare.
        """
        if len(garments) != self.batch_size[0]:
            raise ValueError(
                f"set_garments needs one garment per env ({self.batch_size[0]}), "
                f"got {len(garments)}"
            )
        changed = torch.tensor([g != old for g, old in zip(garments, self.garments, strict=True)])
        self.garments = list(garments)
        self.solver.set_garments(self.garments)
        self._settle(changed)

    def set_participants(self, participants: list[Anthropometry]) -> None:
        """Gives env b the arm ``participants[b]`` (rebuilt in its SAPIEN scene) from the next
        reset on; with ``randomize_participant`` set, resets draw new arms over these, with
        ``pose_jitter`` alone they move each listed arm's fist (its start pose stays)."""
        if len(participants) != self.batch_size[0]:
            raise ValueError(
                f"set_participants needs one participant per env ({self.batch_size[0]}), "
                f"got {len(participants)}"
            )
        # The number of arm capsules is fixed per env (DressingConfig.participant's).
        capsules = self.config.participant.n_capsules
        for arm in participants:
            if arm.n_capsules != capsules:
                raise ValueError(
                    f"a participant with {arm.n_capsules} arm capsules (fingers "
                    f"{arm.fingers}, finger_wrap {arm.finger_wrap}) in an env of {capsules}: "
                    "every arm of one env has DressingConfig.participant's fingers"
                )
        self._listed = list(participants)
        # Only a changed arm is rebuilt and re-read: an oracle loads 28 clones' states per
        # decision, nearly all of the same arms (re-reading them was ~45 % of a 1-step plan).
        changed = torch.tensor(
            [arm != now for arm, now in zip(participants, self.participants, strict=True)]
        )
        for b in torch.nonzero(changed).flatten().tolist():
            self.participants[b] = participants[b]
            self.scenes[b].build_arm(participants[b])
        self._load_arms(changed)

    def set_start_positions(self, positions: torch.Tensor | None) -> None:
        """From the next reset on, env b starts at gripper position ``positions[b]`` (torso
        frame, yaw 0) instead of its scenario's draw, e.g. to replay a recorded trial; ``None``
        gives the starts back to the scenario."""
        if positions is not None:
            positions = torch.as_tensor(positions, dtype=torch.float32, device=self.device)
            if positions.shape != (self.batch_size[0], 3) or not positions.isfinite().all():
                raise ValueError(
                    f"start positions must be finite, shape ({self.batch_size[0]}, 3), "
                    f"got {tuple(positions.shape)}"
                )
            positions = positions.clone()
        self.start_positions = positions

    def _randomize_garments(self, mask: torch.Tensor) -> None:
        ranges = self.config.randomize_garment
        if not ranges or not mask.any():
            return
        garments = list(self.garments)
        for b in torch.nonzero(mask).flatten().tolist():
            u = torch.rand(len(ranges), generator=self._generator, dtype=torch.float64).tolist()
            values = {
                name: lo + (hi - lo) * ui
                for (name, (lo, hi)), ui in zip(ranges.items(), u, strict=True)
            }
            garments[b] = dataclasses.replace(self.config.garment, **values)
        self.set_garments(garments)

    def _load_arms(self, mask: torch.Tensor) -> None:
        """Reads each masked env's colliders and taxels from its SAPIEN scene."""
        if not hasattr(self, "_colliders"):
            B, C = self.batch_size[0], self.config.participant.n_capsules
            z = lambda *s: torch.zeros(B, *s, device=self.device)  # noqa: E731
            self._colliders = Colliders(z(C, 3), z(C, 3), z(C))
            self._taxels, self._centerline = z(keys.N_TAXELS, 3), z(3, 3)
            self._elbow_arc, self._elbow_r, self._elbow_x = z(), z(), z()
            self._shoulder_arc, self._shoulder_r = z(), z()
        for b in torch.nonzero(mask).flatten().tolist():
            arm = self.participants[b]
            a, bb, r = self.scenes[b].colliders()
            f32 = dict(device=self.device, dtype=torch.float32)
            self._colliders.a[b], self._colliders.b[b] = a.to(**f32), bb.to(**f32)
            self._colliders.radius[b] = r.to(**f32)
            self._taxels[b] = arm.taxels().to(**f32)
            self._centerline[b] = arm.centerline().to(**f32)
            self._elbow_arc[b], self._elbow_r[b] = arm.elbow_arc_length(), arm.elbow_radius
            self._elbow_x[b] = float(arm.joints()["elbow"][0])
            self._shoulder_arc[b] = arm.shoulder_arc_length()
            self._shoulder_r[b] = arm.shoulder_radius

    def _randomize_participants(self, mask: torch.Tensor) -> None:
        cfg = self.config
        if not (cfg.randomize_participant or cfg.pose_jitter > 0):
            return
        for b in torch.nonzero(mask).flatten().tolist():
            if cfg.randomize_participant:
                arm = Anthropometry.sample(self._generator, cfg.pose_jitter)
            else:
                u = torch.rand(3, generator=self._generator, dtype=torch.float64)
                jitter = tuple(cfg.pose_jitter * (2 * float(x) - 1) for x in u)
                listed = self._listed[b]
                fist = tuple(c + j for c, j in zip(listed.fist_center, jitter, strict=True))
                arm = dataclasses.replace(listed, fist_center=fist)
            self.participants[b] = arm
            self.scenes[b].build_arm(arm)

    def _draw_start(self, b: int, tries: int = 50) -> torch.Tensor:
        """A start pose for env b; starts of a ``clear_of_arm`` scenario whose hanging sleeve
        would touch the arm are redrawn (the others are used as they are). Without
        ``randomize_participant`` the start is set for the listed arm (a jittered fist moves
        relative to it, as a participant's does to a robot aligned to their nominal pose)."""
        arm = self.participants[b] if self.config.randomize_participant else self._listed[b]
        for _ in range(tries):
            start = self.scenario.start_position(arm, float(self.rim_drop[b]), self._generator)
            start = (start + torch.tensor(self.config.start_offset, dtype=start.dtype)).to(
                self.device, torch.float32
            )
            if not self.scenario.clear_of_arm:
                return start
            one = Colliders(
                self._colliders.a[b : b + 1],
                self._colliders.b[b : b + 1],
                self._colliders.radius[b : b + 1],
            )
            sdf, _ = one.signed_distance((self._rest_shape[b] + start)[:, None])
            if sdf.min() > 2 * self.config.solver.contact_thickness:
                return start
        raise RuntimeError(
            f"no {self.config.scenario!r} start clear of the arm in {tries} draws: the start "
            "box in envs/dressing/scenarios.py overlaps this participant's arm"
        )

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        B = self.batch_size[0]
        mask = torch.ones(B, dtype=torch.bool)
        if tensordict is not None and "_reset" in tensordict.keys():
            mask = tensordict["_reset"].reshape(B).cpu()
        self._randomize_participants(mask)
        self._randomize_garments(mask)
        self._load_arms(mask)
        for b in torch.nonzero(mask).flatten().tolist():
            start = self._draw_start(b) if self.start_positions is None else self.start_positions[b]
            self._pos[b] = start
            self._x[:, b] = self._rest_shape[b] + start
            self.scenes[b].set_gripper_pose(start, 0.0)
        m = mask.to(self.device)
        self._v[:, m] = 0.0
        self._yaw[m] = 0.0
        self._steps[m] = 0
        self._passed[m] = False
        fresh = self._empty_observation()
        meas = fresh[keys.MEASUREMENT]
        meas[:, keys.POS] = self._pos
        fresh[keys.UNTARED_WRENCH] = self._tare.clone()
        fresh[keys.SEAM_POSITION] = self._x[self._rim].mean(0)
        clearance, normal = self._colliders.signed_distance(self._pos[None])
        fresh[keys.ARM_CLEARANCE], fresh[keys.ARM_NORMAL] = clearance.T, normal[0]
        fresh[keys.HELD_CLEARANCE], fresh[keys.HELD_NORMAL] = self._held_clearance()
        self._obs = torch.where(m[:, None], fresh, self._obs)
        return self._obs.clone()

    def _held_clearance(self) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, 1) the least distance from the pinned (held) vertices to the arm's surface, and
        (B, 3) the unit normal there: the held fabric moves rigidly with the gripper."""
        sdf, normal = self._colliders.signed_distance(self._x[self._held])  # (P, B), (P, B, 3)
        nearest = sdf.argmin(0)
        b = torch.arange(sdf.shape[1], device=sdf.device)
        return sdf[nearest, b][:, None], normal[nearest, b]

    def _set_seed(self, seed: int | None) -> None:
        self._generator.manual_seed(0 if seed is None else seed)

    # --- stepping ---------------------------------------------------------------------------
    def _validate_action(self, action: torch.Tensor) -> torch.Tensor:
        if action.shape != (*self.batch_size, keys.ACTION_DIM):
            raise ValueError(
                f"action must have shape {(*self.batch_size, keys.ACTION_DIM)}, "
                f"got {tuple(action.shape)}"
            )
        if not torch.isfinite(action).all():
            raise ValueError("action contains NaN or inf")
        low, high = self.action_spec.space.low, self.action_spec.space.high
        return torch.maximum(torch.minimum(action.to(torch.float32), high), low)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        cfg = self.config
        action = self._validate_action(tensordict[keys.ACTION])
        B = self.batch_size[0]
        noise = (torch.rand(B, 3, generator=self._generator) * 2 - 1) * cfg.velocity_noise
        velocity = action[:, :3] + noise.to(self.device)
        pos0, yaw0 = self._pos, self._yaw
        pos1, yaw1 = pos0 + velocity * self.dt, yaw0 + action[:, 3]
        for b in range(B):  # the gripper is a kinematic SAPIEN actor; the solver reads its pose
            self.scenes[b].set_gripper_pose(pos1[b], float(yaw1[b]))
        grasp0 = pos0 + torch.einsum("bij,gj->gbi", _yaw_matrix(yaw0), self._grasp_local)
        grasp1 = pos1 + torch.einsum("bij,gj->gbi", _yaw_matrix(yaw1), self._grasp_local)
        out = self.solver.step(
            self._x, self._v, grasp0, grasp1, pos0, pos1, self._colliders, self.dt
        )
        self._pos, self._yaw = pos1, yaw1
        self._steps += 1
        return self._observe(velocity, out)

    def _observe(self, velocity: torch.Tensor, out) -> TensorDictBase:
        cfg = self.config
        untared = torch.cat([out.gripper_force, out.gripper_torque], -1)
        # The tare is an offset fixed in the sensor's frame, reported in the torso frame.
        rot = _yaw_matrix(self._yaw)
        tare = torch.cat([rot @ self._tare[:, :3, None], rot @ self._tare[:, 3:, None]], 1)[..., 0]
        wrench = untared - tare
        fmap = force_map(out.contact_force, self._x, self._taxels)
        rim = self._x[self._rim].transpose(0, 1)  # (B, R, 3)
        inside, progress = rim_piercing(rim, self._centerline)
        sim_error = out.diverged
        prev_progress = self._obs[keys.PROGRESS][:, 0]
        meas = torch.cat([self._pos, velocity, self._yaw[:, None], wrench], -1)
        safety = torch.linalg.vector_norm(wrench[:, :3], dim=-1) > cfg.force_limit
        low = torch.tensor(cfg.workspace_low, device=self.device)
        high = torch.tensor(cfg.workspace_high, device=self.device)
        out_of_reach = ((self._pos < low) | (self._pos > high)).any(-1)
        grip_sdf, grip_normal = self._colliders.signed_distance(self._pos[None])
        held_clearance, held_normal = self._held_clearance()
        collision = (grip_sdf[0] < GRIPPER_CLEARANCE) | (held_clearance[:, 0] < HOLD_CLEARANCE)
        complete = inside & (progress >= self._shoulder_arc - self._shoulder_r)
        reached = self._pos[:, 0] >= self._elbow_x
        self._passed |= seam_passed_elbow(progress, inside, self._elbow_arc, self._elbow_r)
        success, terminated = self.scenario.evaluate(
            TrialFlags(
                safety_stop=safety,
                sim_error=sim_error,
                gripper_collision=collision,
                out_of_reach=out_of_reach,
                arm_in_sleeve=inside,
                seam_passed_elbow=self._passed,
                dressing_complete=complete,
                reached_elbow_x=reached,
            )
        )
        truncated = (self._steps >= cfg.max_steps) & ~terminated
        col = lambda t: t[:, None]  # noqa: E731
        obs = TensorDict(
            {
                keys.MEASUREMENT: torch.nan_to_num(meas),
                keys.FORCE_MAP: torch.nan_to_num(fmap),
                keys.UNTARED_WRENCH: torch.nan_to_num(untared),
                keys.PART_FORCE: torch.nan_to_num(
                    torch.stack([fmap[:, part].sum(-1) for part in keys.TAXEL_GROUPS.values()], -1)
                ),
                keys.PROGRESS: col(progress),
                keys.SEAM_POSITION: torch.nan_to_num(rim.mean(1)),
                keys.ARM_CLEARANCE: grip_sdf.T,
                keys.ARM_NORMAL: grip_normal[0],
                keys.HELD_CLEARANCE: held_clearance,
                keys.HELD_NORMAL: held_normal,
                keys.ARM_IN_SLEEVE: col(inside),
                keys.SIM_ERROR: col(sim_error),
                keys.SAFETY_STOP: col(safety),
                keys.SUCCESS: col(success),
                OUT_OF_REACH: col(out_of_reach),
                GRIPPER_COLLISION: col(collision),
                COMPLETE: col(complete),
                REACHED_ELBOW_X: col(reached),
            },
            batch_size=self.batch_size,
            device=self.device,
        )
        self._obs = obs
        result = obs.clone()
        result.set("reward", col(progress - prev_progress).to(torch.float32))
        result.set("terminated", col(terminated))
        result.set("truncated", col(truncated))
        result.set("done", col(terminated | truncated))
        return result

    # --- simulator state, for cloning trials (e.g. an oracle planner) --------------------------
    def get_state(self) -> TensorDict:
        """Everything that determines the next steps of each env, batch ``(B,)`` (a copy).

        The cloth is stored env-major ``(B, V, 3)``; ``participants`` are not tensors and are
        returned by the attribute of the same name.
        """
        td = TensorDict(
            {
                "cloth_x": self._x.transpose(0, 1),
                "cloth_v": self._v.transpose(0, 1),
                "gripper_position": self._pos,
                "gripper_yaw": self._yaw,
                "steps": self._steps,
                "seam_passed": self._passed,
                "observation": self._obs,
            },
            batch_size=self.batch_size,
            device=self.device,
        )
        return td.clone()

    def set_state(self, state: TensorDictBase, participants: list[Anthropometry]) -> None:
        """Loads ``get_state`` output (same batch size) and the participants it belongs to.

        Each env's SAPIEN arm is rebuilt for its participant and the colliders re-read, so the
        solver and the scene stay in step; they become the listed arms (``set_participants``).
        The random generator is not part of the state.
        """
        if state.batch_size != self.batch_size or len(participants) != self.batch_size[0]:
            raise ValueError(
                f"state and participants must have batch size {tuple(self.batch_size)}, got "
                f"{tuple(state.batch_size)} and {len(participants)} participants"
            )
        self.set_participants(participants)
        self._x.copy_(state["cloth_x"].transpose(0, 1))
        self._v.copy_(state["cloth_v"].transpose(0, 1))
        self._pos = state["gripper_position"].clone()
        self._yaw = state["gripper_yaw"].clone()
        self._steps = state["steps"].clone()
        self._passed = state["seam_passed"].clone()
        self._obs = state["observation"].clone()
        for b in range(self.batch_size[0]):
            self.scenes[b].set_gripper_pose(self._pos[b], float(self._yaw[b]))

    # --- read-outs for plots and tests -------------------------------------------------------
    def cloth_positions(self) -> torch.Tensor:
        """(B, V, 3) current cloth vertex positions."""
        return self._x.transpose(0, 1).clone()

    def edge_strain(self) -> torch.Tensor:
        """(B, E) relative stretch of every ring and axial edge."""
        e = self.mesh.stretch_edges.to(self.device)
        length = torch.linalg.vector_norm(self._x[e[:, 0]] - self._x[e[:, 1]], dim=-1)
        return (length / self.mesh.stretch_rest.to(self.device, torch.float32)[:, None] - 1).T

    def edge_strain_p99_max(self) -> torch.Tensor:
        """(B, 2) each env's 99th percentile and largest edge strain (`edge_strain`)."""
        strain = self.edge_strain()
        return torch.stack([strain.quantile(0.99, 1), strain.amax(1)], 1)

    def arm_signed_distance(self) -> torch.Tensor:
        """(B, V) distance of each cloth vertex to the arm's surface (negative inside)."""
        sdf, _ = self._colliders.signed_distance(self._x)
        return sdf.T

    @property
    def garment_weight(self) -> torch.Tensor:
        """(B,) each env's garment weight [N]."""
        return self.solver.total_mass * self.config.solver.gravity


__all__ = ["DressingConfig", "DressingEnv"]
