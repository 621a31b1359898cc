"""Running policies: one logged episode, or policies x scenarios x seeds.

``run_episode`` drives ``FormationEnv`` with a policy (the interface of
``formation_env.policy``) and keeps an ``EpisodeLog``; ``evaluate`` runs and
scores (``episode_metrics``) every policy on every scenario and seed. The
same seeds give the same numbers (the env and the baselines are
deterministic). Policy timings are kept apart from the metrics, since they
are not reproducible.
"""

from __future__ import annotations

import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..actions import robot_row
from ..env import FormationEnv
from ..policy import as_policy, check_actions
from .log import STATE_ARRAYS, EpisodeLog, realism_record
from .metrics import DEFAULT_SETTLE_TIME, DEFAULT_TOLERANCE, episode_metrics, summarize
from .progress import progress_bar


def policy_name(policy: Any) -> str:
    """A short name for tables: the policy's ``name``, else its class name."""
    return str(getattr(policy, "name", None) or type(policy).__name__)


def run_episode(
    policy: Any,
    scenario: str = "paper",
    seed: int | None = 0,
    env_options: Mapping[str, Any] | None = None,
    *,
    name: str | None = None,
    progress: bool = False,
) -> EpisodeLog:
    """Run one episode of ``policy`` and log it.

    Args:
        policy: Anything with the policy interface (``act`` on arrays, or the
            PettingZoo dict form); wrapped by ``as_policy``.
        scenario: A scenario name.
        seed: The env's seed (same seed, same episode).
        env_options: Keyword options of ``formation_env.parallel_env``.
        name: The policy's name in the log (default: its ``name``).
        progress: Show a progress bar over the steps (needs tqdm).

    Returns:
        The episode log.
    """
    pol: Any = as_policy(policy)
    env = FormationEnv(scenario, **dict(env_options or {}))
    observations, infos = env.reset(seed=seed)
    reset = getattr(pol, "reset", None)
    if callable(reset):
        reset()
    sim = env.sim
    assert sim is not None
    agents = list(env.agents)
    robots = [robot_row(a) for a in agents]
    with_diagnostics = callable(getattr(pol, "act_with_diagnostics", None))
    states: dict[str, list[np.ndarray]] = {k: [] for k in STATE_ARRAYS}
    steps: dict[str, list[np.ndarray]] = {"action": [], "applied": [], "clipped": []}
    diagnostics: dict[str, list[np.ndarray]] = {}
    avoiding: list[np.ndarray] = []
    terminated = False

    def record(infos: Mapping[str, Mapping[str, Any]]) -> None:
        tracking = sim.tracking
        states["time"].append(np.asarray(sim.time[0]))
        states["poses"].append(np.array(sim.poses[0]))
        states["desired"].append(np.array(tracking.desired[0]))
        states["reference"].append(np.array(sim.row("pose")[0]))
        states["error"].append(np.array(tracking.error[0]))
        states["reference_velocity"].append(np.array(tracking.observation[0, :, 3:]))
        states["cost"].append(np.array(tracking.cost[0]))
        states["formation"].append(np.stack([infos[a]["formation"] for a in agents]))
        states["formation_desired"].append(
            np.stack([infos[a]["formation_desired"] for a in agents])
        )

    record(infos)
    total = env.scenario.num_steps(env.dt)
    if env.max_cycles is not None:
        total = min(total, int(env.max_cycles))
    bar = progress_bar(total, "step", progress, f"{name or policy_name(pol)}")
    elapsed = 0.0
    while env.agents:
        obs = np.stack([observations[a] for a in agents]).astype(np.float64)
        start = time.perf_counter()
        if with_diagnostics:
            action, diag = pol.act_with_diagnostics(obs)
        else:
            action, diag = pol.act(obs), {}
        took = time.perf_counter() - start
        if steps["action"]:  # the first call may compile (numba): not timed
            elapsed += took
        action = check_actions(action, len(agents), name or policy_name(pol))
        observations, _, terminations, _, infos = env.step(
            {a: action[i] for i, a in enumerate(agents)}
        )
        terminated = terminated or any(terminations.values())
        if env.realism.avoidance:
            avoiding.append(np.array([infos[a]["avoiding"] for a in agents]))
        steps["action"].append(action)
        steps["applied"].append(np.stack([infos[a]["action_applied"] for a in agents]))
        steps["clipped"].append(np.array([infos[a]["clipped"] for a in agents]))
        for key, value in diag.items():
            diagnostics.setdefault(key, []).append(np.asarray(value).reshape(-1))
        record(infos)
        bar.update(1)
    bar.close()
    n_steps = len(steps["action"])
    leaders = [list(lead) for lead in env.scenario.graph.leaders]
    return EpisodeLog(
        policy=name or policy_name(pol),
        scenario=scenario,
        seed=seed,
        dt=env.dt,
        agents=agents,
        robots=robots,
        leaders=leaders,
        limits=env.limits,
        **{k: np.stack(v) for k, v in states.items()},
        action=np.stack(steps["action"]),
        action_applied=np.stack(steps["applied"]),
        clipped=np.stack(steps["clipped"]),
        diagnostics={k: np.stack(v) for k, v in diagnostics.items()},
        step_seconds=elapsed / max(n_steps - 1, 1),
        obstacles=[np.array(p) for p in env.scenario.obstacles],
        safety_radius=env.realism.safety_radius,
        realism=realism_record(env.realism),
        terminated=terminated,
        avoiding=np.stack(avoiding) if avoiding else None,
    )


@dataclass
class Evaluation:
    """Metrics of every episode and the mean time per policy call."""

    rows: list[dict[str, Any]]
    step_ms: dict[str, float]  # policy name -> mean ms per control step
    logs: list[EpisodeLog] = field(default_factory=list)
    failures: list[dict[str, Any]] = field(default_factory=list)
    """The episodes that raised: ``{"policy", "scenario", "seed", "error"}``."""

    def summary(self) -> list[dict[str, Any]]:
        """Mean (NaN-aware) of every metric over seeds, per policy/scenario/robot."""
        return summarize(self.rows)


def evaluate(
    policies: Mapping[str, Any],
    scenarios: Sequence[str],
    seeds: Iterable[int],
    env_options: Mapping[str, Any] | None = None,
    *,
    settle_time: float = DEFAULT_SETTLE_TIME,
    tolerance: float = DEFAULT_TOLERANCE,
    keep_logs: bool = False,
    progress: bool = False,
    keep_going: bool = False,
) -> Evaluation:
    """Run every policy on every scenario and seed, and score the episodes.

    Args:
        policies: Names to policies.
        scenarios: Scenario names.
        seeds: The env seeds.
        env_options: Options for every env (``formation_env.parallel_env``).
        settle_time: See ``episode_metrics``.
        tolerance: See ``episode_metrics``.
        keep_logs: Keep the episode logs in the result.
        progress: Show a progress bar (needs tqdm, the ``plots`` extra).
        keep_going: Record an episode that raises in ``failures`` and run
            the others (else its error is raised, with a note naming the
            policy, scenario and seed).

    Returns:
        The rows of every episode's metrics and the timings, and with
        ``keep_going`` the episodes that raised (a policy's error, a bad
        action) with their policy, scenario and seed.
    """
    seeds = list(seeds)
    jobs = [(p, s, seed) for p in policies for s in scenarios for seed in seeds]
    bar = progress_bar(len(jobs), "episode", progress, "evaluate")
    rows: list[dict[str, Any]] = []
    logs: list[EpisodeLog] = []
    seconds: dict[str, list[float]] = {}
    failures: list[dict[str, Any]] = []
    try:
        for pname, scenario, seed in jobs:
            try:
                log = run_episode(
                    policies[pname], scenario, seed, env_options, name=pname
                )
            except Exception as error:  # a user policy may raise anything
                where = f"the episode of {pname} on {scenario}, seed {seed}"
                if not keep_going:
                    error.add_note(f"in {where}")
                    raise
                message = f"{type(error).__name__}: {error}"
                failures.append(
                    {
                        "policy": pname,
                        "scenario": scenario,
                        "seed": seed,
                        "error": message,
                    }
                )
                bar.update(1)
                continue
            rows.extend(episode_metrics(log, settle_time, tolerance))
            seconds.setdefault(pname, []).append(log.step_seconds)
            if keep_logs:
                logs.append(log)
            bar.update(1)
    finally:
        bar.close()
    step_ms = {p: 1e3 * float(np.mean(s)) for p, s in seconds.items()}
    return Evaluation(rows, step_ms, logs, failures)
