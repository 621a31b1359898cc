"""The ``formation`` command: run a policy with its figures, or evaluate policies.

``formation run`` runs one episode of a policy on a scenario and writes its
log, metrics, the paper's Figs. 6-8 and an animation, and compares it with
the baselines; ``formation evaluate`` scores policies over scenarios and
seeds and prints a table; ``formation compare`` runs the baselines and the
shipped agents on ``paper`` and held-out seeds; ``formation train`` trains
PPO followers; ``formation dataset`` records a follower's episodes as a
Minari dataset. See ``formation --help``.

One module per command (``run``, ``evaluate``, ``compare``, ``train``), what
they share in ``common``, the parser and ``main`` in ``app``, and the
argument types in the leaf module ``arguments`` (which the agents' RLlib
backend imports too). Importing this package loads none of them: ``main``,
``build_parser`` and ``COMPARED`` are imported from their modules on first
use, so ``formation_env.cli.arguments`` stays cheap.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from .app import build_parser, main
    from .run import COMPARED

__all__ = ["COMPARED", "build_parser", "main"]

_HOMES = {"main": "app", "build_parser": "app", "COMPARED": "run"}


def __getattr__(name: str) -> Any:
    """``main``, ``build_parser`` and ``COMPARED``, imported on first use."""
    home = _HOMES.get(name)
    if home is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{home}"), name)
    globals()[name] = value
    return value
