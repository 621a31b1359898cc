"""The AEC form of the env: PettingZoo's ``parallel_to_aec``, each action checked.

``parallel_to_aec`` stores each agent's action and steps the parallel env
when the last agent has acted, so a bad action would fail only then, on
another agent's valid action, and every step after it until ``reset()``.
Here each action is checked when its agent gives it: a bad one raises at
that step, naming the agent, and the env is unchanged.
"""

from __future__ import annotations

from typing import Any

from pettingzoo.utils.conversions import parallel_to_aec_wrapper
from pettingzoo.utils.wrappers import OrderEnforcingWrapper


class CheckedAEC(parallel_to_aec_wrapper):
    """``parallel_to_aec_wrapper`` that checks each action as it is given."""

    def step(self, action: Any) -> None:
        """Check ``action`` of the selected agent, then take it as PettingZoo does."""
        agent = self.agent_selection
        live = not (self.terminations[agent] or self.truncations[agent])
        if live:
            self.env.check_action(agent, action)
        super().step(action)


def checked_aec(parallel: Any) -> OrderEnforcingWrapper:
    """The AEC form of ``parallel`` (a ``FormationEnv``), actions checked on step."""
    return OrderEnforcingWrapper(CheckedAEC(parallel))
