"""The kinds of trained agent: one table that training, loading and export read.

A kind is what ``formation train --kind`` makes and what the agent's
``policy.json`` names in ``"kind"``. ``KINDS`` says, for each, how it is
trained, loaded and exported and what it needs; ``formation train``,
``formation export``, ``formation run`` and ``compare`` (their defaults),
the ``--policy`` names of the shipped agents and ``formation_env.agents.load_policy``
all
read it. The functions are named by ``module:attribute`` strings and imported
on use, so importing this module imports no trainer, no torch and no
stable-baselines3. A new kind is one module (its policy, loader and trainer)
and one entry here.

Two formats are not kinds: an exported ``.onnx`` file (``formation export``)
and an RLlib agent (``formation train --backend rllib``, a pickled
checkpoint: loaded only when trusted); ``load_agent`` recognizes both first.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from formation_env.extras import require

from .policy import head_kind, resolve_model_dir


@dataclass(frozen=True)
class AgentKind:
    """One kind of trained agent: how to train, load and export it, what it needs.

    Attributes:
        name: The ``--kind`` and the ``"kind"`` of ``policy.json``; the shipped
            agent of this kind is ``agents/models/NAME`` (``--policy NAME``).
        summary: What the agent is, for help texts.
        load: ``module:attribute`` of ``load(directory) -> policy``.
        train: ``module:attribute`` of the trainer, with
            ``formation_env.agents.training.train``'s arguments and result.
        export: ``module:attribute`` of ``export(policy, path) -> Path``
            (``formation export --onnx``), or None: the kind does not export.
        needs: The modules inference imports (the ``extra`` installs them).
        train_needs: The modules training imports.
        extra: The extra of ``pyproject.toml`` that installs them.
        recipe: The default recipe in ``agents/config/`` (None: the training
            scenario's ``SCENARIO.yaml``).
    """

    name: str
    summary: str
    load: str
    train: str
    export: str | None
    needs: tuple[str, ...]
    train_needs: tuple[str, ...]
    extra: str = "rl"
    recipe: str | None = None

    def loader(self) -> Callable[[Path], Any]:
        """The loader, its module imported now (after checking ``needs``)."""
        require(self.extra, *self.needs, what=f"a {self.name} agent")
        return _attribute(self.load)

    def trainer(self) -> Callable[..., Any]:
        """The trainer, its module imported now (after checking ``train_needs``)."""
        require(self.extra, *self.train_needs, what=f"training a {self.name} agent")
        return _attribute(self.train)

    def exporter(self) -> Callable[..., Path]:
        """The exporter, its module imported now.

        Raises:
            ValueError: the kind does not export, naming the kinds that do.
        """
        if self.export is None:
            exporting = [k.name for k in KINDS.values() if k.export is not None]
            raise ValueError(
                f"a {self.name} agent does not export to ONNX ({self.summary}); the "
                f"kinds that do: {', '.join(exporting)}"
            )
        return _attribute(self.export)


def _attribute(target: str) -> Any:
    """The attribute named by ``module:attribute``, its module imported now."""
    module_name, _, attribute = target.partition(":")
    return getattr(importlib.import_module(module_name), attribute)


PPO_NEEDS = ("torch", "safetensors")
"""What a PPO actor needs for inference (``formation_env.agents.network``)."""

PPO_TRAIN_NEEDS = ("torch", "stable_baselines3")
"""What PPO training needs (``formation_env.agents.training``)."""

KINDS: Mapping[str, AgentKind] = {
    kind.name: kind
    for kind in (
        AgentKind(
            "ppo",
            "a PPO network whose output, added to the reference's velocities, is "
            "the action (its feedback exactly 0 at zero error)",
            load="formation_env.agents.policy:load_ppo",
            train="formation_env.agents.training:train",
            export="formation_env.agents.onnx_policy:export_onnx",
            needs=PPO_NEEDS,
            train_needs=PPO_TRAIN_NEEDS,
        ),
        AgentKind(
            "ppo-residual",
            "a PPO network whose output is a correction to the RH-LF law's action",
            load="formation_env.agents.policy:load_ppo",
            train="formation_env.agents.training:train",
            export=None,
            needs=PPO_NEEDS,
            train_needs=PPO_TRAIN_NEEDS,
        ),
        AgentKind(
            "gain-schedule",
            "the RH-LF law (14) with margins from a network distilled from "
            "rhlf-rh and tuned on J by evolution strategies (no torch at inference)",
            load="formation_env.agents.gain_schedule:load_gain_schedule",
            train="formation_env.agents.gain_schedule_training:train",
            export=None,
            needs=("safetensors",),
            train_needs=("torch",),
            recipe="gain-schedule.yaml",
        ),
        AgentKind(
            "nmpc-distill",
            "a network on the observation, the measured twist and the last input, "
            "distilled from nmpc and tuned on J by evolution strategies (no torch "
            "at inference)",
            load="formation_env.agents.nmpc_distill:load_nmpc_distill",
            train="formation_env.agents.nmpc_distill_training:train",
            export=None,
            needs=("safetensors",),
            train_needs=("torch",),  # and casadi (the mpc extra): the trainer checks
            recipe="nmpc-distill.yaml",
        ),
    )
}
"""Every kind of trained agent, by name; each ships as ``agents/models/NAME``."""

DEFAULT_KIND = "ppo"
"""The kind of a ``policy.json`` that names none (agents of earlier versions)."""


def get_kind(name: str) -> AgentKind:
    """The kind called ``name``.

    Raises:
        ValueError: no such kind, listing the kinds.
    """
    try:
        return KINDS[name]
    except (KeyError, TypeError):
        raise ValueError(
            f"unknown agent kind {name!r}; the kinds are {', '.join(KINDS)}"
        ) from None


def kind_of(directory: str | Path) -> AgentKind:
    """The kind of the agent in ``directory`` (its ``policy.json``'s ``"kind"``).

    Raises:
        ValueError: ``policy.json`` names a kind this install does not know.
    """
    name = head_kind(directory) or DEFAULT_KIND
    try:
        return get_kind(name)
    except ValueError as error:
        raise ValueError(f"{directory}: its policy.json names {error}") from None


def load_agent(path: str | Path, *, trust_pickles: bool = False) -> Any:
    """Load a trained agent: a directory, a shipped name (``"ppo"``) or a ``.onnx``.

    A ``.onnx`` file (``formation export``) runs with onnxruntime, without
    torch. An RLlib agent (``rllib_policy.json``, or a bare RLlib checkpoint)
    holds pickles that run code when loaded: it loads only with
    ``trust_pickles``, for an agent one made oneself. Any other directory is
    loaded by its kind's loader, once what the kind needs is installed;
    nothing from its files is executed.

    Raises:
        FileNotFoundError: no such agent, or a file of it is missing.
        ValueError: its files are not a valid agent, its kind is unknown, an
            RLlib agent without ``trust_pickles``, or what it needs is not
            installed (naming the extra).
    """
    from .rllib.record import is_rllib_checkpoint

    if str(path).endswith(".onnx"):
        from .onnx_policy import load_onnx_policy

        try:
            return load_onnx_policy(path)
        except ImportError as error:
            raise ValueError(f"{path} is an ONNX policy: {error}") from error
    directory = resolve_model_dir(path)
    if is_rllib_checkpoint(directory):
        return _load_rllib(directory, trust_pickles)
    kind = kind_of(directory)
    try:
        load = kind.loader()
    except ImportError as error:
        raise ValueError(f"{directory} is a {kind.name} agent: {error}") from error
    return load(directory)


def _load_rllib(directory: Path, trust_pickles: bool) -> Any:
    """An RLlib agent, if trusted (its checkpoint is a pickle)."""
    if not trust_pickles:
        raise ValueError(
            f"{directory} is an RLlib agent: its checkpoint is a pickle, which "
            "runs code when loaded; load it only if you made it: add "
            "--trust-pickles to the command (in Python, "
            "formation_env.agents.load_policy(path, trust_pickles=True))"
        )
    from .rllib.loading import load_rllib_policy

    try:
        return load_rllib_policy(directory)
    except ImportError as error:
        raise ValueError(f"{directory} is an RLlib agent: {error}") from error


def export_agent(path: str | Path, onnx: str | Path) -> Path:
    """Write the agent at ``path`` (a directory or shipped name) as ONNX.

    Raises:
        FileNotFoundError: no such agent.
        ValueError: its kind does not export, or it is not a valid agent.
        ImportError: the onnx extra is missing.
    """
    directory = resolve_model_dir(path)
    kind = kind_of(directory)
    export = kind.exporter()
    return export(load_agent(directory), onnx)
