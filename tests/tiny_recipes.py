"""A tiny recipe and budget for every kind of ``agents.kinds.KINDS``.

The tests that train every kind (``test_kinds``, ``test_output_safety``)
take them from here; a new kind needs one here too
(``test_kinds.test_every_kind_has_a_tiny_recipe_here``).
"""

from __future__ import annotations

TINY_PPO = (
    "num_formations: 4\nn_steps: 32\nbatch_size: 64\nn_epochs: 1\n"
    "checkpoint_every: 1\nprefetch: false\n"
)
"""A PPO recipe of one rollout of 256 steps (a checkpoint at every rollout)."""

TINY_GAIN_SCHEDULE = (
    "hidden: [8]\nscenario_options: [{}]\nbc_episodes: 2\ndagger_rounds: 1\n"
    "dagger_episodes: 2\nbc_epochs: 1\nbc_batch: 256\nes_population: 2\n"
    "es_episodes: 1\ngenerations: 1\neval_every: 1\nvalidation_seeds: 1\n"
)
"""Distillation on two episodes, one ES generation of one pair."""

TINY_NMPC_DISTILL = (
    "hidden: [8]\nscenario_options: [{}]\nbc_episodes: 1\ndagger_rounds: 1\n"
    "dagger_episodes: 1\nbc_epochs: 1\nbc_batch: 256\nes_population: 2\n"
    "es_episodes: 1\ngenerations: 2\neval_every: 1\nvalidation_seeds: 1\n"
)
"""Distillation on one nmpc episode and one DAgger episode, two ES generations."""

TINY = {
    "ppo": (TINY_PPO, 256),
    "ppo-residual": (TINY_PPO, 256),
    "gain-schedule": (TINY_GAIN_SCHEDULE, 100_000),
    "nmpc-distill": (TINY_NMPC_DISTILL, 100_000),
}
"""``kind: (recipe, --timesteps)``."""
