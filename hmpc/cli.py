"""The ``hmpc`` command line: collect data, train F and G, evaluate them, run the demo.

Every command reads a YAML recipe; ``--set a.b=value`` overrides one entry (YAML syntax for the
value) and an unknown key is an error.

    hmpc collect [recipes/collect.yaml] [--set trials=100]
    hmpc train recipes/train_estimator.yaml [--set train.max_epochs=5]
    hmpc evaluate --estimator E.pt --predictor P.pt --dataset data/dressing --out outputs/metrics
    hmpc evaluate --predictor P.pt --dataset data/dressing --split val   # model selection
    hmpc decisions --model a=E.pt,P.pt --model b=E2.pt,P2.pt --driver a   # regret vs oracle
    hmpc demo [recipes/demo.yaml]   # a short table1
    hmpc table1 [recipes/table1.yaml] [--set trials=2]   # Table I: participants x horizons
    hmpc sweep [recipes/sweep_horizons.yaml] [--agent]   # one wandb run per grid point
    hmpc check-scenarios [recipes/participants.yaml] [--list evaluation]   # straight pulls

A mistake in what the user gives (a missing or corrupt file, an unknown key, a bad value) is
answered with one line on stderr naming the file or key, and exit status 2.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from hmpc.config import UserError, load_recipe, parse_overrides


def main(argv: list[str] | None = None) -> int:
    """Runs one ``hmpc`` command; returns its exit status (2: a user mistake, explained)."""
    try:
        return _run(argv)
    except UserError as err:
        print(f"hmpc: error: {err}", file=sys.stderr)
        return 2


def _run(argv: list[str] | None) -> int:
    parser = argparse.ArgumentParser(prog="hmpc", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    for name, default in (
        ("collect", "recipes/collect.yaml"),
        ("train", None),
        ("demo", "recipes/demo.yaml"),
        ("table1", "recipes/table1.yaml"),
    ):
        p = sub.add_parser(name)
        p.add_argument("recipe", nargs="?" if default else None, default=default)
        p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ev = sub.add_parser("evaluate", help="held-out metrics report for F, G or the pair")
    ev.add_argument("--estimator")
    ev.add_argument("--predictor")
    ev.add_argument("--dataset", required=True)
    ev.add_argument("--out", default="outputs/metrics")
    ev.add_argument(
        "--split",
        default="test",
        choices=("test", "val"),  # hmpc.eval.metrics.EVAL_SPLITS, without importing torch here
        help="test: the held-out report; val: compare candidate models without reading test",
    )
    dq = sub.add_parser(
        "decisions", help="regret of F o G pairs' choices against the oracle, same states"
    )
    dq.add_argument(
        "--model",
        action="append",
        required=True,
        metavar="NAME=ESTIMATOR.pt,PREDICTOR.pt",
        help="a pair to score (repeat for several)",
    )
    dq.add_argument("--driver", required=True, help="the NAME whose controller moves the envs")
    dq.add_argument("--recipe", default="recipes/mpc.yaml")
    dq.add_argument("--scenario", default="full_arm")
    dq.add_argument("--trials", type=int, default=8)
    dq.add_argument("--max-steps", type=int, default=1500)
    dq.add_argument("--seed", type=int, default=0)
    dq.add_argument("--out", default="outputs/decisions.json")
    cs = sub.add_parser(
        "check-scenarios", help="straight +X pulls: are catch and full_arm caught as in the paper?"
    )
    cs.add_argument("participants", nargs="?", default="recipes/participants.yaml")
    cs.add_argument("--list", default="evaluation", help="which participant list of the file")
    cs.add_argument("--out", default="outputs/scenario_check.json")
    sw = sub.add_parser("sweep", help="Table I over a wandb sweep grid, one wandb run each")
    sw.add_argument("sweep", nargs="?", default="recipes/sweep_horizons.yaml")
    sw.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    sw.add_argument("--agent", action="store_true", help="wandb.sweep + wandb.agent (a server)")
    args = parser.parse_args(argv)

    if args.command == "collect":
        from hmpc.data.collect import collect

        recipe = load_recipe(args.recipe, parse_overrides(args.set))
        print(json.dumps(collect(recipe), indent=1))
    elif args.command == "train":
        from hmpc.train import train_from_recipe

        print(train_from_recipe(args.recipe, parse_overrides(args.set)))
    elif args.command == "evaluate":
        from hmpc.data.dataset import load_dataset
        from hmpc.eval.metrics import evaluate

        results = evaluate(
            args.estimator, args.predictor, load_dataset(args.dataset), args.out, split=args.split
        )
        print(json.dumps(results.get("targets", results), indent=1))
    elif args.command == "decisions":
        from hmpc.eval.decisions import score_decisions
        from hmpc.mpc.policy import load_model

        models = {}
        for item in args.model:
            name, sep, paths = item.partition("=")
            estimator, comma, predictor = paths.partition(",")
            if not (sep and comma and name):
                raise UserError(f"--model expects NAME=ESTIMATOR.pt,PREDICTOR.pt, got {item!r}")
            if name in models:
                raise UserError(f"--model {name!r} is given twice")
            models[name] = load_model({"estimator": estimator, "predictor": predictor})
        report = score_decisions(
            args.recipe, models, args.driver, args.scenario, args.trials, args.max_steps, args.seed
        )
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(report, indent=1))
        print(json.dumps(report, indent=1))
    elif args.command == "check-scenarios":
        from hmpc.eval.scenario_check import check_scenarios

        report = check_scenarios(args.participants, args.list)
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(report, indent=1))
        for scenario in ("catch", "full_arm"):
            print(f"{scenario}: {report[scenario]['as_in_the_paper']:.0%} of {args.list}")
        print(f"rows: {args.out}")
    elif args.command in ("demo", "table1"):  # the demo is a short Table I
        from hmpc.eval.table1 import run_table1

        run_table1(load_recipe(args.recipe, parse_overrides(args.set)))
    elif args.command == "sweep":
        from hmpc.eval.sweep import run_sweep

        run_sweep(args.sweep, parse_overrides(args.set), agent=args.agent)
    return 0


if __name__ == "__main__":
    sys.exit(main())
