"""The policy interface shared by the baselines, trained agents and user policies.

Every policy maps observations to actions in physical units (``docs/env.md``,
"Observation, action, reward", and ``docs/policies.md``), two
ways:

* ``policy.act(obs)``: an array ``(..., 5)`` of observations ``(x_e, y_e,
  theta_e, v_r, omega_r)``, the Kanayama error (5) and the reference
  velocities, to an array ``(..., 2)`` of actions ``(v, omega)``;
* ``policy(observations)``: a PettingZoo dict ``{agent: obs}`` to
  ``{agent: action}``.

A policy may have a ``reset()`` hook, called at the start of every episode;
it must still act on the observation alone. ``ArrayPolicy`` derives the dict
form from ``act``; ``as_policy`` wraps any object or function that has one of
the two forms; ``resolve_policy`` turns a command-line spec (a name of
``NAMED_POLICIES``, the path of a trained agent, or ``module:attribute``)
into a policy.

The resolver stays here, in the core, because it imports no policy package:
``NAMED_POLICIES`` names each policy by a ``module:attribute`` string
(``baselines:RHLFPolicy``, ``agents:load_policy``, ...) that is imported
only when that policy is asked for. ``baselines`` and ``agents`` import this
module; it never imports them.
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
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike

from .actions import agent_name
from .extras import install_hint
from .reading import read_text
from .unicycle import FloatArray, wrap_angle

Observations = Mapping[str, Any]
"""A PettingZoo observation dict ``{agent: obs (5,)}``."""


@runtime_checkable
class Policy(Protocol):
    """Observations to actions, as arrays and as PettingZoo dicts."""

    def act(self, obs: ArrayLike) -> FloatArray:
        """Actions ``(..., 2)`` for observations ``(..., 5)``, physical units."""
        ...

    def __call__(self, observations: Observations) -> dict[str, np.ndarray]:
        """``{agent: action}`` for ``{agent: obs}``."""
        ...


OBSERVATION_BOUND = 1e6
"""``check_observation`` clips the entries to ``+-OBSERVATION_BOUND``."""


def check_observation(obs: ArrayLike) -> FloatArray:
    """Observations ``(..., 5)`` as float64, ready for a control law.

    ``theta_e`` is wrapped to ``[-pi, pi)`` as in (5) (the env already does
    this), and the other entries are clipped to ``+-OBSERVATION_BOUND``
    (1000 km, 1000 km/s): far outside any scenario, it keeps the laws'
    products finite for every finite input.

    Raises:
        ValueError: for a wrong shape or a NaN or infinite entry.
    """
    array = np.array(obs, dtype=np.float64)
    if array.shape[-1:] != (5,):
        raise ValueError(
            "observations must have shape (..., 5) = (x_e, y_e, theta_e, v_r, "
            f"omega_r), got shape {array.shape}"
        )
    if not np.all(np.isfinite(array)):
        raise ValueError(f"observations must be finite, got {array}")
    np.clip(array, -OBSERVATION_BOUND, OBSERVATION_BOUND, out=array)
    array[..., 2] = wrap_angle(array[..., 2])
    return array


def numeric_actions(actions: Any, policy: str = "the policy") -> np.ndarray:
    """``actions`` as an array if it is numbers (integers or floats), else an error.

    Raises:
        ValueError: for None, strings, booleans, objects or a masked array,
            naming ``policy``.
    """
    allowed = "act must return a float array of actions (..., 2)"
    if isinstance(actions, np.ma.MaskedArray):
        raise ValueError(f"{policy}: {allowed}, got a masked array")
    array = None if actions is None else np.asarray(actions)
    if array is None or not (
        np.issubdtype(array.dtype, np.floating)
        or np.issubdtype(array.dtype, np.integer)
    ):
        kind = "None" if array is None else f"dtype {array.dtype}"
        raise ValueError(f"{policy}: {allowed}, got {kind}: {actions!r}")
    return array


def check_actions(
    actions: Any, n_agents: int, policy: str = "the policy"
) -> FloatArray:
    """A policy's actions as ``(n_agents, 2)`` float64, exactly as the interface states.

    Nothing is reshaped: ``(2, m)`` for ``(m, 2)`` is refused (the axes of a
    stacked result swapped), as are strings, booleans, masked arrays, None
    (``numeric_actions``) and NaN or infinite entries.

    Raises:
        ValueError: naming ``policy``, what it returned and what is allowed.
    """
    array = numeric_actions(actions, policy)
    allowed = f"act must return a float array of shape ({n_agents}, 2) (m, 2)"
    if array.shape != (n_agents, 2):
        raise ValueError(f"{policy}: {allowed}, got shape {array.shape}")
    array = array.astype(np.float64)
    if not np.all(np.isfinite(array)):
        raise ValueError(
            f"{policy}: {allowed} with finite entries, got {array.tolist()}"
        )
    return array


class ArrayPolicy:
    """Base class: implement ``act`` and get the dict form and ``reset``.

    The dict form stacks the observations in the dict's order, calls ``act``
    once for all agents, and returns ``float32`` actions (the env's action
    dtype).
    """

    name: str = "policy"

    def act(self, obs: ArrayLike) -> FloatArray:
        """Actions ``(..., 2)`` for observations ``(..., 5)``."""
        raise NotImplementedError

    def reset(self) -> None:
        """Start of an episode (no state to clear here)."""

    def __call__(self, observations: Observations) -> dict[str, np.ndarray]:
        """``{agent: action}`` for ``{agent: obs}``: one ``act`` over all agents."""
        agents = list(observations)
        if not agents:
            return {}
        actions = np.asarray(
            self.act(np.stack([np.asarray(observations[a]) for a in agents])),
            dtype=np.float32,
        )
        return {a: actions[i] for i, a in enumerate(agents)}


class ActPolicy(ArrayPolicy):
    """A policy from an object (or function) with the array form ``act`` only."""

    def __init__(self, act: Callable[[Any], Any], name: str = "policy") -> None:
        self._act = act
        self.name = name

    def act(self, obs: ArrayLike) -> FloatArray:
        """Actions of the wrapped ``act``."""
        result = self._act(np.asarray(obs, dtype=np.float64))
        return numeric_actions(result, self.name).astype(np.float64)


class DictPolicy(ArrayPolicy):
    """A policy from a function of PettingZoo dicts only (``{agent: obs}``).

    ``act`` feeds the rows of ``(..., 5)`` to it as agents ``robot_1, ...``.
    """

    def __init__(
        self, function: Callable[[Observations], Mapping[str, Any]], name: str
    ) -> None:
        self._function = function
        self.name = name

    def __call__(self, observations: Observations) -> dict[str, np.ndarray]:
        """The wrapped function's actions."""
        return {
            a: np.asarray(u, dtype=np.float32)
            for a, u in self._function(observations).items()
        }

    def act(self, obs: ArrayLike) -> FloatArray:
        """Actions of the wrapped function, row by row."""
        array = np.asarray(obs, dtype=np.float64)
        flat = array.reshape(-1, array.shape[-1])
        agents = [agent_name(i) for i in range(flat.shape[0])]
        out = self._function({a: flat[i] for i, a in enumerate(agents)})
        actions = np.stack([np.asarray(out[a], dtype=np.float64) for a in agents])
        return actions.reshape(array.shape[:-1] + (2,))


def as_policy(obj: Any, name: str | None = None) -> ArrayPolicy | Any:
    """Give ``obj`` the full policy interface.

    An object with both ``act`` and ``__call__`` is returned as it is. An
    object with ``act`` only is wrapped (its ``reset`` kept). A plain function
    of one argument is taken as the dict form ``{agent: obs} -> {agent:
    action}``.

    Raises:
        TypeError: if ``obj`` has neither form.
    """
    label = name or getattr(obj, "name", None) or type(obj).__name__
    has_act = callable(getattr(obj, "act", None))
    if has_act and callable(obj) and not inspect.isclass(obj):
        return obj
    wrapped: ArrayPolicy
    if has_act and not inspect.isclass(obj):
        wrapped = ActPolicy(obj.act, label)
    elif callable(obj) and not inspect.isclass(obj):
        wrapped = DictPolicy(obj, label)
    else:
        raise TypeError(
            f"{label!r} is not a policy: it needs act(obs (..., 5)) -> (..., 2) "
            "or __call__({agent: obs}) -> {agent: action}"
        )
    reset = getattr(obj, "reset", None)
    if callable(reset):
        wrapped.reset = reset  # type: ignore[method-assign]
    return wrapped


# ------------------------------------------------------------------ resolver


@dataclass(frozen=True)
class NamedPolicy:
    """A policy known by name: a ``module:attribute`` factory and its arguments.

    The factory is imported on use (``importlib``), so this module, part of
    the core, never imports the packages that hold the policies.
    """

    factory: str
    description: str
    args: tuple[Any, ...] = ()
    kwargs: Mapping[str, Any] = field(default_factory=dict)


TRAINED_AGENT_LOADER = "agents:load_policy"
"""The factory of a trained agent: called with its directory (or shipped name)."""

NAMED_POLICIES: dict[str, NamedPolicy] = {
    "rhlf": NamedPolicy(
        "baselines:RHLFPolicy",
        "the paper's RH-LF feedback law (14)/(23) (baselines.RHLFPolicy)",
    ),
    "rhlf-rh": NamedPolicy(
        "baselines:RHLFPolicy",
        "RH-LF in receding-horizon mode, the paper's Fig. 4 procedure",
        kwargs={"mode": "receding-horizon"},
    ),
    "kanayama": NamedPolicy(
        "baselines:KanayamaPolicy",
        "Kanayama et al. (1990) tracking law (baselines.KanayamaPolicy)",
    ),
    "nmpc": NamedPolicy(
        "baselines:NMPCPolicy",
        "nonlinear MPC of (9), (12), (13) under (6) and (22), by IPOPT "
        "(baselines.NMPCPolicy; the mpc extra)",
    ),
    "ppo": NamedPolicy(
        TRAINED_AGENT_LOADER,
        "the shipped PPO follower (agents/models/ppo)",
        args=("ppo",),
    ),
    "ppo-residual": NamedPolicy(
        TRAINED_AGENT_LOADER,
        "the shipped residual PPO: RH-LF plus a learned correction "
        "(agents/models/ppo-residual)",
        args=("ppo-residual",),
    ),
    "ppo-rh-residual": NamedPolicy(
        "agents.rh_residual:load_rh_residual",
        "the shipped residual over rhlf-rh: RH-LF's receding-horizon choice plus "
        "a learned correction (agents/models/ppo-rh-residual)",
        args=("ppo-rh-residual",),
    ),
    "gain-schedule": NamedPolicy(
        "agents.gain_schedule:load_gain_schedule",
        "the shipped learned gain schedule: the RH-LF law (14) with margins from "
        "a network distilled from rhlf-rh and tuned on J (agents/models/"
        "gain-schedule)",
        args=("gain-schedule",),
    ),
}
"""Every policy ``resolve_policy`` knows by name: the baselines, then the
trained agents that ship with the package."""

BUILTIN_POLICIES: dict[str, str] = {
    name: entry.description
    for name, entry in NAMED_POLICIES.items()
    if entry.factory != TRAINED_AGENT_LOADER
}
"""The baselines ``resolve_policy`` knows by name, with their descriptions."""

SHIPPED_AGENTS: dict[str, str] = {
    name: entry.description
    for name, entry in NAMED_POLICIES.items()
    if entry.factory == TRAINED_AGENT_LOADER
}
"""Trained agents that ship with the package, loaded by ``agents.load_policy``."""

POLICY_SPEC_HELP = (
    "one of "
    + ", ".join(BUILTIN_POLICIES)
    + "; a shipped agent: "
    + ", ".join(SHIPPED_AGENTS)
    + "; the path of a trained agent (a directory, loaded by agents.load_policy); "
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


def load_trained_policy(
    path: str | os.PathLike[str], trust_pickles: bool = False
) -> Any:
    """A trained agent from ``path`` (or a shipped name), by ``agents.load_policy``.

    ``trust_pickles`` lets an RLlib agent (a pickled checkpoint, which runs
    code when loaded) load: only for an agent one made oneself.
    """
    module_name, _, attribute = TRAINED_AGENT_LOADER.partition(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as error:
        raise ValueError(
            f"policy {str(path)!r} is a path, i.e. a trained agent, but the agents "
            f"package does not import ({error}); install the rl extra: "
            + install_hint("rl")
        ) from error
    load = getattr(module, attribute, None)
    if not callable(load):
        raise ValueError(
            f"policy {str(path)!r} is a path, i.e. a trained agent, but this install's "
            "agents package has no load_policy(path) yet; use one of "
            f"{list(BUILTIN_POLICIES)} or module:attribute"
        )
    try:
        loaded = load(path, trust_pickles=True) if trust_pickles else load(path)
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
        spec: A name of ``NAMED_POLICIES`` (``rhlf``, ``rhlf-rh``,
            ``kanayama``, the shipped agents ``ppo`` and ``ppo-residual``),
            the path of a trained agent (loaded by ``agents.load_policy``),
            or ``module:attribute``.
        trust_pickles: Let a path to an RLlib agent (pickles: code runs on
            load) load; only for agents one made (``--trust-pickles``).

    Raises:
        ValueError: for anything else, listing what is allowed.
    """
    if spec in BUILTIN_POLICIES:
        return builtin_policy(spec)
    if spec in SHIPPED_AGENTS:
        entry = NAMED_POLICIES[spec]
        return load_trained_policy(*entry.args, **entry.kwargs)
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
