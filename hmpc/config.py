"""The one recipe loader: YAML files that compose by reference, and one override rule.

Every ``hmpc`` command reads its recipe with :func:`load_recipe` (``hmpc/cli.py``).

- **YAML 1.2 numbers.** PyYAML follows YAML 1.1, where a float needs a dot: ``1e-5`` is read as
  the *string* ``"1e-5"``. :class:`RecipeLoader` also reads exponent-only numbers as floats.
- **References.** A section written ``{from: recipes/mpc.yaml}`` is the section of the same name
  in that file (paths relative to the working directory), so a number lives in one recipe.
- **Defaults.** A command whose recipes may leave keys out (``train``) gives its complete
  recipe as ``defaults``: the file's keys update it (an unknown one is an error that names it)
  and the keys it leaves out keep their defaults.
- **Overrides.** ``--set a.b=value`` (:func:`parse_overrides`) sets an existing key; a key the
  recipe does not have is an error that names it (:func:`apply_overrides`). The exception is
  an ``env`` section (:data:`OPEN_SECTIONS`): it holds ``DressingConfig`` overrides, which
  ``DressingConfig.from_dict`` checks by name, so ``--set env.garment.friction=0.5`` may add
  keys there.

Mistakes in what a user gives (a file, a key, a value) raise :class:`UserError`; the ``hmpc``
command prints its one-line message and exits with status 2.

Example:
    >>> parse_yaml("lr: 1e-4\\nname: run1e5\\nn: 3")
    {'lr': 0.0001, 'name': 'run1e5', 'n': 3}
    >>> recipe = {"optim": {"lr": 0.001}, "candidates": {"from": "recipes/mpc.yaml"}}
    >>> recipe = load_recipe(recipe, parse_overrides(["optim.lr=1e-4"]))
    >>> recipe["optim"], len(recipe["candidates"]["directions"])
    ({'lr': 0.0001}, 7)
    >>> load_recipe(recipe, {"optim.lr_typo": 1.0})
    Traceback (most recent call last):
    ...
    hmpc.config.UserError: recipe: unknown key 'optim.lr_typo'
"""

from __future__ import annotations

import copy
import json
import re
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import yaml


class UserError(ValueError):
    """A mistake in what the user gave (a file, a recipe key or value): a one-line message."""


class RecipeLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` that also reads ``1e-5`` / ``-2E+3`` as floats."""


RecipeLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?[0-9]+[eE][-+]?[0-9]+$"),
    list("-+0123456789"),
)


def parse_yaml(text: str) -> Any:
    """``yaml.safe_load`` with :class:`RecipeLoader`."""
    return yaml.load(text, Loader=RecipeLoader)  # noqa: S506 - a SafeLoader subclass


def read_yaml(path: str | Path) -> dict[str, Any]:
    """A YAML mapping from a file; :class:`UserError` if it is missing, invalid or not a mapping."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"recipe not found: {path}")
    try:
        data = parse_yaml(path.read_text())
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        raise UserError(f"{path}: not valid YAML{where}") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise UserError(f"{path}: a recipe must be a mapping, got {type(data).__name__}")
    return data


def write_json(path: str | Path, report: Mapping[str, Any]) -> Path:
    """Writes a command's report as indented JSON, creating its folder; returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(report, indent=1))
    return path


def resolve_references(recipe: dict[str, Any], where: str = "recipe") -> dict[str, Any]:
    """Replaces every ``{from: FILE}`` section by the section of the same name in ``FILE``."""
    out = {}
    for key, value in recipe.items():
        if isinstance(value, Mapping) and set(value) == {"from"}:
            source = resolve_references(read_yaml(value["from"]), str(value["from"]))
            if key not in source:
                raise UserError(f"{where}: {key}.from: {value['from']} has no {key!r} section")
            value = source[key]
        elif isinstance(value, Mapping):
            value = resolve_references(dict(value), where)
        out[key] = value
    return out


def parse_overrides(items: list[str]) -> dict[str, Any]:
    """``["a.b=1e-4", ...]`` -> ``{"a.b": 0.0001, ...}`` (values read as YAML)."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise UserError(f"--set expects KEY=VALUE, got {item!r}")
        try:
            out[key] = parse_yaml(value)
        except yaml.YAMLError:
            raise UserError(f"--set {key}: {value!r} is not a valid YAML value") from None
    return out


def nest_overrides(overrides: Mapping[str, Any]) -> dict[str, Any]:
    """Dotted overrides as nested sections, for a config built from them (not a recipe).

    Example:
        >>> nest_overrides({"garment.friction": 0.5, "solver.substeps": 40})
        {'garment': {'friction': 0.5}, 'solver': {'substeps': 40}}
    """
    out: dict[str, Any] = {}
    for dotted, value in overrides.items():
        *parents, leaf = dotted.split(".")
        node = out
        for part in parents:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise UserError(f"--set {dotted}: {part!r} is both a value and a section")
        node[leaf] = value
    return out


# Top-level sections whose keys the object they configure checks (DressingConfig.from_dict):
# an override may add keys inside them.
OPEN_SECTIONS = ("env",)


def apply_overrides(
    recipe: dict[str, Any], overrides: Mapping[str, Any], where: str = "recipe"
) -> dict[str, Any]:
    """Sets dotted keys in a nested recipe (a mapping value updates a section); every key must
    already exist in the recipe, except inside an :data:`OPEN_SECTIONS` section."""
    for dotted, value in overrides.items():
        node = recipe
        *parents, leaf = dotted.split(".")
        open_section = bool(parents) and parents[0] in OPEN_SECTIONS
        for i, part in enumerate(parents):
            if open_section and i > 0 and part not in node:
                node[part] = {}
            if not isinstance(node.get(part), dict):
                raise UserError(f"{where}: unknown key {dotted!r}")
            node = node[part]
        if open_section and leaf not in node:
            node[leaf] = {} if isinstance(value, Mapping) else value
        if leaf not in node:
            raise UserError(f"{where}: unknown key {dotted!r}")
        if isinstance(value, Mapping) and isinstance(node[leaf], dict):
            apply_overrides(recipe, {f"{dotted}.{k}": v for k, v in value.items()}, where)
            continue
        node[leaf] = value
    return recipe


def check_keys(recipe: Mapping[str, Any], allowed: set[str], where: str) -> None:
    """:class:`UserError` naming the keys of ``recipe`` that are not in ``allowed``."""
    unknown = set(recipe) - allowed
    if unknown:
        raise UserError(
            f"unknown {where} key(s) {sorted(unknown)}; expected some of {sorted(allowed)}"
        )


def load_recipe(
    recipe: Mapping | str | Path,
    overrides: Mapping[str, Any] | None = None,
    defaults: Callable[[dict[str, Any]], Mapping[str, Any]] | None = None,
) -> dict[str, Any]:
    """A recipe (a YAML file or a mapping) with its references resolved, over ``defaults`` (a
    function of the recipe that returns the command's complete recipe for it, e.g. by its
    ``kind``), and ``overrides`` set.

    Example:
        >>> complete = lambda recipe: {"kind": None, "optim": {"lr": 0.001, "batch_size": 32}}
        >>> load_recipe({"optim": {"lr": 0.01}}, {"optim.batch_size": 8}, complete)
        {'kind': None, 'optim': {'lr': 0.01, 'batch_size': 8}}
    """
    if isinstance(recipe, (str, Path)):
        where, data = str(recipe), read_yaml(recipe)
    elif isinstance(recipe, Mapping):
        where, data = "recipe", copy.deepcopy(dict(recipe))
    else:
        raise UserError(f"a recipe must be a mapping or a file, got {type(recipe).__name__}")
    data = resolve_references(data, where)
    if defaults is not None:
        data = apply_overrides(copy.deepcopy(dict(defaults(data))), data, where)
    return apply_overrides(data, overrides or {}, where)
