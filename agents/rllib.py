"""Multi-agent PPO with Ray RLlib over the formation env, and its trained policies.

``train_rllib`` runs RLlib's PPO (the new API stack: RLModules, Learners,
EnvRunners) on ``formation_env.parallel_env`` wrapped, as it is, by RLlib's
own ``ParallelPettingZooEnv``. The followers share one policy
(``policies="shared"``) or each has its own (``"per-follower"``: module id =
agent name). Sampling runs in the driver (``num_env_runners=0``) or in ``K``
Ray actors; with ``address`` the same call runs on a Ray cluster.

The output directory is an RLlib checkpoint (``Algorithm.from_checkpoint``
restores it) with ``rllib_policy.json`` beside RLlib's files: the policy
mapping, where each module's weights are, how the module's output becomes
a physical action, the scenario, the seed and the command. That file is
the marker ``load_rllib_policy`` (and the ``--policy`` resolver) looks for.

``load_rllib_policy(path)`` returns a deterministic policy with the common
interface (DESIGN.md section 7): each module's ``forward_inference``, the
mean of its action distribution, mapped to physical units as RLlib's env
runner does (``normalize_actions``: ``[-1, 1]`` onto the action space's
bounds) and clipped to the limits (22). A bare RLlib checkpoint of one's
own script also loads (see ``load_rllib_policy``).

Ray is imported inside the functions only: ``import agents`` needs no Ray,
and every entry point raises an ``ImportError`` naming the ``rllib`` extra
when it is absent.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from formation_env.cli.arguments import add_option_argument
from formation_env.files import atomic_write_text
from formation_env.policy import check_observation
from formation_env.unicycle import PAPER_LIMITS, FloatArray

RLLIB_POLICY_FILE = "rllib_policy.json"
"""The marker of a trained RLlib agent: this module's description of it."""

RLLIB_CHECKPOINT_FILE = "rllib_checkpoint.json"
"""RLlib's own marker of a checkpoint directory."""

PROGRESS_FILE = "progress.jsonl"
"""One JSON line per training iteration (steps, J per follower, seconds)."""

FORMAT = "formation-rllib-policy"
FORMAT_VERSION = 1

POLICY_LAYOUTS = ("shared", "per-follower")
"""``shared``: one module for every agent; ``per-follower``: one per agent."""

SHARED_MODULE = "shared"
"""The module id of the shared policy."""

ENV_NAME = "formation_env"
"""The name ``train_rllib`` registers the env creator under with Ray Tune."""

RLLIB_EXTRA_HINT = (
    "Ray RLlib is not installed: install the rllib extra, "
    "pip install 'formation-env[rllib]' (it pins gymnasium 1.2.x, so use a "
    "separate venv, e.g. `make test-rllib` builds .venv-rllib)"
)


def require_rllib() -> None:
    """Import ``ray.rllib``, or raise an ``ImportError`` naming the extra."""
    try:
        import ray.rllib  # noqa: F401
    except ImportError as error:
        raise ImportError(f"{RLLIB_EXTRA_HINT} ({error})") from error


# ------------------------------------------------------------------ the env


def make_rllib_env(env_config: Mapping[str, Any] | None = None) -> Any:
    """The env for RLlib: ``ParallelPettingZooEnv(formation_env.parallel_env(...))``.

    Args:
        env_config: Keyword arguments of ``formation_env.parallel_env``
            (``scenario``, ``render_mode`` and the env and scenario options).
            RLlib passes an ``EnvContext`` (a dict with the worker index).
    """
    require_rllib()
    from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv

    import formation_env

    return ParallelPettingZooEnv(formation_env.parallel_env(**dict(env_config or {})))


def shared_policy_mapping(agent_id: str, *args: Any, **kwargs: Any) -> str:
    """Every agent to the one shared module."""
    return SHARED_MODULE


def per_agent_policy_mapping(agent_id: str, *args: Any, **kwargs: Any) -> str:
    """Each agent to its own module, named like the agent."""
    return str(agent_id)


def policy_mapping(layout: str, agents: Sequence[str]) -> dict[str, str]:
    """Agent name to module id for a layout of ``POLICY_LAYOUTS``."""
    if layout not in POLICY_LAYOUTS:
        raise ValueError(f"policies must be one of {POLICY_LAYOUTS}, got {layout!r}")
    if layout == "shared":
        return dict.fromkeys(agents, SHARED_MODULE)
    return {a: a for a in agents}


def _robot_number(agent: str) -> tuple[int, str]:
    _, _, number = agent.rpartition("_")
    return (int(number), agent) if number.isdigit() else (sys.maxsize, agent)


def env_order(agents: Sequence[str]) -> list[str]:
    """Agent names in the env's order (``robot_2, ..., robot_10``), not RLlib's."""
    return sorted(agents, key=_robot_number)


# ----------------------------------------------------------------- training


@dataclass(frozen=True)
class RLlibPPOConfig:
    """PPO hyperparameters of ``train_rllib`` (RLlib's names in brackets).

    Attributes:
        train_batch_size: Env steps per iteration (``train_batch_size_per_learner``).
        minibatch_size: SGD minibatch, in agent steps (``minibatch_size``).
        num_epochs: Passes over each batch (``num_epochs``).
        lr: Adam learning rate (``lr``).
        gamma: Discount (``gamma``).
        lambda_: GAE lambda (``lambda_``).
        clip_param: PPO ratio clip (``clip_param``).
        vf_clip_param: Value-loss clip (``vf_clip_param``).
        entropy_coeff: Entropy bonus (``entropy_coeff``).
        hidden: Hidden layer sizes of the policy and value MLPs (``fcnet_hiddens``).
        activation: Their activation (``fcnet_activation``).
    """

    train_batch_size: int = 4000
    minibatch_size: int = 500
    num_epochs: int = 10
    lr: float = 3e-4
    gamma: float = 0.99
    lambda_: float = 0.95
    clip_param: float = 0.2
    vf_clip_param: float = 10.0
    entropy_coeff: float = 0.0
    hidden: tuple[int, ...] = (64, 64)
    activation: str = "tanh"

    def __post_init__(self) -> None:
        for name in ("train_batch_size", "minibatch_size", "num_epochs"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value <= 0:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        if not self.hidden or any(int(h) <= 0 for h in self.hidden):
            raise ValueError(f"hidden must be positive layer sizes, got {self.hidden}")

    def as_dict(self) -> dict[str, Any]:
        """The fields, JSON-ready."""
        return {
            "train_batch_size": self.train_batch_size,
            "minibatch_size": self.minibatch_size,
            "num_epochs": self.num_epochs,
            "lr": self.lr,
            "gamma": self.gamma,
            "lambda_": self.lambda_,
            "clip_param": self.clip_param,
            "vf_clip_param": self.vf_clip_param,
            "entropy_coeff": self.entropy_coeff,
            "hidden": list(self.hidden),
            "activation": self.activation,
        }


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


def _json_number(value: Any) -> Any:
    number = float(value)
    return number if np.isfinite(number) else None


def _module_dir(module_id: str) -> str:
    """Where RLlib keeps a module's weights inside an algorithm checkpoint."""
    from ray.rllib.core import (
        COMPONENT_LEARNER,
        COMPONENT_LEARNER_GROUP,
        COMPONENT_RL_MODULE,
    )

    return "/".join(
        (COMPONENT_LEARNER_GROUP, COMPONENT_LEARNER, COMPONENT_RL_MODULE, module_id)
    )


def build_ppo_config(
    env_config: Mapping[str, Any],
    agents: Sequence[str],
    *,
    policies: str = "shared",
    num_env_runners: int = 0,
    seed: int = 0,
    ppo: RLlibPPOConfig | None = None,
) -> Any:
    """RLlib's ``PPOConfig`` for the formation env (new API stack).

    Args:
        env_config: Keyword arguments of ``formation_env.parallel_env``.
        agents: The env's agents (``possible_agents``).
        policies: ``"shared"`` or ``"per-follower"``.
        num_env_runners: Ray actors that sample (0: the driver samples).
        seed: Seeds the env runners (their envs' ``reset``) and torch.
        ppo: The hyperparameters (default ``RLlibPPOConfig()``).
    """
    require_rllib()
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig
    from ray.rllib.core.rl_module.multi_rl_module import MultiRLModuleSpec
    from ray.rllib.core.rl_module.rl_module import RLModuleSpec

    ppo = ppo or RLlibPPOConfig()
    mapping = policy_mapping(policies, agents)
    modules = sorted(set(mapping.values()))
    mapping_fn: Callable[..., str] = (
        shared_policy_mapping if policies == "shared" else per_agent_policy_mapping
    )
    return (
        PPOConfig()
        .environment(
            ENV_NAME,
            env_config=dict(env_config),
            # RLlib's defaults, written out: the module's output is read as
            # [-1, 1] and mapped onto the action space's bounds
            # (load_rllib_policy does the same).
            normalize_actions=True,
            clip_actions=False,
        )
        .framework("torch")
        .env_runners(
            num_env_runners=num_env_runners,
            num_envs_per_env_runner=1,
            rollout_fragment_length="auto",
        )
        .multi_agent(policies=set(modules), policy_mapping_fn=mapping_fn)
        .rl_module(
            rl_module_spec=MultiRLModuleSpec(
                rl_module_specs={m: RLModuleSpec() for m in modules}
            ),
            model_config=DefaultModelConfig(
                fcnet_hiddens=[int(h) for h in ppo.hidden],
                fcnet_activation=ppo.activation,
                vf_share_layers=False,
            ),
        )
        .training(
            train_batch_size_per_learner=ppo.train_batch_size,
            minibatch_size=ppo.minibatch_size,
            num_epochs=ppo.num_epochs,
            lr=ppo.lr,
            gamma=ppo.gamma,
            lambda_=ppo.lambda_,
            clip_param=ppo.clip_param,
            vf_clip_param=ppo.vf_clip_param,
            entropy_coeff=ppo.entropy_coeff,
        )
        .debugging(seed=seed, log_level="WARN")
    )


def _sampled(result: Mapping[str, Any]) -> tuple[int, int]:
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


def _episode_costs(
    result: Mapping[str, Any], agents: Sequence[str]
) -> dict[str, float]:
    """Mean episode ``J = -return`` per agent (NaN before the first episode ends)."""
    returns = result.get("env_runners", {}).get("agent_episode_returns_mean", {})
    return {a: -float(returns.get(a, np.nan)) for a in agents}


def _describe(
    out: Path,
    *,
    scenario: str,
    env_options: Mapping[str, Any],
    env: Any,
    agents: Sequence[str],
    policies: str,
    seed: int,
    num_env_runners: int,
    address: str | None,
    ppo: RLlibPPOConfig,
    command: str,
    iterations: int,
    env_steps: int,
    agent_steps: int,
    seconds: float,
) -> dict[str, Any]:
    import ray

    mapping = policy_mapping(policies, agents)
    space = env.action_space(agents[0])
    return {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "algorithm": "PPO",
        "ray_version": ray.__version__,
        "policies": policies,
        "policy_mapping": mapping,
        "default_module": mapping[agents[0]],
        "modules": {m: _module_dir(m) for m in sorted(set(mapping.values()))},
        "action": {
            "rllib_normalize_actions": True,
            "rllib_clip_actions": False,
            "space_low": [float(x) for x in space.low],
            "space_high": [float(x) for x in space.high],
            "env_normalize_actions": bool(env.normalize_actions),
            "limits_low": [float(x) for x in env.limits.low],
            "limits_high": [float(x) for x in env.limits.high],
        },
        "scenario": scenario,
        "env_options": dict(env_options),
        "seed": seed,
        "num_env_runners": num_env_runners,
        "address": address,
        "command": command,
        "iterations": iterations,
        "env_steps": env_steps,
        "agent_steps": agent_steps,
        "train_seconds": round(seconds, 1),
        "ppo": ppo.as_dict(),
    }


def _start_ray(address: str | None, num_cpus: int | None) -> bool:
    """Connect to ``address`` or start a local Ray; True if this call started it."""
    import ray

    if ray.is_initialized():
        return False
    if address:
        ray.init(address=address, log_to_driver=False)
    else:
        # "local": a new instance, never a cluster found through RAY_ADDRESS or
        # the file a `ray start` on this machine leaves behind.
        ray.init(
            address="local",
            num_cpus=num_cpus,
            include_dashboard=False,
            log_to_driver=False,
            configure_logging=False,
        )
    return True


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
        num_cpus: CPUs of a local Ray instance (default: all).
        command: The command line to record (default ``sys.argv``).
        log: Where to print one line per iteration (None: silent).

    Returns:
        What was trained, and the time it took.

    Raises:
        ImportError: Ray RLlib is not installed (the ``rllib`` extra).
        ValueError: a bad budget, layout or option.
        FileExistsError: ``out`` already holds a trained RLlib agent.
    """
    require_rllib()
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
    ppo = ppo or RLlibPPOConfig()
    out = Path(out).resolve()
    if (out / RLLIB_POLICY_FILE).exists():
        raise FileExistsError(
            f"{out} already holds a trained RLlib agent; choose another --out"
        )
    env_options = dict(env_options or {})
    env_options.pop("render_mode", None)
    env_config = {"scenario": scenario, **env_options}

    import formation_env

    # Built here first: a bad option fails now, not in a remote actor.
    probe = formation_env.parallel_env(**env_config)
    agents = env_order(probe.possible_agents)
    command = command or " ".join(shlex.quote(a) for a in sys.argv)

    import ray
    from ray.tune.registry import register_env

    started = _start_ray(address, num_cpus)
    algo = None
    try:
        register_env(ENV_NAME, make_rllib_env)
        config = build_ppo_config(
            env_config,
            agents,
            policies=policies,
            num_env_runners=num_env_runners,
            seed=seed,
            ppo=ppo,
        )
        algo = config.build_algo()
        out.mkdir(parents=True, exist_ok=True)
        progress = out / PROGRESS_FILE
        progress.write_text("")
        done = env_steps = agent_steps = 0
        costs: dict[str, float] = {}
        per_iteration: list[float] = []
        start = time.perf_counter()

        def save() -> None:
            algo.save_to_path(str(out))
            record = _describe(
                out,
                scenario=scenario,
                env_options=env_options,
                env=probe,
                agents=agents,
                policies=policies,
                seed=seed,
                num_env_runners=num_env_runners,
                address=address,
                ppo=ppo,
                command=command,
                iterations=done,
                env_steps=env_steps,
                agent_steps=agent_steps,
                seconds=time.perf_counter() - start,
            )
            atomic_write_text(out / RLLIB_POLICY_FILE, json.dumps(record, indent=2))

        while (iterations is None or done < iterations) and (
            timesteps is None or agent_steps < timesteps
        ):
            tick = time.perf_counter()
            result = algo.train()
            per_iteration.append(time.perf_counter() - tick)
            done += 1
            env_steps, agent_steps = _sampled(result)
            latest = _episode_costs(result, agents)
            costs.update({a: c for a, c in latest.items() if np.isfinite(c)})
            line = {
                "iteration": done,
                "env_steps": env_steps,
                "agent_steps": agent_steps,
                "seconds": round(per_iteration[-1], 3),
                "J": {a: _json_number(c) for a, c in latest.items()},
            }
            with progress.open("a") as stream:
                stream.write(json.dumps(line) + "\n")
            if log is not None:
                shown = " ".join(
                    f"{a}={c:.3f}" if np.isfinite(c) else f"{a}=-"
                    for a, c in latest.items()
                )
                log(
                    f"iteration {done}: {agent_steps} agent steps, "
                    f"{per_iteration[-1]:.2f} s, mean episode J: {shown}"
                )
            if checkpoint_every and done % checkpoint_every == 0:
                save()
        save()
        seconds = time.perf_counter() - start
    finally:
        if algo is not None:
            algo.stop()
        if started:
            ray.shutdown()
    return RLlibTrainResult(
        out=out,
        iterations=done,
        env_steps=env_steps,
        agent_steps=agent_steps,
        seconds=seconds,
        iteration_seconds=per_iteration,
        J=costs,
    )


# ------------------------------------------------------------------ loading


@dataclass(frozen=True)
class ActionMap:
    """How a module's deterministic output becomes a physical action.

    RLlib's env runner maps the output onto the action space (``[-1, 1]``
    onto ``[low, high]``, then clipped) when ``normalize_actions``, or clips
    it to the space when ``clip_actions``; the env then maps ``Box(-1, 1)``
    onto the limits when it was made with ``normalize_actions=True``. The
    result is clipped to the limits (22).
    """

    space_low: tuple[float, ...] = tuple(PAPER_LIMITS.low)
    space_high: tuple[float, ...] = tuple(PAPER_LIMITS.high)
    rllib_normalize_actions: bool = True
    rllib_clip_actions: bool = False
    env_normalize_actions: bool = False
    limits_low: tuple[float, ...] = tuple(PAPER_LIMITS.low)
    limits_high: tuple[float, ...] = tuple(PAPER_LIMITS.high)

    def __call__(self, output: FloatArray) -> FloatArray:
        """Physical actions ``(..., 2)`` for module outputs ``(..., 2)``."""
        low, high = np.asarray(self.space_low), np.asarray(self.space_high)
        action = np.asarray(output, dtype=np.float64)
        if self.rllib_normalize_actions:
            action = np.clip(low + (action + 1.0) * (high - low) / 2.0, low, high)
        elif self.rllib_clip_actions:
            action = np.clip(action, low, high)
        lim_low, lim_high = np.asarray(self.limits_low), np.asarray(self.limits_high)
        if self.env_normalize_actions:
            action = np.clip(action, -1.0, 1.0)
            action = 0.5 * (lim_high + lim_low) + 0.5 * (lim_high - lim_low) * action
        return np.clip(action, lim_low, lim_high)

    @classmethod
    def from_record(cls, record: Mapping[str, Any]) -> ActionMap:
        """From the ``action`` entry of ``rllib_policy.json``.

        Raises:
            ValueError: an entry is missing, unknown or of the wrong kind.
        """
        vectors = ("space_low", "space_high", "limits_low", "limits_high")
        flags = (
            "rllib_normalize_actions",
            "rllib_clip_actions",
            "env_normalize_actions",
        )
        unknown = sorted(set(record) - set(vectors) - set(flags))
        missing = sorted(set(vectors) - set(record))
        if unknown or missing:
            raise ValueError(f"action entries: unknown {unknown}, missing {missing}")
        try:
            low, high, lim_low, lim_high = (
                tuple(float(x) for x in record[k]) for k in vectors
            )
        except (TypeError, ValueError) as error:
            raise ValueError(
                f"action bounds must be lists of numbers: {error}"
            ) from None
        return cls(
            space_low=low,
            space_high=high,
            rllib_normalize_actions=bool(record.get("rllib_normalize_actions", True)),
            rllib_clip_actions=bool(record.get("rllib_clip_actions", False)),
            env_normalize_actions=bool(record.get("env_normalize_actions", False)),
            limits_low=lim_low,
            limits_high=lim_high,
        )

    @classmethod
    def for_space(cls, low: ArrayLike, high: ArrayLike) -> ActionMap:
        """RLlib's defaults over a module's action space (a bare checkpoint).

        A ``Box(-1, 1)`` space is taken as the env's ``normalize_actions=True``.
        """
        low_, high_ = np.asarray(low, dtype=float), np.asarray(high, dtype=float)
        normalized = bool(np.all(low_ == -1.0) and np.all(high_ == 1.0))
        return cls(
            space_low=tuple(float(x) for x in low_),
            space_high=tuple(float(x) for x in high_),
            env_normalize_actions=normalized,
        )


class RLlibPolicy:
    """A trained RLlib agent with the section 7 policy interface (deterministic).

    ``policy({agent: obs})`` runs each agent's module (one forward pass per
    module, over all of its agents). ``policy.act(obs)`` on bare arrays: with
    one module (shared), every row goes to it. With several (per-follower):
    if the last-but-one axis has exactly ``len(policy.agents)`` rows, row
    ``i`` is agent ``policy.agents[i]`` (the env's order ``robot_2, robot_3,
    ...``, as the evaluation harness stacks them); otherwise every row goes
    to the first follower's module (``default_module``). An agent the
    mapping does not know uses ``default_module`` too.

    Args:
        modules: Module id to RLModule (torch).
        mapping: Agent name to module id.
        default_module: The module for unknown agents and unmatched arrays.
        action_map: Module output to physical action.
        path: Where it was loaded from, for messages.
    """

    def __init__(
        self,
        modules: Mapping[str, Any],
        mapping: Mapping[str, str],
        default_module: str,
        action_map: ActionMap,
        path: str = "",
    ) -> None:
        missing = sorted(set(mapping.values()) - set(modules))
        if missing or default_module not in modules:
            raise ValueError(
                f"policy mapping names module(s) {missing or [default_module]} that "
                f"the checkpoint does not have ({sorted(modules)})"
            )
        self.modules = dict(modules)
        self.mapping = dict(mapping)
        self.agents = env_order(list(mapping))
        self.default_module = default_module
        self.action_map = action_map
        self.path = path
        self.name = f"rllib:{Path(path).name}" if path else "rllib"

    def _forward(self, module_id: str, obs: FloatArray) -> FloatArray:
        """Deterministic actions of one module for ``(m, 5)`` observations."""
        import torch

        module = self.modules[module_id]
        batch = {"obs": torch.as_tensor(obs, dtype=torch.float32)}
        with torch.no_grad():
            out = module.forward_inference(batch)
        dist_cls = module.get_inference_action_dist_cls()
        dist = dist_cls.from_logits(out["action_dist_inputs"]).to_deterministic()
        output = np.asarray(dist.sample().cpu().numpy(), dtype=np.float64)
        return self.action_map(output.reshape(obs.shape[0], -1)[:, :2])

    def module_for(self, agent: str) -> str:
        """The module id that drives ``agent``."""
        return self.mapping.get(agent, self.default_module)

    def act(self, obs: ArrayLike) -> FloatArray:
        """Actions ``(..., 2)`` for observations ``(..., 5)`` (rule: see the class)."""
        array = check_observation(obs)
        shape = array.shape[:-1]
        if len(self.modules) > 1 and len(shape) >= 1 and shape[-1] == len(self.agents):
            rows = array.reshape(-1, len(self.agents), 5)
            action = np.empty(rows.shape[:-1] + (2,))
            for i, agent in enumerate(self.agents):
                action[:, i] = self._forward(self.module_for(agent), rows[:, i])
            return action.reshape(shape + (2,))
        flat = array.reshape(-1, 5)
        if flat.shape[0] == 0:
            return np.zeros(shape + (2,))
        return self._forward(self.default_module, flat).reshape(shape + (2,))

    def __call__(self, observations: Mapping[str, Any]) -> dict[str, np.ndarray]:
        """``{agent: action}`` (float32, physical units) for ``{agent: obs}``."""
        agents = list(observations)
        groups: dict[str, list[str]] = {}
        for agent in agents:
            groups.setdefault(self.module_for(agent), []).append(agent)
        actions: dict[str, np.ndarray] = {}
        for module_id, members in groups.items():
            obs = check_observation(np.stack([observations[a] for a in members]))
            values = self._forward(module_id, obs.reshape(len(members), 5))
            for agent, value in zip(members, values, strict=True):
                actions[agent] = value.astype(np.float32)
        return {a: actions[a] for a in agents}

    def reset(self) -> None:
        """No per-episode state."""

    def __repr__(self) -> str:
        return (
            f"RLlibPolicy(modules={sorted(self.modules)}, "
            f"mapping={self.mapping}, path={self.path!r})"
        )


def is_rllib_checkpoint(path: str | Path) -> bool:
    """Whether ``path`` is a directory ``load_rllib_policy`` can load.

    True for ``train_rllib``'s output (``rllib_policy.json``) and for a bare
    RLlib algorithm checkpoint (``rllib_checkpoint.json``). Needs no Ray.
    """
    directory = Path(path)
    return directory.is_dir() and (
        (directory / RLLIB_POLICY_FILE).is_file()
        or (directory / RLLIB_CHECKPOINT_FILE).is_file()
    )


def _read_record(directory: Path) -> dict[str, Any] | None:
    marker = directory / RLLIB_POLICY_FILE
    if not marker.is_file():
        return None
    try:
        record = json.loads(marker.read_text())
    except (OSError, json.JSONDecodeError) as error:
        raise ValueError(
            f"{marker} is not a valid RLlib policy file: {error}"
        ) from error
    if not isinstance(record, dict) or record.get("format") != FORMAT:
        raise ValueError(f"{marker} is not a {FORMAT} file")
    missing = [k for k in ("policy_mapping", "modules", "action") if k not in record]
    if missing:
        raise ValueError(f"{marker} lacks {missing}")
    if int(record.get("format_version", 0)) > FORMAT_VERSION:
        raise ValueError(
            f"{marker} has format version {record['format_version']}; this install "
            f"reads up to {FORMAT_VERSION}: upgrade formation-env"
        )
    return record


def _bare_checkpoint_modules(directory: Path) -> dict[str, str]:
    """Module id to its directory, for an RLlib checkpoint without our marker."""
    rl_module = directory / Path(_module_dir("x")).parent
    if not rl_module.is_dir():
        raise ValueError(
            f"{directory} is an RLlib checkpoint without RLModules under {rl_module} "
            "(only new-API-stack algorithm checkpoints are supported)"
        )
    found = sorted(p.name for p in rl_module.iterdir() if p.is_dir())
    if not found:
        raise ValueError(f"{directory}: no RLModule in {rl_module}")
    return {m: _module_dir(m) for m in found}


def load_rllib_policy(path: str | Path) -> RLlibPolicy:
    """Load a trained RLlib agent as a deterministic section 7 policy.

    ``path`` is ``train_rllib``'s output directory (its ``rllib_policy.json``
    gives the mapping and the action map), or a bare RLlib algorithm
    checkpoint from one's own PPO script over ``ParallelPettingZooEnv(
    formation_env.parallel_env(...))`` (new API stack). For a bare checkpoint:
    one module drives every agent; several must be named like the agents
    (``robot_2``, ...); actions follow RLlib's defaults (``normalize_actions``
    over the module's action space, a ``Box(-1, 1)`` space meaning the env's
    ``normalize_actions=True``). For anything else, write an
    ``rllib_policy.json`` beside it (the format ``train_rllib`` writes).
    Needs Ray RLlib (not a running Ray instance).

    Raises:
        ImportError: Ray RLlib is not installed (the ``rllib`` extra).
        FileNotFoundError: ``path`` is not a directory of either kind.
        ValueError: the files are there but not a loadable agent.
    """
    directory = Path(path)
    if not is_rllib_checkpoint(directory):
        raise FileNotFoundError(
            f"no RLlib agent at {str(path)!r}: give the directory of "
            f"`formation train --backend rllib` (with {RLLIB_POLICY_FILE}) or an "
            f"RLlib algorithm checkpoint (with {RLLIB_CHECKPOINT_FILE})"
        )
    require_rllib()
    from ray.rllib.core.rl_module.rl_module import RLModule

    record = _read_record(directory)
    if record is not None:
        module_dirs: dict[str, str] = dict(record["modules"])
        mapping: dict[str, str] = dict(record["policy_mapping"])
        default = str(
            record.get("default_module") or mapping[env_order(list(mapping))[0]]
        )
    else:
        module_dirs = _bare_checkpoint_modules(directory)
        default = ""
    modules: dict[str, Any] = {}
    for module_id, relative in module_dirs.items():
        location = directory / relative
        try:
            modules[module_id] = RLModule.from_checkpoint(str(location.resolve()))
        except Exception as error:  # RLlib raises many kinds on a bad checkpoint
            raise ValueError(
                f"cannot load RLModule {module_id!r} from {location}: {error}"
            ) from error
    if record is not None:
        action_map = ActionMap.from_record(record["action"])
    else:
        ids = sorted(modules)
        if len(ids) == 1:
            mapping, default = {}, ids[0]
        elif all(_robot_number(m)[0] != sys.maxsize for m in ids):
            mapping = {m: m for m in ids}
            default = env_order(ids)[0]
        else:
            raise ValueError(
                f"{directory} has modules {ids}: which agent uses which is unknown; "
                f"write a {RLLIB_POLICY_FILE} with a policy_mapping beside it"
            )
        space = modules[default].action_space
        action_map = ActionMap.for_space(space.low, space.high)
    return RLlibPolicy(modules, mapping, default, action_map, str(directory))


# ---------------------------------------------------------------------- CLI


def add_rllib_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``--backend rllib`` options to the ``formation train`` parser.

    Adds ``--policies``, ``--num-env-runners``, ``--address``,
    ``--iterations``, ``--train-batch-size``, ``--checkpoint-every``,
    ``--num-cpus`` and, unless the parser has it, ``--option KEY=VALUE``;
    ``run_rllib_training`` reads them with the train command's
    ``--scenario``, ``--timesteps``, ``--out`` and ``--seed``.
    """
    group = parser.add_argument_group(
        "RLlib backend (--backend rllib; needs the rllib extra)"
    )
    group.add_argument(
        "--policies",
        choices=POLICY_LAYOUTS,
        default="shared",
        help="one policy shared by every follower, or one per follower "
        "(default shared)",
    )
    group.add_argument(
        "--num-env-runners",
        type=int,
        default=0,
        metavar="K",
        help="Ray actors that sample episodes (default 0: the driver samples)",
    )
    group.add_argument(
        "--address",
        default=None,
        metavar="ADDR",
        help="run on this Ray cluster: 'auto' (a cluster this node belongs to, "
        "started with `ray start`), HOST:6379, or ray://HOST:10001 (Ray Client); "
        "default: start a local Ray instance for the run",
    )
    group.add_argument(
        "--iterations",
        type=int,
        default=None,
        metavar="N",
        help="training iterations (with --timesteps too: the first reached)",
    )
    group.add_argument(
        "--train-batch-size",
        type=int,
        default=RLlibPPOConfig.train_batch_size,
        metavar="N",
        help=f"env steps per iteration (default {RLlibPPOConfig.train_batch_size})",
    )
    group.add_argument(
        "--checkpoint-every",
        type=int,
        default=None,
        metavar="N",
        help="also save the checkpoint every N iterations (default: at the end)",
    )
    group.add_argument(
        "--num-cpus",
        type=int,
        default=None,
        metavar="N",
        help="CPUs of the local Ray instance (default: all; not with --address)",
    )
    if "--option" not in parser._option_string_actions:
        add_option_argument(
            group,
            "an env or scenario option, e.g. n_robots=4 (repeatable; default: "
            "the scenario_options of agents/config/SCENARIO.yaml, as for sb3)",
        )


def default_env_options(scenario: str) -> dict[str, Any]:
    """The ``scenario_options`` of ``agents/config/SCENARIO.yaml``, if there is one.

    The same training set-up as the SB3 backend, so agents of both compare.
    """
    path = Path(__file__).resolve().parent / "config" / f"{scenario}.yaml"
    if not path.is_file():
        return {}
    import yaml

    raw = yaml.safe_load(path.read_text()) or {}
    options = raw.get("scenario_options") or {}
    return dict(options) if isinstance(options, dict) else {}


def run_rllib_training(
    args: argparse.Namespace, parser: argparse.ArgumentParser | None = None
) -> int:
    """Run ``formation train --backend rllib`` from parsed arguments.

    Reads ``args.scenario``, ``args.out``, ``args.seed``, ``args.timesteps``,
    ``args.options`` (a list of ``(key, value)``), ``args.progress`` and
    ``args.command_line`` where the train parser has them, and the options of
    ``add_rllib_arguments``. Errors go to ``parser.error`` (exit 2) when a
    parser is given, else they are raised.

    Returns:
        0 on success.
    """
    scenario = getattr(args, "scenario", None) or "random"
    iterations = getattr(args, "iterations", None)
    timesteps = getattr(args, "timesteps", None)
    try:
        if iterations is None and timesteps is None:
            raise ValueError("--backend rllib needs --iterations or --timesteps")
        sb3_only = [
            flag
            for flag, name in (("--resume", "resume"), ("--config", "config"))
            if getattr(args, name, None)
        ]
        if getattr(args, "kind", None) not in (None, "ppo"):
            sb3_only.append("--kind")
        if sb3_only:
            raise ValueError(
                f"{', '.join(sb3_only)}: for --backend sb3 only (RLlib's options: "
                "--policies, --num-env-runners, --address, --iterations, "
                "--train-batch-size, --checkpoint-every)"
            )
        batch = int(getattr(args, "train_batch_size", RLlibPPOConfig.train_batch_size))
        ppo = RLlibPPOConfig(
            train_batch_size=batch,
            minibatch_size=min(RLlibPPOConfig.minibatch_size, batch),
        )
        options = {
            **default_env_options(scenario),
            **dict(getattr(args, "options", None) or []),
        }
        result = train_rllib(
            scenario=scenario,
            out=getattr(args, "out", None) or "runs/rllib",
            iterations=iterations,
            timesteps=timesteps,
            seed=getattr(args, "seed", 0) or 0,
            policies=getattr(args, "policies", "shared"),
            num_env_runners=getattr(args, "num_env_runners", 0),
            address=getattr(args, "address", None),
            env_options=options,
            ppo=ppo,
            checkpoint_every=getattr(args, "checkpoint_every", None),
            num_cpus=getattr(args, "num_cpus", None),
            command=getattr(args, "command_line", None),
            log=print if getattr(args, "progress", True) else None,
        )
    except (ImportError, ValueError, FileExistsError) as error:
        if parser is None:
            raise
        parser.error(str(error))
    per_iteration = (
        result.seconds / result.iterations if result.iterations else float("nan")
    )
    print(
        f"trained {result.iterations} iterations ({result.agent_steps} agent steps) "
        f"in {result.seconds:.1f} s ({per_iteration:.2f} s/iteration); wrote "
        f"{result.out} (evaluate with: formation evaluate --policy {result.out})"
    )
    return 0
