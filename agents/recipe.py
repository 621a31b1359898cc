"""Recipes: the hyperparameter files of the trainers, read by one loader.

A recipe is a YAML file (``agents/config/*.yaml``, ``--config``) read into a
frozen dataclass of its trainer (``agents.training.TrainConfig``,
``agents.gain_schedule_training.GainScheduleConfig``), each a ``Recipe``:
``from_yaml`` reads the file by ``formation_env.storage.reading``'s rules
(``read_recipe``), refuses a key the dataclass does not have, turns the
lists of its tuple fields into tuples, and lets the dataclass check the
values, every error one line naming the file.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, TypeVar

from formation_env.storage.reading import InputFileError, parse_yaml, read_text, shorten

CONFIG_DIR = Path(__file__).resolve().parent / "config"
"""The recipes: one per scenario family (``SCENARIO.yaml``) and per kind."""

MAX_FORMATIONS = 1 << 16
"""The most formations a recipe steps at once (``num_formations``, a batch of
validation or evolution-strategies episodes)."""

MAX_LAYERS, MAX_WIDTH = 8, 1024
"""The most hidden layers of a network, and the widest one."""

R = TypeVar("R", bound="Recipe")
"""A recipe dataclass."""


class Recipe:
    """The base of the recipe dataclasses: ``from_yaml`` reads one."""

    @classmethod
    def from_yaml(cls: type[R], path: str | Path, **overrides: Any) -> R:
        """Read a recipe file; ``overrides`` that are not None replace its keys.

        Raises:
            ValueError: ``"{path}: ..."``: the file cannot be read, holds an
                unknown key, or a value the recipe refuses.
        """
        return load_recipe(cls, path, **overrides)


def load_recipe(cls: type[R], path: str | Path, **overrides: Any) -> R:
    """The recipe ``cls`` (a dataclass) from the YAML file ``path``.

    Raises:
        ValueError: ``"{path}: ..."``: the file cannot be read, holds an
            unknown key, a non-list for a list field, or a value ``cls``
            refuses.
    """
    path = Path(path)
    raw = read_recipe(path)
    raw.update({k: v for k, v in overrides.items() if v is not None})
    known = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(raw) - set(known))
    if unknown:
        raise ValueError(
            f"{path}: unknown key(s) {unknown}; the keys are {sorted(known)}"
        )
    for name, value in raw.items():
        default = known[name].default
        if isinstance(default, tuple):
            if not isinstance(value, list):
                raise ValueError(
                    f"{path}: config {name} must be a list, e.g. "
                    f"{_as_lists(default)}, got {shorten(value)}"
                )
            raw[name] = tuple(value)
    try:
        return cls(**raw)
    except (TypeError, ValueError) as error:
        raise ValueError(f"{path}: {error}") from None


def _as_lists(value: Any) -> Any:
    """A default as YAML writes it: tuples as lists."""
    if isinstance(value, tuple):
        return [_as_lists(v) for v in value]
    return value


def read_recipe(path: Path) -> dict[str, Any]:
    """The mapping of a hyperparameter file (an empty file: no keys).

    Read by ``formation_env.storage.reading``'s rules: a regular file of at most
    1 MiB, ``yaml.safe_load``'s rules, no aliases or anchors, no key twice,
    bounded nesting and integers.

    Raises:
        ValueError: the file cannot be read or does not hold a mapping.
    """
    try:
        raw = parse_yaml(read_text(path, "config"), f"cannot read the config {path}")
    except InputFileError as error:
        raise ValueError(str(error)) from None
    if raw is None:
        return {}
    if not isinstance(raw, dict):
        raise ValueError(f"{path} must hold a mapping of hyperparameters")
    return raw


def check_layer_widths(name: str, widths: Any) -> None:
    """Refuse widths other than 1 to ``MAX_LAYERS`` integers in 1..``MAX_WIDTH``.

    Raises:
        ValueError: ``"config {name} must be ..."``.
    """
    if not (
        isinstance(widths, (list, tuple))
        and 1 <= len(widths) <= MAX_LAYERS
        and all(
            isinstance(w, int) and not isinstance(w, bool) and 0 < w <= MAX_WIDTH
            for w in widths
        )
    ):
        raise ValueError(
            f"config {name} must be a list of positive layer widths (1 to "
            f"{MAX_LAYERS} layers of at most {MAX_WIDTH}), e.g. [64, 64], got "
            f"{shorten(widths)}"
        )
