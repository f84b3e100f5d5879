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
    hmpc render --scenario full_arm --controller mpc [--participant 3] --out outputs/render
    hmpc select [recipes/select.yaml]   # rank (F, G) pairs by closed loop on validation arms
    hmpc sysid recipes/sysid.yaml | sysid-record recipes/sysid_record.yaml | sysid-convert LOG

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
        ("select", "recipes/select.yaml"),
        ("table1", "recipes/table1.yaml"),
    ):
        p = sub.add_parser(name)
        p.add_argument("recipe", nargs="?" if default else None, default=default)
        p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ev = sub.add_parser("evaluate", help="held-out metrics report for F, G or the pair")
    ev.add_argument("--estimator")
    ev.add_argument("--predictor")
    ev.add_argument(
        "--dataset", required=True, nargs="+", help="one or more collection dirs (as trained)"
    )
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
    cs.add_argument("--scenarios", nargs="+", default=["catch", "full_arm"])
    cs.add_argument("--count", type=int, help="only the first N participants of the list")
    cs.add_argument("--oracle", action="store_true", help="also run the oracle at --horizons")
    cs.add_argument("--horizons", type=int, nargs="+", default=[1, 20], help="env steps")
    cs.add_argument("--oracle-steps", type=int, default=1500, help="oracle trial length")
    rd = sub.add_parser("render", help="one trial in 3D: PNG key frames and an animated GIF")
    rd.add_argument("recipe", nargs="?", default="recipes/render.yaml")
    rd.add_argument("--scenario", help="full_arm | catch")
    rd.add_argument("--controller", choices=("straight", "mpc", "oracle"))
    rd.add_argument("--horizon", type=int, help="env steps (20: 0.2 s) for mpc and oracle")
    rd.add_argument("--participant", type=int, help="index into the evaluation participants")
    rd.add_argument("--out", help="output folder")
    rd.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    for name, default in (("sysid", "recipes/sysid.yaml"), ("sysid-record", None)):
        p = sub.add_parser(name, help="system identification (docs/sysid.md)")
        p.add_argument("recipe", nargs="?" if default else None, default=default)
        p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    sc = sub.add_parser("sysid-convert", help="a robot log (CSV/NPZ) to recorded trials")
    sc.add_argument("log", help="CSV or NPZ with the columns of docs/sysid.md")
    sc.add_argument("--out", required=True, help="recorded-trials directory to write")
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
            args.estimator,
            args.predictor,
            load_dataset(args.dataset),
            args.out,
            split=args.split,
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

        bad_count = args.count is not None and args.count < 1
        if not set(args.scenarios) <= {"catch", "full_arm"} or bad_count:
            raise UserError("check-scenarios: --scenarios of catch, full_arm; --count >= 1")
        report = check_scenarios(
            args.participants,
            args.list,
            args.horizons if args.oracle else None,
            tuple(args.scenarios),
            args.count,
            args.oracle_steps,
        )
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(report, indent=1))
        for scenario in args.scenarios:
            print(f"{scenario}: {report[scenario]['as_in_the_paper']:.0%} of {args.list}")
            for horizon, row in report[scenario].get("oracle", {}).items():
                print(f"  oracle {horizon}: {row['success']:.0%} success")
        print(f"rows: {args.out}")
    elif args.command == "render":
        from hmpc.eval.render import render_from_recipe

        flags = {
            "scenario": args.scenario,
            "controller": args.controller,
            "horizon_steps": args.horizon,
            "participant": args.participant,
            "out_dir": args.out,
        }
        overrides = {k: v for k, v in flags.items() if v is not None}
        for path in render_from_recipe(
            load_recipe(args.recipe, {**overrides, **parse_overrides(args.set)})
        ):
            print(path)
    elif args.command == "select":
        from hmpc.eval.select import select_models

        report = select_models(load_recipe(args.recipe, parse_overrides(args.set)))
        print(report["markdown"])
    elif args.command.startswith("sysid"):
        from hmpc.sysid import convert, fit, record

        if args.command == "sysid-convert":
            print(json.dumps(convert.convert_log(args.log, args.out), indent=1))
        else:
            run = fit.run_sysid if args.command == "sysid" else record.record
            report = run(load_recipe(args.recipe, parse_overrides(args.set)))
            print(json.dumps(report.get("recovery", report), indent=1))
    elif args.command in ("demo", "table1"):  # the demo is a short Table I
        from hmpc.eval.table1 import run_table1

        run_table1(load_recipe(args.recipe, parse_overrides(args.set)))
    elif args.command == "sweep":
        from hmpc.eval.sweep import run_sweep

        run_sweep(args.sweep, parse_overrides(args.set), agent=args.agent)
    return 0


if __name__ == "__main__":
    sys.exit(main())
