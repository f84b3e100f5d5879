"""Hand-made stand-ins for ``hmpc.modules.HapticModel`` whose answers are known analytically.

They implement the contract's API (``initial_state``, ``estimate``, ``forecast``, ``commit``;
docs/contracts.md) and record how they were called, so planner and controller tests can assert
both the choice and the call pattern without a trained network.
"""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import torch
import yaml
from tensordict import TensorDict
from torch import nn

from hmpc.keys import (
    ACTION_DIM,
    CONTROL_DT,
    MEAS_DIM,
    N_TAXELS,
    POS,
    TAXELS_FOREARM,
    VEL,
    YAW,
)

RECIPE_PATH = Path(__file__).resolve().parents[1] / "recipes" / "mpc.yaml"


def recipe() -> dict:
    return yaml.safe_load(RECIPE_PATH.read_text())


class Forecast(NamedTuple):
    force_map: torch.Tensor  # (B, K, 37)
    measurements: torch.Tensor  # (B, K, H, 13)
    predictor_state: TensorDict  # (B, K)


class KinematicModel(nn.Module):
    """The gripper moves exactly at the held velocity; the force map is ``force_at(position)``.

    State: ``estimator_steps`` (measurements F has seen), ``decisions`` (committed G steps) and
    ``last_action`` (the committed action). Subclasses define :meth:`force_at`.
    """

    def __init__(self) -> None:
        super().__init__()
        self.forecast_actions: list[torch.Tensor] = []  # actions of every forecast call
        self.forecast_at_step: list[torch.Tensor] = []  # estimator_steps when forecast was called

    def force_at(self, measurement: torch.Tensor) -> torch.Tensor:
        return torch.zeros(*measurement.shape[:-1], N_TAXELS)

    def initial_state(self, batch_size: int) -> TensorDict:
        return TensorDict(
            {
                "estimator_steps": torch.zeros(batch_size, 1),
                "decisions": torch.zeros(batch_size, 1),
                "last_action": torch.zeros(batch_size, ACTION_DIM),
            },
            batch_size=[batch_size],
        )

    def estimate(self, measurement: torch.Tensor, state: TensorDict):
        if measurement.shape != (state.batch_size[0], MEAS_DIM):
            raise ValueError(f"measurement shape {tuple(measurement.shape)}")
        state = state.clone()
        state["estimator_steps"] += 1
        return self.force_at(measurement), state

    def forecast(self, measurement, state, actions, horizon_steps):
        self.forecast_actions.append(actions.clone())
        self.forecast_at_step.append(state["estimator_steps"].clone())
        b, k = actions.shape[:2]
        steps = torch.arange(1, horizon_steps + 1, dtype=torch.float32).view(1, 1, -1, 1)
        held = actions.unsqueeze(2)  # (B, K, 1, 4)
        x = measurement.view(b, 1, 1, MEAS_DIM)
        predicted = torch.zeros(b, k, horizon_steps, MEAS_DIM)
        predicted[..., POS] = x[..., POS] + held[..., :3] * steps * CONTROL_DT
        predicted[..., VEL] = held[..., :3].expand(b, k, horizon_steps, 3)
        predicted[..., YAW] = x[..., YAW] + held[..., 3:] * steps
        predictor_state = TensorDict(
            {
                "decisions": (state["decisions"] + 1).unsqueeze(1).expand(b, k, 1),
                "last_action": actions,
            },
            batch_size=[b, k],
        )
        return Forecast(self.force_at(predicted[:, :, -1]), predicted, predictor_state)

    def commit(self, state, forecast, index):
        chosen = forecast.predictor_state[torch.arange(index.shape[0]), index]
        state = state.clone()
        state["decisions"] = chosen["decisions"]
        state["last_action"] = chosen["last_action"]
        return state


class CatchModel(KinematicModel):
    """A sleeve that catches on the fist: moving +X below ``catch_z`` past ``catch_x`` loads the
    forearm taxels with ``stiffness * (x - catch_x)`` newtons in total (spread evenly)."""

    def __init__(
        self,
        catch_x: float = 0.0,
        catch_z: float = 0.0,
        stiffness: float = 1000.0,
        taxels: slice = TAXELS_FOREARM,
    ) -> None:
        super().__init__()
        self.catch_x, self.catch_z, self.stiffness, self.taxels = (
            catch_x,
            catch_z,
            stiffness,
            taxels,
        )

    def force_at(self, measurement: torch.Tensor) -> torch.Tensor:
        x, z = measurement[..., 0], measurement[..., 2]
        total = self.stiffness * (x - self.catch_x).clamp(min=0) * (z < self.catch_z)
        force_map = torch.zeros(*measurement.shape[:-1], N_TAXELS)
        n = self.taxels.stop - self.taxels.start
        force_map[..., self.taxels] = (total / n).unsqueeze(-1)
        return force_map


class ScriptedModel(KinematicModel):
    """Candidate ``k`` (matched by its action) meets ``table[k, j - 1]`` newtons on
    ``taxels[k]`` at step ``j``: a force that depends on the horizon's step index."""

    def __init__(self, candidates: torch.Tensor, table: torch.Tensor, taxels: list[slice]):
        super().__init__()
        self.candidates, self.table, self.taxels = candidates, table, taxels

    def forecast(self, measurement, state, actions, horizon_steps):
        out = super().forecast(measurement, state, actions, horizon_steps)
        k = (actions.unsqueeze(-2) == self.candidates).all(-1).float().argmax(-1)  # (B, K)
        force_map = torch.zeros(*actions.shape[:2], N_TAXELS)
        for b in range(actions.shape[0]):
            for i in range(actions.shape[1]):
                group = self.taxels[k[b, i]]
                n = group.stop - group.start
                force_map[b, i, group] = self.table[k[b, i], horizon_steps - 1] / n
        return out._replace(force_map=force_map)


def measurement_at(position, batch: int = 1, force=(0.0, 0.0, 0.0)) -> torch.Tensor:
    x = torch.zeros(batch, MEAS_DIM)
    x[:, POS] = torch.as_tensor(position, dtype=torch.float32)
    x[:, 7:10] = torch.as_tensor(force, dtype=torch.float32)
    return x
