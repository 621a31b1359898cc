"""The time-limit flag in the infos, for clients that read it there.

Every episode of the formation env ends by truncation at the scenario's end
(docs/env.md, "Observation, action, reward"): the error is not zero there, and a
learner should bootstrap the value of the last state rather than take it as
terminal. PettingZoo says so with ``truncations``; Stable-Baselines3 reads
``info["TimeLimit.truncated"]`` (with ``info["terminal_observation"]``)
instead, and SuperSuit's conversion to an SB3 ``VecEnv``
(``pettingzoo_env_to_vec_env_v1`` then ``concat_vec_envs_v1(...,
base_class="stable_baselines3")``) folds truncations into ``dones`` without
that key, so SB3's PPO would learn the last step of every episode as
terminal.

``TimeLimitInfo`` wraps a parallel env and adds ``"TimeLimit.truncated"``
to every agent's info at every ``step`` (True where the agent was truncated
and not terminated), which SuperSuit passes through to SB3. It imports
neither of them. The key is in the step infos only, not in the reset infos:
at an episode's end SuperSuit resets the env and merges the new episode's
reset infos over the last step's, so a key in both would reach SB3 with its
reset value.
"""

from __future__ import annotations

from typing import Any

from pettingzoo.utils.wrappers import BaseParallelWrapper

TIME_LIMIT_KEY = "TimeLimit.truncated"
"""The info key Gymnasium's ``TimeLimit`` (v0) and Stable-Baselines3 use."""


class TimeLimitInfo(BaseParallelWrapper):
    """A parallel env whose step infos carry ``"TimeLimit.truncated"`` per agent.

    Args:
        env: a PettingZoo ``ParallelEnv`` (``formation_env.parallel_env(...)``).
    """

    def step(self, actions: dict[str, Any]) -> tuple[Any, Any, Any, Any, Any]:
        """The wrapped env's step; the flag says truncated and not terminated."""
        observations, rewards, terminations, truncations, infos = self.env.step(actions)
        for agent, info in infos.items():
            truncated = bool(truncations.get(agent, False))
            info[TIME_LIMIT_KEY] = truncated and not terminations.get(agent, False)
        return observations, rewards, terminations, truncations, infos
