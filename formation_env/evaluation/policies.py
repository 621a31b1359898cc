"""The ``--policy`` resolver: policy names, trained agents and ``module:attribute``.

The tools (the ``formation`` commands, the evaluation harness, the scripts)
turn a command-line spec into a policy object with ``resolve_policy``; the
env and the rest of the core take policy objects (``formation_env.policy``,
the interface) and resolve nothing. A spec is one of:

* a name of ``NAMED_POLICIES``: a baseline (``BUILTIN_POLICIES``: ``rhlf``,
  ``rhlf-rh``, ``kanayama``, ``nmpc``) or a shipped agent (``SHIPPED_AGENTS``:
  one per kind of ``agents.kinds.KINDS``, ``agents/models/NAME``);
* the path of a trained agent (``formation_env.agents.load_policy``, whatever its kind);
* ``module:attribute`` or ``path/to/file.py:attribute``: a policy object, a
  class or a factory; nothing that is not a policy is called.

The baselines are named by ``module:attribute`` strings, imported when that
policy is asked for (NMPC needs CasADi, the ``mpc`` extra).
"""

from __future__ import annotations

import ast
import importlib
import importlib.util
import inspect
import os
import sys
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..agents import load_policy as load_agent
from ..agents.kinds import KINDS
from ..policy import ArrayPolicy, as_policy
from ..storage.reading import read_text


@dataclass(frozen=True)
class NamedPolicy:
    """A policy known by name: a ``module:attribute`` factory and its arguments.

    The factory is imported on use (``importlib``).
    """

    factory: str
    description: str
    args: tuple[Any, ...] = ()
    kwargs: Mapping[str, Any] = field(default_factory=dict)


TRAINED_AGENT_LOADER = "formation_env.agents:load_policy"
"""The factory of a trained agent: called with its directory (or shipped name)."""

BASELINES: dict[str, NamedPolicy] = {
    "rhlf": NamedPolicy(
        "formation_env.baselines:RHLFPolicy",
        "the paper's RH-LF feedback law (14)/(23) (baselines.RHLFPolicy)",
    ),
    "rhlf-rh": NamedPolicy(
        "formation_env.baselines:RHLFPolicy",
        "RH-LF in receding-horizon mode, the paper's Fig. 4 procedure",
        kwargs={"mode": "receding-horizon"},
    ),
    "kanayama": NamedPolicy(
        "formation_env.baselines:KanayamaPolicy",
        "Kanayama et al. (1990) tracking law (baselines.KanayamaPolicy)",
    ),
    "nmpc": NamedPolicy(
        "formation_env.baselines:NMPCPolicy",
        "nonlinear MPC of (9), (12), (13) under (6) and (22), by IPOPT "
        "(baselines.NMPCPolicy; the mpc extra)",
    ),
}
"""The baselines by name."""

NAMED_POLICIES: dict[str, NamedPolicy] = {
    **BASELINES,
    **{
        kind.name: NamedPolicy(
            TRAINED_AGENT_LOADER,
            f"the shipped {kind.name} agent, {kind.summary} (agents/models/"
            f"{kind.name})",
            args=(kind.name,),
        )
        for kind in KINDS.values()
    },
}
"""Every policy ``resolve_policy`` knows by name: the baselines, then the
trained agents that ship with the package (one per kind)."""

BUILTIN_POLICIES: dict[str, str] = {
    name: entry.description for name, entry in BASELINES.items()
}
"""The baselines ``resolve_policy`` knows by name, with their descriptions."""

SHIPPED_AGENTS: dict[str, str] = {
    name: entry.description
    for name, entry in NAMED_POLICIES.items()
    if name not in BASELINES
}
"""Trained agents shipped with the package (``formation_env.agents.load_policy``)."""

POLICY_SPEC_HELP = (
    "a baseline: "
    + ", ".join(BUILTIN_POLICIES)
    + "; a shipped agent: "
    + ", ".join(SHIPPED_AGENTS)
    + "; the path of a trained agent (a directory, loaded by "
    "formation_env.agents.load_policy); "
    "or module:attribute (also path/to/file.py:attribute) naming a policy "
    "object with act/__call__, or a factory returning one"
)
"""What ``--policy`` accepts, for the commands' help texts."""


def _factory(target: str) -> Any:
    """The attribute named by ``module:attribute``, its module imported now."""
    module_name, _, attribute = target.partition(":")
    return getattr(importlib.import_module(module_name), attribute)


def builtin_policy(name: str) -> ArrayPolicy:
    """A fresh baseline policy by name (see ``BUILTIN_POLICIES``)."""
    if name not in BUILTIN_POLICIES:
        raise ValueError(f"unknown policy {name!r}; allowed: {POLICY_SPEC_HELP}")
    entry = NAMED_POLICIES[name]
    policy: ArrayPolicy = _factory(entry.factory)(*entry.args, **entry.kwargs)
    return policy


def load_trained_policy(path: str | Path, trust_pickles: bool = False) -> Any:
    """A trained agent from ``path`` or a shipped name (``agents.load_policy``).

    ``trust_pickles`` lets an RLlib agent (a pickled checkpoint, which runs
    code when loaded) load: only for an agent one made oneself.

    Raises:
        ValueError: it does not load, saying why.
    """
    try:
        loaded = load_agent(path, trust_pickles=trust_pickles)
    except (OSError, ValueError) as error:
        raise ValueError(
            f"cannot load the trained agent {str(path)!r}: {error}"
        ) from error
    return as_policy(loaded, name=Path(path).name)


def _import_target(module_part: str) -> Any:
    if module_part.endswith(".py"):
        file = Path(module_part)
        if not file.is_file():
            raise ValueError(f"policy file {module_part!r} does not exist")
        module_name = f"_formation_user_policy_{file.stem}"
        spec = importlib.util.spec_from_file_location(module_name, file)
        if spec is None or spec.loader is None:
            raise ValueError(f"cannot import {module_part!r} as a Python file")
        module = importlib.util.module_from_spec(spec)
        sys.modules[module_name] = module
        try:
            spec.loader.exec_module(module)
        except SyntaxError as error:
            del sys.modules[module_name]
            raise ValueError(
                f"policy file {module_part!r} has a syntax error at line "
                f"{error.lineno}: {error.msg}"
            ) from None
        except Exception as error:
            del sys.modules[module_name]
            raise ValueError(
                f"policy file {module_part!r} raised on import: "
                f"{type(error).__name__}: {error}"
            ) from error
        return module
    cwd = os.getcwd()
    if cwd not in sys.path:  # console scripts do not put the cwd on sys.path
        sys.path.insert(0, cwd)
    try:
        return importlib.import_module(module_part)
    except ImportError as error:
        raise ValueError(
            f"cannot import module {module_part!r} of the policy spec: {error}"
        ) from error


def _takes_no_arguments(obj: Callable[..., Any]) -> bool:
    try:
        signature = inspect.signature(obj)
    except (TypeError, ValueError):
        return False
    return all(
        p.default is not inspect.Parameter.empty
        or p.kind in (p.VAR_POSITIONAL, p.VAR_KEYWORD)
        for p in signature.parameters.values()
    )


def _home(obj: Any) -> str:
    """The module that defines ``obj`` (a function's or class's, else its type's)."""
    if inspect.ismethod(obj):
        obj = obj.__func__
    if inspect.isfunction(obj) or inspect.isclass(obj):
        return str(getattr(obj, "__module__", ""))
    return str(getattr(type(obj), "__module__", ""))


def _same_package(home: str, module_name: str) -> bool:
    """Whether module ``home`` is ``module_name`` or in the same top-level package."""
    return home.split(".")[0] == module_name.split(".")[0]


def _check_target(target: Any, module: Any, spec: str) -> None:
    """Refuse what is not a policy before anything of it is called.

    Allowed: a class with ``act`` or ``__call__`` (made with no arguments);
    an object with ``act``; a Python function, or another callable object,
    defined in the package of the module the spec names (a function of no
    arguments is a factory, one of one argument the dict form). A built-in
    function or one imported from elsewhere (``os:system``, a name
    re-exported from another package) is refused uncalled.

    Raises:
        ValueError: naming the spec and what is allowed.
    """
    allowed = (
        "--policy module:attribute takes a policy class (with act or __call__), "
        "an object with act, or a function defined in that module (a factory "
        "of no arguments, or the dict form {agent: obs} -> {agent: action})"
    )
    if inspect.isclass(target):
        if not (
            callable(getattr(target, "act", None))
            or any("__call__" in vars(k) for k in target.__mro__[:-1])
        ):
            raise ValueError(
                f"policy spec {spec!r}: the class {target.__name__} has neither act "
                f"nor __call__; {allowed}"
            )
        return
    if callable(getattr(target, "act", None)) and not inspect.isroutine(target):
        return
    if inspect.isroutine(target) and not inspect.isfunction(
        getattr(target, "__func__", target)
    ):
        raise ValueError(
            f"policy spec {spec!r} names a built-in function, never called as a "
            f"policy; {allowed}"
        )
    if callable(target) and not _same_package(_home(target), module.__name__):
        raise ValueError(
            f"policy spec {spec!r} names a callable of {_home(target) or 'unknown'}, "
            f"not one defined in {module.__name__}; it is not called. {allowed}"
        )


def _standard_library(module_part: str) -> bool:
    """Whether ``module_part`` (not a ``.py`` file) is in Python's standard library."""
    if module_part.endswith(".py"):
        return False
    return module_part.split(".")[0] in sys.stdlib_module_names


def load_attribute_policy(spec: str) -> Any:
    """The policy named by ``module:attribute`` (or ``file.py:attribute``).

    The attribute is a policy object (``act`` and/or ``__call__``); a class
    or a function that takes no arguments is a factory and is called first.
    A function of one argument is the dict form ``{agent: obs} -> {agent:
    action}``. Attributes may be dotted (``module:obj.attr``).

    Nothing that is not a policy is called (``_check_target``): a module of
    the standard library is not imported, and a built-in function, a
    function imported from elsewhere or a class without ``act`` or
    ``__call__`` is refused (``os:system``, ``shutil:rmtree``).
    """
    module_part, _, attribute = spec.rpartition(":")
    if not module_part or not attribute:
        raise ValueError(f"policy spec {spec!r} is not module:attribute")
    if _standard_library(module_part):
        raise ValueError(
            f"policy spec {spec!r}: {module_part} is part of Python's standard "
            "library, which holds no policy; name one in your own module or file "
            "(module:attribute, path/to/file.py:attribute)"
        )
    module = target = _import_target(module_part)
    for part in attribute.split("."):
        try:
            target = getattr(target, part)
        except AttributeError:
            raise ValueError(
                f"module {module_part!r} has no attribute {attribute!r} "
                f"(policy spec {spec!r})"
            ) from None
    _check_target(target, module, spec)
    if inspect.isclass(target) or (
        callable(target)
        and not callable(getattr(target, "act", None))
        and _takes_no_arguments(target)
    ):
        target = target()
    try:
        return as_policy(target, name=attribute)
    except TypeError as error:
        raise ValueError(f"policy spec {spec!r}: {error}") from None


def resolve_policy(spec: str, trust_pickles: bool = False) -> Any:
    """Turn a ``--policy`` value into a policy.

    Args:
        spec: A name of ``NAMED_POLICIES`` (the baselines ``rhlf``,
            ``rhlf-rh``, ``kanayama``, ``nmpc``; the shipped agents, one per
            kind), the path of a trained agent (loaded by
            ``formation_env.agents.load_policy``), or ``module:attribute``.
        trust_pickles: Let a path to an RLlib agent (pickles: code runs on
            load) load; only for agents one made (``--trust-pickles``).

    Raises:
        ValueError: for anything else, listing what is allowed.
    """
    if spec in BUILTIN_POLICIES:
        return builtin_policy(spec)
    if spec in SHIPPED_AGENTS:
        return load_trained_policy(spec)
    if spec.endswith(".py") and ":" not in spec:
        raise ValueError(_attribute_hint(spec))
    if os.path.exists(spec):
        return load_trained_policy(spec, trust_pickles)
    if ":" in spec:
        return load_attribute_policy(spec)
    raise ValueError(
        f"unknown policy {spec!r} (not a built-in name, an existing path or "
        f"module:attribute); --policy takes {POLICY_SPEC_HELP}"
    )


def policy_paths(spec: str) -> list[Path]:
    """The files and folders a ``--policy`` spec reads, as ``resolve_policy`` does.

    A trained agent's path, or the file of ``path/file.py:attribute``; none
    for a name (the shipped agents' folders are outputs of ``formation
    train``, marked so) or an importable module.
    """
    if spec in NAMED_POLICIES:
        return []
    if os.path.exists(spec):
        return [Path(spec)]
    module_part = spec.rpartition(":")[0]
    return [Path(module_part)] if module_part.endswith(".py") else []


def _attribute_hint(spec: str) -> str:
    """What to write for a ``file.py`` given without its ``:attribute``.

    The file's top-level names are read from its syntax tree; nothing in it
    runs.
    """
    base = f"policy {spec!r} is a Python file: name the policy in it, file.py:attribute"
    try:
        tree = ast.parse(read_text(spec, "policy file"), filename=spec)
    except (SyntaxError, ValueError, RecursionError, MemoryError) as error:
        return f"{base} ({spec} cannot be read: {error})"
    names = [
        node.name
        for node in tree.body
        if isinstance(node, (ast.FunctionDef, ast.ClassDef))
    ] + [
        target.id
        for node in tree.body
        if isinstance(node, ast.Assign)
        for target in node.targets
        if isinstance(target, ast.Name)
    ]
    public = [n for n in names if not n.startswith("_")]
    if not public:
        return f"{base}; {spec} defines no top-level name"
    return f"{base}, e.g. " + ", ".join(f"{spec}:{n}" for n in public[:5])
