"""Multi-agent PPO training with Ray RLlib: ``train_rllib`` and its steps.

``train_rllib`` runs RLlib's PPO (the new API stack: RLModules, Learners,
EnvRunners) on the env of ``formation_env.agents.rllib.env``. Sampling runs in the
driver
(``num_env_runners=0``) or in ``K`` Ray actors; with ``address`` the same
call runs on a Ray cluster. The output directory is an RLlib checkpoint
(``Algorithm.from_checkpoint`` restores it) with ``rllib_policy.json``
(``formation_env.agents.rllib.record``) and ``progress.jsonl`` beside RLlib's files.
Needs no Ray to import.
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from formation_env.storage.files import atomic_write_text

from ..checkpoints import recorded_command, training_folder
from ..training import StopSignals
from .cluster import (
    PendingRunnersNotice,
    RunnerHealth,
    check_runner_cpus,
    split_address,
    start_ray,
)
from .config import RLlibPPOConfig, build_ppo_config
from .env import ENV_NAME, POLICY_LAYOUTS, env_order, make_rllib_env, require_rllib
from .record import RLLIB_POLICY_FILE, describe_agent

PROGRESS_FILE = "progress.jsonl"
"""One JSON line per training iteration (steps, J per follower, seconds)."""


class RLlibTrainingInterrupted(KeyboardInterrupt):
    """A run stopped by Ctrl-C or SIGTERM; a Ray cluster it joined runs on."""

    def __init__(self, iterations: int, checkpoint: Path | None, saved_at: int) -> None:
        where = (
            f"the checkpoint of iteration {saved_at} is {checkpoint} (evaluate "
            "with --trust-pickles)"
            if checkpoint is not None
            else "no checkpoint yet (--checkpoint-every N saves one as it goes)"
        )
        super().__init__(f"interrupted after {iterations} iterations; {where}")
        self.iterations, self.checkpoint = iterations, checkpoint


@dataclass
class RLlibTrainResult:
    """What ``train_rllib`` did.

    Attributes:
        out: The checkpoint directory (with ``rllib_policy.json``).
        iterations: Training iterations run.
        env_steps: Env steps sampled (each moves every agent once).
        agent_steps: Agent steps sampled (env steps times agents).
        seconds: Wall time of the iterations (Ray start-up excluded).
        iteration_seconds: Wall time of each iteration.
        J: The latest mean episode cost per agent (``-return``) that RLlib
            reported (agents absent until an episode ends).
    """

    out: Path
    iterations: int
    env_steps: int
    agent_steps: int
    seconds: float
    iteration_seconds: list[float] = field(default_factory=list)
    J: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class TrainingSetup:
    """What one ``train_rllib`` call trains, fixed before the first iteration.

    Attributes:
        out: The output directory (absolute).
        scenario: The training scenario.
        env_options: The options of ``formation_env.parallel_env``.
        env_config: ``{"scenario": scenario, **env_options}``.
        env: The env built from ``env_config`` in the driver.
        agents: Its agents, in the env's order.
        policies: The layout, ``"shared"`` or ``"per-follower"``.
        seed: Seeds RLlib.
        num_env_runners: Ray actors that sample.
        address: The Ray cluster, if any.
        ppo: The hyperparameters.
        command: The command line to record.
    """

    out: Path
    scenario: str
    env_options: dict[str, Any]
    env_config: dict[str, Any]
    env: Any
    agents: list[str]
    policies: str
    seed: int
    num_env_runners: int
    address: str | None
    ppo: RLlibPPOConfig
    command: str


@dataclass
class TrainingProgress:
    """The counters of a run, updated after every iteration.

    Attributes:
        start: ``time.perf_counter()`` when the iterations began.
        iterations: Iterations run.
        env_steps: Env steps sampled.
        agent_steps: Agent steps sampled.
        iteration_seconds: Wall time of each iteration.
        costs: The latest finite mean episode cost of each agent.
    """

    start: float
    iterations: int = 0
    env_steps: int = 0
    agent_steps: int = 0
    iteration_seconds: list[float] = field(default_factory=list)
    costs: dict[str, float] = field(default_factory=dict)

    def budget_left(self, iterations: int | None, timesteps: int | None) -> bool:
        """Whether neither budget (None: unlimited) has been reached."""
        return (iterations is None or self.iterations < iterations) and (
            timesteps is None or self.agent_steps < timesteps
        )


def check_training_arguments(
    iterations: int | None,
    timesteps: int | None,
    num_env_runners: int,
    checkpoint_every: int | None,
    policies: str,
    address: str | None = None,
    num_cpus: int | None = None,
) -> None:
    """Raise a ``ValueError`` for a bad budget, runner count, period, layout or address.

    ``num_cpus`` is for a local instance: with ``address`` it is refused (the
    cluster's nodes have their CPUs already).
    """
    if iterations is None and timesteps is None:
        raise ValueError("give iterations or timesteps (or both: the first reached)")
    for name, value in (("iterations", iterations), ("timesteps", timesteps)):
        if value is not None and (
            not isinstance(value, int) or isinstance(value, bool) or value <= 0
        ):
            raise ValueError(f"{name} must be a positive integer, got {value!r}")
    if not isinstance(num_env_runners, int) or num_env_runners < 0:
        raise ValueError(
            f"num_env_runners must be a non-negative integer, got {num_env_runners!r}"
        )
    if checkpoint_every is not None and checkpoint_every <= 0:
        raise ValueError(f"checkpoint_every must be positive, got {checkpoint_every}")
    if policies not in POLICY_LAYOUTS:
        raise ValueError(f"policies must be one of {POLICY_LAYOUTS}, got {policies!r}")
    if address and num_cpus is not None:
        raise ValueError(
            "--num-cpus: not with --address (the cluster's nodes set their CPUs "
            "with `ray start --num-cpus`); give one or the other"
        )
    if address and address != "auto":
        split_address(address)
    if num_cpus is not None and (not isinstance(num_cpus, int) or num_cpus <= 0):
        raise ValueError(f"num_cpus must be a positive integer, got {num_cpus!r}")


def prepare_training(
    scenario: str,
    out: str | Path,
    env_options: Mapping[str, Any] | None,
    *,
    policies: str,
    seed: int,
    num_env_runners: int,
    address: str | None,
    ppo: RLlibPPOConfig,
    command: str | None,
) -> TrainingSetup:
    """The set-up of a run (see ``train_rllib``), with its env built in the driver.

    The env is built here first, so that a bad option fails now, not in a
    remote actor. A ``render_mode`` among ``env_options`` is dropped; a
    ``command`` of None records ``sys.argv``.

    Raises:
        FileExistsError: ``out`` already holds a trained RLlib agent.
        ValueError: an unknown or bad env option.
    """
    directory = Path(out).resolve()
    if (directory / RLLIB_POLICY_FILE).exists():
        raise FileExistsError(
            f"{directory} already holds a trained RLlib agent; choose another --out"
        )
    options = dict(env_options or {})
    options.pop("render_mode", None)
    env_config = {"scenario": scenario, **options}

    import formation_env

    env = formation_env.parallel_env(**env_config)
    return TrainingSetup(
        out=directory,
        scenario=scenario,
        env_options=options,
        env_config=env_config,
        env=env,
        agents=env_order(env.possible_agents),
        policies=policies,
        seed=seed,
        num_env_runners=num_env_runners,
        address=address,
        ppo=ppo,
        command=recorded_command(command),
    )


def warn(line: str) -> None:
    """A line of the run's that is no progress line: to stderr, ``log`` or not."""
    print(line, file=sys.stderr, flush=True)


def _json_number(value: Any) -> Any:
    number = float(value)
    return number if np.isfinite(number) else None


def sampled_steps(result: Mapping[str, Any]) -> tuple[int, int]:
    """Env and agent steps sampled so far, from an RLlib result dict."""
    runners = result.get("env_runners", {})
    env_steps = runners.get(
        "num_env_steps_sampled_lifetime", result.get("num_env_steps_sampled_lifetime")
    )
    agent_steps = runners.get("num_agent_steps_sampled_lifetime", {})
    if isinstance(agent_steps, Mapping):
        agent_total = sum(float(v) for v in agent_steps.values())
    else:
        agent_total = float(agent_steps or 0)
    return int(float(env_steps or 0)), int(agent_total)


def episode_costs(result: Mapping[str, Any], agents: Sequence[str]) -> dict[str, float]:
    """Mean episode ``J = -return`` per agent (NaN before the first episode ends)."""
    returns = result.get("env_runners", {}).get("agent_episode_returns_mean", {})
    return {a: -float(returns.get(a, np.nan)) for a in agents}


def progress_record(
    progress: TrainingProgress, costs: Mapping[str, float]
) -> dict[str, Any]:
    """The ``progress.jsonl`` line of the latest iteration (NaN costs as null)."""
    return {
        "iteration": progress.iterations,
        "env_steps": progress.env_steps,
        "agent_steps": progress.agent_steps,
        "seconds": round(progress.iteration_seconds[-1], 3),
        "J": {a: _json_number(c) for a, c in costs.items()},
    }


def progress_message(progress: TrainingProgress, costs: Mapping[str, float]) -> str:
    """The log line of the latest iteration."""
    shown = " ".join(
        f"{a}={c:.3f}" if np.isfinite(c) else f"{a}=-" for a, c in costs.items()
    )
    return (
        f"iteration {progress.iterations}: {progress.agent_steps} agent steps, "
        f"{progress.iteration_seconds[-1]:.2f} s, mean episode J: {shown}"
    )


def run_iteration(
    algo: Any,
    setup: TrainingSetup,
    progress: TrainingProgress,
    log: Callable[[str], None] | None,
    health: RunnerHealth | None = None,
) -> None:
    """One ``algo.train()``: update ``progress``, append its line, log it.

    With ``health``, the lines for the env runners RLlib lost or restarted
    go to stderr (``warn``), ``log`` or not.
    """
    tick = time.perf_counter()
    result = algo.train()
    progress.iteration_seconds.append(time.perf_counter() - tick)
    progress.iterations += 1
    progress.env_steps, progress.agent_steps = sampled_steps(result)
    latest = episode_costs(result, setup.agents)
    progress.costs.update({a: c for a, c in latest.items() if np.isfinite(c)})
    with (setup.out / PROGRESS_FILE).open("a") as stream:
        stream.write(json.dumps(progress_record(progress, latest)) + "\n")
    if log is not None:
        log(progress_message(progress, latest))
    for line in health.check(algo, progress.iterations) if health else []:
        warn(line)


def save_checkpoint(
    algo: Any, setup: TrainingSetup, progress: TrainingProgress
) -> None:
    """Save RLlib's checkpoint to ``setup.out`` and describe it beside."""
    algo.save_to_path(str(setup.out))
    record = describe_agent(
        scenario=setup.scenario,
        env_options=setup.env_options,
        env=setup.env,
        agents=setup.agents,
        policies=setup.policies,
        seed=setup.seed,
        num_env_runners=setup.num_env_runners,
        address=setup.address,
        ppo=setup.ppo,
        command=setup.command,
        iterations=progress.iterations,
        env_steps=progress.env_steps,
        agent_steps=progress.agent_steps,
        seconds=time.perf_counter() - progress.start,
    )
    atomic_write_text(setup.out / RLLIB_POLICY_FILE, json.dumps(record, indent=2))


def train_rllib(
    scenario: str = "random",
    out: str | Path = "runs/rllib",
    *,
    iterations: int | None = None,
    timesteps: int | None = None,
    seed: int = 0,
    policies: str = "shared",
    num_env_runners: int = 0,
    address: str | None = None,
    env_options: Mapping[str, Any] | None = None,
    ppo: RLlibPPOConfig | None = None,
    checkpoint_every: int | None = None,
    num_cpus: int | None = None,
    command: str | None = None,
    log: Callable[[str], None] | None = print,
) -> RLlibTrainResult:
    """Train the followers with RLlib's multi-agent PPO; write a checkpoint to ``out``.

    Training stops after ``iterations`` iterations or once ``timesteps``
    agent steps (as ``formation train`` counts them for SB3: one step of
    one follower) have been sampled, whichever comes first.

    Args:
        scenario: The training scenario (``paper`` is held out by convention).
        out: The output directory: an RLlib algorithm checkpoint, with
            ``rllib_policy.json`` and ``progress.jsonl``.
        iterations: Training iterations (each samples ``train_batch_size``
            env steps, then updates).
        timesteps: Agent steps to sample.
        seed: Seeds RLlib (env runners, torch).
        policies: ``"shared"`` (one module for every follower) or
            ``"per-follower"`` (one module per agent, named like it).
        num_env_runners: Ray actors that sample (0: sample in the driver).
        address: A Ray cluster to run on (``"auto"``, ``"HOST:6379"`` or
            ``"ray://HOST:10001"``); None starts a local Ray instance. The
            project must be installed on every node.
        env_options: Options of ``formation_env.parallel_env`` (env and scenario).
        ppo: The PPO hyperparameters.
        checkpoint_every: Also save the checkpoint (and its description)
            every this many iterations, so a killed run leaves a usable agent.
        num_cpus: CPUs of a local Ray instance (default: all; not with
            ``address``).
        command: The command line to record (default ``sys.argv``).
        log: Where to print one line per iteration (None: silent). What
            the run waits for (CPUs other jobs hold) and the env runners
            lost and restarted go to stderr in any case.

    Returns:
        What was trained, and the time it took.

    Raises:
        ImportError: Ray RLlib is not installed (the ``rllib`` extra).
        ValueError: a bad budget, layout or option; an ``out`` that is not
            absent, empty or a training run's folder, or that another command
            holds (``formation_env.storage.output_folder.OutputRefused``).
        FileExistsError: ``out`` already holds a trained RLlib agent.
        RLlibTrainingInterrupted: Ctrl-C or SIGTERM (a ``KeyboardInterrupt``);
            a cluster joined runs on, a local instance is stopped.

    A bad ``address`` (nothing answers, no cluster for ``auto``), ``num_cpus``
    with ``address`` and more env runners than the cluster has CPUs are
    ``ValueError`` too, raised before any training.
    """
    require_rllib()
    check_training_arguments(
        iterations,
        timesteps,
        num_env_runners,
        checkpoint_every,
        policies,
        address,
        num_cpus,
    )
    setup = prepare_training(
        scenario,
        out,
        env_options,
        policies=policies,
        seed=seed,
        num_env_runners=num_env_runners,
        address=address,
        ppo=ppo or RLlibPPOConfig(),
        command=command,
    )

    with training_folder(setup.out, scenario):
        return _train(setup, iterations, timesteps, checkpoint_every, num_cpus, log)


def _train(
    setup: TrainingSetup,
    iterations: int | None,
    timesteps: int | None,
    checkpoint_every: int | None,
    num_cpus: int | None,
    log: Callable[[str], None] | None,
) -> RLlibTrainResult:
    """The run of ``train_rllib``, its output folder locked and checked."""
    import ray
    from ray.tune.registry import register_env

    stops = StopSignals()
    started = False
    algo = None
    progress = TrainingProgress(start=time.perf_counter())
    saved: Path | None = None
    saved_at = 0
    try:
        started = start_ray(setup.address, num_cpus)
        # After ray.init, whose core worker puts a handler of its own on SIGTERM.
        with stops.installed():
            register_env(ENV_NAME, make_rllib_env)
            config = build_ppo_config(
                setup.env_config,
                setup.agents,
                policies=setup.policies,
                num_env_runners=setup.num_env_runners,
                seed=setup.seed,
                ppo=setup.ppo,
            )
            per_runner = float(config.num_cpus_per_env_runner)
            check_runner_cpus(setup.num_env_runners, per_runner)
            with PendingRunnersNotice(setup.num_env_runners, per_runner, warn):
                algo = config.build_algo()
            setup.out.mkdir(parents=True, exist_ok=True)
            (setup.out / PROGRESS_FILE).write_text("")
            progress = TrainingProgress(start=time.perf_counter())
            health = RunnerHealth(algo)
            while progress.budget_left(iterations, timesteps):
                run_iteration(algo, setup, progress, log, health)
                if checkpoint_every and progress.iterations % checkpoint_every == 0:
                    with stops.hold():
                        save_checkpoint(algo, setup, progress)
                    saved, saved_at = setup.out, progress.iterations
            with stops.hold():
                save_checkpoint(algo, setup, progress)
            seconds = time.perf_counter() - progress.start
    except KeyboardInterrupt:
        raise RLlibTrainingInterrupted(progress.iterations, saved, saved_at) from None
    finally:
        if algo is not None:
            algo.stop()
        if started:
            ray.shutdown()  # a cluster joined is left running: this only leaves it
    return RLlibTrainResult(
        out=setup.out,
        iterations=progress.iterations,
        env_steps=progress.env_steps,
        agent_steps=progress.agent_steps,
        seconds=seconds,
        iteration_seconds=progress.iteration_seconds,
        J=progress.costs,
    )
