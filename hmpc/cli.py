"""The ``hmpc`` command line: collect data, train F and G, evaluate them, run the demo.

Every command reads a YAML recipe; ``--set a.b=value`` overrides one entry (YAML syntax for the
value) and an unknown key is an error.

    hmpc collect [recipes/collect.yaml] [--set trials=100]
    hmpc train recipes/train_estimator.yaml [--set train.max_epochs=5]
    hmpc evaluate --estimator E.pt --predictor P.pt --dataset data/dressing --out outputs/metrics
    hmpc evaluate --predictor P.pt --dataset data/dressing --split val   # model selection
    hmpc demo [recipes/demo.yaml]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from hmpc.recipe_yaml import parse_yaml


def parse_overrides(items: list[str]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise SystemExit(f"--set expects key=value, got {item!r}")
        out[key] = parse_yaml(value)
    return out


def apply_overrides(
    recipe: dict[str, Any], overrides: dict[str, Any], where: str
) -> dict[str, Any]:
    """Sets dotted keys in a nested recipe; every path must already exist in the recipe."""
    for dotted, value in overrides.items():
        node = recipe
        parts = dotted.split(".")
        for p in parts[:-1]:
            if not isinstance(node.get(p), dict):
                raise SystemExit(f"unknown {where} key {dotted!r}")
            node = node[p]
        if parts[-1] not in node:
            raise SystemExit(f"unknown {where} key {dotted!r}")
        node[parts[-1]] = value
    return recipe


def load_yaml(path: str | Path) -> dict[str, Any]:
    p = Path(path)
    if not p.is_file():
        raise SystemExit(f"recipe not found: {p}")
    return parse_yaml(p.read_text()) or {}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="hmpc", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    for name, default in (
        ("collect", "recipes/collect.yaml"),
        ("train", None),
        ("demo", "recipes/demo.yaml"),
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
        choices=("test", "val"),  # hmpc.metrics.EVAL_SPLITS, without importing torch here
        help="test: the held-out report; val: compare candidate models without reading test",
    )
    args = parser.parse_args(argv)

    if args.command == "collect":
        from hmpc.collect import collect

        recipe = apply_overrides(load_yaml(args.recipe), parse_overrides(args.set), "collect")
        print(json.dumps(collect(recipe), indent=1))
    elif args.command == "train":
        from hmpc.training import train_from_recipe

        print(train_from_recipe(args.recipe, parse_overrides(args.set)))
    elif args.command == "evaluate":
        from hmpc.metrics import evaluate
        from hmpc.training import load_dataset

        results = evaluate(
            args.estimator, args.predictor, load_dataset(args.dataset), args.out, split=args.split
        )
        print(json.dumps(results.get("targets", results), indent=1))
    elif args.command == "demo":
        from hmpc.demo import run_demo

        recipe = apply_overrides(load_yaml(args.recipe), parse_overrides(args.set), "demo")
        run_demo(recipe)
    return 0


if __name__ == "__main__":
    sys.exit(main())
