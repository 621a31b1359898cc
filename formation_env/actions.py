"""Agents and their actions: who drives which robot, and action -> command.

The one place where an agent name meets a robot row and where an agent's
action becomes the physical command ``(v, omega)`` of its robot. The
PettingZoo env, the batched env, the stable-baselines3 vec env, the RLlib
policy and the residual agent all use it.

* Agents are ``robot_2 .. robot_n`` (the followers), or ``robot_1 ..
  robot_n`` when the group leader is an agent too (``leader="agent"``);
  agent ``robot_k`` drives robot row ``k - 1``.
* With ``normalize_actions`` an action lives in ``Box(-1, 1)`` and maps
  affinely onto its robot's input limits (22):
  ``u = centre + half_range * a`` with ``centre = (high + low) / 2`` and
  ``half_range = (high - low) / 2``, after ``a`` is bounded to ``[-1, 1]``.
  The physics then clips ``u`` to (22) as for any action.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .model.unicycle import FloatArray, InputLimits

AGENT_PREFIX = "robot_"
"""Agent names are ``robot_<k>`` for robot ``R_k`` (row ``k - 1``)."""


def agent_rows(n_robots: int, leader_is_agent: bool) -> NDArray[np.intp]:
    """Rows of the robots that agents drive: the followers, or every robot."""
    return np.arange(0 if leader_is_agent else 1, n_robots, dtype=np.intp)


def agent_name(row: int) -> str:
    """The agent name of robot row ``row`` (``0 -> "robot_1"``)."""
    return f"{AGENT_PREFIX}{int(row) + 1}"


def robot_row(agent: str) -> int:
    """The robot row of agent ``agent`` (``"robot_1" -> 0``).

    Raises:
        ValueError: ``agent`` is not ``robot_<k>`` with ``k >= 1``.
    """
    number = agent[len(AGENT_PREFIX) :] if agent.startswith(AGENT_PREFIX) else ""
    if not number.isdigit() or int(number) < 1:
        raise ValueError(f"agent names are robot_<k> with k >= 1, got {agent!r}")
    return int(number) - 1


@dataclass(frozen=True, eq=False)
class ActionMap:
    """The affine map of normalized actions onto the input limits (22).

    Attributes:
        centre: ``(m, 2)`` ``(high + low) / 2`` of each agent's robot.
        half_range: ``(m, 2)`` ``(high - low) / 2`` of each agent's robot.
        normalized: Whether agents act in ``Box(-1, 1)`` (else in physical
            units, and the map is the identity).
    """

    centre: FloatArray
    half_range: FloatArray
    normalized: bool

    @classmethod
    def for_limits(cls, limits: Sequence[InputLimits], normalized: bool) -> ActionMap:
        """The map of agents whose robots have ``limits`` (one per agent)."""
        low = np.array([lim.low for lim in limits]).reshape(-1, 2)
        high = np.array([lim.high for lim in limits]).reshape(-1, 2)
        centre = 0.5 * (high + low)
        half = 0.5 * (high - low)
        centre.flags.writeable = False
        half.flags.writeable = False
        return cls(centre, half, bool(normalized))

    def to_physical(self, actions: ArrayLike) -> tuple[FloatArray, NDArray[np.bool_]]:
        """Physical commands ``(..., m, 2)`` for actions ``(..., m, 2)``.

        Returns:
            The commands and ``(..., m)`` flags of the actions that bounding
            to ``[-1, 1]`` changed (all False when not ``normalized``).
        """
        value = np.asarray(actions, dtype=np.float64)
        if not self.normalized:
            return value.copy(), np.zeros(value.shape[:-1], dtype=bool)
        bounded = np.maximum(np.minimum(value, 1.0), -1.0)
        changed = bounded != value
        return (
            bounded * self.half_range + self.centre,
            changed[..., 0] | changed[..., 1],
        )

    def to_normalized(self, commands: ArrayLike) -> FloatArray:
        """The normalized actions ``(..., m, 2)`` of physical commands (the inverse)."""
        value = np.asarray(commands, dtype=np.float64)
        if not self.normalized:
            return value.copy()
        return (value - self.centre) / self.half_range
