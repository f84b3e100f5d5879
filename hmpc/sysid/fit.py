"""System identification with CMA-ES: fit the simulator's garment to recorded F/T (paper Sec. V).

``hmpc sysid recipes/sysid.yaml`` reads recorded trials (`hmpc.sysid.replay`), replays them open
loop in the simulator and lets CMA-ES (pycma) move the declared garment parameters
(`hmpc.sysid.params`) in the unit cube until the simulated F/T matches the recording. Every
generation is one batched simulation: env ``k * N + n`` replays trial ``n`` with candidate ``k``.

Loss of a candidate: ``sum_c w_c * MSE_c`` over the recipe's channels (``force`` [N],
``torque`` [N m]), the squared error averaged over trials, steps and axes; with
``loss_window_s`` longer than a step, over the means of consecutive windows of that length
instead of the steps (`hmpc.sysid.replay.channel_errors`); the reported RMSEs are per step.
With ``loss: synthetic_likelihood``, the negative log synthetic likelihood of the recording
under ``loss_copies`` replays of the candidate (`hmpc.sysid.replay.synthetic_nll`; module doc,
"Chaotic contact"), and the fit is then CMA-ES's mean rather than its best (noisy) draw.
A candidate whose cloth diverges in any trial is given twice the generation's worst finite
loss (counted in the log). The search starts at the replay garment (``env.garment``, the defaults).

After the fit, every garment scored (the defaults, the fit and, for simulated recordings, the
hidden one) reports two errors per channel and set: the per-step RMSE and the RMSE of F/T means
over windows of ``heldout_window_s`` (the held-out measure: a garment sets the force's level
over a stretch of a trial smoothly and the timing of each fold and slip chaotically). On noisy
recordings the hidden garment's error is the noise floor, and ``recovery`` the ratios to it.

Chaotic contact (``chaos_ensemble``): where a hooked seam slips at moments that one part in a
million of a parameter moves, the hidden garment replays its recording bit for bit and the same
garment moved by 1e-6 does not (its windowed error ~4x the exact one's on the loaded trials):
the exact replay is a floor that no other simulator, not even the truth computed differently,
can reach. So the defaults, the fit and the hidden garment are also scored as ensembles of
copies moved by +-1e-6 (`nudged_copies`, the same signs for each), and ``recovery``'s
``*_to_chaos_floor`` ratios compare the ensembles' mean errors: the fit's error against the
error of the truth itself under a change no measurement could see (docs/sysid.md).

Identifiability (``profile``, :func:`profiles`, :func:`pinned`): the fit's loss along each
parameter through the optimum, the others held there, at ``points`` values across its bounds
in its own scale and at the optimum moved by +-``move``; F/T pins a parameter down when each
such move raises the loss by at least ``rise`` (relative), and above the chaos band (what the
optimum's own nudged copies score: mean + 2 std), and no value farther away scores below that.
Recovery within ``move`` is then required of the pinned parameters only.

Outputs in ``out_dir``: ``log.jsonl`` (one record per generation), ``state.pkl`` (the CMA-ES
state; rerunning the same command resumes from it, and a larger ``generations`` extends a finished
run), ``fitted_env.yaml`` (``env: {garment: ...}``, a `DressingConfig` override for any recipe's
``env:`` section), ``fit.json`` (parameters and F/T errors of the defaults and the fit, on the fit
and the held-out trials; with the truth when the trials were recorded in simulation; the
profiles), plots (``profile.png`` among them) and an offline wandb run under ``out_dir/wandb``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import pickle
import time
import uuid
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
import yaml
from tensordict import TensorDict
from tqdm.auto import tqdm

from hmpc import keys
from hmpc.config import UserError, check_keys, load_recipe
from hmpc.envs import DressingConfig, DressingEnv
from hmpc.envs.dressing.garment import GarmentConfig
from hmpc.runtime.rollout import env_config
from hmpc.sysid.params import ParameterSpace
from hmpc.sysid.replay import (
    CHANNELS,
    REPLAYS,
    channel_errors,
    load_trials,
    make_replay_env,
    replay,
    synthetic_nll,
    weighted_loss,
)

SYSID_KEYS = {
    "out_dir",
    "trials",
    "heldout",
    "generations",
    "population",
    "sigma0",
    "seed",
    "device",
    "progress",
    "weights",
    "parameters",
    "env",
    "wandb",
    "landscape_points",
    "replay",
    "loss_window_s",
    "heldout_window_s",
    "profile",
    "chaos_ensemble",
    "loss",
    "loss_copies",
}
# What a resumed run must share with the run that wrote the state.
RUN_IDENTITY = (
    "trials", "population", "sigma0", "seed", "weights", "parameters", "env", "replay",
    "loss_window_s", "loss", "loss_copies",
)  # fmt: skip
WANDB_KEYS = {"mode", "project"}
# Identifiability (module doc): values across the bounds, the relative move and the loss rise.
PROFILE_DEFAULTS = {"points": 9, "move": 0.1, "rise": 0.25}
# The windows of the loss and of the held-out measure [s], and their defaults.
WINDOWS = {"loss_window_s": keys.CONTROL_DT, "heldout_window_s": 0.5}
# The truth with every fitted parameter times (1 + NUDGE), scored beside it in fit.json.
NUDGED, NUDGE = "truth_nudged", 1e-6
# Scores of a garment's ensemble of nudged copies (fit.json, under each scored garment).
CHAOS = "chaos_ensemble"
# The fit's loss: squared F/T error of one replay, or the synthetic likelihood of K nudged ones.
LOSSES = ("mse", "synthetic_likelihood")


def check_sysid_config(cfg: Mapping[str, Any]) -> dict[str, Any]:
    """The sysid recipe with its references resolved; :class:`UserError` on a mistake."""
    cfg = load_recipe(cfg)
    check_keys(cfg, SYSID_KEYS, "sysid")
    missing = {"out_dir", "trials", "generations", "population", "parameters"} - set(cfg)
    if missing:
        raise UserError(f"sysid recipe is missing {sorted(missing)}")
    cfg[CHAOS] = cfg.get(CHAOS, 16)
    cfg["loss"], cfg["loss_copies"] = cfg.get("loss", "mse"), cfg.get("loss_copies", 6)
    if cfg["loss"] not in LOSSES:
        raise UserError(f"sysid.loss must be one of {list(LOSSES)}, got {cfg['loss']!r}")
    for key, minimum in (
        ("generations", 1),
        ("population", 2),
        ("landscape_points", 0),
        (CHAOS, 0),
        ("loss_copies", 2),
    ):
        value = cfg.get(key, minimum)
        if not isinstance(value, int) or isinstance(value, bool) or value < minimum:
            raise UserError(f"sysid.{key} must be an int >= {minimum}, got {value!r}")
    sigma0 = cfg.get("sigma0", 0.2)
    if not isinstance(sigma0, (int, float)) or not 0 < sigma0 <= 1:
        raise UserError(f"sysid.sigma0 must lie in (0, 1] (the unit cube), got {sigma0!r}")
    if not isinstance(cfg.get("seed", 1), int) or cfg.get("seed", 1) < 1:
        raise UserError("sysid.seed must be an int >= 1 (pycma reads 0 as 'draw a seed')")
    weights = cfg.get("weights", {"force": 1.0})
    if not isinstance(weights, Mapping) or not weights:
        raise UserError(f"sysid.weights must map channels {sorted(CHANNELS)} to weights")
    for name, w in weights.items():
        if name not in CHANNELS:
            raise UserError(f"sysid.weights: unknown channel {name!r}; expected {sorted(CHANNELS)}")
        if not isinstance(w, (int, float)) or w < 0:
            raise UserError(f"sysid.weights.{name} must be a number >= 0, got {w!r}")
    if not any(w > 0 for w in weights.values()):
        raise UserError("sysid.weights: at least one channel needs a weight > 0")
    cfg["replay"] = cfg.get("replay", "path")  # named in the run's identity either way
    if cfg["replay"] not in REPLAYS:
        raise UserError(f"sysid.replay must be one of {list(REPLAYS)}, got {cfg['replay']!r}")
    for key, default in WINDOWS.items():
        cfg[key] = cfg.get(key, default)
        window = cfg[key]
        steps = window / keys.CONTROL_DT if isinstance(window, (int, float)) else float("nan")
        if isinstance(window, bool) or not (steps >= 1 and abs(steps - round(steps)) < 1e-6):
            raise UserError(
                f"sysid.{key} must be a multiple of the {keys.CONTROL_DT} s step, "
                f">= {keys.CONTROL_DT}, got {window!r}"
            )
    cfg["profile"] = check_profile(cfg.get("profile", {}))
    unknown = set(cfg.get("wandb", {})) - WANDB_KEYS
    if unknown:
        raise UserError(f"sysid.wandb: unknown key(s) {sorted(unknown)}")
    if cfg.get("wandb", {}).get("mode", "offline") not in ("offline", "online", "disabled"):
        raise UserError("sysid.wandb.mode must be offline, online or disabled")
    ParameterSpace.from_config(cfg["parameters"])
    replay_config(cfg)
    return cfg


def check_profile(profile: Any) -> dict[str, Any]:
    """``sysid.profile`` with its defaults (`PROFILE_DEFAULTS`); :class:`UserError` naming a
    bad value."""
    if not isinstance(profile, Mapping):
        raise UserError(f"sysid.profile must map some of {sorted(PROFILE_DEFAULTS)} to values")
    check_keys(profile, set(PROFILE_DEFAULTS), "sysid.profile")
    out = {**PROFILE_DEFAULTS, **profile}
    points, move, rise = out["points"], out["move"], out["rise"]
    if not isinstance(points, int) or isinstance(points, bool) or points < 0 or points == 1:
        raise UserError(f"sysid.profile.points must be 0 (none) or an int >= 2, got {points!r}")
    if isinstance(move, bool) or not isinstance(move, (int, float)) or not 0 < move < 1:
        raise UserError(f"sysid.profile.move must lie in (0, 1) (relative), got {move!r}")
    if isinstance(rise, bool) or not isinstance(rise, (int, float)) or not rise > 0:
        raise UserError(f"sysid.profile.rise must be a number > 0 (relative), got {rise!r}")
    return out


def window_steps(cfg: Mapping[str, Any], key: str, sets: Mapping[str, TensorDict]) -> int:
    """The steps of the window ``cfg[key]`` (`WINDOWS`); :class:`UserError` if a set's trials
    are shorter."""
    window = round(cfg[key] / keys.CONTROL_DT)
    for name, trials in sets.items():
        steps = trials[keys.MEASUREMENT].shape[1]
        if window > steps:
            raise UserError(
                f"sysid.{key} {cfg[key]} s is longer than the {name} trials "
                f"({steps} steps of {keys.CONTROL_DT} s)"
            )
    return window


def replay_config(cfg: Mapping[str, Any]) -> DressingConfig:
    """The recipe's ``env:`` as the replay's DressingConfig (its garment: the defaults)."""
    config = env_config(dict(cfg.get("env", {})), "sysid.env")
    if config.velocity_noise != 0:
        raise UserError("sysid.env.velocity_noise must be 0: a replay is open loop")
    if config.randomize_garment or config.randomize_participant or config.pose_jitter:
        raise UserError("sysid.env: a replay draws nothing (no randomize_*, pose_jitter 0)")
    return config


class Replayer:
    """Replays recorded trials for lists of garments (``mode``: `hmpc.sysid.replay.REPLAYS`);
    one env per batch size, kept. Its loss compares means over windows of ``loss_window``
    steps (1: every step); with ``copies`` >= 2 it is the synthetic likelihood of that many
    replays per garment, the garment itself and copies with the ``nudge`` fields moved by
    +-1e-6 (`nudged_copies`)."""

    def __init__(
        self,
        config: DressingConfig,
        device: str = "cpu",
        mode: str = "path",
        loss_window: int = 1,
        copies: int = 0,
        nudge: Sequence[str] = (),
    ) -> None:
        if copies == 1 or copies < 0 or (copies and not nudge):
            raise ValueError("copies: 0 (one replay) or >= 2 with the fields to nudge")
        self.config, self.device, self.mode = config, device, mode
        self.loss_window, self.copies, self.nudge = loss_window, copies, list(nudge)
        self._envs: dict[int, DressingEnv] = {}

    def __call__(
        self, garments: Sequence[GarmentConfig], trials: TensorDict
    ) -> tuple[torch.Tensor, torch.Tensor]:
        batch = len(garments) * trials.batch_size[0]
        if batch not in self._envs:
            self._envs[batch] = make_replay_env(self.config, batch, self.device)
        return replay(self._envs[batch], garments, trials, self.mode)

    def score(
        self,
        garments: Sequence[GarmentConfig],
        trials: TensorDict,
        weights: Mapping[str, float],
        copies: int | None = None,
    ) -> dict[str, Any]:
        """Per garment: ``loss`` (G,), each channel's per-step RMSE, ``diverged`` (G,) and the
        replays (with copies: those of the garment itself; ``copies`` overrides the
        replayer's, 0 for one replay each)."""
        copies = self.copies if copies is None else copies
        recorded = trials["measurement"]
        if copies:
            every = [c for g in garments for c in (g, *nudged_copies(g, self.nudge, copies - 1))]
            replays, diverged = self(every, trials)
            replays = replays.unflatten(0, (len(garments), copies))
            simulated = replays[:, 0]
            loss = synthetic_nll(replays, recorded, self.loss_window, weights)
            diverged = diverged.unflatten(0, (len(garments), copies)).flatten(1)
        else:
            simulated, diverged = self(garments, trials)
            windowed = channel_errors(simulated, recorded, self.loss_window)
            loss = weighted_loss(windowed, weights)
        errors = channel_errors(simulated, recorded)
        return {
            "loss": loss,
            **{f"{name}_rmse": e for name, e in errors.items()},
            "diverged": diverged.any(1),
            "simulated": simulated,
        }


def penalised(loss: torch.Tensor, diverged: torch.Tensor) -> list[float]:
    """Losses for CMA-ES: a diverged candidate gets twice the worst finite loss (1e6 if none).

    Example:
        >>> penalised(torch.tensor([1.0, 3.0, 0.5]), torch.tensor([False, True, False]))
        [1.0, 2.0, 0.5]
    """
    ok = ~diverged & torch.isfinite(loss)
    worst = float(loss[ok].max()) if ok.any() else 5e5
    return torch.where(ok, loss, torch.full_like(loss, 2 * worst)).tolist()


def run_sysid(cfg: Mapping[str, Any]) -> dict[str, Any]:
    """Runs (or resumes) a fit; writes and returns ``fit.json``'s contents (module doc)."""
    import cma

    cfg = check_sysid_config(cfg)
    out = Path(cfg["out_dir"])
    out.mkdir(parents=True, exist_ok=True)
    space = ParameterSpace.from_config(cfg["parameters"])
    config = replay_config(cfg)
    base = config.garment
    weights = cfg.get("weights", {"force": 1.0})
    trials = load_trials(cfg["trials"])
    sets = {"fit": trials}
    if cfg.get("heldout"):
        sets["heldout"] = load_trials(cfg["heldout"])
    window = window_steps(cfg, "loss_window_s", {"fit": trials})
    window_steps(cfg, "heldout_window_s", sets)  # before the fit, not after it
    copies = cfg["loss_copies"] if cfg["loss"] == "synthetic_likelihood" else 0
    replayer = Replayer(
        config, cfg.get("device", "cpu"), cfg["replay"], window, copies, space.names
    )
    x0 = space.to_unit(space.values_of(base, base))
    if ((x0 < 0) | (x0 > 1)).any():
        bad = [n for n, x in zip(space.names, x0, strict=True) if not 0 <= x <= 1]
        raise UserError(f"sysid.parameters {bad}: the default garment lies outside the bounds")

    es, fresh = _load_state(out, cfg)
    if es is None:
        options = {
            "bounds": [0.0, 1.0],
            "popsize": cfg["population"],
            "seed": cfg.get("seed", 1),
            "verbose": -9,
        }
        es = cma.CMAEvolutionStrategy(x0.tolist(), float(cfg.get("sigma0", 0.2)), options)
    log = _RunLog(out, cfg, fresh, es.countiter)
    bar = tqdm(
        total=cfg["generations"],
        initial=es.countiter,
        desc="sysid",
        unit="gen",
        disable=not cfg.get("progress", True),
    )
    try:
        while es.countiter < cfg["generations"]:
            t0 = time.perf_counter()
            points = es.ask()
            values = [space.to_values(u) for u in points]
            scored = replayer.score([space.garment(base, v) for v in values], trials, weights)
            losses = penalised(scored["loss"], scored["diverged"])
            es.tell(points, losses)
            best = space.to_values(es.result.xbest)
            record = {
                "generation": es.countiter,
                "losses": losses,
                "best": min(losses),
                "mean": float(np.mean(losses)),
                "best_ever": float(es.result.fbest),
                "sigma": float(es.sigma),
                "parameters": values,
                "best_parameters": best,
                "mean_parameters": space.to_values(np.clip(es.mean, 0, 1)),
                "diverged": int(scored["diverged"].sum()),
                **{f"{c}_rmse": scored[f"{c}_rmse"].tolist() for c in CHANNELS},
                "wall_s": time.perf_counter() - t0,
            }
            log.write(record)
            _save_state(out, cfg, es)
            bar.update(1)
            bar.set_postfix(best=f"{es.result.fbest:.4g}", sigma=f"{es.sigma:.3g}")
    finally:
        bar.close()
        log.close()
    # A synthetic likelihood is noisy (its K replays are a sample): its best draw is partly luck,
    # and CMA-ES's mean is the estimate pycma recommends for a noisy loss (xfavorite).
    fitted = es.result.xfavorite if replayer.copies else es.result.xbest
    return finish(out, cfg, space, np.clip(fitted, 0.0, 1.0), replayer, sets)


def finish(
    out: Path,
    cfg: Mapping[str, Any],
    space: ParameterSpace,
    best: Sequence[float],
    replayer: Replayer,
    sets: Mapping[str, TensorDict],
) -> dict[str, Any]:
    """Writes ``fitted_env.yaml``, ``fit.json`` and the plots for the best point found;
    ``sets``: the ``fit`` trials and, if any, the ``heldout`` ones."""
    from hmpc.sysid import plots

    base, weights = replayer.config.garment, cfg.get("weights", {"force": 1.0})
    trials = sets["fit"]
    measure = window_steps(cfg, "heldout_window_s", sets)
    fitted = space.garment(base, space.to_values(best))
    garments = {"default": base, "fitted": fitted}
    truth = _recorded_garment(Path(cfg["trials"]))
    if truth is not None:
        garments["truth"] = truth
        # Where the contact is chaotic in the parameters, the exact truth matches the recording
        # bit for bit and any other value does not: the truth moved by NUDGE is the reference
        # a fit can reach (docs/sysid.md, "How close must a fit be").
        garments[NUDGED] = dataclasses.replace(
            truth, **{p.name: getattr(truth, p.name) * (1 + NUDGE) for p in space.parameters}
        )
    fragment = {"env": {"garment": {p.name: getattr(fitted, p.name) for p in space.parameters}}}
    (out / "fitted_env.yaml").write_text(
        "# hmpc sysid: fitted garment, a DressingConfig override for a recipe's env: section\n"
        + yaml.safe_dump(fragment, sort_keys=False)
    )
    report: dict[str, Any] = {
        "parameters": {name: space.values_of(g, base) for name, g in garments.items()},
        "fitted_env": fragment["env"],
        "generations": _generations(out),
        "heldout_window_s": cfg["heldout_window_s"],
    }
    copies = cfg[CHAOS]
    ensembles = {
        name: nudged_copies(garments[name], space.names, copies)
        for name in ("default", "fitted", "truth")
        if copies and name in garments
    }
    replays = {}
    for set_name, set_trials in sets.items():
        own = replayer.score(list(garments.values()), set_trials, weights)  # the run's loss
        errors = _errors(own, set_trials, measure)
        replays[set_name] = own["simulated"]
        report[set_name] = {
            name: {
                **{key: float(e[i]) for key, e in errors.items()},
                "diverged": bool(own["diverged"][i]),
            }
            for i, name in enumerate(garments)
        }
        if not ensembles:
            continue
        # One replay per copy: its squared-error loss, whatever the run's loss.
        nudged = replayer.score(
            [g for e in ensembles.values() for g in e], set_trials, weights, copies=0
        )
        errors = _errors(nudged, set_trials, measure)
        for j, name in enumerate(ensembles):
            rows = slice(j * copies, (j + 1) * copies)
            report[set_name][name][CHAOS] = {
                "copies": copies,
                **{key: _mean_std(e[rows]) for key, e in errors.items()},
                "diverged": int(nudged["diverged"][rows].sum()),
            }
    settings = cfg["profile"]
    if settings["points"]:
        loss0 = report["fit"]["fitted"]["loss"]
        # What the optimum itself scores under nudges no measurement sees: a move must rise
        # above that band too, or the profile reads chaos as identifiability.
        # (The synthetic likelihood charges that spread itself: no band.)
        chaos = report["fit"]["fitted"].get(CHAOS) if not replayer.copies else None
        band = chaos["loss"]["mean"] + 2 * chaos["loss"]["std"] if chaos else None
        report["profile"] = {
            **settings,
            "loss_at_optimum": loss0,
            "chaos_band": band,
            "threshold": profile_threshold(loss0, settings["rise"], band),
            "parameters": profiles(space, best, loss0, settings, replayer, trials, weights, band),
        }
        plots.plot_profiles(
            report["profile"], report["parameters"].get("truth"), out / "profile.png"
        )
    if truth is not None:
        report["recovery"] = recovery(report, space, sets)
        points = cfg.get("landscape_points", 0)
        if points:
            report["landscape"] = landscape(space, truth, base, points, replayer, trials, weights)
            plots.plot_landscape(
                report["landscape"],
                report["parameters"],
                out / "landscape.png",
                truth_loss=report["fit"]["truth"]["loss"],
            )
    plots.plot_losses(_read_log(out / "log.jsonl"), out / "loss_vs_generation.png")
    for set_name, simulated in replays.items():
        plots.plot_ft(
            sets[set_name]["measurement"],
            {k: v for k, v in zip(garments, simulated, strict=True) if k != NUDGED},
            out / f"ft_{set_name}.png",
            title=f"{set_name} trials: recorded vs simulated F/T",
        )
    if ensembles:
        plots.plot_chaos_floor(report, out / "chaos_floor.png")
    (out / "fit.json").write_text(json.dumps(report, indent=1))
    return report


def recovery(
    report: Mapping[str, Any], space: ParameterSpace, sets: Mapping[str, TensorDict]
) -> dict[str, Any]:
    """Relative parameter errors of the fit against the truth, and the held-out ratios fitted /
    truth (1.0: as good as the simulator with the hidden parameters, whose error on noisy
    recordings is the noise floor) and fitted / truth moved by one part in a million (the same
    where the F/T is smooth in the parameters, nearer 1 where it is chaotic), of the per-step
    RMSE (``rmse_ratio*``) and of the windowed one (``window_rmse_ratio*``); with ensembles of
    nudged copies (module doc), the ratios of their mean errors (``*_to_chaos_floor``;
    ``window_rmse_ratio_to_chaos_floor`` is the held-out target where contact is chaotic).

    With profiles, the parameters F/T pins down (``required``: their recovery within the
    profile's ``move`` is what a fit must meet, ``met``; None when none is pinned)."""
    fit, truth = report["parameters"]["fitted"], report["parameters"]["truth"]
    out: dict[str, Any] = {
        "relative_error": {n: abs(fit[n] - truth[n]) / abs(truth[n]) for n in space.names}
    }
    scored_on = "heldout" if "heldout" in sets else "fit"
    out["rmse_ratio_set"] = scored_on
    scored = report[scored_on]
    for prefix, error in (("rmse_ratio", "rmse"), ("window_rmse_ratio", "window_rmse")):
        out[prefix] = {
            c: scored["fitted"][f"{c}_{error}"] / scored["truth"][f"{c}_{error}"] for c in CHANNELS
        }
        if NUDGED in scored:
            out[f"{prefix}_to_nudged_truth"] = {
                c: scored["fitted"][f"{c}_{error}"] / scored[NUDGED][f"{c}_{error}"]
                for c in CHANNELS
            }
        if CHAOS in scored["fitted"] and CHAOS in scored["truth"]:
            fit_e, truth_e = scored["fitted"][CHAOS], scored["truth"][CHAOS]
            out[f"{prefix}_to_chaos_floor"] = {
                c: fit_e[f"{c}_{error}"]["mean"] / truth_e[f"{c}_{error}"]["mean"] for c in CHANNELS
            }
    if "profile" in report:
        tolerance = report["profile"]["move"]
        pinned_down = report["profile"]["parameters"]
        out["tolerance"] = tolerance
        out["required"] = [n for n in space.names if pinned_down[n]["identifiable"]]
        out["recovered"] = {n: out["relative_error"][n] <= tolerance for n in space.names}
        out["met"] = all(out["recovered"][n] for n in out["required"]) if out["required"] else None
    return out


def landscape(
    space: ParameterSpace,
    truth: GarmentConfig,
    base: GarmentConfig,
    points: int,
    replayer: Replayer,
    trials: TensorDict,
    weights: Mapping[str, float],
) -> dict[str, Any]:
    """For each parameter, the loss at ``points`` values across its bounds (unit-cube grid),
    the others at the truth: a flat curve means F/T cannot identify that parameter."""
    at_truth = space.values_of(truth, base)
    out = {}
    for p in space.parameters:
        values = [p.to_value(u) for u in np.linspace(0.0, 1.0, points)]
        loss, _ = _losses_along(space, at_truth, p.name, values, replayer, trials, weights)
        out[p.name] = {"values": values, "loss": loss, "truth": at_truth[p.name]}
    return out


def profiles(
    space: ParameterSpace,
    optimum: Sequence[float],
    optimum_loss: float,
    settings: Mapping[str, Any],
    replayer: Replayer,
    trials: TensorDict,
    weights: Mapping[str, float],
    band: float | None = None,
) -> dict[str, Any]:
    """Per parameter, the fit's loss along it through the ``optimum`` (a unit-cube point, the
    others held there): ``settings['points']`` values across its bounds in its own scale and the
    optimum's value times 1 -+ ``settings['move']`` (clipped to the bounds), one batch per
    parameter; with what :func:`pinned` makes of them (``band``: its chaos band)."""
    at_optimum = space.to_values(optimum)
    points, move = settings["points"], settings["move"]
    out = {}
    for p in space.parameters:
        value = at_optimum[p.name]
        moved = [min(max(value * (1 + step), p.low), p.high) for step in (-move, move)]
        values = [p.to_value(u) for u in np.linspace(0.0, 1.0, points)] + moved
        loss, diverged = _losses_along(space, at_optimum, p.name, values, replayer, trials, weights)
        out[p.name] = {
            "scale": p.scale,
            "optimum": value,
            "values": values[:points],
            "loss": loss[:points],
            "diverged": diverged[:points],
            "moved_values": moved,
            "moved_loss": loss[points:],
            **pinned(
                value,
                optimum_loss,
                list(zip(values[:points], loss[:points], strict=True)),
                list(zip(moved, loss[points:], strict=True)),
                move,
                settings["rise"],
                band,
            ),
        }
    return out


def profile_threshold(optimum_loss: float, rise: float, band: float | None = None) -> float:
    """The loss a profile value must exceed to differ from the optimum: ``optimum_loss`` raised
    by ``rise`` of its magnitude (a synthetic likelihood may be negative), or the chaos ``band``
    where that is higher.

    Example:
        >>> [profile_threshold(0.02, 0.25), profile_threshold(-2.0, 0.25)]
        [0.025, -1.5]
        >>> profile_threshold(0.02, 0.25, band=0.03)
        0.03
    """
    threshold = optimum_loss + rise * abs(optimum_loss)
    return max(threshold, band) if band is not None else threshold


def pinned(
    optimum: float,
    optimum_loss: float,
    grid: Sequence[tuple[float, float]],
    moved: Sequence[tuple[float, float]],
    move: float,
    rise: float,
    band: float | None = None,
) -> dict[str, Any]:
    """What a profile says of its parameter: ``grid`` and ``moved`` are (value, loss) pairs
    across the bounds and at ``optimum`` times 1 -+ ``move`` (a side clipped onto the optimum
    by a bound is left out). The threshold is `profile_threshold`'s (``band``: the losses of
    the optimum nudged by 1e-6, mean + 2 std).

    - ``rise``: the smaller relative loss rise of the two moves (None at a zero loss);
    - ``curvature``: d^2 loss / dx^2 at x = value / optimum = 1, the central difference of the
      moves (None when a bound clipped one): a quadratic ``a (v - v*)^2`` gives ``2 a v*^2``;
    - ``interval``: the values of the profile scoring at most the threshold, the range the
      data cannot tell from the optimum (at the grid's resolution);
    - ``identifiable``: every move and every grid value farther than the move from the
      optimum scores above that: F/T pins the parameter down to +-``move``.

    Example:
        >>> grid = [(v, (v - 0.6) ** 2 + 0.01) for v in (0.2, 0.4, 0.6, 0.8, 1.0)]
        >>> moved = [(v, (v - 0.6) ** 2 + 0.01) for v in (0.54, 0.66)]
        >>> out = pinned(0.6, 0.01, grid, moved, move=0.1, rise=0.25)
        >>> round(out["rise"], 3), round(out["curvature"], 3), out["interval"], out["identifiable"]
        (0.36, 0.72, [0.6, 0.6], True)
        >>> pinned(0.6, 0.01, grid, moved, move=0.1, rise=0.25, band=0.05)["identifiable"]
        False
    """
    # Relative to |loss| (a synthetic likelihood may be negative), or the band where higher.
    threshold = profile_threshold(optimum_loss, rise, band)
    sides = [(v, loss) for v, loss in moved if v != optimum]
    far = [loss for v, loss in grid if abs(v - optimum) > move * abs(optimum)]
    near = [v for v, loss in (*grid, *sides) if loss <= threshold] + [optimum]
    unclipped = len(sides) == 2 and all(
        math.isclose(v, optimum * (1 + step), rel_tol=1e-9)
        for (v, _), step in zip(sides, (-move, move), strict=True)
    )
    relative = sides and optimum_loss != 0
    curvature = (sides[0][1] + sides[1][1] - 2 * optimum_loss) / move**2 if unclipped else None
    return {
        "rise": (min(loss for _, loss in sides) - optimum_loss) / abs(optimum_loss)
        if relative
        else None,
        "curvature": curvature,
        "interval": [min(near), max(near)],
        "identifiable": bool(sides)
        and all(loss > threshold for _, loss in sides)
        and all(loss > threshold for loss in far),
    }


def nudged_copies(
    garment: GarmentConfig, names: Sequence[str], count: int, seed: int = 0
) -> list[GarmentConfig]:
    """``count`` copies of ``garment`` with each field of ``names`` times 1 +- `NUDGE`, the
    signs drawn from ``seed`` (so every garment's copies move the same way).

    Example:
        >>> garment = GarmentConfig(friction=0.5, damping=2.0)
        >>> copies = nudged_copies(garment, ["friction", "damping"], 3)
        >>> [(round(g.friction * 2e6 - 1e6), round(g.damping * 5e5 - 1e6)) for g in copies]
        [(1, 1), (1, -1), (-1, -1)]
    """
    signs = np.random.default_rng(seed).choice([-1.0, 1.0], size=(count, len(names)))
    return [
        dataclasses.replace(
            garment,
            **{
                n: float(getattr(garment, n) * (1 + NUDGE * s))
                for n, s in zip(names, row, strict=True)
            },
        )
        for row in signs
    ]


def _errors(scored: Mapping[str, Any], trials: TensorDict, window: int) -> dict[str, torch.Tensor]:
    """Per garment of `Replayer.score`'s result: its loss, and per channel the per-step RMSE
    and the RMSE of means over windows of ``window`` steps."""
    windowed = channel_errors(scored["simulated"], trials[keys.MEASUREMENT], window)
    return {
        "loss": scored["loss"],
        **{f"{c}_rmse": scored[f"{c}_rmse"] for c in CHANNELS},
        **{f"{c}_window_rmse": windowed[c] for c in CHANNELS},
    }


def _mean_std(values: torch.Tensor) -> dict[str, float]:
    return {"mean": float(values.mean()), "std": float(values.std()) if len(values) > 1 else 0.0}


def _losses_along(
    space: ParameterSpace,
    center: Mapping[str, float],
    name: str,
    values: Sequence[float],
    replayer: Replayer,
    trials: TensorDict,
    weights: Mapping[str, float],
) -> tuple[list[float], list[bool]]:
    """The loss (`penalised`) and divergence of ``center`` with parameter ``name`` set to each
    of ``values``, in one batch."""
    base = replayer.config.garment
    garments = [space.garment(base, {**center, name: v}) for v in values]
    scored = replayer.score(garments, trials, weights)
    return penalised(scored["loss"], scored["diverged"]), scored["diverged"].tolist()


def _recorded_garment(trials_dir: Path) -> GarmentConfig | None:
    """The hidden garment of simulated recordings (``record.json``), None for a robot's."""
    path = trials_dir / "record.json"
    if not path.is_file():
        return None
    return GarmentConfig(**json.loads(path.read_text())["garment"])


def _identity(cfg: Mapping[str, Any]) -> str:
    return json.dumps({k: cfg.get(k) for k in RUN_IDENTITY}, sort_keys=True, default=str)


def _save_state(out: Path, cfg: Mapping[str, Any], es: Any) -> None:
    """The CMA-ES state with numpy's global generator (pycma samples from it), atomically."""
    tmp = out / "state.pkl.tmp"
    state = {"es": es, "numpy_random": np.random.get_state(), "identity": _identity(cfg)}
    tmp.write_bytes(pickle.dumps(state))
    os.replace(tmp, out / "state.pkl")


def _load_state(out: Path, cfg: Mapping[str, Any]) -> tuple[Any, bool]:
    """(es, fresh): the saved CMA-ES of this recipe's run, or (None, True) for a new run."""
    path = out / "state.pkl"
    if not path.is_file():
        return None, True
    try:
        state = pickle.loads(path.read_bytes())
    except Exception as err:  # a truncated or foreign pickle
        raise UserError(f"{path} is corrupt ({err!r}); delete it to start over") from err
    if state["identity"] != _identity(cfg):
        raise UserError(
            f"{out} holds a sysid run of another recipe (one of {list(RUN_IDENTITY)} differs); "
            "choose another out_dir or delete it"
        )
    np.random.set_state(state["numpy_random"])
    return state["es"], False


def _read_log(path: Path) -> list[dict[str, Any]]:
    if not path.is_file():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def _generations(out: Path) -> int:
    return len(_read_log(out / "log.jsonl"))


class _RunLog:
    """Per-generation records to ``log.jsonl`` and a wandb run (offline by default).

    On resume, records past the saved state (written before a crash) are dropped, and the wandb
    run of ``wandb_id.txt`` continues.
    """

    def __init__(self, out: Path, cfg: Mapping[str, Any], fresh: bool, done: int) -> None:
        self.path = out / "log.jsonl"
        kept = [] if fresh else [r for r in _read_log(self.path) if r["generation"] <= done]
        self.path.write_text("".join(json.dumps(r) + "\n" for r in kept))
        self.run = None
        wandb_cfg = {"mode": "offline", "project": "hmpc-sysid", **cfg.get("wandb", {})}
        if wandb_cfg["mode"] != "disabled":
            import wandb

            id_path = out / "wandb_id.txt"
            if fresh or not id_path.is_file():
                id_path.write_text(uuid.uuid4().hex[:8])
            (out / "wandb").mkdir(exist_ok=True)
            self.run = wandb.init(
                project=wandb_cfg["project"],
                mode=wandb_cfg["mode"],
                dir=str(out),
                id=id_path.read_text().strip(),
                resume="allow",
                config=dict(cfg),
                settings=wandb.Settings(silent=True),
            )

    def write(self, record: dict[str, Any]) -> None:
        with self.path.open("a") as f:
            f.write(json.dumps(record) + "\n")
        if self.run is not None:
            scalars = {k: record[k] for k in ("best", "mean", "best_ever", "sigma", "diverged")}
            scalars.update({f"best/{k}": v for k, v in record["best_parameters"].items()})
            self.run.log(scalars, step=record["generation"])

    def close(self) -> None:
        if self.run is not None:
            self.run.finish()
            self.run = None


__all__ = [
    "Replayer",
    "check_sysid_config",
    "nudged_copies",
    "penalised",
    "pinned",
    "profiles",
    "run_sysid",
]
