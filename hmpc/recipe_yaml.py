"""YAML for recipes and ``--set`` values, with YAML 1.2 numbers.

PyYAML follows YAML 1.1, where a float needs a dot: ``1e-5`` is read as the *string*
``"1e-5"``, and a recipe's ``lr: 1e-4`` then fails type checks. :class:`RecipeLoader` also
reads exponent-only numbers as floats; everything else is ``yaml.SafeLoader``.

Example:
    >>> parse_yaml("lr: 1e-4\\nname: run1e5\\nn: 3")
    {'lr': 0.0001, 'name': 'run1e5', 'n': 3}
"""

from __future__ import annotations

import re
from typing import Any

import yaml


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
