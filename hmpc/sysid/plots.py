"""Figures of a system identification run (matplotlib, Agg): F/T traces, losses, landscapes,
profiles."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import matplotlib.ticker as ticker  # noqa: E402
import torch  # noqa: E402

from hmpc import keys  # noqa: E402

STYLES = {"default": ":", "fitted": "-", "truth": "--"}


def plot_ft(
    recorded: torch.Tensor, simulated: Mapping[str, torch.Tensor], path: Path, title: str
) -> None:
    """One row per trial: force x/y/z and |torque|, recorded (grey) vs each simulated garment
    (``simulated[name]`` (N, T, 13))."""
    n, t = recorded.shape[:2]
    time = torch.arange(t) * keys.CONTROL_DT
    fig, axes = plt.subplots(n, 4, figsize=(14, 2.4 * n), squeeze=False, sharex=True)
    labels = ("F_x [N]", "F_y [N]", "F_z [N]", "|T| [N m]")

    def channels(m: torch.Tensor) -> list[torch.Tensor]:
        force = m[..., keys.FORCE]
        return [force[..., 0], force[..., 1], force[..., 2], m[..., keys.TORQUE].norm(dim=-1)]

    for i in range(n):
        for j, rec in enumerate(channels(recorded[i])):
            ax = axes[i, j]
            ax.plot(time, rec, color="0.6", lw=2.5, label="recorded")
            for name, sim in simulated.items():
                ax.plot(time, channels(sim[i])[j], STYLES.get(name, "-"), lw=1.2, label=name)
            ax.set_ylabel(labels[j]) if i == 0 else None
            if i == n - 1:
                ax.set_xlabel("time [s]")
        axes[i, 0].set_title(f"trial {i}", loc="left", fontsize=9)
    axes[0, -1].legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def plot_losses(log: Sequence[Mapping[str, Any]], path: Path) -> None:
    """Best, mean and best-so-far loss per generation (log scale)."""
    fig, ax = plt.subplots(figsize=(6, 3.5))
    if log:
        gens = [r["generation"] for r in log]
        ax.semilogy(gens, [r["mean"] for r in log], label="generation mean")
        ax.semilogy(gens, [r["best"] for r in log], label="generation best")
        ax.semilogy(gens, [r["best_ever"] for r in log], "k", label="best so far")
        ax.legend()
    ax.set_xlabel("generation")
    ax.set_ylabel("loss (weighted F/T MSE)")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def plot_landscape(
    landscape: Mapping[str, Mapping[str, Any]],
    parameters: Mapping[str, Mapping[str, float]],
    path: Path,
    truth_loss: float | None = None,
) -> None:
    """Loss against each parameter with the others at the truth; truth and fit marked (a star:
    the loss at the truth itself, ``truth_loss``)."""
    names = list(landscape)
    fig, axes = plt.subplots(1, len(names), figsize=(3.6 * len(names), 3.2), squeeze=False)
    for ax, name in zip(axes[0], names, strict=True):
        curve = landscape[name]
        ax.plot(curve["values"], curve["loss"], "o-", ms=3)
        ax.axvline(curve["truth"], color="k", ls="--", lw=1, label="truth")
        ax.axvline(parameters["fitted"][name], color="C3", lw=1, label="fitted")
        if truth_loss is not None:
            ax.plot([curve["truth"]], [truth_loss], "k*", ms=9, label="loss at the truth")
        ax.set_yscale("log")
        ax.set_xlabel(name)
    axes[0, 0].set_ylabel("loss")
    axes[0, 0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def plot_profiles(
    profile: Mapping[str, Any], truth: Mapping[str, float] | None, path: Path
) -> None:
    """The fit's loss along each parameter through the optimum (``fit.json``'s ``profile``):
    the grid across the bounds (dots, on the parameter's own scale), the moves by +-``move``
    (squares, the band shaded), the optimum (a star), the loss a move must exceed for the
    parameter to count as pinned down (dotted) and, for simulated recordings, the truth."""
    curves = profile["parameters"]
    loss0 = profile["loss_at_optimum"]
    threshold = profile.get("threshold", (1 + profile["rise"]) * loss0)
    band = profile.get("chaos_band")
    label = (
        "chaos band" if band is not None and threshold == band else f"+{profile['rise']:.0%} |loss|"
    )
    fig, axes = plt.subplots(1, len(curves), figsize=(3.6 * len(curves), 3.3), squeeze=False)
    for ax, (name, curve) in zip(axes[0], curves.items(), strict=True):
        v0 = curve["optimum"]
        ax.axvspan(v0 * (1 - profile["move"]), v0 * (1 + profile["move"]), color="C0", alpha=0.12)
        ax.plot(curve["values"], curve["loss"], "o-", ms=3, label="profile")
        ax.plot(curve["moved_values"], curve["moved_loss"], "s", color="C0", ms=5)
        ax.plot([v0], [loss0], "*", color="C3", ms=10, label="optimum")
        ax.axhline(threshold, color="0.4", ls=":", lw=1, label=label)
        if truth is not None:
            ax.axvline(truth[name], color="k", ls="--", lw=1, label="truth")
        ax.set_xscale(curve["scale"])
        if curve["scale"] == "log":  # plain numbers: a factor 0.5 reads better than 5 x 10^-1
            ax.xaxis.set_major_locator(ticker.LogLocator(subs=(1.0, 2.0, 5.0)))
            ax.xaxis.set_major_formatter(ticker.FormatStrFormatter("%g"))
            ax.xaxis.set_minor_formatter(ticker.NullFormatter())
        losses = [*curve["loss"], *curve["moved_loss"], loss0]
        if min(losses) > 0:
            ax.set_yscale("log")
        else:  # a synthetic likelihood's negative log may lie below 0
            ax.set_yscale("symlog", linthresh=max(abs(loss0), 1e-3))
        ax.set_xlabel(name)
        title = "pinned down" if curve["identifiable"] else "not pinned down"
        if curve["rise"] is not None:
            title += f", \u00b1{profile['move']:.0%} moves: {curve['rise']:+.0%} loss"
        ax.set_title(title, fontsize=9)
    axes[0, 0].set_ylabel("fit loss")
    axes[0, 0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def plot_chaos_floor(report: Mapping[str, Any], path: Path) -> None:
    """Windowed F/T error per set (``fit.json``'s ``fit`` and ``heldout``) of each scored
    garment's exact replay (dots) and of its ensemble of copies nudged by one part in a
    million (bars: mean, one standard deviation), force and torque side by side: where
    contact is chaotic the exact truth sits far below its own ensemble."""
    sets = [name for name in ("fit", "heldout") if name in report]
    channels = (("force", "N"), ("torque", "N m"))
    fig, axes = plt.subplots(1, 2, figsize=(8.4, 3.4), squeeze=False)
    for ax, (channel, unit) in zip(axes[0], channels, strict=True):
        key = f"{channel}_window_rmse"
        garments = [g for g in report[sets[0]] if g != "truth_nudged"]
        width = 0.8 / len(sets)
        for i, set_name in enumerate(sets):
            xs = [k + (i - (len(sets) - 1) / 2) * width for k in range(len(garments))]
            rows = [report[set_name][g] for g in garments]
            ax.plot(xs, [r[key] for r in rows], "o", color=f"C{i}", ms=5)
            for x, r in zip(xs, rows, strict=True):
                if "chaos_ensemble" in r:
                    e = r["chaos_ensemble"][key]
                    ax.bar(x, e["mean"], width * 0.9, yerr=e["std"], color=f"C{i}", alpha=0.35)
            ax.plot([], [], "s", color=f"C{i}", alpha=0.5, label=f"{set_name}")
        ax.plot([], [], "o", color="0.3", label="exact replay")
        ax.set_xticks(range(len(garments)), garments)
        ax.set_ylabel(f"{channel}, RMSE of {report['heldout_window_s']:g} s means [{unit}]")
        ax.legend(fontsize=7, title="bars: nudged ensemble", title_fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_transfer(
    table: Mapping[str, Mapping[str, Any]], labels: Mapping[str, str], path: Path, title: str
) -> None:
    """Success rate per scenario of the transfer experiment's pairs (``table``:
    :func:`hmpc.sysid.transfer.transfer_table`; ``labels``: pair -> legend, in bar order), with
    each bar's successes / trials."""
    scenarios = list(table)
    fig, ax = plt.subplots(figsize=(2.2 + 2.2 * len(scenarios), 3.6))
    width = 0.8 / len(labels)
    centre = (len(labels) - 1) / 2
    for i, (model, label) in enumerate(labels.items()):
        xs = [k + (i - centre) * width for k in range(len(scenarios))]
        rows = [table[s][model] for s in scenarios]
        bars = ax.bar(xs, [100 * r["success_rate"] for r in rows], width, label=label)
        for bar, r in zip(bars, rows, strict=True):
            ax.annotate(
                f"{r['successes']}/{r['trials']}",
                (bar.get_x() + bar.get_width() / 2, bar.get_height()),
                ha="center",
                va="bottom",
                fontsize=8,
            )
    ax.set_xticks(range(len(scenarios)), scenarios)
    ax.set_ylim(0, 115)
    ax.set_ylabel("success [%]")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=8, loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
