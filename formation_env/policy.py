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
the two forms.

This is the interface only: the core takes policy objects. Turning a
command-line spec (a name, the path of a trained agent, ``module:attribute``)
into one is the tools' (``formation_env.evaluation.resolve_policy``).
``baselines`` and ``agents`` import this module; it imports neither.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable, Mapping
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike

from .actions import agent_name
from .model.unicycle import FloatArray, wrap_angle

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


MOVED_TO_THE_TOOLS = (
    "NAMED_POLICIES",
    "BUILTIN_POLICIES",
    "SHIPPED_AGENTS",
    "POLICY_SPEC_HELP",
    "NamedPolicy",
    "builtin_policy",
    "load_trained_policy",
    "load_attribute_policy",
    "resolve_policy",
    "policy_paths",
)
"""The resolver's names, which earlier versions had here."""


def __getattr__(name: str) -> Any:
    if name in MOVED_TO_THE_TOOLS:
        raise AttributeError(
            f"formation_env.policy has no {name}: the --policy resolver is a tool, "
            f"import it as: from formation_env.evaluation import {name}"
        )
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
