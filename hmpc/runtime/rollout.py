"""The one rollout path: every experiment (demo, decisions, collection) runs ``env.rollout``.

:func:`make_env` wraps a :class:`~hmpc.envs.DressingEnv` with what a stateful policy needs
(torchrl's ``InitTracker`` and the policy's state primer); :func:`run_episodes` runs one trial
per env until every env is done (or ``max_steps``) and returns the ``(B, T)`` rollout;
:func:`episode_summary` reads per-trial outcomes from it. :class:`RowGroups` drives groups of
envs of one batched env with different policies (the rows of a results table).

Example:
    >>> from hmpc.mpc.safety import SafetyMonitor
    >>> from hmpc.mpc.scripted import StraightLinePolicy
    >>> from hmpc.envs import DressingConfig
    >>> policy = StraightLinePolicy(SafetyMonitor(10.0, [-0.3, -0.6, -0.4], [0.9, 0.9, 0.6]))
    >>> env = make_env(DressingConfig(scenario="catch"), policy, batch_size=2)
    >>> rollout = run_episodes(env, policy, max_steps=5)
    >>> rollout.batch_size, episode_summary(rollout)["steps"].tolist()
    (torch.Size([2, 5]), [5, 5])
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, TypeVar

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.data import Composite
from torchrl.envs import EnvBase, InitTracker, TensorDictPrimer, TransformedEnv
from tqdm.auto import tqdm

from hmpc import keys
from hmpc.config import UserError
from hmpc.envs import DressingConfig, DressingEnv
from hmpc.envs.dressing.anthropometry import Anthropometry

Row = TypeVar("Row")


def env_config(fields: dict[str, Any], where: str) -> DressingConfig:
    """``DressingConfig.from_dict`` whose mistakes are :class:`UserError` naming ``where``."""
    try:
        return DressingConfig.from_dict(fields)
    except (TypeError, ValueError) as err:
        raise UserError(f"{where}: {err}") from None


def make_env(
    config: DressingConfig,
    policy: TensorDictModuleBase | None = None,
    batch_size: int | Sequence[int] | torch.Size = 1,
    seed: int | None = None,
    device: torch.device | str = "cpu",
) -> TransformedEnv:
    """A ``DressingEnv`` with ``InitTracker`` and ``policy``'s state primer (if it has one)."""
    env = TransformedEnv(DressingEnv(config, batch_size=batch_size, device=device, seed=seed))
    env.append_transform(InitTracker())
    primer = getattr(policy, "make_tensordict_primer", None)
    if primer is not None:
        env.append_transform(primer())
    return env


def run_episodes(
    env: EnvBase,
    policy: TensorDictModuleBase,
    max_steps: int,
    until_done: bool = True,
    progress: str | None = None,
) -> TensorDictBase:
    """One trial per env: ``env.rollout`` from a reset, ``(B, T)``, ``T <= max_steps``.

    ``until_done``: stop when every env is done; an env that is done earlier is not reset and
    its later rows repeat its last step (torchrl's ``break_when_all_done``). Otherwise exactly
    ``max_steps`` steps run and done envs are reset (torchrl's default). ``progress``: the
    label of a tqdm bar over the steps (none if ``None``).
    """
    if max_steps < 1:
        raise ValueError(f"max_steps must be >= 1, got {max_steps}")
    bar = tqdm(total=max_steps, desc=progress, leave=False, disable=progress is None)
    try:
        with torch.no_grad():
            return env.rollout(
                max_steps,
                policy,
                break_when_any_done=False,
                break_when_all_done=until_done,
                callback=lambda *_: bar.update(1),
            )
    finally:
        bar.close()


def episode_summary(rollout: TensorDictBase, flags: Sequence[str] = ()) -> dict[str, torch.Tensor]:
    """Per trial of a :func:`run_episodes` rollout: ``steps`` (B,) up to and including the step
    that ended it, ``live`` (B, T) those steps, and each flag's (B,) value at that step."""
    done = rollout["next", "done"][..., 0]
    ended_before = (done.cumsum(-1) - done.long()) > 0
    live = ~ended_before
    last = live.sum(-1) - 1
    rows = torch.arange(rollout.batch_size[0])
    out = {"steps": live.sum(-1), "live": live}
    for flag in flags:
        out[flag] = rollout["next", flag][rows, last, 0]
    return out


def run_row_groups(
    config: DressingConfig,
    participants: Sequence[Anthropometry],
    rows: Sequence[Row],
    build: Callable[[Row, DressingEnv, slice], TensorDictModuleBase],
    max_steps: int,
    flags: Sequence[str] = (),
    seed: int | None = None,
    progress: str | None = None,
) -> tuple[TransformedEnv, TensorDictBase, dict[str, torch.Tensor]]:
    """The rows of a results table as one batched env: env ``i * n + b`` is row ``i``'s policy
    on ``participants[b]`` (n of them). ``build(row, env, envs)`` makes row i's policy for the
    envs ``envs`` of ``env`` (an oracle plans on that env). One trial per env
    (:func:`run_episodes`); returns the env (its ``base_env.participants`` as the trials had
    them, e.g. jittered), the rollout and its :func:`episode_summary` with ``peak_force`` (B,),
    each trial's largest tared |F|."""
    n = len(participants)
    env = make_env(config, batch_size=n * len(rows), seed=seed)
    env.base_env.set_participants(list(participants) * len(rows))
    policies = [build(row, env.base_env, slice(i * n, (i + 1) * n)) for i, row in enumerate(rows)]
    policy = RowGroups(policies, rows=n)
    env.append_transform(policy.make_tensordict_primer())
    rollout = run_episodes(env, policy, max_steps, progress=progress)
    final = episode_summary(rollout, flags)
    force = torch.linalg.vector_norm(rollout["next", keys.MEASUREMENT][..., keys.FORCE], dim=-1)
    final["peak_force"] = torch.where(final["live"], force, 0.0).amax(-1)
    return env, rollout, final


class RowGroups(TensorDictModuleBase):
    """Consecutive groups of ``rows`` envs, each driven by its own policy (table rows).

    The state entries of every policy are kept for every env (a union of their specs); each
    policy reads and writes only its rows. An entry whose last dim differs between policies
    (``candidate_cost``: 28 costs for the fixed set, 1 for CEM) is kept at the largest size;
    each policy sees its own size, and the rest is NaN. Its one primer holds that union, so
    torchrl's collectors do not walk into the policies for theirs.
    """

    _owns_tensordict_primers = True  # torchrl: this module's primer covers its children's state

    def __init__(self, policies: Sequence[TensorDictModuleBase], rows: int) -> None:
        super().__init__()
        self.policies = torch.nn.ModuleList(policies)
        self.rows = rows
        self.in_keys = sorted({k for p in policies for k in p.in_keys}, key=str)
        self.out_keys = sorted({k for p in policies for k in p.out_keys}, key=str)
        self._spec = Composite()
        self._sizes: list[dict] = []  # per policy: its state entries' last dims
        for policy in policies:
            state_spec = getattr(policy, "state_spec", None)
            spec = state_spec() if state_spec is not None else Composite()
            sizes = {k: leaf.shape for k, leaf in spec.items(True, True)}
            for key, shape in sizes.items():
                known = self._spec.get(key, None)
                if known is None:
                    self._spec[key] = spec[key]
                elif known.shape != shape:
                    if not shape or known.shape[:-1] != shape[:-1]:
                        raise ValueError(f"state entry {key!r}: shapes {known.shape}, {shape}")
                    if known.shape[-1] < shape[-1]:
                        self._spec[key] = spec[key]
            self._sizes.append(sizes)

    def make_tensordict_primer(self) -> TensorDictPrimer:
        return TensorDictPrimer(self._spec.clone(), expand_specs=True)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        if tensordict.batch_size[0] != self.rows * len(self.policies):
            raise ValueError(
                f"{len(self.policies)} policies x {self.rows} rows need a batch of "
                f"{self.rows * len(self.policies)}, got {tuple(tensordict.batch_size)}"
            )
        outputs = []
        for i, policy in enumerate(self.policies):
            rows = tensordict[i * self.rows : (i + 1) * self.rows].clone(recurse=False)
            for key, shape in self._sizes[i].items():
                value = rows.get(key, None)
                if value is not None and value.shape[1:] != shape:
                    rows.set(key, value[..., : shape[-1]])
            outputs.append(policy(rows))
        for key in self.out_keys:
            root = key[1:] if isinstance(key, tuple) and key[0] == "next" else key
            parts = [out.get(key, None) for out in outputs]
            parts = [
                out.get(root, None) if p is None else p
                for p, out in zip(parts, outputs, strict=True)
            ]
            tensors = [p for p in parts if isinstance(p, torch.Tensor) and p.ndim > 1]
            size = max((p.shape[-1] for p in tensors), default=None)
            parts = [self._widen(p, size) if any(p is t for t in tensors) else p for p in parts]
            present = next(p for p in parts if p is not None)
            parts = [torch.zeros_like(present) if p is None else p for p in parts]
            tensordict.set(key, torch.cat(parts))
        return tensordict

    @staticmethod
    def _widen(value: torch.Tensor, size: int) -> torch.Tensor:
        """``value`` padded along its last dim to ``size`` (NaN; floats only)."""
        if value.shape[-1] == size:
            return value
        pad = torch.full((*value.shape[:-1], size - value.shape[-1]), torch.nan, dtype=value.dtype)
        return torch.cat([value, pad.to(value.device)], -1)


__all__ = ["RowGroups", "episode_summary", "make_env", "run_episodes", "run_row_groups"]
