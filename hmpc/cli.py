"""The ``hmpc`` command line: collect data, train F and G, evaluate them, run the demo.

Every command is one row of :data:`COMMANDS`: its name, its help line, an example, the function
that adds its arguments and the function that runs it, so a command's parser and handler sit
side by side and ``hmpc --help`` lists them all (``hmpc CMD --help`` shows the example). Every
command but ``sysid-convert`` reads a YAML recipe (:func:`hmpc.config.load_recipe`); ``--set
a.b=value`` overrides one entry (YAML syntax for the value) and an unknown key is an error. A
command's own flags (``render``, ``evaluate``, ``decisions``, ``check-scenarios``) set the recipe
keys of the same names; on ``check-scenarios``, ``--set`` overrides the simulator instead.

A mistake in what the user gives (a missing or corrupt file, an unknown key, a bad value) is
answered with one line on stderr naming the file or key, and exit status 2.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from dataclasses import dataclass

from hmpc.config import UserError, load_recipe, nest_overrides, parse_overrides


@dataclass(frozen=True)
class Command:
    """One ``hmpc`` command: its parser and its handler, registered together.

    Handlers import their module when they run, so that ``hmpc --help`` and a mistyped flag
    answer without importing torch.
    """

    name: str
    help: str  # the one line of ``hmpc --help``
    example: str  # a command line shown in ``hmpc NAME --help``
    add_arguments: Callable[[argparse.ArgumentParser], None]
    run: Callable[[argparse.Namespace], None]


def _recipe_arguments(default: str | None) -> Callable[[argparse.ArgumentParser], None]:
    """A recipe (optional where it has a ``default``) and ``--set`` overrides."""

    def add(parser: argparse.ArgumentParser) -> None:
        parser.add_argument("recipe", nargs="?" if default else None, default=default)
        _add_set(parser)

    return add


def _add_set(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")


def _given(args: argparse.Namespace, flags: tuple[str, ...]) -> dict:
    """The ``flags`` given on the command line, by name: each sets the recipe key of its name."""
    return {name: getattr(args, name) for name in flags if getattr(args, name) is not None}


def _recipe(args: argparse.Namespace, flags: tuple[str, ...] = ()) -> dict:
    """The command's recipe with the ``flags`` given and its ``--set`` overrides."""
    return load_recipe(args.recipe, {**_given(args, flags), **parse_overrides(args.set)})


def _collect(args: argparse.Namespace) -> None:
    from hmpc.data.collect import collect

    print(json.dumps(collect(_recipe(args)), indent=1))


def _train(args: argparse.Namespace) -> None:
    from hmpc.train import train_from_recipe

    print(train_from_recipe(args.recipe, parse_overrides(args.set)))


def _table1(args: argparse.Namespace) -> None:
    """``table1`` and ``demo``: the demo is a short Table I."""
    from hmpc.eval.table1 import run_table1

    run_table1(_recipe(args))


def _select(args: argparse.Namespace) -> None:
    from hmpc.eval.select import select_models

    print(select_models(_recipe(args))["markdown"])


_EVALUATE_FLAGS = ("estimator", "predictor", "dataset", "out", "split")


def _evaluate_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("recipe", nargs="?", default="recipes/evaluate.yaml")
    parser.add_argument("--estimator", help="F checkpoint")
    parser.add_argument("--predictor", help="G checkpoint")
    parser.add_argument("--dataset", nargs="+", help="one or more collection dirs (as trained)")
    parser.add_argument("--out", help="report folder")
    parser.add_argument(
        "--split",
        choices=("test", "val"),  # hmpc.eval.metrics.EVAL_SPLITS, without importing torch here
        help="test: the held-out report; val: compare candidate models without reading test",
    )
    _add_set(parser)


def _evaluate(args: argparse.Namespace) -> None:
    from hmpc.eval.metrics import evaluate_from_recipe

    results = evaluate_from_recipe(_recipe(args, _EVALUATE_FLAGS))
    print(json.dumps(results.get("targets", results), indent=1))


_DECISIONS_FLAGS = ("driver", "mpc", "scenario", "trials", "max_steps", "seed", "out")


def _decisions_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("recipe", nargs="?", default="recipes/decisions.yaml")
    parser.add_argument(
        "--model",
        action="append",
        metavar="NAME=ESTIMATOR.pt,PREDICTOR.pt",
        help="a pair to score (repeat for several); replaces the recipe's models",
    )
    parser.add_argument("--driver", help="the NAME whose controller moves the envs")
    parser.add_argument("--recipe", dest="mpc", metavar="MPC_RECIPE", help="the MPC recipe")
    parser.add_argument("--scenario")
    parser.add_argument("--trials", type=int)
    parser.add_argument("--max-steps", type=int)
    parser.add_argument("--seed", type=int)
    parser.add_argument("--out", help="report file (JSON)")
    _add_set(parser)


def _decisions(args: argparse.Namespace) -> None:
    from hmpc.eval.decisions import decisions_from_recipe

    recipe = _recipe(args, _DECISIONS_FLAGS)
    if args.model:
        recipe["models"] = {}
        for item in args.model:
            name, sep, paths = item.partition("=")
            estimator, comma, predictor = paths.partition(",")
            if not (sep and comma and name):
                raise UserError(f"--model expects NAME=ESTIMATOR.pt,PREDICTOR.pt, got {item!r}")
            if name in recipe["models"]:
                raise UserError(f"--model {name!r} is given twice")
            recipe["models"][name] = {"estimator": estimator, "predictor": predictor}
    print(json.dumps(decisions_from_recipe(recipe), indent=1))


def _check_scenarios_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("participants", nargs="?", help="participants file")
    parser.add_argument(
        "--recipe",
        default="recipes/check_scenarios.yaml",
        help="the command's recipe (its defaults); the other flags set its keys",
    )
    parser.add_argument("--list", help="which participant list of the file")
    parser.add_argument("--out", help="report file (JSON)")
    parser.add_argument("--scenarios", nargs="+")
    parser.add_argument("--count", type=int, help="only the first N participants of the list")
    parser.add_argument(
        "--oracle", action="store_true", default=None, help="also run the oracle at --horizons"
    )
    parser.add_argument("--horizons", type=int, nargs="+", help="env steps")
    parser.add_argument("--oracle-steps", type=int, help="oracle trial length")
    parser.add_argument("--mpc", help="the oracle's MPC recipe (cost, candidates)")
    parser.add_argument(
        "--jitter-repeats", type=int, help="N more pulls each with the fist jittered"
    )
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a simulator override (DressingConfig keys: garment.friction=0.5, solver.substeps=..)",
    )


def _check_scenarios(args: argparse.Namespace) -> None:
    from hmpc.eval.scenario_check import CHECK_SCENARIOS_KEYS, check_scenarios_from_recipe

    # Every key of the recipe is a flag of its name; --set here overrides the simulator.
    recipe = load_recipe(args.recipe, _given(args, sorted(CHECK_SCENARIOS_KEYS)))
    report = check_scenarios_from_recipe(recipe, nest_overrides(parse_overrides(args.set)))
    for scenario in recipe["scenarios"]:
        row = report[scenario]
        print(
            f"{scenario}: {row['as_in_the_paper']:.0%} of {recipe['list']} as in the paper, "
            f"{row['hooked_on_the_fist']:.0%} hooked on the fist"
        )
        if "jittered" in row:
            jittered = row["jittered"]
            print(
                f"  with the fist jitter: {jittered['as_in_the_paper']:.0%} as in the paper, "
                f"{jittered['hooked_on_the_fist']:.0%} hooked on the fist"
            )
        for horizon, row in report[scenario].get("oracle", {}).items():
            print(f"  oracle {horizon}: {row['success']:.0%} success")
    print(f"rows: {recipe['out']}")


_RENDER_FLAGS = ("scenario", "controller", "horizon_steps", "participant", "out_dir")


def _render_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("recipe", nargs="?", default="recipes/render.yaml")
    parser.add_argument("--scenario", help="full_arm | catch")
    parser.add_argument(
        "--controller", help="straight_line | mpc | cem | mppi | oracle (hmpc/mpc/controllers.py)"
    )
    parser.add_argument(
        "--horizon", dest="horizon_steps", type=int, help="env steps (20: 0.2 s) of a planner"
    )
    parser.add_argument("--participant", type=int, help="index into the evaluation participants")
    parser.add_argument("--out", dest="out_dir", help="output folder")
    _add_set(parser)


def _render(args: argparse.Namespace) -> None:
    from hmpc.eval.render import render_from_recipe

    for path in render_from_recipe(_recipe(args, _RENDER_FLAGS)):
        print(path)


def _horizon_spread(args: argparse.Namespace) -> None:
    from hmpc.eval.horizon_spread import horizon_spread_from_recipe

    recipe = _recipe(args)
    print(horizon_spread_from_recipe(recipe)["markdown"])
    print(f"horizon_spread.json, .png and .md in {recipe['out_dir']}/")


def _sysid(args: argparse.Namespace) -> None:
    from hmpc.sysid.fit import run_sysid

    report = run_sysid(_recipe(args))
    print(json.dumps(report.get("recovery", report), indent=1))


def _sysid_record(args: argparse.Namespace) -> None:
    from hmpc.sysid.record import record

    print(json.dumps(record(_recipe(args)), indent=1))


def _sysid_transfer(args: argparse.Namespace) -> None:
    from hmpc.sysid.transfer import run_transfer

    print(run_transfer(_recipe(args))["markdown"])


def _sysid_convert_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("log", help="CSV or NPZ with the columns of docs/sysid.md")
    parser.add_argument("--out", required=True, help="recorded-trials directory to write")


def _sysid_convert(args: argparse.Namespace) -> None:
    from hmpc.sysid.convert import convert_log

    print(json.dumps(convert_log(args.log, args.out), indent=1))


def _sweep_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("sweep", nargs="?", default="recipes/sweep_horizons.yaml")
    _add_set(parser)
    parser.add_argument("--agent", action="store_true", help="wandb.sweep + wandb.agent (a server)")


def _sweep(args: argparse.Namespace) -> None:
    from hmpc.eval.sweep import run_sweep

    run_sweep(args.sweep, parse_overrides(args.set), agent=args.agent)


COMMANDS: tuple[Command, ...] = (
    Command(
        "collect",
        "self-supervised trials (random, or driven by the MPC or the oracle), chunked, resumable",
        "hmpc collect recipes/collect.yaml --set trials=100",
        _recipe_arguments("recipes/collect.yaml"),
        _collect,
    ),
    Command(
        "train",
        "train F or G with early stopping and resume",
        "hmpc train recipes/train_estimator.yaml --set train.max_epochs=5",
        _recipe_arguments(None),
        _train,
    ),
    Command(
        "demo",
        "a short Table I: learned MPC (3 horizons) and straight line, 1 trial per cell",
        "hmpc demo recipes/demo.yaml",
        _recipe_arguments("recipes/demo.yaml"),
        _table1,
    ),
    Command(
        "select",
        "rank (F, G) pairs by closed-loop success on the validation participants",
        "hmpc select recipes/select.yaml",
        _recipe_arguments("recipes/select.yaml"),
        _select,
    ),
    Command(
        "table1",
        "Table I: controllers x participants x scenarios x trials, resumable",
        "hmpc table1 recipes/table1.yaml --set trials=2",
        _recipe_arguments("recipes/table1.yaml"),
        _table1,
    ),
    Command(
        "evaluate",
        "held-out metrics report for F, G or the pair",
        "hmpc evaluate --estimator E.pt --predictor P.pt --dataset data/dressing --split val",
        _evaluate_arguments,
        _evaluate,
    ),
    Command(
        "decisions",
        "regret of F o G pairs' choices against the oracle, same states",
        "hmpc decisions --model a=E.pt,P.pt --model b=E2.pt,P2.pt --driver a",
        _decisions_arguments,
        _decisions,
    ),
    Command(
        "check-scenarios",
        "straight +X pulls: are catch and full_arm caught as in the paper?",
        "hmpc check-scenarios recipes/participants.yaml --list validation --oracle",
        _check_scenarios_arguments,
        _check_scenarios,
    ),
    Command(
        "render",
        "one trial in 3D: PNG key frames and an animated GIF",
        "hmpc render --scenario full_arm --controller mpc --participant 3 --out outputs/render",
        _render_arguments,
        _render,
    ),
    Command(
        "horizon-spread",
        "each candidate's forecast and true force at H = 1, 5, 20 steps, in closed-loop states",
        "hmpc horizon-spread recipes/horizon_spread.yaml --set count=2",
        _recipe_arguments("recipes/horizon_spread.yaml"),
        _horizon_spread,
    ),
    Command(
        "sysid",
        "fit the simulated garment to recorded F/T with CMA-ES (docs/sysid.md)",
        "hmpc sysid recipes/sysid.yaml",
        _recipe_arguments("recipes/sysid.yaml"),
        _sysid,
    ),
    Command(
        "sysid-record",
        "simulated recorded trials from a hidden garment, to test a fit (docs/sysid.md)",
        "hmpc sysid-record recipes/sysid_record.yaml",
        _recipe_arguments(None),
        _sysid_record,
    ),
    Command(
        "sysid-transfer",
        "record a hidden garment, fit it, fine-tune on the fit, dress in the hidden garment",
        "hmpc sysid-transfer recipes/sysid_transfer.yaml",
        _recipe_arguments("recipes/sysid_transfer.yaml"),
        _sysid_transfer,
    ),
    Command(
        "sysid-convert",
        "a robot log (CSV/NPZ) to recorded trials",
        "hmpc sysid-convert robot_log.csv --out data/robot/fit",
        _sysid_convert_arguments,
        _sysid_convert,
    ),
    Command(
        "sweep",
        "Table I over a wandb sweep grid, one wandb run each",
        "hmpc sweep recipes/sweep_horizons.yaml --agent",
        _sweep_arguments,
        _sweep,
    ),
)


def build_parser() -> argparse.ArgumentParser:
    """The ``hmpc`` parser: one subcommand per row of :data:`COMMANDS`."""
    parser = argparse.ArgumentParser(prog="hmpc", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    for command in COMMANDS:
        p = sub.add_parser(
            command.name,
            help=command.help,
            description=command.help,
            epilog=f"example:\n  {command.example}",
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
        command.add_arguments(p)
        p.set_defaults(handler=command.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Runs one ``hmpc`` command; returns its exit status (2: a user mistake, explained)."""
    try:
        args = build_parser().parse_args(argv)
        args.handler(args)
    except UserError as err:
        print(f"hmpc: error: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
