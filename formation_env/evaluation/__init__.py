"""Evaluation harness: run any policy on scenarios and seeds, log and score it.

A tool on top of the core (the env, the scenarios, the policy interface):

* ``log``: ``EpisodeLog``, one episode step by step, and its files
  (``save_log``, ``load_log``);
* ``rollout``: ``run_episode`` (one logged episode of a policy) and
  ``evaluate`` (policies x scenarios x seeds, scored);
* ``metrics``: ``episode_metrics`` per follower and in total (the list is in
  that module), ``summarize`` (means over seeds);
* ``tables``: rows of metrics as CSV/JSON (``write_rows``) and text
  (``format_table``);
* ``progress``: progress bars and ``time_per_step``;
* ``policies``: the ``--policy`` resolver, ``resolve_policy`` (names of
  baselines and shipped agents, trained agents by path, ``module:attribute``);
* ``comparison`` (``formation compare``) and ``across_runs``, its statistics
  over training runs (rliable, the ``stats`` extra), imported on their own.

Every public name is importable from here: ``from formation_env.evaluation
import run_episode``. The same seeds give the same numbers (the env and the
baselines are deterministic); policy timings are kept apart from the
metrics, since they are not reproducible.
"""

from __future__ import annotations

from .log import (
    STATE_ARRAYS,
    STEP_ARRAYS,
    EpisodeLog,
    formation_labels,
    load_log,
    pair_label,
    realism_record,
    save_log,
)
from .metrics import (
    DEFAULT_SETTLE_TIME,
    DEFAULT_TOLERANCE,
    METRICS,
    SAFETY_METRICS,
    episode_metrics,
    on_limit,
    settling_time,
    summarize,
)
from .policies import (
    BUILTIN_POLICIES,
    NAMED_POLICIES,
    POLICY_SPEC_HELP,
    SHIPPED_AGENTS,
    NamedPolicy,
    builtin_policy,
    load_attribute_policy,
    load_trained_policy,
    policy_paths,
    resolve_policy,
)
from .progress import progress_bar, time_per_step
from .rollout import Evaluation, evaluate, policy_name, run_episode
from .tables import format_table, write_rows

__all__ = [
    "BUILTIN_POLICIES",
    "DEFAULT_SETTLE_TIME",
    "DEFAULT_TOLERANCE",
    "METRICS",
    "NAMED_POLICIES",
    "POLICY_SPEC_HELP",
    "SAFETY_METRICS",
    "SHIPPED_AGENTS",
    "STATE_ARRAYS",
    "STEP_ARRAYS",
    "EpisodeLog",
    "Evaluation",
    "NamedPolicy",
    "builtin_policy",
    "episode_metrics",
    "evaluate",
    "format_table",
    "formation_labels",
    "load_attribute_policy",
    "load_log",
    "load_trained_policy",
    "on_limit",
    "pair_label",
    "policy_paths",
    "policy_name",
    "progress_bar",
    "realism_record",
    "resolve_policy",
    "run_episode",
    "save_log",
    "settling_time",
    "summarize",
    "time_per_step",
    "write_rows",
]
