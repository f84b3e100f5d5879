"""The fixed participants of a participants recipe (``recipes/participants.yaml``) as arms.

Table I, model selection, the scenario check and rendering run on them; collection and training
read them too, to refuse trials on held-out arms.
"""

from __future__ import annotations

from pathlib import Path

from hmpc.config import UserError, load_recipe
from hmpc.envs.dressing.anthropometry import Anthropometry


def load_participants(path: str | Path, which: str) -> list[Anthropometry]:
    """One list (``evaluation`` or ``validation``) of a participants recipe as arms."""
    recipe = load_recipe(path)
    if which not in recipe:
        raise UserError(f"{path}: no participant list {which!r}; it has {sorted(recipe)}")
    try:
        return [Anthropometry(**p) for p in recipe[which]]
    except (TypeError, ValueError) as err:
        raise UserError(f"{path}: {which}: {err}") from None


def tuning_participants(path: str | Path, which: str, command: str) -> list[Anthropometry]:
    """A list to choose or tune on (:func:`load_participants`): ``evaluation`` is refused with a
    :class:`UserError` naming ``command``, since it is read once, for Table I."""
    if which == "evaluation":
        raise UserError(
            f"{command}: the evaluation participants are held out for Table I; use the "
            "validation list"
        )
    return load_participants(path, which)
