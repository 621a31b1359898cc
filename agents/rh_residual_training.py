"""Training the residual over ``rhlf-rh`` (``formation train --kind ppo-rh-residual``).

PPO (stable-baselines3) on ``agents.FormationVecEnv`` of ``random``, one
shared policy for every follower, as ``agents.training``, with three
differences:

* the env's actions are ``rhlf-rh``'s plus the policy's residual
  (``agents.rh_residual.RHResidualHead``, through ``agents.residual.
  ResidualActions``);
* the actor's output layer starts at zero: the deterministic policy *is*
  ``rhlf-rh`` at step 0;
* every ``eval_every`` steps the deterministic policy is scored on the
  validation seeds (``VALIDATION_SEED_START + k``, ``random`` at its
  defaults plus the command's options, never ``paper`` nor the held-out
  seeds) by the median over seeds of ``J / J_rhlf-rh``; each scored policy
  is kept in ``OUT/checkpoints/snapshots/step_N`` and the best one (the
  earliest among equals, so step 0, ``rhlf-rh`` itself, if nothing beats it)
  is the agent written to ``OUT``.

``train.json`` records the command, the seed, the wall time, the validation
curve (step, wall seconds, median ratio, mean ``J``) and the chosen step.
"""

from __future__ import annotations

import json
import shlex
import shutil
import sys
import time
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

from formation_env.batch import BatchedFormationEnv
from formation_env.config import split_options
from formation_env.files import atomic_path, atomic_write_text
from formation_env.reading import shorten

from .checkpoints import clear_earlier_run, training_folder
from .network import ACTOR_FILE, ActorNetwork
from .policy import MODEL_FILE, POLICY_FILE
from .rh_residual import (
    KIND,
    VALIDATION_SEED_START,
    RHResidualHead,
    receding_horizon_base,
    save_rh_residual,
)
from .training import (
    CONFIG_DIR,
    MAX_FORMATIONS,
    TrainConfig,
    TrainResult,
    make_vec_env,
    new_model,
    read_recipe,
)

CONFIG_FILE = CONFIG_DIR / "rh-residual.yaml"
"""The recipe's hyperparameters."""

SNAPSHOTS = Path("checkpoints") / "snapshots"
"""Where the scored policies are kept, under ``OUT``."""


@dataclass(frozen=True)
class RHResidualConfig:
    """The recipe: PPO's set-up (``agents.training.TrainConfig``) and validation.

    Attributes:
        ppo: PPO hyperparameters, the env set-up and ``residual_scale``.
        eval_every: Env steps between validations (at a rollout's start).
        validation_seeds: How many validation seeds.
        critic_warmup: Env steps over which only the value function learns
            (the actor frozen at ``rhlf-rh``), so that the first policy
            updates follow advantages of a fitted critic (0: none).
    """

    ppo: TrainConfig
    eval_every: int = 250_000
    validation_seeds: int = 48
    critic_warmup: int = 0

    def __post_init__(self) -> None:
        for name in ("eval_every", "validation_seeds", "critic_warmup"):
            value = getattr(self, name)
            low = 0 if name == "critic_warmup" else 1
            if not isinstance(value, int) or isinstance(value, bool) or value < low:
                kind = "an integer >= 0" if low == 0 else "a positive integer"
                raise ValueError(f"config {name} must be {kind}, got {shorten(value)}")
        if self.validation_seeds > MAX_FORMATIONS:
            raise ValueError(
                f"config validation_seeds must be at most {MAX_FORMATIONS:,} (an "
                f"episode each, stepped at once), got {self.validation_seeds:,}"
            )

    @classmethod
    def from_yaml(cls, path: str | Path) -> RHResidualConfig:
        """Read the recipe (``read_recipe``); unknown keys are refused."""
        path = Path(path)
        raw = read_recipe(path)
        own = {f.name for f in fields(cls)} - {"ppo"}
        ppo_keys = {f.name for f in fields(TrainConfig)} - {"kind"}
        unknown = sorted(set(raw) - own - ppo_keys)
        if unknown:
            raise ValueError(
                f"{path}: unknown key(s) {unknown}; the keys are "
                f"{sorted(own | ppo_keys)}"
            )
        ppo = {k: v for k, v in raw.items() if k in ppo_keys}
        if "net_arch" in ppo:
            if not isinstance(ppo["net_arch"], list):
                raise ValueError(f"{path}: net_arch must be a list of layer widths")
            ppo["net_arch"] = tuple(ppo["net_arch"])
        try:
            return cls(
                ppo=TrainConfig(**ppo), **{k: v for k, v in raw.items() if k in own}
            )
        except ValueError as error:
            raise ValueError(f"{path}: {error}") from None

    def record(self) -> dict[str, Any]:
        """The recipe as JSON-ready values (``kind`` is this module's)."""
        ppo = {
            k: list(v) if isinstance(v, tuple) else v
            for k, v in asdict(self.ppo).items()
        }
        ppo["kind"] = KIND
        own = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "ppo"}
        return {**ppo, **own}


class _BaseActionHead:
    """``ResidualActions``' head: the residual added to ``rhlf-rh`` at the obs."""

    def __init__(self, head: RHResidualHead) -> None:
        self.head = head
        self.base = receding_horizon_base()

    def to_action(self, output: np.ndarray, obs: np.ndarray) -> np.ndarray:
        return self.head.to_action(output, self.base.act(obs))


def episode_costs(
    act: Any,
    seeds: list[int],
    scenario: str = "random",
    options: dict[str, Any] | None = None,
) -> np.ndarray:
    """Total ``J`` (9) of ``act`` on each seed's episode, all stepped as one batch.

    ``act`` maps ``(N, 5)`` observations to ``(N, 2)`` physical actions. The
    episodes are the ones ``formation_env.parallel_env(scenario).reset(seed=s)``
    draws (``BatchedFormationEnv``); they must all have the same length (true
    of ``random``).
    """
    env_options, scenario_options = split_options(dict(options or {}))
    env = BatchedFormationEnv(
        len(seeds), scenario, scenario_options, auto_reset=False, **env_options
    )
    try:
        obs = env.reset(seed=list(seeds))
        total = np.zeros(len(seeds))
        while True:
            flat = np.asarray(obs, dtype=np.float64).reshape(-1, 5)
            out = env.step(np.asarray(act(flat)).reshape(obs.shape[:-1] + (2,)))
            total -= out.reward.sum(axis=1)
            ended = out.truncated | out.terminated
            if ended.all():
                return total
            if ended.any():
                raise ValueError(
                    f"the validation episodes of {scenario!r} end at different steps"
                )
            obs = out.observation
    finally:
        env.close()


def train(
    scenario: str = "random",
    timesteps: int = 3_000_000,
    out: str | Path = "runs/ppo-rh-residual",
    *,
    seed: int = 0,
    config: str | Path | None = None,
    resume: bool = False,
    trust_pickles: bool = False,
    overwrite: bool = False,
    progress: bool = True,
    kind: str | None = KIND,
    scenario_options: dict[str, Any] | None = None,
    command: str | None = None,
    log: Any = None,
) -> TrainResult:
    """Train the residual over ``rhlf-rh`` and write the best validated agent.

    The arguments are ``agents.training.train``'s (``formation train``).

    Raises:
        FileExistsError: ``out`` holds a run and not ``overwrite``.
        ValueError: a bad config, ``resume`` (these runs start over), or
            ``kind`` other than ``"ppo-rh-residual"``.
    """
    import torch
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import VecMonitor

    from .residual import ResidualActions

    if kind not in (None, KIND):
        raise ValueError(f"this trainer makes {KIND!r} agents, not {kind!r}")
    if not isinstance(timesteps, int) or isinstance(timesteps, bool) or timesteps <= 0:
        raise ValueError(f"timesteps must be a positive integer, got {timesteps!r}")
    if resume:
        raise ValueError(
            f"{KIND} runs do not resume (they take minutes): start over with "
            "--overwrite"
        )
    say = log or (lambda line: print(line, file=sys.stderr))
    cfg = RHResidualConfig.from_yaml(config if config is not None else CONFIG_FILE)
    ppo_cfg = cfg.ppo
    extra = dict(scenario_options or {})
    out = Path(out)
    record_command = command or " ".join(shlex.quote(a) for a in sys.argv)
    names = (ACTOR_FILE, POLICY_FILE, MODEL_FILE, "train.json", "checkpoints")
    with training_folder(out, scenario, config):
        clear_earlier_run(out, [out / n for n in names], overwrite)
        torch.set_num_threads(1)
        base = receding_horizon_base()
        seeds = [VALIDATION_SEED_START + k for k in range(cfg.validation_seeds)]
        base_j = episode_costs(base.act, seeds, scenario, extra)
        head = RHResidualHead(residual_scale=ppo_cfg.residual_scale)
        raw = make_vec_env(scenario, ppo_cfg, seed, extra)  # kind ppo: no wrapper
        monitor = VecMonitor(ResidualActions(raw, _BaseActionHead(head)))  # type: ignore[arg-type]
        try:
            venv, model = new_model(monitor, ppo_cfg, seed)
            with torch.no_grad():  # the deterministic policy starts at rhlf-rh
                action_net: Any = model.policy.action_net
                action_net.weight.zero_()
                action_net.bias.zero_()
            _freeze_actor(model, cfg.critic_warmup > 0)
            return _run(
                model,
                venv,
                BaseCallback,
                cfg,
                head,
                seeds,
                base_j,
                out,
                timesteps,
                seed,
                scenario,
                extra,
                progress,
                record_command,
                say,
            )
        finally:
            monitor.close()


def _actor_parameters(model: Any) -> list[Any]:
    policy = model.policy
    return [
        *policy.mlp_extractor.policy_net.parameters(),
        *policy.action_net.parameters(),
        policy.log_std,
    ]


def _freeze_actor(model: Any, frozen: bool) -> None:
    """Freeze (or free) the actor and its noise; the critic always learns."""
    for parameter in _actor_parameters(model):
        parameter.requires_grad_(not frozen)


def _snapshot(
    model: Any, venv: Any, head: RHResidualHead
) -> tuple[ActorNetwork, RHResidualHead]:
    stats = venv.obs_rms
    now = RHResidualHead(
        residual_scale=head.residual_scale,
        obs_mean=tuple(float(x) for x in stats.mean),
        obs_var=tuple(float(x) for x in stats.var),
        clip_obs=float(venv.clip_obs),
        epsilon=float(venv.epsilon),
    )
    return ActorNetwork.from_sb3(model), now


def _run(
    model: Any,
    venv: Any,
    BaseCallback: Any,
    cfg: RHResidualConfig,
    head: RHResidualHead,
    seeds: list[int],
    base_j: np.ndarray,
    out: Path,
    timesteps: int,
    seed: int,
    scenario: str,
    extra: dict[str, Any],
    progress: bool,
    command: str,
    say: Any,
) -> TrainResult:
    from .rh_residual import RHResidualPolicy

    snapshots = out / SNAPSHOTS
    curve: list[dict[str, Any]] = []
    start = time.perf_counter()
    best: dict[str, Any] = {}

    def validate() -> None:
        steps = int(model.num_timesteps)
        actor, now = _snapshot(model, venv, head)
        policy = RHResidualPolicy(actor, now)
        costs = episode_costs(policy.act, seeds, scenario, extra)
        ratio = float(np.median(costs / base_j))
        folder = snapshots / f"step_{steps:010d}"
        save_rh_residual(folder, actor, now)
        entry = {
            "step": steps,
            "seconds": round(time.perf_counter() - start, 1),
            "median_ratio": round(ratio, 6),
            "mean_J": round(float(np.mean(costs)), 6),
            "snapshot": str(folder.relative_to(out)),
        }
        curve.append(entry)
        if not best or ratio < best["median_ratio"]:
            best.update(entry)
        say(
            f"{KIND}: step {steps}: validation median J / J_rhlf-rh {ratio:.4f}, "
            f"mean J {entry['mean_J']:.4f} ({entry['seconds']:.0f} s)"
        )

    class Validation(BaseCallback):
        """Score the deterministic policy every ``eval_every`` steps."""

        def __init__(self) -> None:
            super().__init__()
            self.last = 0

        def _on_rollout_start(self) -> None:
            if self.model.num_timesteps >= cfg.critic_warmup:
                _freeze_actor(self.model, False)
            if self.model.num_timesteps - self.last >= cfg.eval_every:
                validate()
                self.last = self.model.num_timesteps

        def _on_step(self) -> bool:
            return True

    validate()  # step 0: rhlf-rh itself (ratio 1)
    model.learn(
        total_timesteps=timesteps,
        callback=Validation(),
        progress_bar=progress,
    )
    if curve[-1]["step"] != int(model.num_timesteps):
        validate()
    seconds = time.perf_counter() - start
    with atomic_path(out / MODEL_FILE) as tmp:
        model.save(tmp)
    chosen = out / best["snapshot"]
    for name in (ACTOR_FILE, POLICY_FILE):
        shutil.copyfile(chosen / name, out / name)
    steps = int(model.num_timesteps)
    record = {
        "command": command,
        "scenario": scenario,
        "seed": seed,
        "timesteps": steps,
        "requested_timesteps": timesteps,
        "train_seconds_this_run": round(seconds, 1),
        "options": {
            k: list(v) if isinstance(v, tuple) else v for k, v in extra.items()
        },
        "config": cfg.record(),
        "validation": {
            "seeds": f"random {seeds[0]} ... {seeds[-1]}",
            "rhlf_rh_mean_J": round(float(np.mean(base_j)), 6),
            "chosen_step": best["step"],
            "chosen_median_ratio": best["median_ratio"],
            "curve": curve,
        },
    }
    atomic_write_text(out / "train.json", json.dumps(record, indent=2))
    say(
        f"{KIND}: kept step {best['step']} (validation median J / J_rhlf-rh "
        f"{best['median_ratio']:.4f})"
    )
    return TrainResult(out=out, timesteps=steps, seconds=seconds, steps_this_run=steps)
