"""Every docstring example of the installed packages runs (hmpc, hmpc.envs, hmpc.modules)."""

from __future__ import annotations

import doctest
import importlib
import pkgutil
from pathlib import Path

import pytest

import hmpc
import hmpc.envs
import hmpc.modules

ROOT = Path(__file__).parents[1]
MODULES = sorted(
    info.name
    for package in (hmpc, hmpc.envs, hmpc.modules)
    for info in pkgutil.walk_packages(package.__path__, f"{package.__name__}.")
    if not info.ispkg
)


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples_run(name, monkeypatch):
    monkeypatch.chdir(ROOT)  # examples read recipes/*.yaml
    module = importlib.import_module(name)
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS, report=True, verbose=False)
    assert result.failed == 0, f"{result.failed} of {result.attempted} examples failed in {name}"
